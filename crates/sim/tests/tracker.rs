//! Tests of the simulated laser tracker: noise statistics against its model,
//! frames, determinism.
#![allow(clippy::unwrap_used)]

use calib::instrument::TrackerModel;
use geom::{Point3, Vector3};
use nalgebra::Isometry3;
use sim::tracker::{SimTracker, beam_axes};

fn station() -> Isometry3<f64> {
    Isometry3::new(
        Vector3::new(1200.0, 14000.0, 900.0),
        Vector3::new(0.1, 0.05, 1.2),
    )
}

#[test]
fn noise_matches_the_model_radially_and_transversely() {
    let mut t = SimTracker::new(station(), TrackerModel::at500(), 42);
    let dir = Vector3::new(0.6, -0.48, 0.64).normalize();
    let in_tracker = Point3::from(dir * 8000.0);
    let point = t.world_from_tracker * in_tracker;
    let exact = t.exact(&point);
    assert!((exact - in_tracker).norm() < 1e-9);
    let (radial, t1, t2) = beam_axes(&exact.coords);
    let n = 5000;
    let mut comps = [Vec::new(), Vec::new(), Vec::new()];
    for _ in 0..n {
        let e = t.measure(&point) - exact;
        for (c, u) in comps.iter_mut().zip([radial, t1, t2]) {
            c.push(e.dot(&u));
        }
    }
    let sr = t.model.sigma_distance_mm(8.0);
    let st = t.model.sigma_transverse_mm(8.0);
    for (k, (c, sigma)) in comps.iter().zip([sr, st, st]).enumerate() {
        let mean = c.iter().sum::<f64>() / n as f64;
        let sd = (c.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n as f64 - 1.0)).sqrt();
        assert!(
            (sd / sigma - 1.0).abs() < 0.05,
            "axis {k}: sd {sd} vs model {sigma}"
        );
        assert!(
            mean.abs() < 3.0 * sigma / (n as f64).sqrt(),
            "axis {k}: bias {mean}"
        );
    }
    // Radial noise is much smaller than transverse at 8 m, as the AT500 spec says.
    assert!(sr < st / 3.0);
}

#[test]
fn exact_is_the_point_in_the_tracker_frame() {
    let t = SimTracker::new(station(), TrackerModel::at500(), 1);
    let p = Point3::new(500.0, 12000.0, 2000.0);
    let back = t.world_from_tracker * t.exact(&p);
    assert!((back - p).norm() < 1e-9);
    assert!((t.exact(&t.station_in_world())).coords.norm() < 1e-9);
}

#[test]
fn same_seed_same_numbers_different_seed_different() {
    let p = Point3::new(4000.0, 10000.0, 1500.0);
    let mut a = SimTracker::new(station(), TrackerModel::at500(), 9);
    let mut b = SimTracker::new(station(), TrackerModel::at500(), 9);
    let mut c = SimTracker::new(station(), TrackerModel::at500(), 10);
    let ma: Vec<_> = (0..20).map(|_| a.measure(&p)).collect();
    let mb: Vec<_> = (0..20).map(|_| b.measure(&p)).collect();
    let mc: Vec<_> = (0..20).map(|_| c.measure(&p)).collect();
    assert_eq!(ma, mb);
    assert_ne!(ma, mc);
}

#[test]
fn odd_points_do_not_panic() {
    let mut t = SimTracker::new(Isometry3::identity(), TrackerModel::at500(), 1);
    // At the station: the model's beam is Z; the noise is the constant part.
    let m = t.measure(&Point3::origin());
    assert!(m.coords.norm() < 1.0);
    let nan = t.measure(&Point3::new(f64::NAN, 0.0, 0.0));
    assert!(nan.x.is_nan());
    let inf = t.measure(&Point3::new(f64::INFINITY, 0.0, 0.0));
    assert!(!inf.x.is_finite());
}

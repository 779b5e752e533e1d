//! End to end: a tracker session measured on the twin, calibrated by the
//! `calib` workflows, scored against the twin's ground truth. The pair
//! calibration's error must be consistent with the error it predicts.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use calib::pair::PairOptions;
use calib::session::calibrate_session;
use geom::Point3;
use sim::session::{SessionSpec, common_points_in_base1, generate, write};

/// The session of the shipped twin cell under `seed`.
fn twin_session(seed: u64) -> SessionSpec {
    let config = cellconfig::CellConfig::parse(
        sim::twin::TWIN_CELL_TOML,
        std::path::Path::new("data/cell/twin.toml"),
    )
    .unwrap();
    SessionSpec::for_cell(&config.layout, seed)
}

#[test]
fn sessions_are_deterministic() {
    let spec = twin_session(2016);
    let (a, _) = generate(&spec).unwrap();
    let (b, _) = generate(&spec).unwrap();
    assert_eq!(a, b);
    let (c, _) = generate(&SessionSpec { seed: 7, ..spec }).unwrap();
    assert_ne!(a, c);
    let names: Vec<&str> = a.iter().map(|(n, _)| n.as_str()).collect();
    for f in [
        "robot1_plane.csv",
        "robot1_circle.csv",
        "robot1_xpoint.csv",
        "robot1_rail.csv",
        "robot2_plane.csv",
        "robot2_circle.csv",
        "robot2_xpoint.csv",
        "robot2_rail.csv",
        "common1.csv",
        "common2.csv",
        "validate1.csv",
        "validate2.csv",
        "truth.json",
    ] {
        assert!(names.contains(&f), "{f} missing");
    }
    // The common points are each tracker's raw measurements, in its own frame:
    // nothing in the files has seen a true base frame.
    for f in [
        "base1.csv",
        "base2.csv",
        "validate_base1.csv",
        "validate_base2.csv",
    ] {
        assert!(
            !names.contains(&f),
            "{f} written: points through a true base"
        );
    }
}

#[test]
fn calibration_on_the_twin_matches_truth_within_its_prediction() {
    let seeds = 6;
    let (mut sum_centroid, mut sum_far) = (0.0, 0.0);
    let (mut pred_centroid, mut pred_far) = (0.0, 0.0);
    for seed in 0..seeds {
        let spec = twin_session(seed);
        let (files, truth) = generate(&spec).unwrap();
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), &files).unwrap();
        let s = calibrate_session(
            dir.path(),
            &PairOptions::default(),
            "twin",
            "2026-01-01T00:00:00Z",
        )
        .unwrap();

        // Base frames: the paper's construction recovers the twin's true bases.
        for (k, t) in [(0, truth.tracker_from_base1), (1, truth.tracker_from_base2)] {
            let b = s.bases[k].as_ref().unwrap();
            let dp = (b.tracker_from_base.translation.vector - t.translation.vector).norm();
            let dr = b.tracker_from_base.rotation.angle_to(&t.rotation);
            assert!(
                dp < 0.3,
                "seed {seed} robot {}: origin off by {dp} mm",
                k + 1
            );
            // The mounting-hole point at A1 = 0 sits where A1's gearbox
            // left it: half its 1 arcmin lost motion (1.45e-4 rad) turns
            // the constructed X axis.
            assert!(
                dr < 2e-4,
                "seed {seed} robot {}: rotation off by {dr} rad",
                k + 1
            );
            assert!(b.warnings.is_empty(), "{:?}", b.warnings);
        }

        // Pair: the error of mapping exact points, next to the prediction.
        let est = s.pair.base1_from_base2;
        let pts = common_points_in_base1();
        let centroid = Point3::from(
            pts.iter().map(|p| p.coords).sum::<nalgebra::Vector3<f64>>() / pts.len() as f64,
        );
        let far = s.pair.workspace_worst_corner;
        for (target, sum) in [(centroid, &mut sum_centroid), (far, &mut sum_far)] {
            let in2 = truth.base1_from_base2.inverse() * target;
            *sum += (est * in2 - target).norm_squared();
        }
        pred_centroid += s.pair.predicted_centroid_mm.powi(2);
        pred_far += s.pair.predicted_workspace_worst_mm.powi(2);
        assert!(s.pair.outliers.is_empty());
        // The chain: both base frames' covariances are in the prediction.
        assert_eq!(s.pair.bases_included, [true, true]);
        assert!(s.pair.predicted_from_bases_mm[1] > 0.0);

        // Coincidence test: the corrected robots agree to about half a mm.
        // (0.3 mm with kinematic errors only: the one correction move turns
        // A1 back through its 1 arcmin lost motion, a few tenths of a mm at
        // the flange, which a single correction cannot take out.)
        let v = s.validation.as_ref().unwrap();
        assert!(
            v.mean_distance_mm < 0.8,
            "seed {seed}: mean coincidence {}",
            v.mean_distance_mm
        );
        assert_eq!(v.iso9283.len(), 2);
    }
    let ratio_centroid = (sum_centroid / pred_centroid).sqrt();
    let ratio_far = (sum_far / pred_far).sqrt();
    // Six sessions: the RMS ratio is a rough statistic, so the band is wide;
    // an error model off by a factor of two would still fail it.
    assert!(
        (0.4..2.0).contains(&ratio_centroid),
        "centroid: measured/predicted {ratio_centroid}"
    );
    // At the far corner the prediction is conservative (these six sessions
    // measure a third to a half of it): the band's lower end allows that; an
    // optimistic prediction, the dangerous error, still fails at 2.
    assert!(
        (0.3..2.0).contains(&ratio_far),
        "far corner: measured/predicted {ratio_far} (centroid {ratio_centroid})"
    );
}

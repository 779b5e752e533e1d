//! Tests of the simulated fuselage panel: hole geometry, ids, reference
//! holes, fixture error, exact ray intersection against a brute-force march.
#![allow(clippy::unwrap_used)]

use std::collections::HashSet;

use geom::{Point3, Vector3};
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::panel::{PanelSpec, SimPanel};
use sim::robot::SimError;

fn placement() -> Isometry3<f64> {
    Isometry3::new(
        Vector3::new(2500.0, 15000.0, 1600.0),
        Vector3::new(0.05, -0.1, 3.0),
    )
}

fn panel() -> SimPanel {
    SimPanel::new(PanelSpec::default(), placement(), 2.0, 0.3, 17).unwrap()
}

#[test]
fn holes_lie_on_the_outer_surface_with_radial_normals() {
    let p = panel();
    let r = p.spec.radius_mm;
    for h in &p.holes {
        let from_axis = Vector3::new(h.position.x + r, 0.0, h.position.z);
        assert!((from_axis.norm() - r).abs() < 1e-9, "{}", h.id);
        assert!(
            (h.normal.into_inner() - from_axis / r).norm() < 1e-12,
            "{}",
            h.id
        );
        assert!(h.position.y.abs() <= p.spec.length_mm / 2.0);
        assert!(h.position.z.atan2(h.position.x + r).abs() <= p.spec.arc_deg.to_radians() / 2.0);
        assert_eq!(h.diameter_mm, 4.8);
    }
    // The middle of the panel is the origin, normal X.
    let (o, n) = p.spec.outer_surface_at(0.0, 0.0);
    assert!(o.coords.norm() < 1e-12 && (n.into_inner() - Vector3::x()).norm() < 1e-12);
}

#[test]
fn ids_are_unique_and_counted() {
    let p = panel();
    let ids: HashSet<&str> = p.holes.iter().map(|h| h.id.as_str()).collect();
    assert_eq!(ids.len(), p.holes.len());
    assert_eq!(p.holes.len(), 4 * 48 + 4);
    assert_eq!(p.reference_holes().count(), 4);
    assert!(p.hole("R01C001").is_ok() && p.hole("REF4").is_ok());
    assert_eq!(
        p.hole("R99C999").unwrap_err(),
        SimError::UnknownHole {
            id: "R99C999".into()
        }
    );
    assert!(matches!(
        p.hole_true_in_world("nope"),
        Err(SimError::UnknownHole { .. })
    ));
}

#[test]
fn reference_holes_are_outside_the_production_pattern() {
    for refs in [4, 8] {
        let spec = PanelSpec {
            reference_holes: refs,
            ..PanelSpec::default()
        };
        let p = SimPanel::new(spec, placement(), 0.0, 0.0, 1).unwrap();
        let r = spec.radius_mm;
        let arc = |h: &sim::panel::Hole| r * h.position.z.atan2(h.position.x + r);
        let max_y = p
            .production_holes()
            .map(|h| h.position.y.abs())
            .fold(0.0, f64::max);
        let max_arc = p
            .production_holes()
            .map(|h| arc(h).abs())
            .fold(0.0, f64::max);
        assert_eq!(p.reference_holes().count(), refs);
        for (k, h) in p.reference_holes().enumerate() {
            let (y, a) = (h.position.y.abs(), arc(h).abs());
            assert!(
                y > max_y + 1.0 || a > max_arc + 1.0,
                "{} inside the pattern",
                h.id
            );
            if k < 4 {
                // Corners: outside in both directions.
                assert!(y > max_y + 1.0 && a > max_arc + 1.0, "{}", h.id);
            }
        }
    }
}

#[test]
fn fixture_error_has_the_requested_size() {
    for (mm, deg, seed) in [(2.0, 0.3, 1), (0.5, 0.05, 2), (10.0, 1.0, 3)] {
        let p = SimPanel::new(PanelSpec::default(), placement(), mm, deg, seed).unwrap();
        let e = p.fixture_error();
        assert!((e.translation.vector.norm() - mm).abs() < 1e-9);
        assert!((e.rotation.angle().to_degrees() - deg).abs() < 1e-9);
        let (nom, _) = p.hole_nominal_in_world("R02C010").unwrap();
        let (tru, n) = p.hole_true_in_world("R02C010").unwrap();
        let h = p.hole("R02C010").unwrap();
        assert!((tru - p.world_from_panel_true * h.position).norm() < 1e-9);
        assert!((n.into_inner() - p.world_from_panel_true * h.normal.into_inner()).norm() < 1e-12);
        assert!((nom - tru).norm() > 0.0);
    }
    let exact = SimPanel::new(PanelSpec::default(), placement(), 0.0, 0.0, 5).unwrap();
    assert_eq!(exact.world_from_panel_true, exact.world_from_panel_nominal);
    let a = SimPanel::new(PanelSpec::default(), placement(), 1.0, 0.1, 5).unwrap();
    let b = SimPanel::new(PanelSpec::default(), placement(), 1.0, 0.1, 5).unwrap();
    let c = SimPanel::new(PanelSpec::default(), placement(), 1.0, 0.1, 6).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.world_from_panel_true, c.world_from_panel_true);
}

#[test]
fn bad_specs_are_refused() {
    let bad = |spec: PanelSpec| SimPanel::new(spec, placement(), 0.0, 0.0, 1);
    let d = PanelSpec::default();
    assert!(matches!(
        bad(PanelSpec {
            radius_mm: -1.0,
            ..d
        }),
        Err(SimError::InvalidSpec { .. })
    ));
    assert!(matches!(
        bad(PanelSpec {
            arc_deg: f64::NAN,
            ..d
        }),
        Err(SimError::InvalidSpec { .. })
    ));
    assert!(matches!(
        bad(PanelSpec {
            thickness_mm: 3000.0,
            ..d
        }),
        Err(SimError::InvalidSpec { .. })
    ));
    assert!(matches!(
        bad(PanelSpec {
            hole_columns: 400,
            ..d
        }),
        Err(SimError::InvalidSpec { .. })
    ));
    assert!(matches!(
        bad(PanelSpec {
            reference_holes: 9,
            ..d
        }),
        Err(SimError::InvalidSpec { .. })
    ));
    assert!(matches!(
        bad(PanelSpec {
            hole_diameter_mm: 30.0,
            ..d
        }),
        Err(SimError::InvalidSpec { .. })
    ));
    assert!(matches!(
        bad(PanelSpec {
            hole_rows: usize::MAX,
            ..d
        }),
        Err(SimError::InvalidSpec { .. })
    ));
    assert!(SimPanel::new(d, placement(), -1.0, 0.0, 1).is_err());
    assert!(SimPanel::new(d, placement(), 0.0, f64::INFINITY, 1).is_err());
    let none = SimPanel::new(
        PanelSpec {
            hole_rows: 0,
            hole_columns: 0,
            ..d
        },
        placement(),
        0.0,
        0.0,
        1,
    )
    .unwrap();
    assert_eq!(none.holes.len(), 4);
}

/// The first crossing of the ray with the true skin, found by marching in
/// 0.25 mm steps and bisecting.
fn march(p: &SimPanel, origin: &Point3, dir: &Vector3, max_s: f64) -> Option<Point3> {
    let s = &p.spec;
    let d = dir.normalize();
    let local = |t: f64| {
        p.world_from_panel_true
            .inverse_transform_point(&(origin + d * t))
    };
    let inside = |q: &Point3| {
        q.y.abs() <= s.length_mm / 2.0
            && q.z.atan2(q.x + s.radius_mm).abs() <= s.arc_deg.to_radians() / 2.0
    };
    let g = |t: f64, r: f64| {
        let q = local(t);
        (q.x + s.radius_mm).hypot(q.z) - r
    };
    let step = 0.25;
    let mut t0 = 0.0;
    while t0 < max_s {
        let t1 = t0 + step;
        let mut best: Option<f64> = None;
        for r in [s.radius_mm, s.radius_mm - s.thickness_mm] {
            if g(t0, r).signum() != g(t1, r).signum() {
                let (mut a, mut b) = (t0, t1);
                for _ in 0..80 {
                    let m = 0.5 * (a + b);
                    if g(a, r).signum() == g(m, r).signum() {
                        a = m
                    } else {
                        b = m
                    }
                }
                let t = 0.5 * (a + b);
                if inside(&local(t)) && best.is_none_or(|x| t < x) {
                    best = Some(t);
                }
            }
        }
        if let Some(t) = best {
            return Some(origin + d * t);
        }
        t0 = t1;
    }
    None
}

#[test]
fn ray_intersection_matches_a_brute_force_march() {
    let p = panel();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (mut hits, mut misses, mut inner) = (0, 0, 0);
    for _ in 0..150 {
        // A target near the section (sometimes beyond its edges), a start 20..1500 mm
        // away on the outside or the inside.
        let y = rng.random_range(-3300.0..3300.0);
        let arc = rng.random_range(-800.0..800.0);
        let (target, n) = p.spec.outer_surface_at(y, arc);
        let depth = rng.random_range(-3.0..1.0);
        let target = target + n.into_inner() * depth;
        let outside = rng.random_bool(0.7);
        let back = rng.random_range(20.0..1500.0) * if outside { 1.0 } else { -1.0 };
        let wobble = Vector3::new(
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
        );
        let start = target + (n.into_inner() + wobble) * back;
        let (o, dir) = (
            p.world_from_panel_true * start,
            p.world_from_panel_true * (target - start),
        );
        let exact = p.intersect_true_surface(&o, &dir);
        let brute = march(&p, &o, &dir, dir.norm() + 200.0);
        match (exact, brute) {
            (Some((a, normal)), Some(b)) => {
                assert!((a - b).norm() < 1e-6, "exact {a} vs march {b}");
                assert!(normal.dot(&dir) <= 0.0, "normal must face the ray");
                let hit = p.true_surface_hit(&o, &dir).unwrap();
                assert!((hit.distance_mm - (a - o).norm()).abs() < 1e-9);
                if !hit.outer {
                    inner += 1;
                }
                hits += 1;
            }
            (None, None) => misses += 1,
            (e, b) => panic!("exact {e:?} vs march {b:?} from {o} along {dir}"),
        }
    }
    assert!(
        hits > 80 && misses > 5 && inner > 20,
        "{hits} hits ({inner} inner), {misses} misses"
    );
}

#[test]
fn rays_that_miss_the_section_give_none() {
    let p = panel();
    let w = p.world_from_panel_true;
    let (centre, n) = p.spec.outer_surface_at(0.0, 0.0);
    let from = w * (centre + n.into_inner() * 100.0);
    // Pointing away.
    assert!(
        p.intersect_true_surface(&from, &(w * n.into_inner()))
            .is_none()
    );
    // Parallel to the axis.
    assert!(
        p.intersect_true_surface(&from, &(w * Vector3::y()))
            .is_none()
    );
    // Beyond the end of the section.
    let (end, _) = p.spec.outer_surface_at(3100.0, 0.0);
    assert!(
        p.intersect_true_surface(&(w * (end + Vector3::x() * 50.0)), &(w * -Vector3::x()))
            .is_none()
    );
    // Beyond the edge of the arc (the skin there does not exist).
    let (edge, m) = p.spec.outer_surface_at(0.0, 900.0);
    let s = w * (edge + m.into_inner() * 50.0);
    assert!(
        p.intersect_true_surface(&s, &(w * -m.into_inner()))
            .is_none()
    );
    // Degenerate rays.
    assert!(p.intersect_true_surface(&from, &Vector3::zeros()).is_none());
    assert!(
        p.intersect_true_surface(&from, &Vector3::new(f64::NAN, 0.0, 1.0))
            .is_none()
    );
    assert!(
        p.intersect_true_surface(&Point3::new(f64::INFINITY, 0.0, 0.0), &Vector3::x())
            .is_none()
    );
    // A ray straight in hits the outer skin 100 mm away, normal outward.
    let hit = p.true_surface_hit(&from, &(w * -n.into_inner())).unwrap();
    assert!(hit.outer && (hit.distance_mm - 100.0).abs() < 1e-9);
    assert!((hit.normal.into_inner() - w * n.into_inner()).norm() < 1e-12);
}

#[test]
fn collision_patch_holds_the_skin() {
    let p = panel();
    let patch = p.to_collision_patch().unwrap();
    for id in ["R01C001", "R04C048", "REF2"] {
        let (h, n) = p.hole_true_in_world(id).unwrap();
        assert!(patch.distance_to_point(&h).abs() < 1e-6, "{id}");
        assert!((patch.distance_to_point(&(h + n.into_inner() * 10.0)) - 10.0).abs() < 1e-6);
    }
    let nominal = p.nominal_collision_patch().unwrap();
    let (h, _) = p.hole_nominal_in_world("R02C002").unwrap();
    assert!(nominal.distance_to_point(&h).abs() < 1e-6);
}

mod no_panics {
    use super::*;
    use proptest::prelude::*;

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![-5000.0..5000.0, proptest::num::f64::ANY]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        #[test]
        fn rays_never_panic_and_hits_are_on_the_skin(o in proptest::array::uniform3(any_f64()),
                                                     d in proptest::array::uniform3(any_f64())) {
            let p = panel();
            let (centre, _) = p.hole_true_in_world("R02C024").unwrap();
            let origin = centre + Vector3::new(o[0], o[1], o[2]);
            let dir = Vector3::new(d[0], d[1], d[2]);
            if let Some(hit) = p.true_surface_hit(&origin, &dir) {
                let q = p.world_from_panel_true.inverse_transform_point(&hit.point);
                let rho = (q.x + p.spec.radius_mm).hypot(q.z);
                let off = (rho - p.spec.radius_mm).abs().min((rho - p.spec.radius_mm + p.spec.thickness_mm).abs());
                prop_assert!(off < 1e-6, "{} mm off the skin", off);
                prop_assert!(hit.distance_mm >= 0.0);
            }
        }
    }
}

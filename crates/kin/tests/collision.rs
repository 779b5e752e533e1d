//! Capsule and skin distances against brute force: dense sampling of the
//! segments and of the patch surface, on random and on deliberately awkward
//! (parallel, intersecting, collinear, zero-length) geometry.
//!
//! Tolerances: segment distances are no larger than the minimum of a
//! 400 x 400 grid over both segments and no smaller than that grid allows,
//! and satisfy the (sufficient) optimality conditions to 1e-9 mm per metre
//! of coordinates; patch closest points are on the patch and at least as
//! close as every point of a dense grid; capsule-to-patch distances are
//! within 1e-3 mm of a brute force whose own bracket is proved below 1e-3 mm.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use geom::{Point3, Vector3};
use kin::collision::{
    Capsule, CollisionError, CylinderPatch, closest_points_segments, min_distance,
};
use nalgebra::Isometry3;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

fn random_point(r: &mut ChaCha8Rng, half: f64) -> Point3 {
    Point3::new(
        r.random_range(-half..half),
        r.random_range(-half..half),
        r.random_range(-half..half),
    )
}

fn random_unit(r: &mut ChaCha8Rng) -> Vector3 {
    loop {
        let v = random_point(r, 1.0).coords;
        let n = v.norm();
        if n > 0.1 && n <= 1.0 {
            return v / n;
        }
    }
}

/// Brute-force segment distance: the minimum over a 400 x 400 grid of
/// parameters on both segments, and how far above the true minimum it can be
/// (every parameter pair is within half a grid step of a node in each
/// coordinate, and the distance changes by at most the distance moved).
fn brute_segments(p1: &Point3, q1: &Point3, p2: &Point3, q2: &Point3) -> (f64, f64) {
    let n = 400;
    let h = 1.0 / (n - 1) as f64;
    let mut best = f64::INFINITY;
    for i in 0..n {
        let a = p1 + (q1 - p1) * (i as f64 * h);
        for k in 0..n {
            let b = p2 + (q2 - p2) * (k as f64 * h);
            best = best.min((a - b).norm());
        }
    }
    (best, 0.5 * h * ((q1 - p1).norm() + (q2 - p2).norm()))
}

/// Checks the optimality conditions of the convex problem at the returned
/// points: along each segment, the gradient of the squared distance is zero
/// in the interior and points inwards at a clamped end. These are sufficient
/// for the global minimum, so this check is exact where the grid is coarse.
fn check_kkt(
    p1: &Point3,
    q1: &Point3,
    p2: &Point3,
    q2: &Point3,
    c1: &Point3,
    c2: &Point3,
    tol: f64,
) {
    let d = c1 - c2;
    for (p, q, c, sign) in [(p1, q1, c1, 1.0), (p2, q2, c2, -1.0)] {
        let u = q - p;
        let uu = u.norm_squared();
        if uu == 0.0 {
            continue;
        }
        let s = (c - p).dot(&u) / uu;
        let g = sign * d.dot(&u) / uu.sqrt(); // derivative of |d|²/2 per mm along the segment
        let end_tol = 1e-12;
        if s <= end_tol {
            assert!(
                g >= -tol,
                "clamped at the start but the distance falls inwards: {g}"
            );
        } else if s >= 1.0 - end_tol {
            assert!(
                g <= tol,
                "clamped at the end but the distance falls inwards: {g}"
            );
        } else {
            assert!(g.abs() <= tol, "interior point with slope {g}");
        }
    }
}

/// Checks the exact segment distance against brute force, the optimality
/// conditions, and that the returned points are on the segments and as far
/// apart as stated.
fn check_segments(p1: &Point3, q1: &Point3, p2: &Point3, q2: &Point3) {
    let (d, c1, c2) = closest_points_segments(p1, q1, p2, q2);
    let scale = 1.0
        + [p1, q1, p2, q2]
            .iter()
            .map(|p| p.coords.norm())
            .fold(0.0, f64::max);
    let tiny = 1e-12 * scale;
    assert!(close((c1 - c2).norm(), d, tiny));
    let on_segment = |c: &Point3, a: &Point3, b: &Point3| {
        let (dd, _, _) = closest_points_segments(c, c, a, b);
        dd <= 1e-9 * scale
    };
    assert!(on_segment(&c1, p1, q1), "first point off its segment");
    assert!(on_segment(&c2, p2, q2), "second point off its segment");
    let (brute, bound) = brute_segments(p1, q1, p2, q2);
    assert!(d <= brute + tiny, "exact {d} > brute force {brute}");
    assert!(
        d >= brute - bound - tiny,
        "exact {d} < brute force {brute} - {bound}"
    );
    check_kkt(p1, q1, p2, q2, &c1, &c2, 1e-9 * scale);
    // Order of the segments and of their ends does not matter.
    let (e, _, _) = closest_points_segments(q2, p2, q1, p1);
    assert!(close(d, e, tiny));
}

#[derive(Debug, Clone, Copy)]
enum Layout {
    General,
    Parallel,
    Intersecting,
    CollinearOverlap,
    FirstIsPoint,
    BothPoints,
    NearlyParallel,
}

fn layout() -> impl Strategy<Value = Layout> {
    prop_oneof![
        Just(Layout::General),
        Just(Layout::Parallel),
        Just(Layout::Intersecting),
        Just(Layout::CollinearOverlap),
        Just(Layout::FirstIsPoint),
        Just(Layout::BothPoints),
        Just(Layout::NearlyParallel),
    ]
}

/// Two segments (mm, within about a metre of the origin) in the given layout.
fn segments(layout: Layout, seed: u64) -> [Point3; 4] {
    let mut r = rng(seed);
    let p1 = random_point(&mut r, 1000.0);
    let q1 = random_point(&mut r, 1000.0);
    let u = q1 - p1;
    match layout {
        Layout::General => [
            p1,
            q1,
            random_point(&mut r, 1000.0),
            random_point(&mut r, 1000.0),
        ],
        Layout::Parallel => {
            let p2 = random_point(&mut r, 1000.0);
            let k = r.random_range(-1.5..1.5);
            [p1, q1, p2, p2 + u * k]
        }
        Layout::Intersecting => {
            let x = p1 + u * r.random_range(0.0..1.0);
            let dir = random_unit(&mut r);
            let (a, b) = (r.random_range(0.0..800.0), r.random_range(0.0..800.0));
            [p1, q1, x - dir * a, x + dir * b]
        }
        Layout::CollinearOverlap => {
            let (a, b) = (r.random_range(-0.5..1.0), r.random_range(0.0..1.5));
            [p1, q1, p1 + u * a, p1 + u * b]
        }
        Layout::FirstIsPoint => [
            p1,
            p1,
            random_point(&mut r, 1000.0),
            random_point(&mut r, 1000.0),
        ],
        Layout::BothPoints => {
            let p2 = random_point(&mut r, 1000.0);
            [p1, p1, p2, p2]
        }
        Layout::NearlyParallel => {
            let p2 = random_point(&mut r, 1000.0);
            let tilt = random_unit(&mut r) * u.norm() * 10f64.powf(r.random_range(-12.0..-3.0));
            [p1, q1, p2, p2 + u * r.random_range(-1.5..1.5) + tilt]
        }
    }
}

#[test]
fn segment_hand_values() {
    let p = |x, y, z| Point3::new(x, y, z);
    // Skew, perpendicular: along X at z = 0 and along Y at z = 5.
    let (d, c1, c2) = closest_points_segments(
        &p(-1.0, 0.0, 0.0),
        &p(1.0, 0.0, 0.0),
        &p(0.0, -1.0, 5.0),
        &p(0.0, 1.0, 5.0),
    );
    assert!(close(d, 5.0, 1e-12));
    assert!((c1 - p(0.0, 0.0, 0.0)).norm() < 1e-12 && (c2 - p(0.0, 0.0, 5.0)).norm() < 1e-12);
    // Skew, closest at an end of each.
    let (d, _, _) = closest_points_segments(
        &p(0.0, 0.0, 0.0),
        &p(1.0, 0.0, 0.0),
        &p(4.0, 4.0, 0.0),
        &p(4.0, 10.0, 0.0),
    );
    assert!(close(d, 5.0, 1e-12));
    // Parallel, overlapping: the offset.
    let (d, _, _) = closest_points_segments(
        &p(0.0, 0.0, 0.0),
        &p(10.0, 0.0, 0.0),
        &p(5.0, 3.0, 0.0),
        &p(20.0, 3.0, 0.0),
    );
    assert!(close(d, 3.0, 1e-12));
    // Parallel, not overlapping: end to end.
    let (d, _, _) = closest_points_segments(
        &p(0.0, 0.0, 0.0),
        &p(10.0, 0.0, 0.0),
        &p(13.0, 4.0, 0.0),
        &p(20.0, 4.0, 0.0),
    );
    assert!(close(d, 5.0, 1e-12));
    // Collinear: overlapping and apart.
    let (d, _, _) = closest_points_segments(
        &p(0.0, 0.0, 0.0),
        &p(10.0, 0.0, 0.0),
        &p(5.0, 0.0, 0.0),
        &p(20.0, 0.0, 0.0),
    );
    assert_eq!(d, 0.0);
    let (d, _, _) = closest_points_segments(
        &p(0.0, 0.0, 0.0),
        &p(10.0, 0.0, 0.0),
        &p(12.0, 0.0, 0.0),
        &p(20.0, 0.0, 0.0),
    );
    assert!(close(d, 2.0, 1e-12));
    // Crossing.
    let (d, c1, _) = closest_points_segments(
        &p(-1.0, -1.0, 0.0),
        &p(1.0, 1.0, 0.0),
        &p(-1.0, 1.0, 0.0),
        &p(1.0, -1.0, 0.0),
    );
    assert!(d < 1e-12 && c1.coords.norm() < 1e-12);
    // Points.
    let (d, _, _) = closest_points_segments(
        &p(0.0, 3.0, 0.0),
        &p(0.0, 3.0, 0.0),
        &p(-1.0, 0.0, 0.0),
        &p(1.0, 0.0, 0.0),
    );
    assert!(close(d, 3.0, 1e-12));
    let (d, _, _) = closest_points_segments(
        &p(1.0, 2.0, 3.0),
        &p(1.0, 2.0, 3.0),
        &p(4.0, 6.0, 3.0),
        &p(4.0, 6.0, 3.0),
    );
    assert!(close(d, 5.0, 1e-12));
    // Nearly parallel metre-long links 10 mm apart, angle 1e-12 rad.
    let (d, _, _) = closest_points_segments(
        &p(0.0, 0.0, 0.0),
        &p(1000.0, 0.0, 0.0),
        &p(500.0, 10.0, 0.0),
        &p(1500.0, 10.0 + 1e-9, 0.0),
    );
    assert!(close(d, 10.0, 1e-9));
    // Non-finite input: NaN, no panic.
    let (d, _, _) = closest_points_segments(
        &p(f64::NAN, 0.0, 0.0),
        &p(1.0, 0.0, 0.0),
        &p(0.0, 1.0, 0.0),
        &p(1.0, 1.0, 0.0),
    );
    assert!(d.is_nan());
    let (d, _, _) = closest_points_segments(
        &p(f64::INFINITY, 0.0, 0.0),
        &p(1.0, 0.0, 0.0),
        &p(0.0, 1.0, 0.0),
        &p(1.0, 1.0, 0.0),
    );
    assert!(d.is_nan());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(40))]

    #[test]
    fn segments_match_brute_force(layout in layout(), seed in any::<u64>()) {
        let [p1, q1, p2, q2] = segments(layout, seed);
        check_segments(&p1, &q1, &p2, &q2);
    }
}

#[test]
fn capsule_distance_sign() {
    let p = |x, y, z| Point3::new(x, y, z);
    let link = Capsule::new(p(0.0, 0.0, 0.0), p(1000.0, 0.0, 0.0), 100.0).unwrap();
    // Parallel link 300 mm away, radius 150: 50 mm of clearance.
    let near = Capsule::new(p(0.0, 300.0, 0.0), p(1000.0, 300.0, 0.0), 150.0).unwrap();
    assert!(close(link.distance(&near), 50.0, 1e-12));
    assert!(close(near.distance(&link), 50.0, 1e-12));
    // Touching.
    let touch = Capsule::new(p(500.0, 250.0, 0.0), p(500.0, 900.0, 0.0), 150.0).unwrap();
    assert!(close(link.distance(&touch), 0.0, 1e-12));
    // Overlapping by 30 mm.
    let over = Capsule::new(p(500.0, 220.0, 0.0), p(500.0, 900.0, 0.0), 150.0).unwrap();
    assert!(close(link.distance(&over), -30.0, 1e-12));
    // Crossing cores: penetration is the sum of the radii.
    let cross = Capsule::new(p(500.0, -500.0, 0.0), p(500.0, 500.0, 0.0), 40.0).unwrap();
    assert!(close(link.distance(&cross), -140.0, 1e-12));
    // Spheres: 5 mm apart centre to centre, radii 1 and 2.
    let a = Capsule::sphere(p(0.0, 0.0, 0.0), 1.0).unwrap();
    let b = Capsule::sphere(p(3.0, 4.0, 0.0), 2.0).unwrap();
    assert!(close(a.distance(&b), 2.0, 1e-12));
    // Beyond the end cap: end to end along the axis.
    let beyond = Capsule::new(p(1300.0, 0.0, 0.0), p(1400.0, 0.0, 0.0), 50.0).unwrap();
    assert!(close(link.distance(&beyond), 150.0, 1e-12));
    // A rigid motion of both keeps the distance.
    let iso = Isometry3::new(
        Vector3::new(3000.0, -200.0, 700.0),
        Vector3::new(0.3, -1.1, 2.0),
    );
    assert!(close(
        link.transformed(&iso).distance(&near.transformed(&iso)),
        50.0,
        1e-9
    ));
    // The closest points come with the distance.
    let (d, c1, c2) = link.closest_points(&over);
    assert!(close(d, -30.0, 1e-12));
    assert!((c1 - p(500.0, 0.0, 0.0)).norm() < 1e-9 && (c2 - p(500.0, 220.0, 0.0)).norm() < 1e-9);
    // Bounding sphere.
    let (c, r) = link.bounding_sphere();
    assert!((c - p(500.0, 0.0, 0.0)).norm() < 1e-12 && close(r, 600.0, 1e-12));
}

#[test]
fn capsule_new_checks() {
    let o = Point3::origin();
    assert!(Capsule::new(o, Point3::new(1.0, 0.0, 0.0), 0.0).is_ok());
    assert!(matches!(
        Capsule::new(o, o, -1.0),
        Err(CollisionError::Negative {
            what: "capsule radius",
            ..
        })
    ));
    assert!(matches!(
        Capsule::new(o, o, f64::NAN),
        Err(CollisionError::NotFinite { .. })
    ));
    assert!(matches!(
        Capsule::new(Point3::new(f64::INFINITY, 0.0, 0.0), o, 1.0),
        Err(CollisionError::NotFinite { .. })
    ));
    assert!(matches!(
        Capsule::sphere(Point3::new(0.0, f64::NAN, 0.0), 1.0),
        Err(CollisionError::NotFinite { .. })
    ));
}

/// A robot-like chain of `n` capsules: links of 100..1200 mm, radii 50..250 mm.
fn chain(r: &mut ChaCha8Rng, n: usize, base: Point3) -> Vec<Capsule> {
    let mut at = base;
    (0..n)
        .map(|_| {
            let next = at + random_unit(r) * r.random_range(100.0..1200.0);
            let c = Capsule {
                a: at,
                b: if r.random_bool(0.1) { at } else { next },
                radius: r.random_range(50.0..250.0),
            };
            at = next;
            c
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn min_distance_is_the_brute_force_minimum(
        seed in any::<u64>(),
        na in 1usize..12,
        nb in 1usize..12,
        gap in 0.0..6000.0f64,
    ) {
        let mut r = rng(seed);
        let a = chain(&mut r, na, Point3::origin());
        let b = chain(&mut r, nb, Point3::new(gap, 0.0, 0.0));
        let mut brute = (f64::INFINITY, 0, 0);
        for (i, ca) in a.iter().enumerate() {
            for (j, cb) in b.iter().enumerate() {
                let d = ca.distance(cb);
                if d < brute.0 {
                    brute = (d, i, j);
                }
            }
        }
        let (d, i, j) = min_distance(&a, &b).unwrap();
        prop_assert!(close(d, brute.0, 1e-9), "{} vs brute force {}", d, brute.0);
        prop_assert!(close(a[i].distance(&b[j]), d, 1e-12));
        prop_assert_eq!((i, j), (brute.1, brute.2));
    }
}

#[test]
fn min_distance_edge_cases() {
    let mut r = rng(7);
    let a = chain(&mut r, 6, Point3::origin());
    assert_eq!(min_distance(&a, &[]), None);
    assert_eq!(min_distance(&[], &a), None);
    let one = [Capsule::sphere(Point3::new(5000.0, 0.0, 0.0), 10.0).unwrap()];
    let (_, _, j) = min_distance(&a, &one).unwrap();
    assert_eq!(j, 0);
    // A NaN anywhere wins over every number, so a bad pose never looks safe.
    let mut b = chain(&mut r, 6, Point3::new(20_000.0, 0.0, 0.0));
    b[4].b.x = f64::NAN;
    let (d, _, j) = min_distance(&a, &b).unwrap();
    assert!(d.is_nan());
    assert_eq!(j, 4);
}

/// Random skin patches: any orientation, radius 1.5..3 m, angle ranges from
/// a few degrees to the full turn (crossing ±180 degrees), up to 3 m long.
fn random_patch(r: &mut ChaCha8Rng) -> CylinderPatch {
    let axis = random_unit(r);
    let reference = random_unit(r); // made perpendicular by the constructor
    let start = r.random_range(-360.0..360.0);
    let span = if r.random_bool(0.15) {
        360.0
    } else {
        r.random_range(5.0..300.0)
    };
    let min = r.random_range(-2000.0..1000.0);
    let max = min + r.random_range(10.0..3000.0);
    CylinderPatch::new(
        random_point(r, 2000.0),
        axis * r.random_range(0.5..3.0),
        reference,
        r.random_range(1500.0..3000.0),
        [start, start + span],
        [min, max],
        r.random_range(0.0..5.0),
    )
    .unwrap()
}

/// Coordinates of `p` in the patch's cylinder frame: (angle in degrees,
/// along the axis, distance from the axis).
fn cylinder_coords(s: &CylinderPatch, p: &Point3) -> (f64, f64, f64) {
    let w = p - s.axis_point();
    let h = w.dot(s.axis());
    let radial = w - s.axis() * h;
    let binormal = s.axis().cross(s.reference());
    let angle = radial
        .dot(&binormal)
        .atan2(radial.dot(s.reference()))
        .to_degrees();
    (angle, h, radial.norm())
}

/// True when `angle` (degrees) is in `[start, end]` modulo 360, within `tol`.
fn angle_in_range(angle: f64, [start, end]: [f64; 2], tol: f64) -> bool {
    let delta = (angle - start).rem_euclid(360.0);
    delta <= end - start + tol || delta >= 360.0 - tol
}

/// A random query point for a patch: inside or outside the radius, within or
/// beyond the angle and length limits, sometimes on the axis.
fn random_query(r: &mut ChaCha8Rng, s: &CylinderPatch) -> Point3 {
    let [a0, a1] = s.angle_range_deg();
    let [l0, l1] = s.length_range();
    let angle = r.random_range(a0 - 90.0..a1 + 90.0);
    let along = r.random_range(l0 - 800.0..l1 + 800.0);
    let rho = if r.random_bool(0.05) {
        0.0
    } else {
        s.radius() * r.random_range(0.0..1.6)
    };
    let on = s.point_at(angle, along);
    let centre = s.axis_point() + s.axis() * along;
    centre + (on - centre) * (rho / s.radius())
}

/// The nodes of an `n x n` grid over the patch's mid-surface.
fn patch_grid(s: &CylinderPatch, n: usize) -> Vec<Point3> {
    let [a0, a1] = s.angle_range_deg();
    let [l0, l1] = s.length_range();
    let mut nodes = Vec::with_capacity(n * n);
    for i in 0..n {
        let angle = a0 + (a1 - a0) * i as f64 / (n - 1) as f64;
        for k in 0..n {
            nodes.push(s.point_at(angle, l0 + (l1 - l0) * k as f64 / (n - 1) as f64));
        }
    }
    nodes
}

#[test]
fn patch_closest_point_beats_a_dense_grid() {
    let mut r = rng(2024);
    let n = 300;
    for _ in 0..12 {
        let s = random_patch(&mut r);
        let nodes = patch_grid(&s, n);
        let [a0, a1] = s.angle_range_deg();
        let [l0, l1] = s.length_range();
        // Half the diagonal of a grid cell: how far any patch point is from a node.
        let arc = s.radius() * (a1 - a0).to_radians() / (n - 1) as f64;
        let cell = 0.5 * (arc * arc + ((l1 - l0) / (n - 1) as f64).powi(2)).sqrt();
        for _ in 0..6 {
            let p = random_query(&mut r, &s);
            let c = s.closest_point(&p);
            // On the patch: at the radius, within the angle and length ranges.
            let (angle, h, rho) = cylinder_coords(&s, &c);
            assert!(
                close(rho, s.radius(), 1e-9 * s.radius()),
                "rho {rho} radius {} p {p:?} c {c:?} patch {s:?}",
                s.radius()
            );
            assert!(
                angle_in_range(angle, [a0, a1], 1e-9),
                "angle {angle} outside [{a0}, {a1}]"
            );
            assert!(h >= l0 - 1e-9 && h <= l1 + 1e-9);
            // As close as every node, and no closer than a node allows.
            let d = (p - c).norm();
            let grid = nodes
                .iter()
                .map(|q| (p - q).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(
                d <= grid + 1e-9,
                "closest point at {d}, a grid node at {grid}"
            );
            assert!(
                d >= grid - cell - 1e-9,
                "closest point at {d} beats the grid {grid} by more than {cell}"
            );
            assert!(close(
                s.distance_to_point(&p),
                d - s.half_thickness(),
                1e-12
            ));
        }
    }
}

fn fuselage() -> CylinderPatch {
    // Axis along X, angle 0 at +Z (crown), the upper 120 degrees, 3 m long,
    // 2 m radius, 1.6 mm skin.
    CylinderPatch::new(
        Point3::origin(),
        Vector3::x(),
        Vector3::z(),
        2000.0,
        [-60.0, 60.0],
        [0.0, 3000.0],
        0.8,
    )
    .unwrap()
}

#[test]
fn patch_hand_values() {
    let s = fuselage();
    let p = |x, y, z| Point3::new(x, y, z);
    // Inside and outside the radius, in range: radial.
    assert!(close(
        s.distance_to_point(&p(1000.0, 0.0, 1900.0)),
        99.2,
        1e-9
    ));
    assert!(close(
        s.distance_to_point(&p(1000.0, 0.0, 2100.0)),
        99.2,
        1e-9
    ));
    assert!(close(
        s.distance_to_point(&p(1000.0, 0.0, 2000.0)),
        -0.8,
        1e-9
    ));
    // Angle +90 degrees is towards -Y (axis X, reference Z: +90 is X × Z = -Y).
    assert!((s.point_at(90.0, 0.0) - p(0.0, -2000.0, 0.0)).norm() < 1e-9);
    // Beyond the angle limit: the edge line at +60 or -60 degrees.
    let c = s.closest_point(&p(1500.0, -3000.0, 0.0)); // at +90 degrees
    assert!((c - s.point_at(60.0, 1500.0)).norm() < 1e-9);
    let c = s.closest_point(&p(1500.0, 3000.0, 0.0)); // at -90 degrees
    assert!((c - s.point_at(-60.0, 1500.0)).norm() < 1e-9);
    // Opposite the middle of the gap (180 degrees): both edges are as far;
    // slightly to one side picks that side.
    let c = s.closest_point(&p(100.0, -1.0, -2000.0));
    assert!((c - s.point_at(60.0, 100.0)).norm() < 1e-9);
    let c = s.closest_point(&p(100.0, 1.0, -2000.0));
    assert!((c - s.point_at(-60.0, 100.0)).norm() < 1e-9);
    // Beyond the length limit: the end arc.
    let c = s.closest_point(&p(-500.0, 0.0, 2300.0));
    assert!((c - p(0.0, 0.0, 2000.0)).norm() < 1e-9);
    assert!(close(
        s.distance_to_point(&p(-400.0, 0.0, 2300.0)),
        500.0 - 0.8,
        1e-9
    ));
    // On the axis: every angle is equally far; the distance is the radius.
    assert!(close(
        s.distance_to_point(&p(700.0, 0.0, 0.0)),
        2000.0 - 0.8,
        1e-9
    ));
    // Non-finite: NaN, no panic.
    assert!(s.distance_to_point(&p(f64::NAN, 0.0, 0.0)).is_nan());
    let cap = Capsule {
        a: p(f64::INFINITY, 0.0, 0.0),
        b: p(0.0, 0.0, 0.0),
        radius: 1.0,
    };
    assert!(s.distance_to_capsule(&cap).is_nan());
}

#[test]
fn patch_accepts_loose_directions_and_checks_inputs() {
    // The axis is normalised and the reference made perpendicular.
    let s = CylinderPatch::new(
        Point3::origin(),
        Vector3::new(5.0, 0.0, 0.0),
        Vector3::new(3.0, 0.0, 2.0),
        2000.0,
        [-60.0, 60.0],
        [0.0, 3000.0],
        0.8,
    )
    .unwrap();
    assert!((s.axis() - Vector3::x()).norm() < 1e-15);
    assert!((s.reference() - Vector3::z()).norm() < 1e-15);
    assert_eq!(s.angle_range_deg(), [-60.0, 60.0]);
    assert_eq!(s.length_range(), [0.0, 3000.0]);
    assert_eq!(s.half_thickness(), 0.8);
    assert_eq!(s.radius(), 2000.0);

    let o = Point3::origin();
    let (x, z) = (Vector3::x(), Vector3::z());
    let build =
        |axis: Vector3,
         reference: Vector3,
         radius: f64,
         angle: [f64; 2],
         length: [f64; 2],
         ht: f64| { CylinderPatch::new(o, axis, reference, radius, angle, length, ht) };
    let ok = build(x, z, 1.0, [0.0, 360.0], [0.0, 0.0], 0.0);
    assert!(
        ok.is_ok(),
        "full turn, zero length, zero thickness are allowed"
    );
    assert_eq!(
        build(Vector3::zeros(), z, 1.0, [0.0, 1.0], [0.0, 1.0], 0.0),
        Err(CollisionError::ZeroDirection {
            what: "axis direction"
        })
    );
    assert!(matches!(
        build(x, Vector3::zeros(), 1.0, [0.0, 1.0], [0.0, 1.0], 0.0),
        Err(CollisionError::ZeroDirection { .. })
    ));
    assert_eq!(
        build(x, x * -2.0, 1.0, [0.0, 1.0], [0.0, 1.0], 0.0),
        Err(CollisionError::ReferenceAlongAxis)
    );
    for bad in [0.0, -5.0] {
        assert_eq!(
            build(x, z, bad, [0.0, 1.0], [0.0, 1.0], 0.0),
            Err(CollisionError::BadRadius { value: bad })
        );
    }
    assert!(matches!(
        build(x, z, 1.0, [10.0, 5.0], [0.0, 1.0], 0.0),
        Err(CollisionError::BadAngleRange { .. })
    ));
    assert!(matches!(
        build(x, z, 1.0, [0.0, 360.5], [0.0, 1.0], 0.0),
        Err(CollisionError::BadAngleRange { .. })
    ));
    assert!(matches!(
        build(x, z, 1.0, [0.0, 1.0], [2.0, 1.0], 0.0),
        Err(CollisionError::BadLengthRange { .. })
    ));
    assert!(matches!(
        build(x, z, 1.0, [0.0, 1.0], [0.0, 1.0], -0.1),
        Err(CollisionError::Negative {
            what: "half thickness",
            ..
        })
    ));
    for bad in [f64::NAN, f64::INFINITY] {
        assert!(matches!(
            build(x, z, bad, [0.0, 1.0], [0.0, 1.0], 0.0),
            Err(CollisionError::NotFinite { .. })
        ));
        assert!(matches!(
            build(x, z, 1.0, [bad, 1.0], [0.0, 1.0], 0.0),
            Err(CollisionError::NotFinite { .. })
        ));
        assert!(matches!(
            build(x, z, 1.0, [0.0, 1.0], [0.0, bad], 0.0),
            Err(CollisionError::NotFinite { .. })
        ));
        assert!(matches!(
            build(x, z, 1.0, [0.0, 1.0], [0.0, 1.0], bad),
            Err(CollisionError::NotFinite { .. })
        ));
        assert!(matches!(
            build(
                Vector3::new(bad, 0.0, 1.0),
                z,
                1.0,
                [0.0, 1.0],
                [0.0, 1.0],
                0.0
            ),
            Err(CollisionError::NotFinite { .. })
        ));
        assert!(matches!(
            CylinderPatch::new(
                Point3::new(0.0, bad, 0.0),
                x,
                z,
                1.0,
                [0.0, 1.0],
                [0.0, 1.0],
                0.0
            ),
            Err(CollisionError::NotFinite { .. })
        ));
    }
}

/// Brute-force distance from segment `a b` to the patch's mid-surface:
/// 2001 samples with the (separately tested) exact point distance, then 401
/// more samples inside every interval that could hold a smaller value (the
/// distance changes by at most the distance moved). Returns the best sample
/// and a proved lower bound on the true minimum.
fn brute_segment_patch(s: &CylinderPatch, a: &Point3, b: &Point3) -> (f64, f64) {
    let g = |t: f64| {
        let q = a + (b - a) * t;
        (q - s.closest_point(&q)).norm()
    };
    let len = (b - a).norm();
    let n1 = 2001;
    let coarse: Vec<f64> = (0..n1).map(|k| g(k as f64 / (n1 - 1) as f64)).collect();
    let best_coarse = coarse.iter().copied().fold(f64::INFINITY, f64::min);
    let h1 = 1.0 / (n1 - 1) as f64;
    let mut best = best_coarse;
    let mut lower = best_coarse;
    for k in 0..n1 - 1 {
        let lb = 0.5 * (coarse[k] + coarse[k + 1] - len * h1);
        if lb >= best_coarse {
            lower = lower.min(lb);
            continue;
        }
        // Fine enough for the lower bound to be within 1e-3 mm of a sample.
        let n2 = ((len * h1 / 1e-3).ceil() as usize + 1).max(401);
        let h2 = h1 / (n2 - 1) as f64;
        let mut prev = coarse[k];
        for i in 1..n2 {
            let v = if i == n2 - 1 {
                coarse[k + 1]
            } else {
                g(k as f64 * h1 + i as f64 * h2)
            };
            best = best.min(v);
            lower = lower.min(0.5 * (prev + v - len * h2));
            prev = v;
        }
    }
    (best, lower.min(best))
}

/// A random capsule near a patch: its ends are random query points (inside,
/// outside, beyond the limits), or one end is near the skin, or it is short.
fn random_capsule_near(r: &mut ChaCha8Rng, s: &CylinderPatch) -> Capsule {
    let a = random_query(r, s);
    let b = match r.random_range(0..4) {
        0 => random_query(r, s),
        1 => a + random_unit(r) * r.random_range(100.0..1500.0),
        2 => a + random_unit(r) * r.random_range(0.0..20.0),
        _ => {
            let [a0, a1] = s.angle_range_deg();
            let [l0, l1] = s.length_range();
            let on = s.point_at(r.random_range(a0..=a1), r.random_range(l0..=l1));
            on + random_unit(r) * r.random_range(0.0..300.0)
        }
    };
    Capsule {
        a,
        b,
        radius: r.random_range(0.0..200.0),
    }
}

#[test]
fn capsule_to_patch_matches_brute_force() {
    let mut r = rng(99);
    for case in 0..60 {
        let s = random_patch(&mut r);
        let cap = random_capsule_near(&mut r, &s);
        let (d, q, c) = s.closest_to_segment(&cap.a, &cap.b);
        let (brute, lower) = brute_segment_patch(&s, &cap.a, &cap.b);
        assert!(
            brute - lower <= 1e-3,
            "case {case}: brute force bracket {lower}..{brute}"
        );
        assert!(d <= brute + 1e-6, "case {case}: {d} > brute force {brute}");
        assert!(
            d >= lower - 1e-9,
            "case {case}: {d} < brute-force lower bound {lower}"
        );
        // The returned points: on the segment, on the patch, at that distance.
        assert!(close((q - c).norm(), d, 1e-9));
        assert!(closest_points_segments(&q, &q, &cap.a, &cap.b).0 < 1e-6);
        assert!((s.closest_point(&c) - c).norm() < 1e-6);
        let expect = d - s.half_thickness() - cap.radius;
        assert!(close(s.distance_to_capsule(&cap), expect, 1e-12));
    }
}

#[test]
fn capsule_to_patch_against_sampled_segment_and_surface() {
    // Fully independent of closest_point: 201 segment samples against a
    // 200 x 200 grid of the surface, on a smaller patch.
    let mut r = rng(5);
    let s = CylinderPatch::new(
        Point3::new(100.0, -50.0, 20.0),
        Vector3::new(0.2, 1.0, 0.1),
        Vector3::z(),
        1800.0,
        [-20.0, 25.0],
        [-200.0, 400.0],
        1.0,
    )
    .unwrap();
    let nodes = patch_grid(&s, 200);
    let arc = s.radius() * 45f64.to_radians() / 199.0;
    let cell = 0.5 * (arc * arc + (600.0f64 / 199.0).powi(2)).sqrt();
    for _ in 0..4 {
        let cap = random_capsule_near(&mut r, &s);
        let len = (cap.b - cap.a).norm();
        let mut brute = f64::INFINITY;
        for k in 0..=200 {
            let q = cap.a + (cap.b - cap.a) * (k as f64 / 200.0);
            for node in &nodes {
                brute = brute.min((q - node).norm());
            }
        }
        let (d, _, _) = s.closest_to_segment(&cap.a, &cap.b);
        assert!(d <= brute + 1e-6, "{d} > sampled {brute}");
        assert!(
            d >= brute - cell - 0.5 * len / 200.0 - 1e-9,
            "{d} far below sampled {brute}"
        );
    }
}

#[test]
fn capsule_to_patch_hand_values() {
    let s = fuselage();
    let p = |x, y, z| Point3::new(x, y, z);
    // A link along the axis 150 mm inside the skin, radius 100: 150 - 0.8 - 100.
    let link = Capsule {
        a: p(500.0, 0.0, 1850.0),
        b: p(2500.0, 0.0, 1850.0),
        radius: 100.0,
    };
    assert!(close(s.distance_to_capsule(&link), 49.2, 1e-6));
    // A drill piercing the skin radially: penetration = half thickness + radius.
    let drill = Capsule {
        a: p(1000.0, 0.0, 1900.0),
        b: p(1000.0, 0.0, 2050.0),
        radius: 5.0,
    };
    assert!(close(s.distance_to_capsule(&drill), -5.8, 1e-6));
    // A sphere is a point distance minus its radius.
    let ball = Capsule::sphere(p(1000.0, 300.0, 1500.0), 20.0).unwrap();
    assert!(close(
        s.distance_to_capsule(&ball),
        s.distance_to_point(&ball.a) - 20.0,
        1e-12
    ));
    // A chord through the cylinder below the patch crosses the surface twice,
    // both outside the angle range; it rises towards +Y, so the edge at -60
    // degrees (y > 0) is the closest, at the chord's foot on that edge line.
    let chord = Capsule {
        a: p(1000.0, -2500.0, -800.0),
        b: p(1000.0, 2500.0, -200.0),
        radius: 0.0,
    };
    let edge = s.point_at(-60.0, 1000.0);
    let (d, _, c) = s.closest_to_segment(&chord.a, &chord.b);
    let expect = closest_points_segments(&edge, &edge, &chord.a, &chord.b).0;
    assert!((c - edge).norm() < 1e-6, "{c:?} is not {edge:?}");
    assert!(close(d, expect, 1e-6));
    // A segment across the patch's angle range outside the skin, dipping
    // close to it at two places (near both edges): the closer dip wins.
    let across = Capsule {
        a: s.point_at(-70.0, 800.0),
        b: s.point_at(70.0, 810.0),
        radius: 0.0,
    };
    let (d, _, _) = s.closest_to_segment(&across.a, &across.b);
    let (brute, lower) = brute_segment_patch(&s, &across.a, &across.b);
    assert!(d <= brute + 1e-6 && d >= lower - 1e-9);
}

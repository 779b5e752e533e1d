//! `cargo bench -p kin`: forward and inverse kinematics per call, ours next to
//! rs-opw-kinematics in the same run on the same poses, and the minimum
//! distance between two robots' bodies per call. Prints a table.

#![allow(clippy::unwrap_used)] // a benchmark harness: a failure should stop it loudly

use std::hint::black_box;
use std::time::Instant;

use kin::RobotModel;
use kin::body::EndEffector;
use kin::collision::min_distance;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rs_opw_kinematics::kinematic_traits::Kinematics;
use rs_opw_kinematics::kinematics_impl::OPWKinematics;
use rs_opw_kinematics::parameters::opw_kinematics::Parameters;

fn reference(m: &RobotModel) -> OPWKinematics {
    let o = m.opw_mm;
    let mut p = Parameters::new();
    p.a1 = o.a1 / 1000.0;
    p.a2 = o.a2 / 1000.0;
    p.b = o.b / 1000.0;
    p.c1 = o.c1 / 1000.0;
    p.c2 = o.c2 / 1000.0;
    p.c3 = o.c3 / 1000.0;
    p.c4 = o.c4 / 1000.0;
    p.offsets = m.offsets_deg.map(f64::to_radians);
    p.sign_corrections = m.sign_corrections;
    OPWKinematics::new(p)
}

/// Nanoseconds per call: the best of 5 rounds over all inputs.
fn time<T>(inputs: &[T], mut f: impl FnMut(&T)) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t0 = Instant::now();
        for x in inputs {
            f(x);
        }
        best = best.min(t0.elapsed().as_secs_f64() * 1e9 / inputs.len() as f64);
    }
    best
}

fn main() {
    let m = RobotModel::kr500_r2830().unwrap();
    let r = reference(&m);
    // Deterministic joint sets within limits.
    let mut state = 0x2016u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let n = 20_000;
    let joints: Vec<[f64; 6]> = (0..n)
        .map(|_| {
            let mut q = [0.0; 6];
            for (i, v) in q.iter_mut().enumerate() {
                let [lo, hi] = m.limits_deg[i];
                *v = lo + (hi - lo) * next();
            }
            q
        })
        .collect();
    let joints_rad: Vec<[f64; 6]> = joints.iter().map(|q| q.map(f64::to_radians)).collect();
    let poses: Vec<Isometry3<f64>> = joints.iter().map(|q| m.forward(q)).collect();
    let ref_poses: Vec<_> = joints_rad.iter().map(|q| r.forward(q)).collect();

    let fk_ours = time(&joints, |q| {
        black_box(m.forward(black_box(q)));
    });
    let fk_ref = time(&joints_rad, |q| {
        black_box(r.forward(black_box(q)));
    });
    let ik_ours = time(&poses, |p| {
        black_box(m.inverse(black_box(p)));
    });
    let ik_ref = time(&ref_poses, |p| {
        black_box(r.inverse(black_box(p)));
    });
    let sol_ours: usize = poses.iter().map(|p| m.inverse(p).len()).sum();
    let sol_ref: usize = ref_poses.iter().map(|p| r.inverse(p).len()).sum();

    // Two robots across a panel, 4.5 m apart, random in-limit configurations.
    let ee = Some(EndEffector {
        length_mm: 600.0,
        radius_mm: 200.0,
    });
    let base2 = Isometry3::from_parts(
        Translation3::new(4500.0, 0.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
    );
    let pairs: Vec<([f64; 6], [f64; 6])> = joints.windows(2).map(|w| (w[0], w[1])).collect();
    let dist = time(&pairs, |(a, b)| {
        let c1 = m.capsules(a, &Isometry3::identity(), ee).unwrap();
        let c2 = m.capsules(b, &base2, ee).unwrap();
        black_box(min_distance(&c1, &c2));
    });
    let caps1: Vec<_> = pairs
        .iter()
        .map(|(a, _)| m.capsules(a, &Isometry3::identity(), ee).unwrap())
        .collect();
    let caps2: Vec<_> = pairs
        .iter()
        .map(|(_, b)| m.capsules(b, &base2, ee).unwrap())
        .collect();
    let idx: Vec<usize> = (0..pairs.len()).collect();
    let dist_only = time(&idx, |&i| {
        black_box(min_distance(&caps1[i], &caps2[i]));
    });

    println!(
        "Kinematics, KUKA KR 500 R2830, {n} random in-limit configurations (best of 5 rounds)"
    );
    println!(
        "  {:<38} {:>12} {:>18} {:>8}",
        "operation", "tandem ns", "rs-opw-kin ns", "ratio"
    );
    println!(
        "  {:<38} {:>12.1} {:>18.1} {:>8.2}",
        "forward kinematics (flange pose)",
        fk_ours,
        fk_ref,
        fk_ours / fk_ref
    );
    println!(
        "  {:<38} {:>12.1} {:>18.1} {:>8.2}",
        "inverse kinematics (all solutions)",
        ik_ours,
        ik_ref,
        ik_ours / ik_ref
    );
    println!(
        "  solutions per pose: tandem {:.2} (8 OPW branches, A4/A6 turns within limits, each FK-checked), rs-opw-kinematics {:.2}",
        sol_ours as f64 / n as f64,
        sol_ref as f64 / n as f64
    );
    println!("  ratio = tandem / rs-opw-kinematics (below 1 is faster)");
    println!();
    println!("Minimum distance between two robots (6 capsules each, end effectors included)");
    println!(
        "  {:<38} {:>12.1} ns",
        "capsules from joints + distance", dist
    );
    println!("  {:<38} {:>12.1} ns", "distance only", dist_only);
}

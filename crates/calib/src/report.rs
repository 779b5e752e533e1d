//! Reports: each workflow's result as readable text and as the JSON document
//! whose keys users and scripts rely on (listed in the README).
//!
//! This module owns presentation only; every number comes from the workflow
//! modules unchanged.

use std::fmt::Write as _;

use geom::frame::Kuka;
use nalgebra::Isometry3;
use serde_json::{Value, json};

use crate::base::BaseReport;
use crate::calfile::rows;
use crate::noise::NoiseTest;
use crate::pair::{ACCURACY_BUDGET_MM, PairReport};
use crate::rail::RailReport;
use crate::robot::{RobotIdReport, Validation};
use crate::session::Verdict;
use crate::validate::ValidateReport;

fn kuka_json(iso: &Isometry3<f64>) -> Value {
    let k = Kuka::from_isometry(iso);
    json!({"x": k.x, "y": k.y, "z": k.z, "a": k.a, "b": k.b, "c": k.c})
}

fn quaternion(iso: &Isometry3<f64>) -> [f64; 4] {
    let q = iso.rotation;
    // One sign for a given rotation: w >= 0.
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

fn matrix_text(out: &mut String, iso: &Isometry3<f64>) {
    for row in rows(iso) {
        let _ = writeln!(
            out,
            "    [{:>10.6} {:>10.6} {:>10.6} {:>12.4}]",
            row[0], row[1], row[2], row[3]
        );
    }
}

fn kuka_text(out: &mut String, iso: &Isometry3<f64>) {
    let k = Kuka::from_isometry(iso);
    let _ = writeln!(
        out,
        "  KUKA frame: X {:.4} Y {:.4} Z {:.4} mm, A {:.5} B {:.5} C {:.5} deg",
        k.x, k.y, k.z, k.a, k.b, k.c
    );
}

fn noise_json(t: &NoiseTest) -> Value {
    json!({
        "instrument_mm": t.instrument_mm,
        "from_residuals_mm": t.from_residuals_mm,
        "used_mm": t.used_mm(),
        "chi_squared": t.chi_squared,
        "dof": t.dof,
        "quantile_95": t.quantile,
        "residuals_exceed_instrument": t.exceeds(),
    })
}

/// One-sigma figures of a 6x6 `[dt (mm); dw (rad)]` covariance: translation
/// in mm and rotation in degrees, per axis.
fn motion_sigmas(c: &nalgebra::Matrix6<f64>) -> ([f64; 3], [f64; 3]) {
    let d = |k: usize| c[(k, k)].max(0.0).sqrt();
    (
        [d(0), d(1), d(2)],
        [d(3).to_degrees(), d(4).to_degrees(), d(5).to_degrees()],
    )
}

fn warnings_text(out: &mut String, warnings: &[String]) {
    if warnings.is_empty() {
        let _ = writeln!(out, "Warnings: none");
    } else {
        let _ = writeln!(out, "Warnings:");
        for w in warnings {
            let _ = writeln!(out, "  - {w}");
        }
    }
}

/// `calib pair --json`.
pub fn pair_json(r: &PairReport) -> Value {
    json!({
        "base1_from_base2": rows(&r.base1_from_base2),
        "quaternion": quaternion(&r.base1_from_base2),
        "kuka": kuka_json(&r.base1_from_base2),
        "residuals": r.residuals.iter().map(|p| json!({
            "name": p.name, "error_mm": p.error_mm,
            "dx_mm": p.delta_mm.x, "dy_mm": p.delta_mm.y, "dz_mm": p.delta_mm.z,
            "outlier": p.outlier,
        })).collect::<Vec<_>>(),
        "rms_mm": r.rms_mm,
        "max_mm": r.max_mm,
        "predicted_error_mm": {
            "centroid": r.predicted_centroid_mm,
            "workspace_worst": r.predicted_workspace_worst_mm,
            "workspace_worst_corner": [r.workspace_worst_corner.x, r.workspace_worst_corner.y, r.workspace_worst_corner.z],
            "from_bases": r.predicted_from_bases_mm,
            "bases_included": r.bases_included,
        },
        "workspace": {
            "min": [r.workspace.min.x, r.workspace.min.y, r.workspace.min.z],
            "max": [r.workspace.max.x, r.workspace.max.y, r.workspace.max.z],
        },
        "point_sigma_mm": {
            "used": r.sigma_used_mm,
            "instrument": r.sigma_instrument_mm,
            "from_residuals": r.sigma_from_residuals_mm,
            "test": r.noise_test.as_ref().map(noise_json),
            "why": r.noise_test.as_ref().map(|t| t.explain()),
        },
        "transform_sigma": {
            "translation_mm": r.translation_sigma_mm,
            "rotation_deg": r.rotation_sigma_deg,
        },
        "warnings": r.warnings,
        "outliers": r.outliers,
    })
}

/// `calib pair`, as text.
pub fn pair_text(r: &PairReport) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "Robot pair calibration: base1_from_base2 (maps BASE2 coordinates to BASE1)"
    );
    matrix_text(&mut o, &r.base1_from_base2);
    kuka_text(&mut o, &r.base1_from_base2);
    let q = quaternion(&r.base1_from_base2);
    let _ = writeln!(
        o,
        "  quaternion [w x y z]: [{:.8} {:.8} {:.8} {:.8}]",
        q[0], q[1], q[2], q[3]
    );
    let _ = writeln!(o, "\nResiduals ({} points):", r.residuals.len());
    let _ = writeln!(
        o,
        "  {:<20} {:>9} {:>9} {:>9} {:>9}",
        "point", "dx mm", "dy mm", "dz mm", "|d| mm"
    );
    for p in &r.residuals {
        let _ = writeln!(
            o,
            "  {:<20} {:>9.4} {:>9.4} {:>9.4} {:>9.4}{}",
            p.name,
            p.delta_mm.x,
            p.delta_mm.y,
            p.delta_mm.z,
            p.error_mm,
            if p.outlier { "  OUTLIER" } else { "" }
        );
    }
    let _ = writeln!(o, "  RMS {:.4} mm, max {:.4} mm", r.rms_mm, r.max_mm);
    let _ = writeln!(
        o,
        "\nPredicted error (RMS, point noise {:.4} mm per axis per file{}):",
        r.sigma_used_mm,
        match r.bases_included {
            [true, true] => ", and both base frames' covariances",
            [true, false] => ", and BASE1's covariance (BASE2's points were given in BASE2)",
            [false, true] => ", and BASE2's covariance (BASE1's points were given in BASE1)",
            [false, false] =>
                "; the points were given in the base frames, whose error is not included",
        }
    );
    if let Some(t) = &r.noise_test {
        let _ = writeln!(o, "  point noise used: {}", t.explain());
    }
    let share = |k: usize| {
        if r.bases_included.contains(&true) {
            format!(
                "{:.4} mm of it from the base frames; ",
                r.predicted_from_bases_mm[k]
            )
        } else {
            String::new()
        }
    };
    let _ = writeln!(
        o,
        "  at the points' centroid:        {:.4} mm{}",
        r.predicted_centroid_mm,
        if r.bases_included.contains(&true) {
            format!("  ({})", share(0).trim_end_matches("; "))
        } else {
            String::new()
        }
    );
    let c = r.workspace_worst_corner;
    let _ = writeln!(
        o,
        "  at the worst workspace corner:  {:.4} mm  ({}at {:.0}, {:.0}, {:.0} in BASE1)",
        r.predicted_workspace_worst_mm,
        share(1),
        c.x,
        c.y,
        c.z
    );
    let t = r.translation_sigma_mm;
    let w = r.rotation_sigma_deg;
    let _ = writeln!(
        o,
        "  transform 1-sigma: translation {:.4} {:.4} {:.4} mm, rotation {:.6} {:.6} {:.6} deg",
        t[0], t[1], t[2], w[0], w[1], w[2]
    );
    if !r.outliers.is_empty() {
        let _ = writeln!(o, "Outliers: {}", r.outliers.join(", "));
    }
    warnings_text(&mut o, &r.warnings);
    o
}

/// `calib base --json`.
pub fn base_json(r: &BaseReport) -> Value {
    json!({
        "tracker_from_base": rows(&r.tracker_from_base),
        "kuka": kuka_json(&r.tracker_from_base),
        "plane_rms_mm": r.plane_rms_mm,
        "plane_flatness_mm": r.plane_flatness_mm,
        "plane_points": r.plane_points,
        "circle_radius_mm": r.circle_radius_mm,
        "circle_rms_mm": r.circle_rms_mm,
        "circle_plane_rms_mm": r.circle_plane_rms_mm,
        "circle_points": r.circle_points,
        "arc_deg": r.arc_deg,
        "axis_tilt_deg": r.axis_tilt_deg,
        "circle_height_mm": r.circle_height_mm,
        "x_points": r.x_points,
        "x_point_spread_mm": r.x_point_spread_mm,
        "sigma": {
            "translation_mm": motion_sigmas(&r.covariance).0,
            "rotation_deg": motion_sigmas(&r.covariance).1,
        },
        "covariance": crate::calfile::covariance_mm_deg(&r.covariance),
        "noise": {
            "plane": r.noise.plane.as_ref().map(noise_json),
            "circle": r.noise.circle.as_ref().map(noise_json),
            "x_point": r.noise.x_point.as_ref().map(noise_json),
        },
        "warnings": r.warnings,
    })
}

/// `calib base`, as text.
pub fn base_text(r: &BaseReport) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "Base frame: tracker_from_base (the base frame in the tracker's frame)"
    );
    matrix_text(&mut o, &r.tracker_from_base);
    kuka_text(&mut o, &r.tracker_from_base);
    let _ = writeln!(
        o,
        "\nBase plane:  {} points, RMS {:.4} mm, flatness {:.4} mm",
        r.plane_points, r.plane_rms_mm, r.plane_flatness_mm
    );
    let _ = writeln!(
        o,
        "A1 circle:   {} points, radius {:.4} mm, fit RMS {:.4} mm, off-plane RMS {:.4} mm, arc {:.1} deg",
        r.circle_points, r.circle_radius_mm, r.circle_rms_mm, r.circle_plane_rms_mm, r.arc_deg
    );
    let _ = writeln!(
        o,
        "A1 axis:     {:.4} deg from the plane normal; circle {:.2} mm above the plane",
        r.axis_tilt_deg, r.circle_height_mm
    );
    let _ = writeln!(
        o,
        "X point:     {} measurement(s), spread {:.4} mm",
        r.x_points, r.x_point_spread_mm
    );
    let (t, w) = motion_sigmas(&r.covariance);
    let _ = writeln!(
        o,
        "Frame 1-sigma (base axes): origin {:.4} {:.4} {:.4} mm, rotation {:.6} {:.6} {:.6} deg",
        t[0], t[1], t[2], w[0], w[1], w[2]
    );
    for (what, test) in [
        ("plane", &r.noise.plane),
        ("circle", &r.noise.circle),
        ("X point", &r.noise.x_point),
    ] {
        match test {
            Some(t) => {
                let _ = writeln!(o, "  {what} noise used: {}", t.explain());
            }
            None => {
                let _ = writeln!(
                    o,
                    "  {what} noise used: the instrument's (no residual degrees of freedom)"
                );
            }
        }
    }
    warnings_text(&mut o, &r.warnings);
    o
}

/// `calib rail --json`.
pub fn rail_json(r: &RailReport) -> Value {
    json!({
        "direction": [r.direction.x, r.direction.y, r.direction.z],
        "origin": [r.origin.x, r.origin.y, r.origin.z],
        "length_mm": r.length_mm,
        "rms_mm": r.rms_mm,
        "max_mm": r.max_mm,
        "straightness_vertical_mm": r.straightness_vertical_mm,
        "straightness_lateral_mm": r.straightness_lateral_mm,
        "incline_deg": r.incline_deg,
        "points": r.points.iter().map(|p| json!({
            "name": p.name, "along_mm": p.along_mm, "vertical_mm": p.vertical_mm, "lateral_mm": p.lateral_mm,
        })).collect::<Vec<_>>(),
        "warnings": r.warnings,
    })
}

/// `calib rail`, as text.
pub fn rail_text(r: &RailReport) -> String {
    let mut o = String::new();
    let d = r.direction;
    let _ = writeln!(
        o,
        "Rail axis: direction [{:.6} {:.6} {:.6}], incline {:.4} deg",
        d.x, d.y, d.z, r.incline_deg
    );
    let _ = writeln!(
        o,
        "  origin (first position) [{:.3} {:.3} {:.3}] mm, travel measured {:.1} mm",
        r.origin.x, r.origin.y, r.origin.z, r.length_mm
    );
    let _ = writeln!(
        o,
        "  distance from the line: RMS {:.4} mm, max {:.4} mm",
        r.rms_mm, r.max_mm
    );
    let _ = writeln!(
        o,
        "  straightness (peak to valley): vertical {:.4} mm, lateral {:.4} mm",
        r.straightness_vertical_mm, r.straightness_lateral_mm
    );
    let _ = writeln!(
        o,
        "\n  {:<20} {:>12} {:>12} {:>12}",
        "point", "along mm", "vertical mm", "lateral mm"
    );
    for p in &r.points {
        let _ = writeln!(
            o,
            "  {:<20} {:>12.3} {:>12.4} {:>12.4}",
            p.name, p.along_mm, p.vertical_mm, p.lateral_mm
        );
    }
    warnings_text(&mut o, &r.warnings);
    o
}

/// `calib validate --json`.
pub fn validate_json(r: &ValidateReport) -> Value {
    json!({
        "points": r.points.iter().map(|p| json!({
            "name": p.name, "cycle": p.cycle,
            "dx_mm": p.delta_mm.x, "dy_mm": p.delta_mm.y, "dz_mm": p.delta_mm.z,
            "sum_abs_mm": p.sum_abs_mm, "distance_mm": p.distance_mm,
        })).collect::<Vec<_>>(),
        "max_sum_abs_mm": r.max_sum_abs_mm,
        "mean_sum_abs_mm": r.mean_sum_abs_mm,
        "max_distance_mm": r.max_distance_mm,
        "mean_distance_mm": r.mean_distance_mm,
        "iso9283": r.iso9283.iter().map(|i| json!({
            "name": i.name, "cycles": i.cycles, "ap_mm": i.ap_mm,
            "rp_base1_mm": i.rp_base1_mm, "rp_base2_mm": i.rp_base2_mm,
        })).collect::<Vec<_>>(),
        "warnings": r.warnings,
    })
}

/// `calib validate`, as text.
pub fn validate_text(r: &ValidateReport) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "Coincidence test: robot 1 (BASE1) against robot 2 mapped into BASE1"
    );
    let _ = writeln!(
        o,
        "  {:<20} {:>5} {:>9} {:>9} {:>9} {:>10} {:>9}",
        "point", "cycle", "dx mm", "dy mm", "dz mm", "sum|.| mm", "dist mm"
    );
    for p in &r.points {
        let _ = writeln!(
            o,
            "  {:<20} {:>5} {:>9.4} {:>9.4} {:>9.4} {:>10.4} {:>9.4}",
            p.name, p.cycle, p.delta_mm.x, p.delta_mm.y, p.delta_mm.z, p.sum_abs_mm, p.distance_mm
        );
    }
    let _ = writeln!(
        o,
        "  sum of axes: max {:.4} mm, mean {:.4} mm",
        r.max_sum_abs_mm, r.mean_sum_abs_mm
    );
    let _ = writeln!(
        o,
        "  distance:    max {:.4} mm, mean {:.4} mm",
        r.max_distance_mm, r.mean_distance_mm
    );
    if !r.iso9283.is_empty() {
        let _ = writeln!(o, "\nISO 9283 (repeated points):");
        let _ = writeln!(
            o,
            "  {:<20} {:>6} {:>10} {:>12} {:>12}",
            "point", "cycles", "AP mm", "RP1 mm", "RP2 mm"
        );
        for i in &r.iso9283 {
            let _ = writeln!(
                o,
                "  {:<20} {:>6} {:>10.4} {:>12.4} {:>12.4}",
                i.name, i.cycles, i.ap_mm, i.rp_base1_mm, i.rp_base2_mm
            );
        }
    }
    warnings_text(&mut o, &r.warnings);
    o
}

/// `calib session --json`'s `verdict`.
pub fn verdict_json(v: &Verdict) -> Value {
    json!({"within_budget": v.within_budget(), "budget_mm": ACCURACY_BUDGET_MM, "outside": v.outside})
}

/// The session's last line: `Verdict: within the 0.25 mm budget`, or
/// `Verdict: OUTSIDE the 0.25 mm budget: ...` with every figure over it.
pub fn verdict_text(v: &Verdict) -> String {
    if v.within_budget() {
        format!("Verdict: within the {ACCURACY_BUDGET_MM} mm budget\n")
    } else {
        format!(
            "Verdict: OUTSIDE the {ACCURACY_BUDGET_MM} mm budget: {}\n",
            v.outside.join("; ")
        )
    }
}

/// The check-file comparison of a robot identification: the identified and
/// the nominal model against the same poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotCheck {
    /// The identified model (with its identified target).
    pub identified: Validation,
    /// The nominal model (with the target it fits best on the identification poses).
    pub nominal: Validation,
}

fn validation_json(v: &Validation) -> Value {
    json!({"mean_mm": v.mean_mm, "max_mm": v.max_mm, "rms_mm": v.rms_mm, "points": v.points})
}

/// `tandem calib robot --json`.
pub fn robot_json(r: &RobotIdReport, check: Option<&RobotCheck>) -> Value {
    let o = &r.observability;
    let t = r.target_in_flange_mm;
    let mut v = json!({
        "parameters": r.parameters.iter().map(|p| json!({
            "name": p.name,
            "unit": p.unit,
            "nominal": p.nominal,
            "identified": p.identified,
            "sigma": p.sigma,
        })).collect::<Vec<_>>(),
        "rms_before_mm": r.rms_before_mm,
        "rms_after_mm": r.rms_after_mm,
        "max_after_mm": r.max_after_mm,
        "unidentifiable": r.unidentifiable,
        "redundant": r.redundant,
        "observability": {
            "o1": o.o1,
            "condition_number": o.condition_number,
            "singular_min": o.singular_min,
            "singular_max": o.singular_max,
            "poses": o.poses,
            "parameters": o.parameters,
        },
        "target_in_flange_mm": [t.x, t.y, t.z],
        "iterations": r.iterations,
    });
    if let Some(c) = check {
        v["validation"] = validation_json(&c.identified);
        v["validation_nominal"] = validation_json(&c.nominal);
    }
    v
}

/// `tandem calib robot` as text.
pub fn robot_text(r: &RobotIdReport, check: Option<&RobotCheck>) -> String {
    let mut s = String::new();
    let o = &r.observability;
    let _ = writeln!(
        s,
        "Kinematic identification: {} poses, {} parameters, {} iterations",
        o.poses, o.parameters, r.iterations
    );
    let _ = writeln!(
        s,
        "RMS residual: {:.4} mm nominal -> {:.4} mm identified (max {:.4} mm)",
        r.rms_before_mm, r.rms_after_mm, r.max_after_mm
    );
    let _ = writeln!(
        s,
        "{:<14} {:>14} {:>14} {:>12} {:>10}",
        "parameter", "nominal", "identified", "change", "sigma"
    );
    for p in &r.parameters {
        let _ = writeln!(
            s,
            "{:<14} {:>14.5} {:>14.5} {:>12.5} {:>10.5} {}",
            p.name,
            p.nominal,
            p.identified,
            p.identified - p.nominal,
            p.sigma,
            p.unit
        );
    }
    let _ = writeln!(
        s,
        "Observability: O1 {:.4} (larger is better), condition number {:.1} \
         (lengths in mm, angles in mrad)",
        o.o1, o.condition_number
    );
    if r.unidentifiable.is_empty() {
        let _ = writeln!(s, "Every parameter of the minimal set is identified.");
    } else {
        let _ = writeln!(
            s,
            "Not identifiable from these poses (kept nominal): {}; add poses that move them",
            r.unidentifiable.join(", ")
        );
    }
    let _ = writeln!(
        s,
        "Redundant for a target on the flange (kept nominal): {}",
        r.redundant.join(", ")
    );
    if let Some(c) = check {
        for (what, v) in [("identified", &c.identified), ("nominal", &c.nominal)] {
            let _ = writeln!(
                s,
                "Check poses, {what} model: mean {:.4} mm, max {:.4} mm, RMS {:.4} mm ({} points)",
                v.mean_mm, v.max_mm, v.rms_mm, v.points
            );
        }
    }
    s
}

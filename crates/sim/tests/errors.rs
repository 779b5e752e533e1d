//! Tests of the twin's error sources beyond the kinematics: each has the
//! effect it should, and each turned off gives back the exact twin.

#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failed test

use geom::{Point3, Vector3};
use kin::RobotModel;
use nalgebra::Isometry3;
use sim::errors::{Backlash, Compliance, RailDrive, Thermal};
use sim::panel::{ClampLoad, PanelSpec, ShapeError, SimPanel, SkinDeflection, SkinErrors};
use sim::robot::{ErrorModel, SimRobot};
use sim::twin::{Twin, TwinSpec};

fn world_from_rail() -> Isometry3<f64> {
    Isometry3::new(Vector3::new(0.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.0))
}

fn robot(errors: ErrorModel) -> SimRobot {
    SimRobot::new(
        RobotModel::kr500_r2830().unwrap(),
        world_from_rail(),
        &errors,
        7,
    )
}

/// The true flange's position less the believed one (mm), at `q`.
fn deviation(r: &mut SimRobot, q: [f64; 6]) -> Vector3 {
    r.move_joints(q).unwrap();
    r.flange_in_world_exact().translation.vector - r.nominal_flange_in_world().translation.vector
}

const WORK: [f64; 6] = [10.0, -70.0, 100.0, 20.0, 45.0, -30.0];

#[test]
fn sag_under_gravity_grows_with_reach_and_points_down() {
    let gravity_only = Compliance {
        clamp_force: false,
        ..Compliance::default()
    };
    let mut r = robot(ErrorModel {
        compliance: Some(gravity_only),
        ..ErrorModel::none()
    });
    // The arm reaching further out, the forearm level.
    let poses = [
        [0.0, -100.0, 100.0, 0.0, 0.0, 0.0],
        [0.0, -80.0, 80.0, 0.0, 0.0, 0.0],
        [0.0, -60.0, 60.0, 0.0, 0.0, 0.0],
        [0.0, -40.0, 40.0, 0.0, 0.0, 0.0],
    ];
    let mut last = (0.0, 0.0);
    for q in poses {
        let d = deviation(&mut r, q);
        let reach = r.nominal_flange_in_world().translation.vector.xy().norm();
        assert!(d.z < 0.0, "{q:?}: the flange sags down, not {d:?}");
        assert!(reach > last.0, "{q:?}: reach {reach} after {}", last.0);
        assert!(
            d.norm() > last.1,
            "{q:?}: sag {} after {}",
            d.norm(),
            last.1
        );
        // A KR 500-class arm with a 250 kg end effector: millimetres, not centimetres.
        assert!((0.3..4.0).contains(&d.norm()), "{q:?}: sag {}", d.norm());
        last = (reach, d.norm());
    }
    // Stiffer joints sag less, in proportion.
    let stiff = Compliance {
        stiffness_nm_per_rad: gravity_only.stiffness_nm_per_rad.map(|k| 2.0 * k),
        ..gravity_only
    };
    let mut s = robot(ErrorModel {
        compliance: Some(stiff),
        ..ErrorModel::none()
    });
    let (a, b) = (deviation(&mut r, WORK), deviation(&mut s, WORK));
    assert!(
        (b.norm() / a.norm() - 0.5).abs() < 0.01,
        "{} against {}",
        b.norm(),
        a.norm()
    );
}

#[test]
fn the_clamp_force_pushes_the_tool_back_in_proportion() {
    let clamp_only = Compliance {
        gravity: false,
        ..Compliance::default()
    };
    let mut r = robot(ErrorModel {
        compliance: Some(clamp_only),
        ..ErrorModel::none()
    });
    let tcp = Isometry3::translation(450.0, 0.0, 0.0);
    assert!(
        deviation(&mut r, WORK).norm() < 1e-9,
        "no force, no deflection"
    );
    r.set_tool_load(1000.0, tcp);
    let d1 = deviation(&mut r, WORK);
    r.set_tool_load(2000.0, tcp);
    let d2 = deviation(&mut r, WORK);
    let tool_x = (r.flange_in_world_exact() * tcp).rotation * Vector3::x();
    assert!(
        d1.dot(&tool_x) < 0.0,
        "pushed back along the tool axis: {d1:?}"
    );
    assert!(
        (d2.norm() / d1.norm() - 2.0).abs() < 0.02,
        "{} against {}",
        d2.norm(),
        d1.norm()
    );
    assert!((0.05..3.0).contains(&d1.norm()), "1000 N: {} mm", d1.norm());
    r.set_tool_load(0.0, tcp);
    assert!(deviation(&mut r, WORK).norm() < 1e-9);
}

#[test]
fn thermal_growth_over_a_shift_is_half_a_millimetre_at_15_m() {
    let t = Thermal::default();
    let eight_h = 8.0 * 3600.0;
    let g = t.growth_mm(15000.0, eight_h);
    assert!((g - 0.5175).abs() < 1e-9, "{g}");
    assert!((format!("{g:.2}") == "0.52"), "{g}");
    assert_eq!(t.growth_mm(15000.0, 0.0), 0.0);
    assert!((t.growth_mm(15000.0, eight_h / 2.0) - g / 2.0).abs() < 1e-12);
    assert_eq!(
        t.growth_mm(0.0, eight_h),
        0.0,
        "the fixed point does not move"
    );
    // On the robot: the base moves along the rail as the clock runs.
    let mut r = robot(ErrorModel {
        thermal: Some(t),
        ..ErrorModel::none()
    });
    r.move_e1(15000.0).unwrap();
    r.move_joints(WORK).unwrap();
    let at0 = r.world_from_base().translation.vector;
    assert!((at0 - r.nominal_world_from_base().translation.vector).norm() < 1e-9);
    r.set_time_s(eight_h);
    let moved = r.world_from_base().translation.vector - at0;
    let axis = r.nominal.rail_axis();
    assert!((moved.dot(&axis) - 0.5175).abs() < 1e-9, "{moved:?}");
    assert!((moved - axis * moved.dot(&axis)).norm() < 1e-9);
}

#[test]
fn backlash_depends_on_the_approach_direction() {
    let mut r = robot(ErrorModel {
        backlash: Some(Backlash::default()),
        ..ErrorModel::none()
    });
    let below = WORK.map(|q| q - 5.0);
    let above = WORK.map(|q| q + 5.0);
    r.move_joints(below).unwrap();
    let from_below = deviation(&mut r, WORK);
    assert_eq!(r.approach_directions(), [1.0; 6]);
    r.move_joints(below).unwrap();
    let again = deviation(&mut r, WORK);
    r.move_joints(above).unwrap();
    let from_above = deviation(&mut r, WORK);
    assert_eq!(r.approach_directions(), [-1.0; 6]);
    assert!(
        (from_below - again).norm() < 1e-9,
        "the same side, the same place"
    );
    let jump = (from_below - from_above).norm();
    // 1 arcmin of lost motion per axis at a reach of about 2.5 m: tenths of a millimetre.
    assert!(
        (0.2..2.0).contains(&jump),
        "{jump} mm between the two sides"
    );
    // The true joints lag half the band behind the way they came.
    let q = r.true_joints_deg(&WORK);
    for (t, c) in q.iter().zip(WORK) {
        assert!((t - c - 0.5 / 60.0).abs() < 1e-12, "{t} for {c}");
    }
    let mut off = robot(ErrorModel::none());
    assert_eq!(deviation(&mut off, WORK).norm(), 0.0);
}

#[test]
fn a_joint_under_load_rests_on_one_flank_whichever_way_it_came() {
    let gravity_only = Compliance {
        clamp_force: false,
        ..Compliance::default()
    };
    let both = ErrorModel {
        backlash: Some(Backlash::default()),
        compliance: Some(gravity_only),
        ..ErrorModel::none()
    };
    let mut r = robot(both);
    let mut joints = Vec::new();
    for from in [WORK.map(|q| q - 5.0), WORK.map(|q| q + 5.0)] {
        r.move_joints(from).unwrap();
        r.move_joints(WORK).unwrap();
        joints.push(r.true_joints_deg(&WORK));
    }
    // A1 (vertical, no gravity torque) flips by the whole band; A2 and A3
    // (the arm's weight) do not.
    assert!(((joints[0][0] - joints[1][0]).abs() - 1.0 / 60.0).abs() < 1e-9);
    assert!((joints[0][1] - joints[1][1]).abs() < 1e-12);
    assert!((joints[0][2] - joints[1][2]).abs() < 1e-12);
}

#[test]
fn the_rack_and_pinion_error_repeats_with_the_pinion_and_grows_with_the_scale() {
    let drive = RailDrive::default();
    let mut r = robot(ErrorModel {
        rail_drive: Some(drive),
        ..ErrorModel::none()
    });
    let c = drive.pinion_circumference_mm;
    let e = |r: &SimRobot, x: f64| r.carriage_error_mm(x);
    let scale_per_turn = e(&r, 10_000.0 + c) - e(&r, 10_000.0);
    assert!((scale_per_turn.abs() - drive.scale_um_per_m * 1e-6 * c).abs() < 1e-9);
    // Within a turn the cyclic part shows.
    let cyclic: Vec<f64> = (0..8)
        .map(|k| e(&r, 10_000.0 + c * k as f64 / 8.0) - scale_per_turn * k as f64 / 8.0)
        .collect();
    let spread = cyclic.iter().copied().fold(f64::MIN, f64::max)
        - cyclic.iter().copied().fold(f64::MAX, f64::min);
    assert!(
        spread > drive.cyclic_mm && spread <= 2.0 * drive.cyclic_mm + 1e-9,
        "{spread}"
    );
    // 30 m of rack at 20 um/m: 0.6 mm at the end.
    assert!((e(&r, 30_000.0).abs() - 0.6).abs() <= drive.cyclic_mm + 1e-9);
    r.move_e1(30_000.0).unwrap();
    let d = r.world_from_base().translation.vector - r.nominal_world_from_base().translation.vector;
    assert!((d.norm() - e(&r, 30_000.0).abs()).abs() < 1e-9);
}

#[test]
fn every_robot_source_off_is_the_exact_robot_and_each_on_is_not() {
    let on = ErrorModel::default();
    let sources = [
        ErrorModel {
            compliance: on.compliance,
            ..ErrorModel::none()
        },
        ErrorModel {
            backlash: on.backlash,
            ..ErrorModel::none()
        },
        ErrorModel {
            rail_drive: on.rail_drive,
            ..ErrorModel::none()
        },
        ErrorModel {
            thermal: on.thermal,
            ..ErrorModel::none()
        },
    ];
    for e in sources {
        let mut r = robot(e);
        r.set_time_s(4.0 * 3600.0);
        r.set_tool_load(1000.0, Isometry3::translation(450.0, 0.0, 0.0));
        r.move_e1(12_000.0).unwrap();
        assert!(deviation(&mut r, WORK).norm() > 1e-3, "{e:?}");
    }
    let mut r = robot(ErrorModel::none());
    r.set_time_s(4.0 * 3600.0);
    r.set_tool_load(1000.0, Isometry3::translation(450.0, 0.0, 0.0));
    r.move_e1(12_000.0).unwrap();
    assert!(deviation(&mut r, WORK).norm() < 1e-9);
    assert_eq!(r.true_joints_deg(&WORK), WORK);
}

fn placement() -> Isometry3<f64> {
    Isometry3::new(
        Vector3::new(2500.0, 15000.0, 1600.0),
        Vector3::new(0.0, 0.0, 0.0),
    )
}

fn shaped_panel(skin: SkinErrors) -> SimPanel {
    SimPanel::new(PanelSpec::default(), placement(), 0.0, 0.0, 17)
        .unwrap()
        .with_skin_errors(skin, 17)
        .unwrap()
}

#[test]
fn the_shape_error_is_smooth_of_its_amplitude_and_seen_by_rays_and_holes() {
    let shape = ShapeError::default();
    let p = shaped_panel(SkinErrors {
        shape: Some(shape),
        deflection: None,
    });
    let spec = p.spec;
    let half_arc = spec.radius_mm * spec.arc_deg.to_radians() / 2.0;
    let mut peak: f64 = 0.0;
    for i in 0..=40 {
        for j in 0..=40 {
            let y = -spec.length_mm / 2.0 + spec.length_mm * i as f64 / 40.0;
            let arc = -half_arc + 2.0 * half_arc * j as f64 / 40.0;
            peak = peak.max(p.skin_offset_mm(y, arc).abs());
            // Smooth: under a micrometre per millimetre.
            let step = (p.skin_offset_mm(y + 1.0, arc) - p.skin_offset_mm(y, arc)).abs();
            assert!(step < 1e-3, "{step}");
        }
    }
    assert!((peak - shape.amplitude_mm).abs() < 0.01, "peak {peak}");
    // A ray along the nominal normal meets the skin the offset further out.
    let nominal = shaped_panel(SkinErrors::default());
    for h in p.holes.iter().step_by(37) {
        let (pn, nn) = nominal.hole_true_in_world(&h.id).unwrap();
        let (pt, nt) = p.hole_true_in_world(&h.id).unwrap();
        let off = p.skin_offset_mm(h.position.y, p.panel_coords(&h.position).1);
        assert!(((pt - pn).dot(&nn) - off).abs() < 1e-9, "{}", h.id);
        assert!(nn.angle(&nt).to_degrees() < 0.05, "{}", h.id);
        let from = pn + nn.into_inner() * 40.0;
        let hit = p.true_surface_hit(&from, &-nn.into_inner()).unwrap();
        assert!(
            (hit.distance_mm - (40.0 - off)).abs() < 1e-6,
            "{}: {}",
            h.id,
            hit.distance_mm
        );
        assert!((hit.point - pt).norm() < 1e-3, "{}", h.id);
        assert!(hit.normal.angle(&nt).to_degrees() < 1e-3, "{}", h.id);
    }
}

#[test]
fn the_clamp_deflection_scales_with_force_and_vanishes_at_the_frames() {
    let d = SkinDeflection::default();
    let mut p = shaped_panel(SkinErrors {
        shape: None,
        deflection: Some(d),
    });
    let t = p.spec.thickness_mm;
    let at = |p: &mut SimPanel, f: f64| {
        p.set_clamp(Some(ClampLoad {
            y_mm: 100.0,
            arc_mm: 20.0,
            inward_force_n: f,
        }));
        -p.skin_offset_mm(100.0, 20.0)
    };
    let (w1, w2) = (at(&mut p, 100.0), at(&mut p, 200.0));
    assert!(w1 > 0.0, "pushed in: {w1}");
    assert!((w2 / w1 - 2.0).abs() < 1e-9);
    // The load point is 100 + s/2 from the frame below.
    let a = 100.0 + d.frame_pitch_mm / 2.0;
    assert!((w1 - d.at_load_mm(100.0, a, t)).abs() < 1e-12);
    // Nothing at the frames, nothing beyond the bay or half a pitch around.
    let frame = d.frame_pitch_mm / 2.0;
    assert!(p.skin_offset_mm(frame, 20.0).abs() < 1e-12);
    assert!(p.skin_offset_mm(-frame, 20.0).abs() < 1e-12);
    assert_eq!(p.skin_offset_mm(frame + 50.0, 20.0), 0.0);
    assert_eq!(p.skin_offset_mm(100.0, 20.0 + d.frame_pitch_mm / 2.0), 0.0);
    // The middle of a bay under 1000 N net: a few millimetres on an
    // unstiffened 4 mm skin (the upper bound this model is).
    let mid = d.at_load_mm(1000.0, d.frame_pitch_mm / 2.0, t);
    assert!((1.0..10.0).contains(&mid), "{mid}");
    // Seen by the true holes and by rays.
    let h = p.holes[10].clone();
    let (y, arc) = p.panel_coords(&h.position);
    p.set_clamp(Some(ClampLoad {
        y_mm: y,
        arc_mm: arc,
        inward_force_n: 50.0,
    }));
    let (pt, n) = p.hole_true_in_world(&h.id).unwrap();
    p.set_clamp(None);
    let (p0, _) = p.hole_true_in_world(&h.id).unwrap();
    assert!(
        ((p0 - pt).dot(&n)
            - d.at_load_mm(
                50.0,
                y + frame - ((y / d.frame_pitch_mm) + 0.5).floor() * d.frame_pitch_mm,
                t
            ))
        .abs()
            < 1e-6
    );
}

fn twin_geometry() -> cell::layout::CellGeometry {
    cellconfig::CellConfig::parse(
        sim::twin::TWIN_CELL_TOML,
        std::path::Path::new("data/cell/twin.toml"),
    )
    .unwrap()
    .layout
}

#[test]
fn an_exact_twin_sees_the_nominal_cell() {
    let g = twin_geometry();
    let mut twin = Twin::new(&g, &TwinSpec::exact(3)).unwrap();
    assert_eq!(
        twin.flange_from_true_tool(),
        g.end_effector.flange_from_tool()
    );
    let sources = twin.error_sources();
    for s in &sources {
        assert_eq!(s.enabled, s.name == "laser tracker noise", "{}", s.name);
    }
    // A clamp force and a shift later, still nothing moves.
    twin.set_tool_load(0, 1000.0);
    twin.advance_clock(8.0 * 3600.0);
    twin.robots[0].move_e1(12_000.0).unwrap();
    twin.robots[0].move_joints(WORK).unwrap();
    let r = &twin.robots[0];
    let d = r.flange_in_world_exact().translation.vector
        - r.nominal_flange_in_world().translation.vector;
    assert!(d.norm() < 1e-9);
    assert_eq!(twin.clock_s(), 8.0 * 3600.0);
}

#[test]
fn the_default_twin_lists_every_source_with_its_figures_and_source() {
    let g = twin_geometry();
    let twin = Twin::new(&g, &TwinSpec::new(3)).unwrap();
    let sources = twin.error_sources();
    let names: Vec<&str> = sources.iter().map(|s| s.name.as_str()).collect();
    for n in [
        "joint compliance under gravity",
        "joint compliance under the clamp force",
        "gearbox backlash (lost motion)",
        "E1 rack and pinion",
        "rail thermal growth",
        "tool centre point mounting",
        "laser sensors mounting",
        "line scanner mounting",
        "panel shape",
        "panel deflection under the clamp",
        "laser tracker noise",
    ] {
        assert!(names.contains(&n), "{n} missing from {names:?}");
    }
    for s in &sources {
        assert!(s.enabled, "{}", s.name);
        assert!(
            !s.source.is_empty() && !s.magnitude.is_empty(),
            "{}",
            s.name
        );
        assert!(
            s.magnitude
                .iter()
                .all(|q| q.value.is_finite() && !q.unit.is_empty()),
            "{}",
            s.name
        );
    }
    let json = serde_json::to_value(&sources).unwrap();
    assert_eq!(json[0]["magnitude"][0]["unit"], "mm");
    // The mountings are off by exactly their figures.
    let m = sim::twin::Mounting::default();
    let off = g.end_effector.flange_from_tool().inverse() * twin.flange_from_true_tool();
    assert!((off.translation.vector.norm() - m.tcp_mm).abs() < 1e-9);
    assert!((off.rotation.angle().to_degrees() - m.tcp_deg).abs() < 1e-9);
}

#[test]
fn balanced_feet_do_not_deflect_the_skin_and_one_foot_does() {
    let g = twin_geometry();
    let mut twin = Twin::new(
        &g,
        &TwinSpec {
            mounting: None,
            ..TwinSpec::exact(5)
        },
    )
    .unwrap();
    twin.panel = twin
        .panel
        .clone()
        .with_skin_errors(
            SkinErrors {
                shape: None,
                deflection: Some(SkinDeflection::default()),
            },
            5,
        )
        .unwrap();
    let program = twin.program(1);
    let hole = program.holes.iter().find(|h| !h.reference).unwrap().clone();
    let (p, n) = twin.panel.hole_true_in_world(&hole.id).unwrap();
    // Both tools on the hole's axis, facing each other through the skin.
    let frame = |origin: Point3, x: Vector3| {
        let rot = nalgebra::UnitQuaternion::rotation_between(&Vector3::x(), &x).unwrap();
        Isometry3::from_parts(origin.coords.into(), rot)
    };
    let outside = frame(p, -n.into_inner());
    let inside = frame(p - n.into_inner() * hole.stack_mm, n.into_inner());
    let tool = g.end_effector.flange_from_tool();
    // Each robot reaches the side of the skin it stands on.
    let mut sides = Vec::new();
    for k in 0..2 {
        let (lo, hi) = twin.robots[k].rail_travel_mm();
        let placed = [outside, inside]
            .into_iter()
            .enumerate()
            .find_map(|(side, t)| {
                let target = t * tool.inverse();
                (0..=((hi - lo) / 250.0) as usize)
                    .map(|i| lo + 250.0 * i as f64)
                    .find(|e| {
                        twin.robots[k]
                            .clone()
                            .move_ptp(&target, Some(*e), None)
                            .is_ok()
                    })
                    .map(|e| (side, target, e))
            });
        let (side, target, e1) = placed.unwrap();
        twin.robots[k].move_ptp(&target, Some(e1), None).unwrap();
        sides.push(side);
    }
    assert_ne!(sides[0], sides[1], "one robot each side");
    twin.set_tool_load(0, 1000.0);
    let one = twin.panel.clamp().unwrap();
    assert!((one.inward_force_n.abs() - 1000.0).abs() < 1e-6, "{one:?}");
    twin.set_tool_load(1, 1000.0);
    let both = twin.panel.clamp().unwrap();
    assert!(both.inward_force_n.abs() < 1e-6, "{both:?}");
    let (pb, _) = twin.panel.hole_true_in_world(&hole.id).unwrap();
    assert!((pb - p).norm() < 1e-9);
    twin.set_tool_load(1, 800.0);
    let (pu, _) = twin.panel.hole_true_in_world(&hole.id).unwrap();
    let push0 = twin.true_tool_exact(0).rotation * Vector3::x();
    let moved = (pu - p).dot(&push0);
    assert!(
        moved > 0.0,
        "the net 200 N of robot 1's foot pushes the skin its way: {moved}"
    );
}

#[test]
fn a_reversal_shorter_than_the_lost_motion_leaves_the_link_where_it_was() {
    // Backlash only: the link lags the input by half the band on the side
    // it last moved towards, and a short reversal only crosses the band.
    let r0 = robot(ErrorModel {
        backlash: Some(Backlash::default()),
        ..ErrorModel::none()
    });
    let mut r = r0;
    let mut q = WORK;
    r.move_joints(q).unwrap();
    q[0] += 1.0;
    r.move_joints(q).unwrap();
    let settled = r.flange_in_world_exact();
    // Back by a fifth of the 1 arcmin band: the input crosses part of the
    // band, the link does not move.
    let fifth = 1.0 / 60.0 / 5.0;
    q[0] -= fifth;
    r.move_joints(q).unwrap();
    let after_short = r.flange_in_world_exact();
    assert!(
        (after_short.translation.vector - settled.translation.vector).norm() < 1e-9,
        "the link moved on a reversal inside the band"
    );
    assert!((r.approach_directions()[0] - 0.6).abs() < 1e-9);
    // Back by a full degree: the link follows on the other flank, a whole
    // band behind where the commanded joint alone would put it.
    q[0] -= 1.0;
    r.move_joints(q).unwrap();
    assert_eq!(r.approach_directions()[0], -1.0);
}

#[test]
fn the_hole_trackers_see_the_datum_holes_and_the_tools_where_they_truly_are() {
    let g = twin_geometry();
    let mut twin = Twin::new(&g, &TwinSpec::new(5)).unwrap();
    let mut trackers = sim::guidance::HoleTrackers::new(&twin);
    let ids: Vec<String> = twin.panel.reference_holes().map(|h| h.id.clone()).collect();
    for side in 0..2 {
        let w = trackers.world_from_tracker(side);
        for id in &ids {
            let (p, n) = twin.panel.hole_true_in_world(id).unwrap();
            let truth = if side == 0 {
                p
            } else {
                p - n.into_inner() * g.panel.thickness_mm
            };
            let seen = w * trackers.datum_hole(&twin, side, id).unwrap();
            // A few hundredths at a few metres: the tracker's MPE.
            assert!((seen - truth).norm() < 0.1, "side {side} {id}");
        }
        twin.robots[side].move_joints(WORK).unwrap();
        let truth = twin.true_tool(side);
        let seen = w * trackers.tool(&twin, side);
        let off = (seen.translation.vector - truth.translation.vector).norm();
        let turn = seen.rotation.angle_to(&truth.rotation).to_degrees();
        // The probe's relation (0.02 mm, 0.01 deg) and its noise over the
        // lever.
        assert!(off < 0.2 && off > 0.0, "side {side}: {off} mm");
        assert!(turn < 0.05, "side {side}: {turn} deg");
    }
    assert!(trackers.datum_hole(&twin, 0, "NOPE").is_err());
}

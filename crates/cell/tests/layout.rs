//! The cell geometry: the calibration moved along the measured rails, and
//! the slave placed opposite the master at a non-zero approach standoff.

#![allow(clippy::unwrap_used)]

use cell::layout::CellGeometry;
use cell::plan::{backed_off, flange_targets};
use cell::process::slave_pose;
use geom::{Point3, Vector3};
use nalgebra::{Isometry3, Unit};

fn twin() -> CellGeometry {
    cellconfig::CellConfig::parse(
        sim::twin::TWIN_CELL_TOML,
        std::path::Path::new("data/cell/twin.toml"),
    )
    .unwrap()
    .layout
}

/// The twin's geometry with its exact nominal calibration at the station.
fn calibrated() -> CellGeometry {
    let mut g = twin();
    let s = g.station_e1_mm;
    g.base1_from_base2 = Some(g.world_from_base(0, s).inverse() * g.world_from_base(1, s));
    g
}

#[test]
fn the_calibration_moves_with_the_rails() {
    let g = calibrated();
    g.validate().unwrap();
    for (e1, e2) in [(15000.0, 15000.0), (9000.0, 21000.0), (27000.0, 3000.0)] {
        let want = g.world_from_base(1, e2).inverse() * g.world_from_base(0, e1);
        let got = g.base2_from_base1(e1, e2).unwrap();
        let p = Point3::new(1200.0, -300.0, 800.0);
        assert!((want * p - got * p).norm() < 1e-6, "{e1} {e2}");
        let back = g.base_from_base(0, e1, 1, e2).unwrap();
        assert!((back * (got * p) - p).norm() < 1e-6);
    }
}

#[test]
fn a_measured_rail_direction_is_the_one_used() {
    let mut g = calibrated();
    // Robot 2's rail measured 0.01 rad off the model's axis: 10 m of travel
    // moves its base 100 mm sideways in BASE2.
    let d = Unit::new_normalize(Vector3::new(0.01, 1.0, 0.0));
    g.rails[1].direction_in_base = d;
    g.rails[1].measured = true;
    let s = g.station_e1_mm;
    let at = g.base2_from_base1(s, s + 10_000.0).unwrap();
    let station = g.base2_from_base1(s, s).unwrap();
    // A point fixed in BASE1 seen from BASE2 10 m further along: shifted by -10 m * d.
    let p = Point3::new(500.0, 0.0, 0.0);
    let shift = at * p - station * p;
    assert!((shift + d.into_inner() * 10_000.0).norm() < 1e-6, "{shift}");
    assert!(g.base1_from_base2.is_some());
    g.base1_from_base2 = None;
    assert!(g.base2_from_base1(s, s).is_err());
}

#[test]
fn a_reversed_or_wild_rail_direction_is_refused() {
    let mut g = twin();
    g.rails[0].direction_in_base = Unit::new_normalize(Vector3::new(0.0, -1.0, 0.0));
    let e = g.validate().unwrap_err();
    assert!(e.field.starts_with("rails[0]"), "{e}");
}

#[test]
fn the_slave_is_right_at_a_non_zero_standoff() {
    let g = calibrated();
    let standoff = g.end_effector.approach_standoff_mm;
    assert!(standoff > 0.0);
    let tool = g.end_effector.tool_length_mm;
    let hole = cell::hole::Hole {
        id: "H".into(),
        position: Point3::new(0.0, 300.0, 100.0),
        normal: Unit::new_normalize(Vector3::x()),
        diameter_mm: 4.8,
        fastener: "F".into(),
        stack_mm: 4.0,
        side: cell::hole::RobotId::One,
        reference: false,
    };
    let t = flange_targets(&hole, &g).unwrap();
    let e = g.station_e1_mm;
    let (m, s) = (0usize, 1usize);
    // The master approaches at the standoff, then advances to the skin.
    let approach = backed_off(&t.master_in_world, standoff);
    let contact = backed_off(&approach, -standoff);
    assert!((contact.translation.vector - t.master_in_world.translation.vector).norm() < 1e-9);
    let master_in_base = g.world_from_base(m, e).inverse() * contact;
    let b = g.base_from_base(s, e, m, e).unwrap();
    let slave_contact =
        g.world_from_base(s, e) * slave_pose(&master_in_base, &b, tool, hole.stack_mm);
    let tcp = |f: &Isometry3<f64>| f * Point3::new(tool, 0.0, 0.0);
    // The tools meet through the stack, on one axis, facing each other.
    assert!((tcp(&slave_contact) - tcp(&contact)).norm() - hole.stack_mm < 1e-6);
    assert!((tcp(&slave_contact) - tcp(&t.slave_in_world)).norm() < 1e-6);
    let (xa, xb) = (
        contact.rotation * Vector3::x(),
        slave_contact.rotation * Vector3::x(),
    );
    assert!((xa + xb).norm() < 1e-9);
    // Both at their approach: the tool points stack + two standoffs apart.
    let slave_approach = backed_off(&slave_contact, standoff);
    let gap = (tcp(&slave_approach) - tcp(&approach)).norm();
    assert!(
        (gap - (hole.stack_mm + 2.0 * standoff)).abs() < 1e-6,
        "{gap}"
    );
}

#[test]
fn an_identified_model_is_commanded_pre_compensated_for_the_nominal_one() {
    let mut g = twin();
    let q0 = [10.0, -80.0, 95.0, 20.0, 45.0, -30.0];
    let want = g.model.forward(&q0);
    // Without an identified model: the nominal solution and the pose itself.
    let plain = g.command_in_base(1, &want, Some(&q0)).unwrap();
    assert_eq!(plain.flange_in_base, want);
    assert!(
        plain
            .joints_deg
            .iter()
            .zip(&q0)
            .all(|(a, b)| (a - b).abs() < 1e-9)
    );

    let mut chain = kin::chain::ChainModel::from_nominal(&g.model);
    chain.joints[1].zero_deg += 0.03;
    chain.joints[2].frame.position_mm[2] += 0.8;
    chain.joints[3].frame.rotation_deg[0] += 0.02;
    chain.base_from_root.position_mm[0] += 0.3;
    g.identified_models[1] = Some(chain.clone());
    g.validate().unwrap();
    let c = g.command_in_base(1, &want, Some(&q0)).unwrap();
    // The identified model puts the flange on the pose at those joints ...
    let reached = chain.forward(&c.joints_deg);
    assert!((reached.translation.vector - want.translation.vector).norm() < 1e-6);
    assert!(reached.rotation.angle_to(&want.rotation) < 1e-9);
    // ... the commanded pose is where the nominal model puts them ...
    let d = (c.flange_in_base.translation.vector - want.translation.vector).norm();
    assert!(d > 0.3, "pre-compensation of {d} mm");
    // ... so the controller's own inverse kinematics lands on them.
    let config = g.model.arm_config(&c.joints_deg);
    let s = g
        .model
        .inverse_in_config(&c.flange_in_base, config, &c.joints_deg)
        .unwrap();
    assert!(
        s.joints_deg
            .iter()
            .zip(&c.joints_deg)
            .all(|(a, b)| (a - b).abs() < 1e-6)
    );
    let believed = g.believed_flange_in_world(1, &c.joints_deg, 15000.0);
    let expected = g.world_from_base(1, 15000.0) * want;
    assert!((believed.translation.vector - expected.translation.vector).norm() < 1e-6);
    // Robot 1 has none.
    assert_eq!(
        g.command_in_base(0, &want, Some(&q0))
            .unwrap()
            .flange_in_base,
        want
    );
    // A model identified for another robot is refused.
    let mut other = chain;
    other.nominal.opw_mm.a1 += 10.0;
    g.identified_models[1] = Some(other);
    assert!(g.validate().unwrap_err().field == "identified_models[1]");
}

#[test]
fn the_panel_outline_from_above_is_the_skin_at_its_true_size() {
    let g = twin();
    let p = g.panel;
    let outline = g.panel_outline_mm();
    assert!(outline.len() >= 4, "{outline:?}");
    // The twin's panel stands upright (its arc in world z), turned 180 deg
    // about z: from above it is a strip as long as the panel along world
    // y, as deep as the arc's sagitta and the skin along world x.
    let xs: Vec<f64> = outline.iter().map(|q| q[0]).collect();
    let ys: Vec<f64> = outline.iter().map(|q| q[1]).collect();
    let span = |v: &[f64]| {
        v.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - v.iter().copied().fold(f64::INFINITY, f64::min)
    };
    assert!((span(&ys) - p.length_mm).abs() < 1e-6, "{}", span(&ys));
    let sagitta = p.radius_mm * (1.0 - (p.arc_deg.to_radians() / 2.0).cos());
    let depth = sagitta + p.thickness_mm * (p.arc_deg.to_radians() / 2.0).cos();
    assert!((span(&xs) - depth).abs() < 1e-6, "{} vs {depth}", span(&xs));
    let origin = g.world_from_panel.translation.vector;
    let max_x = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min_x = xs.iter().copied().fold(f64::INFINITY, f64::min);
    // Panel +X (the outer skin's normal at the origin) is world -x here.
    assert!(
        (min_x - origin.x).abs() < 1e-6,
        "the skin's crest at the origin"
    );
    assert!((max_x - (origin.x + depth)).abs() < 1e-6);
    // Counter-clockwise: a positive area, the strip's.
    let area: f64 = (0..outline.len())
        .map(|i| {
            let (a, b) = (outline[i], outline[(i + 1) % outline.len()]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        / 2.0;
    assert!(area > 0.0 && area <= depth * p.length_mm + 1e-6, "{area}");
}

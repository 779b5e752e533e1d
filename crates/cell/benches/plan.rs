//! `cargo bench -p cell`: the planner on 5,000 holes over a panel-sized area
//! (a grid with jitter on the twin's 6 m x 1.4 m panel section, holes drilled
//! from both sides at random). Prints a table: the time of the sequencing on
//! the geometric metric (straight lines between holes) with the tour length
//! next to nearest neighbour and the minimum-spanning-tree lower bound, then
//! the full kinematic plan (both robots' rail positions and joints, clearance,
//! cycle time), and for reference a uniform random instance of the same size.

#![allow(clippy::unwrap_used)] // a benchmark harness: a failure should stop it loudly

use std::time::Instant;

use cell::hole::{Hole, Program, RobotId};
use cell::layout::CellGeometry;
use cell::plan::{
    PlanOptions, minimum_spanning_tree_length, nearest_neighbour_path, plan, sequence,
};
use geom::{Point3, Vector3};
use nalgebra::Unit;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The shipped twin cell's geometry (`data/cell/twin.toml`), uncalibrated.
fn twin() -> CellGeometry {
    cellconfig::CellConfig::parse(
        sim::twin::TWIN_CELL_TOML,
        std::path::Path::new("data/cell/twin.toml"),
    )
    .unwrap()
    .layout
}

const RADIUS: f64 = 2000.0;
const SKIN: f64 = 4.0;

/// 100 columns along the panel (60 mm pitch) by 50 rows around it (27 mm
/// pitch), each hole moved by up to +/-5 mm, drilled from side 1 or 2 at random.
fn panel_program(seed: u64) -> Program {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut holes = Vec::with_capacity(5000);
    for col in 0..100 {
        for row in 0..50 {
            let y = (col as f64 - 49.5) * 60.0 + rng.random_range(-5.0..5.0);
            let arc = (row as f64 - 24.5) * 27.0 + rng.random_range(-5.0..5.0);
            let side = if rng.random_bool(0.5) {
                RobotId::One
            } else {
                RobotId::Two
            };
            let phi = arc / RADIUS;
            let (s, c) = phi.sin_cos();
            let (r, sign) = if side == RobotId::One {
                (RADIUS, 1.0)
            } else {
                (RADIUS - SKIN, -1.0)
            };
            holes.push(Hole {
                id: format!("H{col:03}-{row:02}"),
                position: Point3::new(-RADIUS + r * c, y, r * s),
                normal: Unit::new_normalize(Vector3::new(c, 0.0, s) * sign),
                diameter_mm: 4.9,
                fastener: "NAS1097AD6".into(),
                stack_mm: SKIN,
                side,
                reference: false,
            });
        }
    }
    Program {
        source: "bench grid".into(),
        holes,
    }
}

fn world_points(program: &Program, layout: &CellGeometry, side: RobotId) -> Vec<Point3> {
    program
        .holes
        .iter()
        .filter(|h| h.side == side)
        .map(|h| layout.world_from_panel * h.position)
        .collect()
}

fn row(name: &str, pts: &[Point3]) {
    let t0 = Instant::now();
    let s = sequence(pts, 10);
    let total = t0.elapsed().as_secs_f64() * 1e3;
    let t1 = Instant::now();
    let _ = nearest_neighbour_path(pts, 0);
    let t_nn = t1.elapsed().as_secs_f64() * 1e3;
    let t2 = Instant::now();
    let _ = minimum_spanning_tree_length(pts);
    let t_mst = t2.elapsed().as_secs_f64() * 1e3;
    println!(
        "{:<26} {:>6} {:>9.1} {:>9.1} {:>10.1} {:>10.1} {:>10.1} {:>8.3} {:>8.3}",
        name,
        pts.len(),
        total,
        (total - t_nn - t_mst).max(0.0),
        s.length_mm / 1000.0,
        s.nn_length_mm / 1000.0,
        s.lower_bound_mm / 1000.0,
        s.length_mm / s.nn_length_mm,
        s.length_mm / s.lower_bound_mm,
    );
}

fn main() {
    let layout = twin();
    let program = panel_program(2016);
    println!(
        "cell::plan benchmark: 5,000 holes, 6 m x 1.4 m panel, grid with +/-5 mm jitter, both sides at random"
    );
    println!();
    println!("sequencing on the geometric metric (straight lines between holes, world, mm)");
    println!(
        "{:<26} {:>6} {:>9} {:>9} {:>10} {:>10} {:>10} {:>8} {:>8}",
        "instance",
        "holes",
        "total ms",
        "heur. ms",
        "tour m",
        "NN m",
        "MST LB m",
        "tour/NN",
        "tour/LB"
    );
    let p1 = world_points(&program, &layout, RobotId::One);
    let p2 = world_points(&program, &layout, RobotId::Two);
    row("panel grid, side 1", &p1);
    row("panel grid, side 2", &p2);
    let all: Vec<Point3> = program
        .holes
        .iter()
        .map(|h| layout.world_from_panel * h.position)
        .collect();
    row("panel grid, one batch", &all);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let uniform: Vec<Point3> = (0..5000)
        .map(|_| {
            Point3::new(
                rng.random_range(0.0..6000.0),
                rng.random_range(0.0..1400.0),
                0.0,
            )
        })
        .collect();
    row("uniform random, 6 x 1.4 m", &uniform);
    println!(
        "(total = sequence() with its nearest-neighbour path and MST bound; heur. = the heuristic alone)"
    );
    println!();

    println!(
        "full kinematic plan (rail positions and joints of both robots per hole, clearance, cycle time)"
    );
    let t0 = Instant::now();
    let p = plan(&program, &layout, &PlanOptions::default()).unwrap();
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "{:>6} {:>8} {:>9} {:>10} {:>10} {:>10} {:>8} {:>8} {:>9} {:>11}",
        "holes",
        "plan s",
        "batches",
        "tour m",
        "NN m",
        "MST LB m",
        "tour/NN",
        "tour/LB",
        "travel s",
        "cycle h"
    );
    println!(
        "{:>6} {:>8.2} {:>9} {:>10.1} {:>10.1} {:>10.1} {:>8.3} {:>8.3} {:>9.0} {:>11.2}",
        p.steps.len(),
        secs,
        format!("{} ({} sw)", p.batches.len(), p.role_switches),
        p.tour_length_mm / 1000.0,
        p.nn_tour_length_mm / 1000.0,
        p.lower_bound_mm / 1000.0,
        p.tour_length_mm / p.nn_tour_length_mm,
        p.tour_length_mm / p.lower_bound_mm,
        p.travel_s,
        p.estimated_cycle_s / 3600.0,
    );
    let min_clear = p
        .steps
        .iter()
        .map(|s| s.min_distance_mm)
        .fold(f64::INFINITY, f64::min);
    let e1_moves = p
        .steps
        .windows(2)
        .filter(|w| {
            (w[0].e1_mm[0] - w[1].e1_mm[0]).abs() > 0.5
                || (w[0].e1_mm[1] - w[1].e1_mm[1]).abs() > 0.5
        })
        .count();
    println!(
        "process {:.0} s ({:.1} s/hole), {:.2} holes/min overall; smallest robot-robot clearance {:.0} mm; rail moves at {} of {} steps",
        p.process_s,
        p.process_s / p.steps.len() as f64,
        p.steps.len() as f64 / (p.estimated_cycle_s / 60.0),
        min_clear,
        e1_moves,
        p.steps.len().saturating_sub(1),
    );
}

//! `tandem kin ...`: forward and inverse kinematics and rail placement on the command line.

use std::path::{Path, PathBuf};

use clap::Subcommand;
use geom::frame::Kuka;
use kin::RobotModel;
use kin::rail::E1Options;
use serde_json::json;

use crate::Failure;

/// Kinematics commands.
#[derive(Debug, Subcommand)]
pub enum KinCommand {
    /// Flange pose for joint values: in the base, or in the rail frame with --e1.
    Fk {
        /// A1..A6 in degrees, as the controller shows them.
        #[arg(long, value_parser = parse_six, allow_hyphen_values = true)]
        joints: [f64; 6],
        /// Rail position (mm): the pose is then in the rail frame (the base at E1 = 0).
        #[arg(long, allow_hyphen_values = true)]
        e1: Option<f64>,
        /// Robot model file (default: the shipped KR 500 R2830).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// All joint solutions for a flange pose X,Y,Z,A,B,C (mm, deg).
    Ik {
        /// X,Y,Z,A,B,C of the flange in the base (or the rail frame with --e1).
        #[arg(long, value_parser = parse_six, allow_hyphen_values = true)]
        pose: [f64; 6],
        /// Rail position (mm).
        #[arg(long, allow_hyphen_values = true)]
        e1: Option<f64>,
        /// Robot model file.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Choose the rail position E1 and joints for a flange pose in the rail frame.
    Place {
        /// X,Y,Z,A,B,C of the flange in the rail frame.
        #[arg(long, value_parser = parse_six, allow_hyphen_values = true)]
        pose: [f64; 6],
        /// Where the robot is now: E1 (mm).
        #[arg(long = "current-e1", allow_hyphen_values = true)]
        current_e1: Option<f64>,
        /// Where the robot is now: A1..A6 (deg); needs --current-e1.
        #[arg(long = "current-joints", value_parser = parse_six, allow_hyphen_values = true, requires = "current_e1")]
        current_joints: Option<[f64; 6]>,
        /// Robot model file.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

fn parse_six(s: &str) -> Result<[f64; 6], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| {
            let t = t.trim();
            match t.parse::<f64>() {
                Ok(x) if x.is_finite() => Ok(x),
                _ => Err(format!("\"{t}\" is not a finite number")),
            }
        })
        .collect::<Result<_, _>>()?;
    v.try_into()
        .map_err(|v: Vec<f64>| format!("expected 6 comma-separated numbers, got {}", v.len()))
}

/// The robot model in the file `model` (at most
/// [`kin::model::MAX_FILE_BYTES`]), or the shipped KR 500 R2830.
pub(crate) fn load(model: Option<&Path>) -> Result<RobotModel, Failure> {
    match model {
        None => RobotModel::kr500_r2830().map_err(Failure::other),
        Some(path) => {
            let limit = fileio::Limit::new("robot model", kin::model::MAX_FILE_BYTES);
            let text = fileio::read_text(path, limit).map_err(Failure::input)?;
            RobotModel::parse(&path.display().to_string(), &text).map_err(Failure::input)
        }
    }
}

fn kuka_json(k: &Kuka) -> serde_json::Value {
    json!({"x": k.x, "y": k.y, "z": k.z, "a": k.a, "b": k.b, "c": k.c})
}

fn pose_from(p: &[f64; 6]) -> nalgebra::Isometry3<f64> {
    Kuka {
        x: p[0],
        y: p[1],
        z: p[2],
        a: p[3],
        b: p[4],
        c: p[5],
    }
    .to_isometry()
}

fn check_e1(m: &RobotModel, e1: Option<f64>) -> Result<(), Failure> {
    if let Some(e) = e1 {
        if !e.is_finite() {
            return Err(Failure::input("--e1 must be a finite number"));
        }
        if let Some(r) = m.rail
            && !(r.min_mm..=r.max_mm).contains(&e)
        {
            return Err(Failure::input(format!(
                "--e1 {e} mm is outside the rail's travel [{}, {}] mm",
                r.min_mm, r.max_mm
            )));
        }
    }
    Ok(())
}

/// Runs a kinematics command.
pub fn run(cmd: KinCommand) -> Result<(), Failure> {
    match cmd {
        KinCommand::Fk {
            joints,
            e1,
            model,
            json,
        } => {
            let m = load(model.as_deref())?;
            check_e1(&m, e1)?;
            let pose = match e1 {
                Some(e) => m.forward_on_rail(&joints, e),
                None => m.forward(&joints),
            };
            let k = Kuka::from_isometry(&pose);
            let within = m.within_limits(&joints);
            let config = m.arm_config(&joints);
            if json {
                outln!(
                    "{}",
                    serde_json::to_string_pretty(&json!({
                        "pose": kuka_json(&k),
                        "status": config.status(),
                        "turn": config.turn(),
                        "frame": if e1.is_some() { "rail" } else { "base" },
                        "e1_mm": e1,
                        "within_limits": within,
                    }))
                    .unwrap_or_default()
                );
            } else {
                outln!(
                    "flange in {}: X {:.4} Y {:.4} Z {:.4} mm, A {:.4} B {:.4} C {:.4} deg, {config}{}",
                    if e1.is_some() { "rail frame" } else { "base" },
                    k.x + 0.0,
                    k.y + 0.0,
                    k.z + 0.0,
                    k.a + 0.0,
                    k.b + 0.0,
                    k.c + 0.0,
                    if within {
                        ""
                    } else {
                        "  (joints outside their limits)"
                    }
                );
            }
        }
        KinCommand::Ik {
            pose,
            e1,
            model,
            json,
        } => {
            let m = load(model.as_deref())?;
            check_e1(&m, e1)?;
            let target = pose_from(&pose);
            let sols = match e1 {
                Some(e) => m.inverse_on_rail(&target, e),
                None => m.inverse(&target),
            };
            let mut none = sols.is_empty().then(|| {
                let frame = e1.map_or_else(
                    || "in the base".to_string(),
                    |e| format!("in the rail frame at E1 = {e} mm"),
                );
                let p = pose.map(|v| v.to_string()).join(",");
                Failure::other(format!("no solution: the pose {p} {frame} is out of reach"))
            });
            if !json && let Some(f) = none.take() {
                return Err(f);
            }
            if json {
                let list: Vec<_> = sols
                    .iter()
                    .map(|s| {
                        let c = m.arm_config(&s.joints_deg);
                        json!({
                            "joints": s.joints_deg,
                            "status": c.status(),
                            "turn": c.turn(),
                            "within_limits": s.within_limits,
                        })
                    })
                    .collect();
                outln!(
                    "{}",
                    serde_json::to_string_pretty(&json!({"solutions": list})).unwrap_or_default()
                );
                if let Some(f) = none {
                    return Err(f);
                }
            } else {
                outln!("{} solutions (A1..A6 deg):", sols.len());
                for s in &sols {
                    // `+ 0.0` prints -0 as 0.
                    let j = s.joints_deg.map(|v| v + 0.0);
                    let c = m.arm_config(&s.joints_deg);
                    outln!(
                        "  {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9.4}  S {:>1} T {:>2}  {}",
                        j[0],
                        j[1],
                        j[2],
                        j[3],
                        j[4],
                        j[5],
                        c.status(),
                        c.turn(),
                        if s.within_limits {
                            "within limits"
                        } else {
                            "outside limits"
                        }
                    );
                }
            }
        }
        KinCommand::Place {
            pose,
            current_e1,
            current_joints,
            model,
            json,
        } => {
            let m = load(model.as_deref())?;
            check_e1(&m, current_e1)?;
            let target = pose_from(&pose);
            let current = current_e1.map(|e| {
                (
                    e,
                    current_joints.unwrap_or([0.0, -90.0, 90.0, 0.0, 0.0, 0.0]),
                )
            });
            let Some(c) = m.choose_e1(&target, current, &E1Options::default()) else {
                return Err(Failure::input(
                    "no rail position reaches the pose within joint limits",
                ));
            };
            let config = m.arm_config(&c.joints_deg);
            if json {
                outln!(
                    "{}",
                    serde_json::to_string_pretty(&json!({
                        "e1_mm": c.e1_mm, "joints": c.joints_deg,
                        "status": config.status(), "turn": config.turn(), "cost": c.cost,
                        "limit_margin_deg": c.limit_margin_deg,
                    }))
                    .unwrap_or_default()
                );
            } else {
                let j = c.joints_deg;
                outln!(
                    "E1 {:.1} mm; A1..A6 {:.4} {:.4} {:.4} {:.4} {:.4} {:.4} deg ({config}); cost {:.4}, smallest limit margin {:.1} deg",
                    c.e1_mm,
                    j[0],
                    j[1],
                    j[2],
                    j[3],
                    j[4],
                    j[5],
                    c.cost,
                    c.limit_margin_deg
                );
            }
        }
    }
    Ok(())
}

//! `tandem calib ...`: argument parsing and printing for the calibration workflows.

use std::path::{Path, PathBuf};

use calib::base::{BaseInput, calibrate_base};
use calib::calfile::{CalibrationFile, FORMAT, InstrumentRecord, VERSION, rows};
use calib::instrument::{DEFAULT_RANGE_M, TrackerModel};
use calib::pair::{PairOptions, Workspace, calibrate_pair};
use calib::poses::read_pose_file;
use calib::rail::calibrate_rail;
use calib::report;
use calib::robot::{IdOptions, identify, validate_model};
use calib::session::{calibrate_session, pair_record, robot_record};
use calib::tracker::read_tracker_file;
use calib::validate::validate;
use clap::{Args, Subcommand};
use geom::Point3;
use geom::fit::{fit_circle, fit_plane};
use kin::chain::ChainModel;

use crate::{Failure, plots};

/// Calibration commands.
#[derive(Debug, Subcommand)]
pub enum CalibCommand {
    /// One robot's base frame in the tracker's frame (plane, A1 circle, X point).
    Base {
        /// Points on the base mounting plane.
        #[arg(long)]
        plane: PathBuf,
        /// Flange target while only A1 turns.
        #[arg(long)]
        circle: PathBuf,
        /// Mounting-hole point with the robot at Y = 0 (repeats are averaged).
        #[arg(long = "x-point")]
        x_point: PathBuf,
        #[command(flatten)]
        noise: Noise,
        #[command(flatten)]
        out: Output,
    },
    /// base1_from_base2 from common points measured in both base frames, or
    /// in each tracker's frame and mapped through the estimated base frames.
    Pair {
        #[command(flatten)]
        points: PointFiles,
        #[command(flatten)]
        fit: FitArgs,
        /// Also write a calibration file with this transform.
        #[arg(long = "out")]
        out_file: Option<PathBuf>,
        #[command(flatten)]
        out: Output,
    },
    /// The rail (seventh axis) direction and straightness.
    Rail {
        /// One target measured at several rail positions, in travel order.
        #[arg(long)]
        points: PathBuf,
        #[command(flatten)]
        out: Output,
    },
    /// The coincidence test (paper's Fig. 7) and ISO 9283 figures.
    Validate {
        /// Robot 1's attained points in BASE1.
        #[arg(
            long,
            conflicts_with = "tracker1",
            required_unless_present = "tracker1"
        )]
        base1: Option<PathBuf>,
        /// Robot 2's attained points, by name, in BASE2.
        #[arg(
            long,
            conflicts_with = "tracker2",
            required_unless_present = "tracker2"
        )]
        base2: Option<PathBuf>,
        /// Robot 1's attained points in tracker 1's frame (mapped into BASE1
        /// through the calibration file's robot 1 base frame).
        #[arg(long)]
        tracker1: Option<PathBuf>,
        /// Robot 2's attained points in tracker 2's frame (likewise).
        #[arg(long)]
        tracker2: Option<PathBuf>,
        /// Calibration file giving base1_from_base2 (and the base frames).
        #[arg(long)]
        calibration: PathBuf,
        #[command(flatten)]
        out: Output,
    },
    /// Kinematic identification of one robot from a target measured at many poses.
    Robot {
        /// The identification poses (`name,a1,a2,a3,a4,a5,a6,x,y,z`).
        #[arg(long)]
        poses: PathBuf,
        /// Independent poses to check the identified model against.
        #[arg(long)]
        check: Option<PathBuf>,
        /// Write the identified model here (a file the cell config can name).
        #[arg(long = "out")]
        out_file: Option<PathBuf>,
        /// The nominal robot model file (default: the shipped KR 500 R2830).
        #[arg(long)]
        model: Option<PathBuf>,
        /// The target's offset on the flange when it is known, x,y,z (mm,
        /// flange frame); then the flange's offset along A6 is identified
        /// instead of it.
        #[arg(long, value_parser = parse_point)]
        target: Option<[f64; 3]>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Everything, from a folder of tracker files named as `tandem sim tracker-session` writes them.
    Session {
        /// The folder.
        dir: PathBuf,
        #[command(flatten)]
        fit: FitArgs,
        /// Write the calibration file here.
        #[arg(long = "out")]
        out_file: Option<PathBuf>,
        /// Print the report as one JSON document.
        #[arg(long)]
        json: bool,
        /// Draw the charts (pair residuals, coincidence errors, rails) into this folder.
        #[arg(long = "plot-dir")]
        plot_dir: Option<PathBuf>,
    },
}

/// The pair options for a cell's own tracker session: the default noise, and
/// the workspace of that cell's rails seen from its calibration station.
pub fn cell_pair_options(geometry: &cell::layout::CellGeometry) -> PairOptions {
    let travel = geometry
        .model
        .rail
        .map_or(calib::pair::CELL_RAIL_TRAVEL_MM, |r| (r.min_mm, r.max_mm));
    PairOptions {
        workspace: Workspace::along_rail(travel, geometry.station_e1_mm),
        ..PairOptions::default()
    }
}

/// Where `calib pair` finds each robot's common points.
#[derive(Debug, Args)]
pub struct PointFiles {
    /// Common points in BASE1.
    #[arg(
        long,
        conflicts_with = "tracker1",
        required_unless_present = "tracker1"
    )]
    base1: Option<PathBuf>,
    /// The same points, by name, in BASE2.
    #[arg(
        long,
        conflicts_with = "tracker2",
        required_unless_present = "tracker2"
    )]
    base2: Option<PathBuf>,
    /// Common points in tracker 1's frame, mapped into BASE1 through the
    /// robot 1 base frame of --bases (its covariance then joins the
    /// prediction).
    #[arg(long, requires = "bases")]
    tracker1: Option<PathBuf>,
    /// Common points in tracker 2's frame, likewise through robot 2's base.
    #[arg(long, requires = "bases")]
    tracker2: Option<PathBuf>,
    /// A calibration file holding the robots' base frames (`robots[].
    /// tracker_from_base`, e.g. from `tandem calib session`).
    #[arg(long)]
    bases: Option<PathBuf>,
}

/// Robot `id`'s base frame (and its covariance, when stored) from a calibration file.
fn base_of(
    cal: &CalibrationFile,
    path: &Path,
    id: u32,
) -> Result<(nalgebra::Isometry3<f64>, Option<nalgebra::Matrix6<f64>>), Failure> {
    let robot = cal.robots.iter().find(|r| r.id == id);
    let rows = robot
        .and_then(|r| r.tracker_from_base.as_ref())
        .ok_or_else(|| {
            Failure::input(format!(
                "{}: robots: no tracker_from_base for robot {id}; points in tracker {id}'s frame \
             need robot {id}'s base frame",
                path.display()
            ))
        })?;
    let frame = calib::calfile::from_rows(rows).map_err(|e| {
        Failure::input(format!(
            "{}: robot {id}: tracker_from_base: {e}",
            path.display()
        ))
    })?;
    Ok((frame, robot.and_then(|r| r.base_covariance())))
}

/// A file's name, its points in a base frame, and that frame's covariance
/// when the points went through an estimated one.
type InBase = (
    String,
    Vec<calib::tracker::TrackerPoint>,
    Option<nalgebra::Matrix6<f64>>,
);

/// One robot's points in its base frame: read from `base` as they are, or
/// from `tracker` through the base frame in `cal`. Returns the file name, the
/// points and the base frame's covariance when they went through it.
fn points_in_base(
    id: u32,
    base: Option<&PathBuf>,
    tracker: Option<&PathBuf>,
    cal: Option<(&CalibrationFile, &Path)>,
) -> Result<InBase, Failure> {
    match (base, tracker, cal) {
        (Some(b), None, _) => {
            let (f, p) = read(b)?;
            Ok((f, p, None))
        }
        (None, Some(t), Some((cal, cal_path))) => {
            let (frame, covariance) = base_of(cal, cal_path, id)?;
            let (f, p) = read(t)?;
            Ok((f, calib::session::through_base(p, &frame), covariance))
        }
        (None, Some(_), None) => Err(Failure::input(format!(
            "--tracker{id} needs a calibration file with robot {id}'s base frame"
        ))),
        _ => Err(Failure::input(format!(
            "robot {id}'s points: give exactly one of --base{id} and --tracker{id}"
        ))),
    }
}

/// How the common points are fitted (shared by `pair` and `session`).
#[derive(Debug, Args)]
pub struct FitArgs {
    /// Reject outliers among the common points (least median of squares,
    /// then refit) and name them.
    #[arg(long)]
    robust: bool,
    /// Box in BASE1 for the worst predicted error: xmin,ymin,zmin,xmax,ymax,zmax
    /// (mm; negative numbers parse, `--workspace -1000,...`). Default: the
    /// 30 m rails seen from the station at mid-rail,
    /// -1000,-15000,0,5000,15000,3000.
    #[arg(long, value_parser = parse_box, allow_hyphen_values = true)]
    workspace: Option<Workspace>,
    #[command(flatten)]
    noise: Noise,
}

impl FitArgs {
    /// The pair options and the instrument's name.
    fn resolve(&self) -> Result<(PairOptions, String), Failure> {
        let (sigma, instrument) = self.noise.resolve()?;
        Ok((
            PairOptions {
                robust: self.robust,
                point_sigma_mm: sigma,
                workspace: self.workspace.unwrap_or_default(),
                base_covariances: [None, None],
            },
            instrument,
        ))
    }
}

/// Report format options shared by the commands.
#[derive(Debug, Args)]
pub struct Output {
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Draw the residuals or errors into this PNG file.
    #[arg(long)]
    plot: Option<PathBuf>,
}

/// The point noise assumed for predictions.
#[derive(Debug, Args)]
pub struct Noise {
    /// Per-axis standard deviation of one measured point, in each file (mm).
    /// Default: the AT500's MPE at --tracker-range-m, read as 2 sigma.
    #[arg(long = "sigma-mm")]
    sigma_mm: Option<f64>,
    /// Typical tracker range for the default noise (m).
    #[arg(long = "tracker-range-m", default_value_t = DEFAULT_RANGE_M)]
    range_m: f64,
    /// Instrument name recorded in the calibration file.
    #[arg(long)]
    instrument: Option<String>,
}

impl Noise {
    fn resolve(&self) -> Result<(f64, String), Failure> {
        let tracker = TrackerModel::at500();
        if !(self.range_m.is_finite() && self.range_m >= 0.0) {
            return Err(Failure::input(format!(
                "--tracker-range-m: {} is not a range in metres",
                self.range_m
            )));
        }
        let sigma = match self.sigma_mm {
            Some(s) if s.is_finite() && s > 0.0 => s,
            Some(s) => {
                return Err(Failure::input(format!(
                    "--sigma-mm: {s} is not a positive number"
                )));
            }
            None => tracker.isotropic_sigma_mm(self.range_m),
        };
        let name = match (&self.instrument, self.sigma_mm) {
            (Some(n), _) => n.clone(),
            (None, Some(s)) => format!("laser tracker, {s} mm per axis"),
            (None, None) => format!("{} at {} m", tracker.name, self.range_m),
        };
        Ok((sigma, name))
    }
}

fn parse_box(s: &str) -> Result<Workspace, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .map_err(|_| format!("\"{t}\" is not a number"))
        })
        .collect::<Result<_, _>>()?;
    let [x0, y0, z0, x1, y1, z1] = v[..] else {
        return Err(format!(
            "expected 6 numbers xmin,ymin,zmin,xmax,ymax,zmax, got {}",
            v.len()
        ));
    };
    if v.iter().any(|x| !x.is_finite()) {
        return Err("numbers must be finite".into());
    }
    if x0 > x1 || y0 > y1 || z0 > z1 {
        return Err("each min must be at most its max".into());
    }
    Ok(Workspace {
        min: Point3::new(x0, y0, z0),
        max: Point3::new(x1, y1, z1),
    })
}

fn parse_point(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .map_err(|_| format!("\"{t}\" is not a number"))
        })
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([x, y, z]),
        [_, _, _] => Err("numbers must be finite".into()),
        _ => Err(format!("expected 3 numbers x,y,z, got {}", v.len())),
    }
}

fn read(path: &Path) -> Result<(String, Vec<calib::tracker::TrackerPoint>), Failure> {
    Ok((
        path.display().to_string(),
        read_tracker_file(path).map_err(Failure::input)?,
    ))
}

/// Draws the plot if asked, then prints the report as JSON or text.
fn emit<R>(
    out: &Output,
    r: &R,
    json: fn(&R) -> serde_json::Value,
    text: fn(&R) -> String,
    draw: fn(&Path, &R) -> Result<(), Failure>,
) -> Result<(), Failure> {
    if let Some(path) = &out.plot {
        draw(path, r)?;
    }
    if out.json {
        print_json(&json(r));
    } else {
        out!("{}", text(r));
    }
    Ok(())
}

fn print_json(v: &serde_json::Value) {
    outln!("{}", serde_json::to_string_pretty(v).unwrap_or_default());
}

fn now_rfc3339() -> String {
    humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string()
}

/// Runs one calibration command.
pub fn run(cmd: CalibCommand) -> Result<(), Failure> {
    match cmd {
        CalibCommand::Base {
            plane,
            circle,
            x_point,
            noise,
            out,
        } => {
            let (pf, pp) = read(&plane)?;
            let (cf, cp) = read(&circle)?;
            let (xf, xp) = read(&x_point)?;
            let r = calibrate_base(&BaseInput {
                plane: (&pf, &pp),
                circle: (&cf, &cp),
                x_point: (&xf, &xp),
                point_sigma_mm: noise.resolve()?.0,
            })?;
            if let Some(path) = &out.plot {
                let pos = |v: &[calib::tracker::TrackerPoint]| {
                    v.iter().map(|p| p.position).collect::<Vec<_>>()
                };
                let plane_res = fit_plane(&pos(&pp))
                    .map(|f| f.residuals_mm)
                    .unwrap_or_default();
                let circle_res = fit_circle(&pos(&cp))
                    .map(|f| f.radial_residuals_mm)
                    .unwrap_or_default();
                plots::base(path, &r, &plane_res, &circle_res)?;
            }
            if out.json {
                print_json(&report::base_json(&r));
            } else {
                out!("{}", report::base_text(&r));
            }
        }
        CalibCommand::Pair {
            points,
            fit,
            out_file,
            out,
        } => {
            let (mut options, instrument) = fit.resolve()?;
            let sigma = options.point_sigma_mm;
            let bases = match &points.bases {
                Some(path) => Some((CalibrationFile::read(path)?, path.clone())),
                None => None,
            };
            let cal = bases.as_ref().map(|(c, p)| (c, p.as_path()));
            let (f1, p1, c1) =
                points_in_base(1, points.base1.as_ref(), points.tracker1.as_ref(), cal)?;
            let (f2, p2, c2) =
                points_in_base(2, points.base2.as_ref(), points.tracker2.as_ref(), cal)?;
            options.base_covariances = [c1, c2];
            let r = calibrate_pair(&f1, &p1, &f2, &p2, &options)?;
            if let Some(path) = &out.plot {
                plots::pair(path, &r)?;
            }
            if let Some(path) = &out_file {
                let cal = CalibrationFile {
                    format: FORMAT.into(),
                    version: VERSION,
                    created: now_rfc3339(),
                    instrument: InstrumentRecord {
                        name: instrument,
                        point_sigma_mm: sigma,
                    },
                    base1_from_base2: rows(&r.base1_from_base2),
                    pair: Some(pair_record(&r)),
                    // The base frames the points came through, when they did.
                    robots: match &bases {
                        Some((c, _)) => c.robots.clone(),
                        None => vec![robot_record(1, None, None), robot_record(2, None, None)],
                    },
                };
                cal.write(path)?;
            }
            if out.json {
                print_json(&report::pair_json(&r));
            } else {
                out!("{}", report::pair_text(&r));
                if let Some(path) = &out_file {
                    outln!("Calibration file written: {}", path.display());
                }
            }
        }
        CalibCommand::Rail { points, out } => {
            let (f, p) = read(&points)?;
            let r = calibrate_rail(&f, &p)?;
            emit(&out, &r, report::rail_json, report::rail_text, plots::rail)?;
        }
        CalibCommand::Validate {
            base1,
            base2,
            tracker1,
            tracker2,
            calibration,
            out,
        } => {
            let cal = CalibrationFile::read(&calibration)?;
            let t = cal.base1_from_base2().map_err(|e| {
                Failure::input(format!("{}: base1_from_base2: {e}", calibration.display()))
            })?;
            let with = Some((&cal, calibration.as_path()));
            let (f1, p1, _) = points_in_base(1, base1.as_ref(), tracker1.as_ref(), with)?;
            let (f2, p2, _) = points_in_base(2, base2.as_ref(), tracker2.as_ref(), with)?;
            let r = validate(&f1, &p1, &f2, &p2, &t)?;
            emit(
                &out,
                &r,
                report::validate_json,
                report::validate_text,
                plots::validate,
            )?;
        }
        CalibCommand::Robot {
            poses,
            check,
            out_file,
            model,
            target,
            json,
        } => robot(
            &poses,
            check.as_deref(),
            out_file.as_deref(),
            model.as_deref(),
            target,
            json,
        )?,
        CalibCommand::Session {
            dir,
            fit,
            out_file,
            json,
            plot_dir,
        } => {
            let (options, instrument) = fit.resolve()?;
            let s = calibrate_session(&dir, &options, &instrument, &now_rfc3339())?;
            if let Some(d) = &plot_dir {
                std::fs::create_dir_all(d)
                    .map_err(|e| Failure::other(format!("{}: cannot create: {e}", d.display())))?;
                plots::pair(&d.join("pair_residuals.png"), &s.pair)?;
                if let Some(v) = &s.validation {
                    plots::validate(&d.join("coincidence.png"), v)?;
                }
                for (i, rail) in s.rails.iter().enumerate() {
                    if let Some(r) = rail {
                        plots::rail(&d.join(format!("robot{}_rail.png", i + 1)), r)?;
                    }
                }
            }
            if let Some(path) = &out_file {
                s.calibration.write(path)?;
            }
            if json {
                let mut v = serde_json::json!({
                    "pair": report::pair_json(&s.pair),
                    "bases": s.bases.iter().map(|b| b.as_ref().map(report::base_json)).collect::<Vec<_>>(),
                    "rails": s.rails.iter().map(|r| r.as_ref().map(report::rail_json)).collect::<Vec<_>>(),
                    "validation": s.validation.as_ref().map(report::validate_json),
                    "verdict": report::verdict_json(&s.verdict()),
                });
                v["calibration"] = serde_json::to_value(&s.calibration).unwrap_or_default();
                print_json(&v);
            } else {
                for (i, b) in s.bases.iter().enumerate() {
                    if let Some(b) = b {
                        outln!("=== Robot {} base frame ===", i + 1);
                        out!("{}", report::base_text(b));
                        outln!();
                    }
                }
                for (i, r) in s.rails.iter().enumerate() {
                    if let Some(r) = r {
                        outln!("=== Robot {} rail ===", i + 1);
                        out!("{}", report::rail_text(r));
                        outln!();
                    }
                }
                outln!("=== Robot pair ===");
                out!("{}", report::pair_text(&s.pair));
                if let Some(v) = &s.validation {
                    outln!("\n=== Validation ===");
                    out!("{}", report::validate_text(v));
                }
                if let Some(path) = &out_file {
                    outln!("\nCalibration file written: {}", path.display());
                }
                out!("\n{}", report::verdict_text(&s.verdict()));
            }
        }
    }
    Ok(())
}

/// `tandem calib robot`.
fn robot(
    poses: &Path,
    check: Option<&Path>,
    out_file: Option<&Path>,
    model: Option<&Path>,
    target: Option<[f64; 3]>,
    json: bool,
) -> Result<(), Failure> {
    let nominal = crate::kin_cmd::load(model)?;
    let file = poses.display().to_string();
    let measured = read_pose_file(poses).map_err(Failure::input)?;
    let options = IdOptions {
        known_target_mm: target,
        ..IdOptions::default()
    };
    let r = identify(&file, &measured, &nominal, &options)?;
    let check = match check {
        Some(path) => {
            let points = read_pose_file(path).map_err(Failure::input)?;
            let start = ChainModel::from_nominal(&nominal);
            Some(report::RobotCheck {
                identified: validate_model(&r.model, &r.target_in_flange_mm, &points),
                nominal: validate_model(&start, &r.nominal_target_in_flange_mm, &points),
            })
        }
        None => None,
    };
    if let Some(path) = out_file {
        calib::calfile::write_atomic(path, r.model.to_json().as_bytes())?;
    }
    if json {
        print_json(&report::robot_json(&r, check.as_ref()));
    } else {
        out!("{}", report::robot_text(&r, check.as_ref()));
        if let Some(path) = out_file {
            outln!("Identified model written: {}", path.display());
        }
    }
    Ok(())
}

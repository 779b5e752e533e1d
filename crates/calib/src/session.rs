//! A whole calibration from one folder of tracker files, with the file names
//! the digital twin's tracker-session generator writes:
//!
//! | file | content | needed |
//! |---|---|---|
//! | `robotN_plane.csv`, `robotN_circle.csv`, `robotN_xpoint.csv` | base-frame measurement of robot N (tracker frame) | all three or none, per robot |
//! | `robotN_rail.csv` | one target at several rail positions (tracker frame, same station as robot N's base) | optional |
//! | `common1.csv`, `common2.csv` | common points in tracker 1's and tracker 2's frames (each side's own station) | per robot, this or `baseN.csv` |
//! | `base1.csv`, `base2.csv` | common points already in BASE1 and BASE2 | per robot, this or `commonN.csv` |
//! | `validate1.csv`, `validate2.csv` | coincidence test (both robots at the same points), in each tracker's frame | optional; per robot this or `validate_baseN.csv` |
//! | `validate_base1.csv`, `validate_base2.csv` | the same, already in BASE1 and BASE2 | optional |
//!
//! Points in a tracker's frame are mapped into the robot's base through the
//! base frame this session estimates from that robot's plane, circle and
//! mounting-hole files (the source paper's chain: so robot N's files must be
//! there), and the pair's predicted error then includes that base frame's
//! covariance. Points already in a base frame carry whatever base frame they
//! were expressed through; its error is not in the prediction, and the report
//! says so.
//!
//! This module owns finding the files and assembling the calibration file; the
//! computations are the workflow modules'.

use std::path::{Path, PathBuf};

use crate::CalibError;
use crate::base::{BaseInput, BaseReport, calibrate_base};
use crate::calfile::{
    BaseRecord, CalibrationFile, FORMAT, InstrumentRecord, PairRecord, PredictedError, RailRecord,
    RobotRecord, VERSION, covariance_mm_deg, rows,
};
use crate::pair::{ACCURACY_BUDGET_MM, PairOptions, PairReport, calibrate_pair, mm_against_budget};
use crate::rail::{RailReport, calibrate_rail};
use crate::tracker::{TrackerPoint, read_tracker_file};
use crate::validate::{ValidateReport, validate};

/// Everything a session calibration found.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionReport {
    /// Base frames of robots 1 and 2, where measured.
    pub bases: [Option<BaseReport>; 2],
    /// Rails of robots 1 and 2, where measured.
    pub rails: [Option<RailReport>; 2],
    /// The common-point fit.
    pub pair: PairReport,
    /// The coincidence test, where measured.
    pub validation: Option<ValidateReport>,
    /// The calibration file to write.
    pub calibration: CalibrationFile,
}

/// Whether a session's figures are within the accuracy budget
/// ([`ACCURACY_BUDGET_MM`]), each compared unrounded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Verdict {
    /// Every figure over the budget, in words with its value; empty when
    /// the session is within it.
    pub outside: Vec<String>,
}

impl Verdict {
    /// No figure over the budget.
    pub fn within_budget(&self) -> bool {
        self.outside.is_empty()
    }
}

impl SessionReport {
    /// The verdict on the budget: the pair's predicted error at the
    /// workspace's worst corner and the coincidence test's largest distance.
    pub fn verdict(&self) -> Verdict {
        let mut outside = Vec::new();
        let predicted = self.pair.predicted_workspace_worst_mm;
        if predicted > ACCURACY_BUDGET_MM {
            outside.push(format!(
                "predicted error {} mm at the worst workspace corner",
                mm_against_budget(predicted)
            ));
        }
        if let Some(v) = &self.validation
            && v.max_distance_mm > ACCURACY_BUDGET_MM
        {
            outside.push(format!(
                "validation (coincidence test) {} mm at its largest",
                mm_against_budget(v.max_distance_mm)
            ));
        }
        Verdict { outside }
    }
}

fn read(path: &Path) -> Result<(String, Vec<TrackerPoint>), CalibError> {
    Ok((path.display().to_string(), read_tracker_file(path)?))
}

fn optional(path: PathBuf) -> Option<PathBuf> {
    path.is_file().then_some(path)
}

/// One robot's points in its base frame, and where they came from.
struct InBase {
    /// The file read (errors and reports name it).
    file: String,
    /// The points, in BASEN.
    points: Vec<TrackerPoint>,
    /// Mapped from the tracker's frame through the estimated base frame.
    through_base: bool,
}

/// Robot `n`'s points from `{tracker_stem}{n}.csv` (tracker n's frame,
/// mapped through `base`) or `{base_stem}{n}.csv` (BASEn already); `None`
/// when neither is there.
fn in_base(
    dir: &Path,
    n: usize,
    tracker_stem: &str,
    base_stem: &str,
    base: Option<&BaseReport>,
) -> Result<Option<InBase>, CalibError> {
    let tracker_path = optional(dir.join(format!("{tracker_stem}{n}.csv")));
    let base_path = optional(dir.join(format!("{base_stem}{n}.csv")));
    match (tracker_path, base_path) {
        (Some(t), Some(b)) => Err(CalibError::Input {
            file: t.display().to_string(),
            problem: format!(
                "{} is here too: robot {n}'s points come either in tracker {n}'s frame or in \
                 BASE{n}, keep one",
                b.display()
            ),
        }),
        (Some(t), None) => {
            let (file, points) = read(&t)?;
            let Some(base) = base else {
                return Err(CalibError::Input {
                    file,
                    problem: format!(
                        "points in tracker {n}'s frame need robot {n}'s base measurement \
                         (robot{n}_plane.csv, robot{n}_circle.csv, robot{n}_xpoint.csv) to reach \
                         BASE{n}"
                    ),
                });
            };
            Ok(Some(InBase {
                file,
                points: through_base(points, &base.tracker_from_base),
                through_base: true,
            }))
        }
        (None, Some(b)) => {
            let (file, points) = read(&b)?;
            Ok(Some(InBase {
                file,
                points,
                through_base: false,
            }))
        }
        (None, None) => Ok(None),
    }
}

/// Points measured in a tracker's frame, expressed in a robot's base frame
/// through `tracker_from_base` (the estimate `calib base` gives); names and
/// lines are kept.
pub fn through_base(
    points_in_tracker: Vec<TrackerPoint>,
    tracker_from_base: &nalgebra::Isometry3<f64>,
) -> Vec<TrackerPoint> {
    let base_from_tracker = tracker_from_base.inverse();
    points_in_tracker
        .into_iter()
        .map(|p| TrackerPoint {
            position: base_from_tracker * p.position,
            ..p
        })
        .collect()
}

/// Runs every workflow the folder has files for; `created` is the timestamp
/// written into the calibration file, `instrument` its instrument name.
pub fn calibrate_session(
    dir: &Path,
    options: &PairOptions,
    instrument: &str,
    created: &str,
) -> Result<SessionReport, CalibError> {
    let mut bases: [Option<BaseReport>; 2] = [None, None];
    let mut rails: [Option<RailReport>; 2] = [None, None];
    for n in 1..=2usize {
        let names = ["plane", "circle", "xpoint"].map(|k| dir.join(format!("robot{n}_{k}.csv")));
        let present: Vec<bool> = names.iter().map(|p| p.is_file()).collect();
        if present.iter().any(|p| *p) {
            if let Some(missing) = names.iter().zip(&present).find(|(_, p)| !**p) {
                return Err(CalibError::Input {
                    file: missing.0.display().to_string(),
                    problem: format!(
                        "missing: robot {n}'s base measurement needs plane, circle and xpoint files"
                    ),
                });
            }
            let (pf, plane) = read(&names[0])?;
            let (cf, circle) = read(&names[1])?;
            let (xf, xpoint) = read(&names[2])?;
            bases[n - 1] = Some(calibrate_base(&BaseInput {
                plane: (&pf, &plane),
                circle: (&cf, &circle),
                x_point: (&xf, &xpoint),
                point_sigma_mm: options.point_sigma_mm,
            })?);
        }
        if let Some(path) = optional(dir.join(format!("robot{n}_rail.csv"))) {
            let (f, pts) = read(&path)?;
            rails[n - 1] = Some(calibrate_rail(&f, &pts)?);
        }
    }
    let mut common: Vec<InBase> = Vec::with_capacity(2);
    for n in 1..=2usize {
        let found = in_base(dir, n, "common", "base", bases[n - 1].as_ref())?;
        common.push(found.ok_or_else(|| CalibError::Input {
            file: dir.join(format!("common{n}.csv")).display().to_string(),
            problem: format!(
                "missing: robot {n}'s common points, as common{n}.csv (tracker {n}'s frame) or \
                 base{n}.csv (BASE{n})"
            ),
        })?);
    }
    let mut pair_options = options.clone();
    for (n, c) in common.iter().enumerate() {
        pair_options.base_covariances[n] = if c.through_base {
            bases[n].as_ref().map(|b| b.covariance)
        } else {
            None
        };
    }
    let pair = calibrate_pair(
        &common[0].file,
        &common[0].points,
        &common[1].file,
        &common[1].points,
        &pair_options,
    )?;

    let v1 = in_base(dir, 1, "validate", "validate_base", bases[0].as_ref())?;
    let v2 = in_base(dir, 2, "validate", "validate_base", bases[1].as_ref())?;
    let validation = match (v1, v2) {
        (Some(a), Some(b)) => Some(validate(
            &a.file,
            &a.points,
            &b.file,
            &b.points,
            &pair.base1_from_base2,
        )?),
        (None, None) => None,
        (Some(p), None) | (None, Some(p)) => {
            return Err(CalibError::Input {
                file: p.file,
                problem: "the coincidence test needs both robots' files (validate1.csv or \
                          validate_base1.csv, and validate2.csv or validate_base2.csv)"
                    .into(),
            });
        }
    };

    let calibration = CalibrationFile {
        format: FORMAT.into(),
        version: VERSION,
        created: created.into(),
        instrument: InstrumentRecord {
            name: instrument.into(),
            point_sigma_mm: options.point_sigma_mm,
        },
        base1_from_base2: rows(&pair.base1_from_base2),
        pair: Some(pair_record(&pair)),
        robots: (0..2)
            .map(|i| robot_record(i as u32 + 1, bases[i].as_ref(), rails[i].as_ref()))
            .collect(),
    };
    Ok(SessionReport {
        bases,
        rails,
        pair,
        validation,
        calibration,
    })
}

/// The calibration file's summary of a pair fit.
pub fn pair_record(pair: &PairReport) -> PairRecord {
    PairRecord {
        points: pair.residuals.iter().filter(|r| !r.outlier).count(),
        rms_mm: pair.rms_mm,
        max_mm: pair.max_mm,
        predicted_error_mm: PredictedError {
            centroid: pair.predicted_centroid_mm,
            workspace_worst: pair.predicted_workspace_worst_mm,
            from_bases: Some(pair.predicted_from_bases_mm),
        },
        outliers: pair.outliers.clone(),
        warnings: pair.warnings.clone(),
    }
}

/// The calibration file's record of one robot.
pub fn robot_record(id: u32, base: Option<&BaseReport>, rail: Option<&RailReport>) -> RobotRecord {
    RobotRecord {
        id,
        tracker_from_base: base.map(|b| rows(&b.tracker_from_base)),
        base: base.map(|b| BaseRecord {
            covariance: Some(covariance_mm_deg(&b.covariance)),
            plane_rms_mm: b.plane_rms_mm,
            plane_flatness_mm: b.plane_flatness_mm,
            circle_radius_mm: b.circle_radius_mm,
            circle_rms_mm: b.circle_rms_mm,
            arc_deg: b.arc_deg,
            axis_tilt_deg: b.axis_tilt_deg,
        }),
        rail: rail.map(|r| RailRecord {
            direction_in_tracker: [r.direction.x, r.direction.y, r.direction.z],
            origin_in_tracker: [r.origin.x, r.origin.y, r.origin.z],
            direction_in_base: base.map(|b| {
                let d = b.tracker_from_base.rotation.inverse() * r.direction;
                [d.x, d.y, d.z]
            }),
            length_mm: r.length_mm,
            straightness_vertical_mm: r.straightness_vertical_mm,
            straightness_lateral_mm: r.straightness_lateral_mm,
            straightness: r
                .points
                .iter()
                .map(|p| [p.along_mm, p.vertical_mm, p.lateral_mm])
                .collect(),
        }),
    }
}

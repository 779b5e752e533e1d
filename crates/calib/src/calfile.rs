//! The calibration file: a versioned JSON document that the cell reads at
//! start-up, holding the two base frames, `base1_from_base2`, the rail axes,
//! the instrument and the date.
//!
//! Matrices are 4x4, row-major, mm: `[[r11, r12, r13, tx], ..., [0, 0, 0, 1]]`.
//! Reading checks the format name and version and that every matrix is a rigid
//! transform, and names the file and what is wrong; writing goes through a
//! temporary file and a rename, so a failure never leaves half a file. This
//! module owns the format; the workflows that fill it are elsewhere.

use std::path::Path;

use geom::frame::{from_row_major, to_row_major};
use nalgebra::{Isometry3, Matrix6};
use serde::{Deserialize, Serialize};

use crate::CalibError;

/// The `format` field's value.
pub const FORMAT: &str = "tandem-calibration";
/// The version this build writes and reads.
pub const VERSION: u32 = 1;
/// Largest `|R^T R - I|` element accepted in a stored rotation.
pub const ROTATION_TOLERANCE: f64 = 1e-6;
/// Largest calibration file read (bytes).
pub const MAX_FILE_BYTES: u64 = 4 * 1024 * 1024;

/// A 4x4 row-major homogeneous matrix.
pub type Matrix4Rows = [[f64; 4]; 4];

/// The calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`] when written by this build.
    pub version: u32,
    /// When the calibration was computed (RFC 3339, UTC).
    pub created: String,
    /// What measured the points.
    pub instrument: InstrumentRecord,
    /// Maps BASE2 coordinates to BASE1 coordinates.
    pub base1_from_base2: Matrix4Rows,
    /// How `base1_from_base2` was fitted.
    pub pair: Option<PairRecord>,
    /// Per robot: base frame and rail.
    pub robots: Vec<RobotRecord>,
}

/// The instrument.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstrumentRecord {
    /// Name and specification.
    pub name: String,
    /// Per-axis standard deviation of a measured point assumed for predictions (mm).
    pub point_sigma_mm: f64,
}

/// Summary of the common-point fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairRecord {
    /// Common points used (after outlier rejection).
    pub points: usize,
    /// RMS residual (mm).
    pub rms_mm: f64,
    /// Largest residual (mm).
    pub max_mm: f64,
    /// Predicted RMS error: at the points' centroid and at the workspace's worst corner (mm).
    pub predicted_error_mm: PredictedError,
    /// Rejected point names.
    pub outliers: Vec<String>,
    /// Warnings given at calibration.
    pub warnings: Vec<String>,
}

/// Predicted RMS error of a mapped point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PredictedError {
    /// At the common points' centroid (mm).
    pub centroid: f64,
    /// At the worst corner of the workspace box (mm).
    pub workspace_worst: f64,
    /// The base frames' share of the two (mm RMS, centroid then worst
    /// corner); absent in files written before the prediction included them.
    #[serde(default)]
    pub from_bases: Option<[f64; 2]>,
}

/// One robot's calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotRecord {
    /// Robot number (1 or 2; BASE1 belongs to robot 1).
    pub id: u32,
    /// The base frame in the tracker's frame, when measured.
    pub tracker_from_base: Option<Matrix4Rows>,
    /// Quality of the base-frame measurement.
    pub base: Option<BaseRecord>,
    /// The rail axis, when measured.
    pub rail: Option<RailRecord>,
}

/// A 6x6 covariance of a small motion `[dt (mm); dw (deg)]`, row-major.
pub type Covariance6Rows = [[f64; 6]; 6];

/// Quality figures of a base-frame measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaseRecord {
    /// First-order covariance of the frame's error motion `[dt (mm); dw
    /// (deg)]` in base coordinates ([`crate::base::BaseReport::covariance`]
    /// in mm and degrees); absent in files written before it existed.
    #[serde(default)]
    pub covariance: Option<Covariance6Rows>,
    /// Plane fit RMS (mm).
    pub plane_rms_mm: f64,
    /// Plane flatness, peak to valley (mm).
    pub plane_flatness_mm: f64,
    /// A1 circle radius (mm).
    pub circle_radius_mm: f64,
    /// A1 circle fit RMS (mm).
    pub circle_rms_mm: f64,
    /// A1 rotation covered (degrees).
    pub arc_deg: f64,
    /// A1 axis against the plane normal (degrees).
    pub axis_tilt_deg: f64,
}

/// A rail (seventh axis).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RailRecord {
    /// Unit direction of travel in the tracker's frame.
    pub direction_in_tracker: [f64; 3],
    /// The first measured position's foot on the axis, tracker frame (mm).
    pub origin_in_tracker: [f64; 3],
    /// Unit direction of travel in the robot's base frame, when the base is known.
    pub direction_in_base: Option<[f64; 3]>,
    /// Travel covered by the measurement (mm).
    pub length_mm: f64,
    /// Vertical straightness, peak to valley (mm).
    pub straightness_vertical_mm: f64,
    /// Lateral straightness, peak to valley (mm).
    pub straightness_lateral_mm: f64,
    /// The straightness table: per measured position, `[along, vertical,
    /// lateral]` (mm): travel from the first position and the deviation
    /// from the fitted line (absent in files written before it existed).
    #[serde(default)]
    pub straightness: Vec<[f64; 3]>,
}

/// A transform as 4x4 rows.
pub fn rows(iso: &Isometry3<f64>) -> Matrix4Rows {
    let m = to_row_major(iso);
    let mut out = [[0.0; 4]; 4];
    for (i, v) in m.iter().enumerate() {
        out[i / 4][i % 4] = *v;
    }
    out
}

/// A covariance of `[dt (mm); dw (rad)]` as rows in mm and degrees.
pub fn covariance_mm_deg(c: &Matrix6<f64>) -> Covariance6Rows {
    let scale = |k: usize| if k < 3 { 1.0 } else { 1f64.to_degrees() };
    let mut out = [[0.0; 6]; 6];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = c[(i, j)] * scale(i) * scale(j);
        }
    }
    out
}

/// Rows in mm and degrees back to a covariance of `[dt (mm); dw (rad)]`.
pub fn covariance_from_mm_deg(rows: &Covariance6Rows) -> Matrix6<f64> {
    let scale = |k: usize| if k < 3 { 1.0 } else { 1f64.to_radians() };
    Matrix6::from_fn(|i, j| rows[i][j] * scale(i) * scale(j))
}

/// Checks a stored covariance: finite, symmetric, non-negative variances.
fn check_covariance(c: &Covariance6Rows) -> Result<(), String> {
    for i in 0..6 {
        if !(c[i][i].is_finite() && c[i][i] >= 0.0) {
            return Err(format!(
                "variance {i} is {}, not a non-negative number",
                c[i][i]
            ));
        }
        for j in 0..6 {
            let (a, b) = (c[i][j], c[j][i]);
            if !a.is_finite() || (a - b).abs() > 1e-9 * (c[i][i] * c[j][j]).sqrt().max(1e-30) {
                return Err(format!(
                    "element ({i}, {j}) is {a} and ({j}, {i}) is {b}: not symmetric"
                ));
            }
        }
    }
    Ok(())
}

impl RobotRecord {
    /// The base frame's covariance of `[dt (mm); dw (rad)]`, when stored.
    pub fn base_covariance(&self) -> Option<Matrix6<f64>> {
        self.base
            .as_ref()
            .and_then(|b| b.covariance.as_ref())
            .map(covariance_from_mm_deg)
    }
}

/// The largest translation component a calibration file's frames may have (mm): a
/// kilometre is beyond any cell and any tracker's range.
pub const MAX_TRANSLATION_MM: f64 = 1_000_000.0;

/// The rigid transform of a 4x4 row-major matrix (rotation orthonormal
/// within the file's tolerance).
pub fn from_rows(m: &Matrix4Rows) -> Result<Isometry3<f64>, geom::GeomError> {
    let mut flat = [0.0; 16];
    for (i, v) in flat.iter_mut().enumerate() {
        *v = m[i / 4][i % 4];
    }
    from_row_major(&flat, ROTATION_TOLERANCE)
}

impl CalibrationFile {
    /// Parses and checks a calibration file's bytes; `file` names it in errors.
    pub fn parse(file: &str, bytes: &[u8]) -> Result<Self, CalibError> {
        let bad = |problem: String| CalibError::CalibrationFile {
            file: file.into(),
            problem,
        };
        // Look at the version before the full structure, so that a newer file
        // gets "newer version" rather than a confusing field error.
        #[derive(Deserialize)]
        struct Head {
            format: Option<String>,
            version: Option<u32>,
        }
        let head: Head =
            serde_json::from_slice(bytes).map_err(|e| bad(format!("not valid JSON: {e}")))?;
        match head.format.as_deref() {
            Some(FORMAT) => {}
            Some(other) => {
                // Debug-quoted: a name with control characters stays on one line.
                return Err(bad(format!("format is {other:?}, expected \"{FORMAT}\"")));
            }
            None => return Err(bad(format!("no \"format\" field; not a {FORMAT} file"))),
        }
        match head.version {
            Some(VERSION) => {}
            Some(v) => {
                return Err(bad(format!(
                    "version {v}; this build reads version {VERSION}"
                )));
            }
            None => return Err(bad("no \"version\" field".into())),
        }
        let cal: CalibrationFile =
            serde_json::from_slice(bytes).map_err(|e| bad(format!("{e}")))?;
        let within = |what: &str, m: &Matrix4Rows| -> Result<(), CalibError> {
            let t = from_rows(m).map_err(|e| bad(format!("{what}: {e}")))?;
            // The largest component (a norm of huge ones overflows).
            let d = t.translation.vector.amax();
            if d > MAX_TRANSLATION_MM {
                return Err(bad(format!(
                    "{what}: a translation of {d:.3e} mm is beyond {MAX_TRANSLATION_MM} mm (no \
                     cell is that large)"
                )));
            }
            Ok(())
        };
        within("base1_from_base2", &cal.base1_from_base2)?;
        let mut ids = Vec::new();
        for r in &cal.robots {
            if ids.contains(&r.id) {
                return Err(bad(format!("robot {} appears twice", r.id)));
            }
            ids.push(r.id);
            if let Some(m) = &r.tracker_from_base {
                within(&format!("robot {}: tracker_from_base", r.id), m)?;
            }
            if let Some(c) = r.base.as_ref().and_then(|b| b.covariance.as_ref()) {
                check_covariance(c)
                    .map_err(|e| bad(format!("robot {}: base.covariance: {e}", r.id)))?;
            }
            if let Some(rail) = &r.rail {
                for (what, v) in [
                    ("direction_in_tracker", Some(rail.direction_in_tracker)),
                    ("direction_in_base", rail.direction_in_base),
                ] {
                    if let Some(v) = v {
                        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                        if !n.is_finite() || (n - 1.0).abs() > 1e-6 {
                            return Err(bad(format!(
                                "robot {}: rail {what} is not a unit vector (length {n})",
                                r.id
                            )));
                        }
                    }
                }
            }
        }
        if !cal.instrument.point_sigma_mm.is_finite() || cal.instrument.point_sigma_mm < 0.0 {
            return Err(bad(
                "instrument.point_sigma_mm must be a non-negative number".into(),
            ));
        }
        Ok(cal)
    }

    /// Reads (at most [`MAX_FILE_BYTES`], [`fileio::read_bytes`]) and
    /// checks a calibration file.
    pub fn read(path: &Path) -> Result<Self, CalibError> {
        let file = path.display().to_string();
        let limit = fileio::Limit::new("calibration file", MAX_FILE_BYTES);
        let bytes = fileio::read_bytes(path, limit).map_err(|e| CalibError::CalibrationFile {
            file: file.clone(),
            problem: e.problem.to_string(),
        })?;
        Self::parse(&file, &bytes)
    }

    /// `base1_from_base2` as a transform (checked when the file was parsed).
    pub fn base1_from_base2(&self) -> Result<Isometry3<f64>, geom::GeomError> {
        from_rows(&self.base1_from_base2)
    }

    /// The JSON text, pretty-printed, ending in a newline.
    pub fn to_json(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).unwrap_or_default();
        s.push('\n');
        s
    }

    /// Writes the file atomically.
    pub fn write(&self, path: &Path) -> Result<(), CalibError> {
        write_atomic(path, self.to_json().as_bytes())
    }
}

/// Writes `bytes` to `path` through a temporary file in the same directory and
/// a rename, so readers see the old file or the new one, never a partial one
/// ([`fileio::write_atomic`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CalibError> {
    fileio::write_atomic(path, bytes).map_err(|e| CalibError::Write {
        file: path.display().to_string(),
        source: e.source,
    })
}

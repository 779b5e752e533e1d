//! The calibration as the operator interfaces show it reads both documents
//! a cell has: a calibration file's pair record and a full `calib pair`
//! report.
#![allow(clippy::unwrap_used, missing_docs)]

use control::CalibrationView;

#[test]
fn a_calibration_view_reads_a_calibration_files_pair_and_a_full_report() {
    // A calibration file's pair record.
    let file: CalibrationView = serde_json::from_value(serde_json::json!({
        "points": 12, "rms_mm": 0.06, "max_mm": 0.1,
        "predicted_error_mm": {"centroid": 0.1, "workspace_worst": 0.37, "from_bases": [0.1, 0.36]},
        "outliers": [], "warnings": ["w"]
    }))
    .unwrap();
    assert_eq!(file.points, Some(12));
    assert!(file.residuals.is_empty());
    assert_eq!(file.warnings, ["w"]);
    // A full `calib pair` report: residuals per point, no `points`.
    let report: CalibrationView = serde_json::from_value(serde_json::json!({
        "rms_mm": 0.06, "max_mm": 0.1,
        "predicted_error_mm": {"centroid": 0.1, "workspace_worst": 0.37},
        "point_sigma_mm": {"used": 0.02, "instrument": 0.015},
        "residuals": [{"name": "N01", "error_mm": 0.05, "dx_mm": 0.03, "dy_mm": 0.03, "dz_mm": 0.02, "outlier": true}],
        "outliers": ["N01"], "warnings": []
    }))
    .unwrap();
    assert_eq!(report.points, None);
    assert!(report.residuals[0].outlier);
    assert_eq!(report.point_sigma_mm.unwrap().used, 0.02);
    // Without the figures it is refused.
    assert!(serde_json::from_value::<CalibrationView>(serde_json::json!({"points": 3})).is_err());
}

//! End-to-end tests of the chart writers: PNG header, size, content and the
//! error paths (including that failures leave no files behind).

use std::path::Path;

use plot::{BarSeries, Limit, LineSeries, PlotError};

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

/// Checks the signature, the IHDR size (1280×720) and that the image is not
/// blank (a plain white 1280×720 PNG compresses to a few KB).
fn assert_chart_png(path: &Path) -> Vec<u8> {
    let bytes = std::fs::read(path).expect("chart file is readable");
    assert_eq!(bytes[..8], PNG_SIGNATURE, "PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR");
    let width = u32::from_be_bytes(bytes[16..20].try_into().expect("4 bytes"));
    let height = u32::from_be_bytes(bytes[20..24].try_into().expect("4 bytes"));
    assert_eq!((width, height), (1280, 720));
    assert!(
        bytes.len() > 10_000,
        "suspiciously small PNG ({} bytes): blank image?",
        bytes.len()
    );
    bytes
}

/// File names in `dir`, sorted.
fn entries(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("directory is readable")
        .map(|e| {
            e.expect("directory entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    names.sort();
    names
}

fn categories(n: usize) -> Vec<String> {
    (0..n).map(|i| format!("P{i}")).collect()
}

fn bars(path: &Path, title: &str, values: &[f64]) -> Result<(), PlotError> {
    let cats = categories(values.len());
    let other: Vec<f64> = values.iter().map(|v| v * 0.5 - 0.1).collect();
    plot::bar_chart(
        path,
        title,
        "error [mm]",
        &cats,
        &[
            BarSeries {
                label: "before",
                values,
            },
            BarSeries {
                label: "after",
                values: &other,
            },
        ],
        &[Limit {
            label: "tolerance",
            value: 0.3,
        }],
    )
}

fn lines(path: &Path, title: &str, points: &[(f64, f64)]) -> Result<(), PlotError> {
    let shifted: Vec<(f64, f64)> = points.iter().map(|&(x, y)| (x, y * 0.5)).collect();
    plot::line_chart(
        path,
        title,
        "iteration",
        "cost",
        &[
            LineSeries {
                label: "cost",
                points,
            },
            LineSeries {
                label: "half cost",
                points: &shifted,
            },
        ],
        &[Limit {
            label: "threshold",
            value: 0.2,
        }],
    )
}

const VALUES: [f64; 6] = [0.1, 0.45, 0.3, 0.2, 0.6, 0.05];
const POINTS: [(f64, f64); 6] = [
    (0.0, 3.0),
    (1.0, 1.5),
    (2.0, 0.8),
    (3.0, 0.4),
    (4.0, 0.25),
    (5.0, 0.2),
];

#[test]
fn bar_chart_writes_png_and_only_the_png() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bars.png");
    bars(&path, "Residuals", &VALUES).unwrap();
    assert_chart_png(&path);
    assert_eq!(entries(dir.path()), ["bars.png"], "no temp file left");
}

#[test]
fn line_chart_writes_png_and_only_the_png() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("lines.png");
    lines(&path, "Convergence", &POINTS).unwrap();
    assert_chart_png(&path);
    assert_eq!(entries(dir.path()), ["lines.png"], "no temp file left");
}

#[test]
fn different_data_gives_different_images() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.png"), dir.path().join("b.png"));
    bars(&a, "Residuals", &VALUES).unwrap();
    bars(&b, "Residuals", &[0.5, 0.1, 0.2, 0.6, 0.3, 0.45]).unwrap();
    assert_ne!(assert_chart_png(&a), assert_chart_png(&b));

    let mut other = POINTS;
    other[2].1 = 2.5;
    lines(&a, "Convergence", &POINTS).unwrap();
    lines(&b, "Convergence", &other).unwrap();
    assert_ne!(assert_chart_png(&a), assert_chart_png(&b));
}

#[test]
fn same_data_gives_identical_images() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.png"), dir.path().join("b.png"));
    bars(&a, "Residuals", &VALUES).unwrap();
    bars(&b, "Residuals", &VALUES).unwrap();
    assert_eq!(assert_chart_png(&a), assert_chart_png(&b));
}

#[test]
fn title_text_is_rendered() {
    let dir = tempfile::tempdir().unwrap();
    let (with, without) = (dir.path().join("with.png"), dir.path().join("without.png"));
    bars(&with, "Hole position error", &VALUES).unwrap();
    bars(&without, "", &VALUES).unwrap();
    assert_ne!(assert_chart_png(&with), assert_chart_png(&without));

    lines(&with, "Solver convergence", &POINTS).unwrap();
    lines(&without, "", &POINTS).unwrap();
    assert_ne!(assert_chart_png(&with), assert_chart_png(&without));

    // Different titles of the same length differ too: glyphs, not a box.
    let other = dir.path().join("other.png");
    bars(&with, "AAAA", &VALUES).unwrap();
    bars(&other, "BBBB", &VALUES).unwrap();
    assert_ne!(assert_chart_png(&with), assert_chart_png(&other));
}

#[test]
fn thousand_categories_render() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("many.png");
    let values: Vec<f64> = (0..1000).map(|i| ((i as f64) * 0.37).sin()).collect();
    bars(&path, "1000 holes", &values).unwrap();
    assert_chart_png(&path);
}

#[test]
fn one_category_renders() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("one.png");
    bars(&path, "One hole", &[0.4]).unwrap();
    assert_chart_png(&path);
}

#[test]
fn awkward_but_valid_data_renders() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("odd.png");
    // All zero, all negative, huge, tiny, single point, long labels.
    for values in [
        vec![0.0, 0.0, 0.0],
        vec![-1.0, -2.0, -0.5],
        vec![1e12, 3e12, 2e12],
        vec![1e-9, 3e-9, 2e-9],
    ] {
        let cats: Vec<String> = (0..values.len())
            .map(|i| format!("a very long category label that must be shortened {i}"))
            .collect();
        plot::bar_chart(
            &path,
            &"a long title ".repeat(30),
            "y",
            &cats,
            &[BarSeries {
                label: &"long legend label ".repeat(10),
                values: &values,
            }],
            &[],
        )
        .unwrap();
        assert_chart_png(&path);
    }
    plot::line_chart(
        &path,
        "single point",
        "",
        "",
        &[
            LineSeries {
                label: "one",
                points: &[(1.0, 1.0)],
            },
            LineSeries {
                label: "empty",
                points: &[],
            },
        ],
        &[],
    )
    .unwrap();
    assert_chart_png(&path);

    // Many series: legend wraps and says how many it left out.
    let labels: Vec<String> = (0..60).map(|i| format!("series number {i}")).collect();
    let series: Vec<BarSeries<'_>> = labels
        .iter()
        .map(|l| BarSeries {
            label: l,
            values: &VALUES,
        })
        .collect();
    plot::bar_chart(&path, "many series", "y", &categories(6), &series, &[]).unwrap();
    assert_chart_png(&path);
}

#[test]
fn empty_input_is_no_data() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.png");
    let err = plot::bar_chart(&path, "t", "y", &categories(3), &[], &[]).unwrap_err();
    assert!(matches!(err, PlotError::NoData), "{err:?}");
    let err = plot::bar_chart(
        &path,
        "t",
        "y",
        &[],
        &[BarSeries {
            label: "s",
            values: &[],
        }],
        &[],
    )
    .unwrap_err();
    assert!(matches!(err, PlotError::NoData), "{err:?}");
    let err = plot::line_chart(&path, "t", "x", "y", &[], &[]).unwrap_err();
    assert!(matches!(err, PlotError::NoData), "{err:?}");
    let err = plot::line_chart(
        &path,
        "t",
        "x",
        "y",
        &[LineSeries {
            label: "s",
            points: &[],
        }],
        &[],
    )
    .unwrap_err();
    assert!(matches!(err, PlotError::NoData), "{err:?}");
    assert!(entries(dir.path()).is_empty());
}

#[test]
fn length_mismatch_names_the_series() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mismatch.png");
    let err = plot::bar_chart(
        &path,
        "t",
        "y",
        &categories(3),
        &[
            BarSeries {
                label: "good",
                values: &[1.0, 2.0, 3.0],
            },
            BarSeries {
                label: "short",
                values: &[1.0, 2.0],
            },
        ],
        &[],
    )
    .unwrap_err();
    match err {
        PlotError::LengthMismatch {
            series,
            expected,
            found,
        } => assert_eq!((series.as_str(), expected, found), ("short", 3, 2)),
        other => panic!("expected LengthMismatch, got {other:?}"),
    }
    assert!(entries(dir.path()).is_empty());
}

#[test]
fn non_finite_values_name_series_and_index() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nan.png");
    let err = bars(&path, "t", &[0.1, 0.2, f64::NAN, 0.3]).unwrap_err();
    match err {
        PlotError::NotFinite { series, index } => {
            assert_eq!((series.as_str(), index), ("before", 2))
        }
        other => panic!("expected NotFinite, got {other:?}"),
    }
    let err = lines(&path, "t", &[(0.0, 1.0), (f64::INFINITY, 2.0)]).unwrap_err();
    match err {
        PlotError::NotFinite { series, index } => assert_eq!((series.as_str(), index), ("cost", 1)),
        other => panic!("expected NotFinite, got {other:?}"),
    }
    let err = plot::bar_chart(
        &path,
        "t",
        "y",
        &categories(1),
        &[BarSeries {
            label: "s",
            values: &[1.0],
        }],
        &[
            Limit {
                label: "ok",
                value: 1.0,
            },
            Limit {
                label: "upper",
                value: f64::NEG_INFINITY,
            },
        ],
    )
    .unwrap_err();
    match err {
        PlotError::NotFinite { series, index } => {
            assert_eq!((series.as_str(), index), ("upper", 1))
        }
        other => panic!("expected NotFinite, got {other:?}"),
    }
    assert!(entries(dir.path()).is_empty());
}

#[test]
fn missing_directory_is_io_error_without_leftovers() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("does-not-exist").join("chart.png");
    let err = bars(&path, "t", &VALUES).unwrap_err();
    match &err {
        PlotError::Io { path: p, .. } => assert_eq!(p, &path),
        other => panic!("expected Io, got {other:?}"),
    }
    assert!(err.to_string().contains("chart.png"), "{err}");
    assert!(std::error::Error::source(&err).is_some());
    let err = lines(&path, "t", &POINTS).unwrap_err();
    assert!(matches!(err, PlotError::Io { .. }), "{err:?}");
    assert!(entries(dir.path()).is_empty(), "nothing created");
}

#[test]
fn failed_rename_leaves_no_temp_file() {
    // The destination is a non-empty directory: rendering succeeds but the
    // final rename cannot replace it.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("chart.png");
    std::fs::create_dir(&path).unwrap();
    std::fs::write(path.join("keep"), b"x").unwrap();
    let err = bars(&path, "t", &VALUES).unwrap_err();
    assert!(matches!(err, PlotError::Io { .. }), "{err:?}");
    assert_eq!(entries(dir.path()), ["chart.png"]);
    assert_eq!(entries(&path), ["keep"]);
}

#[test]
fn failed_render_does_not_touch_existing_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("chart.png");
    bars(&path, "first", &VALUES).unwrap();
    let before = assert_chart_png(&path);

    bars(&path, "second", &[0.1, f64::NAN, 0.2, 0.3, 0.4, 0.5]).unwrap_err();
    lines(&path, "second", &[(0.0, f64::NAN)]).unwrap_err();
    assert_eq!(std::fs::read(&path).unwrap(), before, "file unchanged");
    assert_eq!(entries(dir.path()), ["chart.png"]);

    // A successful render replaces it.
    lines(&path, "second", &POINTS).unwrap();
    assert_ne!(assert_chart_png(&path), before);
    assert_eq!(entries(dir.path()), ["chart.png"]);
}

#[test]
fn path_without_file_name_is_io_error() {
    let err = bars(Path::new("/"), "t", &VALUES).unwrap_err();
    assert!(matches!(err, PlotError::Io { .. }), "{err:?}");
}

/// Writes the sample charts to `$PLOT_SAMPLE_DIR` for eyeballing, when set.
#[test]
fn sample_charts_when_requested() {
    let Some(dir) = std::env::var_os("PLOT_SAMPLE_DIR") else {
        return;
    };
    let dir = Path::new(&dir);
    bars(
        &dir.join("plot-sample-bar.png"),
        "Residuals per hole",
        &VALUES,
    )
    .unwrap();
    lines(
        &dir.join("plot-sample-line.png"),
        "Solver convergence",
        &POINTS,
    )
    .unwrap();
}

#[test]
fn extreme_finite_values_do_not_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("extreme.png");
    for values in [
        [-f64::MAX, f64::MAX, 0.0],
        [f64::MIN_POSITIVE, 0.0, 5e-324],
        [1e300, 1e300, 1e300],
        [1e149, 0.0, 5e148],
        [-1e-149, 0.0, 5e-150],
        [1e149, 1e149, 1e149],
        [1.0, 1.0 + 1e-13, 1.0],
    ] {
        // Either a chart or an error, never a panic or a partial file.
        match bars(&path, "extreme", &values) {
            Ok(()) => {
                assert_chart_png(&path);
            }
            Err(e) => assert!(matches!(e, PlotError::Draw(_)), "{e:?}"),
        }
        let points: Vec<(f64, f64)> = values.iter().map(|&v| (v, v)).collect();
        match lines(&path, "extreme", &points) {
            Ok(()) => {
                assert_chart_png(&path);
            }
            Err(e) => assert!(matches!(e, PlotError::Draw(_)), "{e:?}"),
        }
    }
    let names = entries(dir.path());
    assert!(names.is_empty() || names == ["extreme.png"], "{names:?}");
}

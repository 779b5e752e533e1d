//! PNG charts for Tandem calibration reports.
//!
//! This crate owns the *drawing* of report figures: grouped bar charts
//! ([`bar_chart`]) and line charts ([`line_chart`]), each written as a
//! 1280×720 PNG with a title, axis labels, a legend and optional horizontal
//! reference lines ([`Limit`], e.g. a tolerance). Text is rendered with an
//! embedded DejaVu Sans font, so no system font or graphics library is needed.
//!
//! It does **not** compute anything: callers pass finished numbers (residuals,
//! errors, statistics…) and this crate only validates that they are finite and
//! consistently shaped before drawing them.
//!
//! Files are written atomically: the chart is rendered to a temporary file in
//! the destination directory and then renamed over the destination, so a
//! failed render never leaves a partial PNG behind (and never damages an
//! existing file).
//!
//! # Example
//!
//! ```
//! use plot::{BarSeries, Limit, LineSeries};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dir = tempfile::tempdir()?;
//!
//! let categories = vec!["J1".to_string(), "J2".to_string(), "J3".to_string()];
//! let before = [0.42, 0.31, 0.57];
//! let after = [0.08, 0.05, 0.11];
//! plot::bar_chart(
//!     &dir.path().join("residuals.png"),
//!     "Joint residuals",
//!     "RMS error [mm]",
//!     &categories,
//!     &[
//!         BarSeries { label: "before", values: &before },
//!         BarSeries { label: "after", values: &after },
//!     ],
//!     &[Limit { label: "tolerance", value: 0.2 }],
//! )?;
//!
//! let convergence = [(0.0, 3.1), (1.0, 0.9), (2.0, 0.2), (3.0, 0.11)];
//! plot::line_chart(
//!     &dir.path().join("convergence.png"),
//!     "Solver convergence",
//!     "iteration",
//!     "cost",
//!     &[LineSeries { label: "cost", points: &convergence }],
//!     &[],
//! )?;
//!
//! assert!(dir.path().join("residuals.png").is_file());
//! assert!(dir.path().join("convergence.png").is_file());
//! # Ok(())
//! # }
//! ```

use std::ffi::OsString;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::series::LineSeries as PathLine;
use plotters::style::{FontStyle, register_font};

mod text;

/// Width of every chart, in pixels.
const WIDTH: u32 = 1280;
/// Height of every chart, in pixels.
const HEIGHT: u32 = 720;
/// Font family every text style uses; the embedded DejaVu Sans is registered
/// under this name (plotters' `FontFamily::SansSerif` looks it up by it).
const FONT: &str = "sans-serif";

const TITLE_SIZE: f64 = 26.0;
const LEGEND_SIZE: f64 = 16.0;
const TICK_SIZE: f64 = 14.0;
const DESC_SIZE: f64 = 17.0;

const OUTER_MARGIN: i32 = 12;
const LEGEND_ROW_HEIGHT: i32 = 24;
const LEGEND_MAX_ROWS: usize = 4;
const LEGEND_LABEL_MAX_PX: i32 = 320;
const CHART_MARGIN_LEFT: u32 = 12;
const CHART_MARGIN_RIGHT: u32 = 36;
const CHART_MARGIN_TOP: u32 = 8;
const CHART_MARGIN_BOTTOM: u32 = 10;
/// Longest (rotated) category label, in pixels; longer ones are shortened.
const CATEGORY_LABEL_MAX_PX: i32 = 150;

/// Headroom added beyond the data (and limits), as a fraction of the span.
const HEADROOM: f64 = 0.08;
/// Padding on each side of a line chart's x range, as a fraction of the span.
const X_PADDING: f64 = 0.03;

/// Colours of data series (Tableau 10 without its red, which is kept for limits).
const SERIES_COLOURS: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Colours of limit lines (drawn dashed).
const LIMIT_COLOURS: [RGBColor; 4] = [
    RGBColor(214, 39, 40),
    RGBColor(30, 30, 30),
    RGBColor(120, 20, 120),
    RGBColor(200, 90, 0),
];

/// One series of a grouped bar chart: one value per category.
#[derive(Debug, Clone, Copy)]
pub struct BarSeries<'a> {
    /// Name shown in the legend.
    pub label: &'a str,
    /// One value per category, in the same order as the categories.
    pub values: &'a [f64],
}

/// A horizontal reference line drawn across the whole chart, e.g. a tolerance.
#[derive(Debug, Clone, Copy)]
pub struct Limit<'a> {
    /// Name shown in the legend.
    pub label: &'a str,
    /// Height of the line, in the units of the y axis.
    pub value: f64,
}

/// One series of a line chart: a polyline with a marker at every point.
#[derive(Debug, Clone, Copy)]
pub struct LineSeries<'a> {
    /// Name shown in the legend.
    pub label: &'a str,
    /// `(x, y)` points, joined in the given order.
    pub points: &'a [(f64, f64)],
}

/// Why a chart could not be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// There is nothing to draw: no categories, no series, or no points.
    #[error("nothing to plot: no categories, series or points were given")]
    NoData,
    /// A bar series does not have exactly one value per category.
    #[error("series {series:?} has {found} values, but there are {expected} categories")]
    LengthMismatch {
        /// Label of the offending series.
        series: String,
        /// Number of categories.
        expected: usize,
        /// Number of values in the series.
        found: usize,
    },
    /// A value is NaN or infinite.
    ///
    /// For a limit, `series` is the limit's label and `index` its position in
    /// the `limits` slice.
    #[error("series {series:?} has a non-finite value at index {index}")]
    NotFinite {
        /// Label of the offending series (or limit).
        series: String,
        /// Index of the offending value (or point, or limit).
        index: usize,
    },
    /// The drawing library reported an error while rendering.
    #[error("could not draw the chart: {0}")]
    Draw(String),
    /// The PNG could not be written to `path`.
    #[error("could not write the chart to {}: {source}", path.display())]
    Io {
        /// The destination that was requested.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// Draws a grouped bar chart and writes it as a 1280×720 PNG to `path`.
///
/// There is one group per entry of `categories` and, within each group, one
/// bar per entry of `series` (in order, each series in its own colour). Every
/// series must have exactly `categories.len()` values. Each `limits` entry is
/// drawn as a dashed horizontal line. The legend lists the series and the
/// limits by label.
///
/// The y axis spans from `min(0, data, limits)` to `max(0, data, limits)`,
/// with 8 % headroom on each side that is not zero (bars start on the edge of
/// the plot when all values have one sign). Category labels are written under the axis, horizontally
/// when they fit, otherwise rotated and, when there are too many to show all,
/// only every n-th one (with n a round number); over-long labels are shortened
/// with "…".
///
/// The file is replaced atomically; on error it is left untouched.
///
/// # Errors
///
/// [`PlotError::NoData`] without categories or series,
/// [`PlotError::LengthMismatch`] when a series has the wrong number of values,
/// [`PlotError::NotFinite`] for a NaN or infinite value or limit,
/// [`PlotError::Io`] when the file cannot be written, and
/// [`PlotError::Draw`] when rendering fails (including for values spanning a
/// range too vast or too narrow to put on an axis, beyond about 1e150 or
/// below about 1e-150).
pub fn bar_chart(
    path: &Path,
    title: &str,
    y_label: &str,
    categories: &[String],
    series: &[BarSeries<'_>],
    limits: &[Limit<'_>],
) -> Result<(), PlotError> {
    if categories.is_empty() || series.is_empty() {
        return Err(PlotError::NoData);
    }
    for s in series {
        if s.values.len() != categories.len() {
            return Err(PlotError::LengthMismatch {
                series: s.label.to_owned(),
                expected: categories.len(),
                found: s.values.len(),
            });
        }
        check_finite(s.label, s.values.iter().copied())?;
    }
    check_limits(limits)?;
    ensure_font()?;

    // Bars grow from zero, so zero is always in range.
    let (mut lo, mut hi) = (0.0_f64, 0.0_f64);
    for v in series
        .iter()
        .flat_map(|s| s.values.iter())
        .chain(limits.iter().map(|l| &l.value))
    {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    let (y_lo, y_hi) = checked_range(padded_range(lo, hi, true, HEADROOM))?;

    write_atomically(path, |tmp| {
        render_bar_chart(
            tmp,
            title,
            y_label,
            categories,
            series,
            limits,
            (y_lo, y_hi),
        )
    })
}

/// Draws a line chart (lines with a marker at every point) and writes it as a
/// 1280×720 PNG to `path`.
///
/// Each series gets its own colour and marker shape; its points are joined in
/// the given order. Each `limits` entry is drawn as a dashed horizontal line.
/// The legend lists the series and the limits by label. Both axes span the
/// data (and limits, for y) with a little headroom.
///
/// The file is replaced atomically; on error it is left untouched.
///
/// # Errors
///
/// [`PlotError::NoData`] when there is no series or no series has a point,
/// [`PlotError::NotFinite`] for a NaN or infinite coordinate or limit,
/// [`PlotError::Io`] when the file cannot be written, and
/// [`PlotError::Draw`] when rendering fails (including for values spanning a
/// range too vast or too narrow to put on an axis, beyond about 1e150 or
/// below about 1e-150).
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[LineSeries<'_>],
    limits: &[Limit<'_>],
) -> Result<(), PlotError> {
    if series.iter().all(|s| s.points.is_empty()) {
        return Err(PlotError::NoData);
    }
    for s in series {
        if let Some(index) = s
            .points
            .iter()
            .position(|(x, y)| !x.is_finite() || !y.is_finite())
        {
            return Err(PlotError::NotFinite {
                series: s.label.to_owned(),
                index,
            });
        }
    }
    check_limits(limits)?;
    ensure_font()?;

    let points = || series.iter().flat_map(|s| s.points.iter());
    let (x_min, x_max) = min_max(points().map(|p| p.0));
    let (y_min, y_max) = min_max(points().map(|p| p.1).chain(limits.iter().map(|l| l.value)));
    let x_range = checked_range(padded_range(x_min, x_max, false, X_PADDING))?;
    let y_range = checked_range(padded_range(y_min, y_max, false, HEADROOM))?;

    write_atomically(path, |tmp| {
        render_line_chart(
            tmp, title, x_label, y_label, series, limits, x_range, y_range,
        )
    })
}

// ---------------------------------------------------------------------------
// Validation and ranges
// ---------------------------------------------------------------------------

fn check_finite(label: &str, values: impl Iterator<Item = f64>) -> Result<(), PlotError> {
    for (index, v) in values.enumerate() {
        if !v.is_finite() {
            return Err(PlotError::NotFinite {
                series: label.to_owned(),
                index,
            });
        }
    }
    Ok(())
}

fn check_limits(limits: &[Limit<'_>]) -> Result<(), PlotError> {
    match limits.iter().position(|l| !l.value.is_finite()) {
        Some(index) => Err(PlotError::NotFinite {
            series: limits[index].label.to_owned(),
            index,
        }),
        None => Ok(()),
    }
}

fn min_max(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    })
}

/// Widens `[lo, hi]` by `fraction` of its span on each side and makes a
/// degenerate range non-empty. With `zero_based` (bars, whose range always
/// contains zero), a bound that is exactly zero stays there, so bars start on
/// the edge of the plot.
fn padded_range(lo: f64, hi: f64, zero_based: bool, fraction: f64) -> (f64, f64) {
    let span = hi - lo;
    let magnitude = hi.abs().max(lo.abs());
    if !(span > 0.0 && span > 1e-12 * magnitude) {
        // All values (practically) equal: give them room relative to their size.
        let half = if magnitude > 0.0 {
            magnitude / 2.0
        } else {
            0.5
        };
        return if zero_based && magnitude == 0.0 {
            (0.0, 2.0 * half)
        } else {
            (lo - half, hi + half)
        };
    }
    let pad = span * fraction;
    let lo = if zero_based && lo == 0.0 {
        0.0
    } else {
        lo - pad
    };
    let hi = if zero_based && hi == 0.0 {
        0.0
    } else {
        hi + pad
    };
    (lo, hi)
}

/// Rejects axis ranges the drawing library cannot subdivide: spans that
/// overflow to infinity or are too small to be told apart from zero.
fn checked_range((lo, hi): (f64, f64)) -> Result<(f64, f64), PlotError> {
    let span = hi - lo;
    if (1e-150..=1e150).contains(&span) && lo.is_finite() && hi.is_finite() {
        Ok((lo, hi))
    } else {
        Err(PlotError::Draw(format!(
            "cannot draw an axis from {lo:e} to {hi:e}"
        )))
    }
}

// ---------------------------------------------------------------------------
// Font, files and errors
// ---------------------------------------------------------------------------

/// Registers the embedded DejaVu Sans as "sans-serif", once per process.
fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok());
    if ok {
        Ok(())
    } else {
        Err(PlotError::Draw(
            "the embedded DejaVu Sans font could not be loaded".to_owned(),
        ))
    }
}

/// Renders through `render` into a temporary `.png` next to `path`, then
/// renames it over `path`. The temporary file is removed on any error.
fn write_atomically(
    path: &Path,
    render: impl FnOnce(&Path) -> Result<(), PlotError>,
) -> Result<(), PlotError> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let io_err = |source| PlotError::Io {
        path: path.to_path_buf(),
        source,
    };
    let Some(file_name) = path.file_name() else {
        return Err(io_err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "the path has no file name",
        )));
    };
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    // The name must end in ".png": the bitmap encoder picks the format from it.
    let mut tmp_name = OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(
        ".tmp-{}-{}.png",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let tmp = dir.join(tmp_name);

    // Creating the file up front reports a missing directory or a permission
    // problem as an I/O error rather than as an opaque encoder error.
    fs::File::create(&tmp).map_err(io_err)?;
    let result = render(&tmp).and_then(|()| fs::rename(&tmp, path).map_err(io_err));
    if result.is_err() {
        // Best effort: the temp file may be gone already.
        let _ = fs::remove_file(&tmp);
    }
    result
}

pub(crate) fn draw_err<E: std::error::Error + Send + Sync>(
    e: DrawingAreaErrorKind<E>,
) -> PlotError {
    PlotError::Draw(e.to_string())
}

// ---------------------------------------------------------------------------
// Layout shared by both charts
// ---------------------------------------------------------------------------

pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

#[derive(Clone, Copy)]
enum Marker {
    Circle,
    Triangle,
    Square,
    Diamond,
}

const MARKERS: [Marker; 4] = [
    Marker::Circle,
    Marker::Square,
    Marker::Triangle,
    Marker::Diamond,
];

/// Draws a filled marker centred on a pixel of the whole image.
fn draw_marker(
    area: &Area<'_>,
    (x, y): (i32, i32),
    marker: Marker,
    size: i32,
    colour: RGBColor,
) -> Result<(), PlotError> {
    let style = colour.filled();
    match marker {
        Marker::Circle => area.draw(&Circle::new((x, y), size, style)),
        Marker::Square => {
            let s = size - 1;
            area.draw(&Rectangle::new([(x - s, y - s), (x + s, y + s)], style))
        }
        Marker::Triangle => area.draw(&Polygon::new(
            vec![
                (x, y - size - 1),
                (x - size - 1, y + size),
                (x + size + 1, y + size),
            ],
            style,
        )),
        Marker::Diamond => area.draw(&Polygon::new(
            vec![
                (x, y - size - 1),
                (x + size + 1, y),
                (x, y + size + 1),
                (x - size - 1, y),
            ],
            style,
        )),
    }
    .map_err(draw_err)
}

/// What a legend entry's swatch looks like.
#[derive(Clone, Copy)]
enum Swatch {
    Bar(RGBColor),
    Line(RGBColor, Marker),
    Limit(RGBColor),
    /// No swatch: plain text such as "(+3 more)".
    None,
}

struct LegendEntry {
    swatch: Swatch,
    label: String,
}

/// One legend row: its entries with their widths, and the row's width.
type LegendRow = (Vec<(LegendEntry, i32)>, i32);

const SWATCH_W: i32 = 28;
const SWATCH_GAP: i32 = 8;
const ENTRY_GAP: i32 = 28;

/// Lays the legend out in rows (at most [`LEGEND_MAX_ROWS`], the last one
/// ending in "(+N more)" when entries do not fit), shortening long labels.
fn layout_legend(entries: Vec<LegendEntry>) -> Result<Vec<LegendRow>, PlotError> {
    let max_row = WIDTH as i32 - 2 * OUTER_MARGIN;
    let total = entries.len();
    let mut rows: Vec<LegendRow> = Vec::new();
    let mut row: Vec<(LegendEntry, i32)> = Vec::new();
    let mut row_w = 0;
    for (i, mut entry) in entries.into_iter().enumerate() {
        entry.label = text::fit(&entry.label, LEGEND_SIZE, LEGEND_LABEL_MAX_PX)?;
        let w = SWATCH_W + SWATCH_GAP + text::width(&entry.label, LEGEND_SIZE)?;
        let needed = if row.is_empty() {
            w
        } else {
            row_w + ENTRY_GAP + w
        };
        if needed > max_row && !row.is_empty() {
            rows.push((std::mem::take(&mut row), row_w));
            if rows.len() == LEGEND_MAX_ROWS {
                // Out of room: say how many entries were left out.
                if let Some((last, last_w)) = rows.last_mut() {
                    let mut left_out = total - i;
                    let more_w = text::width(&format!("(+{} more)", total), LEGEND_SIZE)?;
                    while *last_w + ENTRY_GAP + more_w > max_row && last.len() > 1 {
                        if let Some((_, w)) = last.pop() {
                            *last_w -= ENTRY_GAP + w;
                            left_out += 1;
                        }
                    }
                    let label = format!("(+{left_out} more)");
                    let more_w = text::width(&label, LEGEND_SIZE)?;
                    *last_w += ENTRY_GAP + more_w;
                    last.push((
                        LegendEntry {
                            swatch: Swatch::None,
                            label,
                        },
                        more_w,
                    ));
                }
                return Ok(rows);
            }
            row_w = w;
        } else {
            row_w = needed;
        }
        row.push((entry, w));
    }
    if !row.is_empty() {
        rows.push((row, row_w));
    }
    Ok(rows)
}

/// Draws the legend rows, centred, starting at pixel row `top`.
fn draw_legend(area: &Area<'_>, rows: &[LegendRow], top: i32) -> Result<(), PlotError> {
    let style = text::Style::new(LEGEND_SIZE).anchor(text::Along::Start, text::Across::Middle);
    for (r, (entries, row_w)) in rows.iter().enumerate() {
        let cy = top + LEGEND_ROW_HEIGHT * r as i32 + LEGEND_ROW_HEIGHT / 2;
        let mut x = (WIDTH as i32 - row_w) / 2;
        for (entry, w) in entries {
            let text_x = match entry.swatch {
                Swatch::None => x,
                Swatch::Bar(c) => {
                    area.draw(&Rectangle::new(
                        [(x + 4, cy - 8), (x + SWATCH_W - 4, cy + 8)],
                        c.filled(),
                    ))
                    .map_err(draw_err)?;
                    x + SWATCH_W + SWATCH_GAP
                }
                Swatch::Line(c, m) => {
                    area.draw(&PathElement::new(
                        vec![(x, cy), (x + SWATCH_W, cy)],
                        c.stroke_width(2),
                    ))
                    .map_err(draw_err)?;
                    draw_marker(area, (x + SWATCH_W / 2, cy), m, 4, c)?;
                    x + SWATCH_W + SWATCH_GAP
                }
                Swatch::Limit(c) => {
                    for seg in 0..3 {
                        let x0 = x + seg * 11;
                        area.draw(&PathElement::new(
                            vec![(x0, cy), (x0 + 6, cy)],
                            c.stroke_width(2),
                        ))
                        .map_err(draw_err)?;
                    }
                    x + SWATCH_W + SWATCH_GAP
                }
            };
            text::draw(area, &entry.label, style, (text_x, cy))?;
            x += w + ENTRY_GAP;
        }
    }
    Ok(())
}

/// Draws the title and the legend at the top of `root` and returns the area
/// left for the chart itself.
fn draw_header<'a>(
    root: &Area<'a>,
    title: &str,
    entries: Vec<LegendEntry>,
) -> Result<Area<'a>, PlotError> {
    let mut y = OUTER_MARGIN;
    if !title.is_empty() {
        let style = text::Style::new(TITLE_SIZE).anchor(text::Along::Middle, text::Across::Top);
        let title = text::fit(title, TITLE_SIZE, WIDTH as i32 - 2 * OUTER_MARGIN)?;
        text::draw(root, &title, style, (WIDTH as i32 / 2, y))?;
        y += TITLE_SIZE as i32 + 10;
    }
    let rows = layout_legend(entries)?;
    draw_legend(root, &rows, y)?;
    y += LEGEND_ROW_HEIGHT * rows.len() as i32 + 4;
    let (_, rest) = root.split_vertically(y);
    Ok(rest)
}

fn limit_entries(limits: &[Limit<'_>]) -> impl Iterator<Item = LegendEntry> {
    limits.iter().enumerate().map(|(i, l)| LegendEntry {
        swatch: Swatch::Limit(LIMIT_COLOURS[i % LIMIT_COLOURS.len()]),
        label: l.label.to_owned(),
    })
}

fn draw_limits(
    chart: &mut Chart<'_, '_>,
    limits: &[Limit<'_>],
    (x0, x1): (f64, f64),
) -> Result<(), PlotError> {
    for (i, l) in limits.iter().enumerate() {
        let colour = LIMIT_COLOURS[i % LIMIT_COLOURS.len()];
        chart
            .draw_series(DashedLineSeries::new(
                [(x0, l.value), (x1, l.value)],
                10,
                6,
                colour.stroke_width(2),
            ))
            .map_err(draw_err)?;
    }
    Ok(())
}

/// Formats tick labels with just enough decimals for the tick spacing.
fn tick_formatter(lo: f64, hi: f64) -> impl Fn(&f64) -> String {
    let step = (hi - lo) / 10.0;
    let decimals = if step > 0.0 {
        (-step.log10().floor()).clamp(0.0, 9.0) as usize
    } else {
        0
    };
    let large = hi.abs().max(lo.abs()) >= 1e7;
    move |v: &f64| {
        if large {
            return if *v == 0.0 {
                "0".to_owned()
            } else {
                format!("{v:.2e}")
            };
        }
        let s = format!("{v:.decimals$}");
        // Avoid "-0.00" for values that round to zero.
        if s.trim_start_matches('-')
            .chars()
            .all(|c| c == '0' || c == '.')
        {
            s.trim_start_matches('-').to_owned()
        } else {
            s
        }
    }
}

/// Width of the area left of the plot: tick labels, tick marks and the
/// rotated axis description.
fn y_label_area(fmt: &dyn Fn(&f64) -> String, (lo, hi): (f64, f64)) -> Result<u32, PlotError> {
    let mut widest = 0;
    for v in [lo, hi, (lo + hi) / 2.0, lo + (hi - lo) * 0.9] {
        widest = widest.max(text::width(&fmt(&v), TICK_SIZE)?);
    }
    Ok(u32::try_from(widest).unwrap_or(0) + TICK_GAP as u32 + DESC_SIZE as u32 + 16)
}

/// Gap between an axis and its tick labels (tick mark included), in pixels.
const TICK_GAP: i32 = 9;

/// Axis text of a chart.
struct Axes<'f> {
    /// Formatter of the x tick labels; `None` leaves the x axis unlabelled
    /// (the bar chart writes its category labels itself).
    x_ticks: Option<&'f dyn Fn(&f64) -> String>,
    x_desc: &'f str,
    y_ticks: &'f dyn Fn(&f64) -> String,
    y_desc: &'f str,
    x_range: (f64, f64),
    y_range: (f64, f64),
}

/// Draws grid, axes and tick marks with plotters, then the tick labels and
/// axis descriptions with [`text`].
fn draw_axes(root: &Area<'_>, chart: &mut Chart<'_, '_>, axes: &Axes<'_>) -> Result<(), PlotError> {
    // plotters picks the tick values; record them through the formatters and
    // let it draw empty labels.
    let xs = std::cell::RefCell::new(Vec::new());
    let ys = std::cell::RefCell::new(Vec::new());
    let record_x = |v: &f64| {
        xs.borrow_mut().push(*v);
        String::new()
    };
    let record_y = |v: &f64| {
        ys.borrow_mut().push(*v);
        String::new()
    };
    let mut mesh = chart.configure_mesh();
    if axes.x_ticks.is_some() {
        mesh.x_labels(12).x_label_formatter(&record_x);
    } else {
        mesh.disable_x_mesh().x_labels(0);
    }
    mesh.y_labels(10)
        .y_label_formatter(&record_y)
        .label_style((FONT, TICK_SIZE))
        .set_all_tick_mark_size(5)
        .max_light_lines(1)
        .light_line_style(RGBColor(242, 242, 242))
        .bold_line_style(RGBColor(215, 215, 215))
        .axis_style(BLACK.stroke_width(1))
        .draw()
        .map_err(draw_err)?;

    let (x_lo, x_hi) = axes.x_range;
    let (y_lo, y_hi) = axes.y_range;
    let (left, bottom) = chart.backend_coord(&(x_lo, y_lo));
    let (right, top) = chart.backend_coord(&(x_hi, y_hi));

    let mut ys = ys.into_inner();
    ys.sort_by(f64::total_cmp);
    ys.dedup();
    let style = text::Style::new(TICK_SIZE).anchor(text::Along::End, text::Across::Middle);
    for v in ys {
        let y = chart.backend_coord(&(x_lo, v)).1;
        text::draw(root, &(axes.y_ticks)(&v), style, (left - TICK_GAP, y))?;
    }
    if let Some(fmt) = axes.x_ticks {
        let mut xs = xs.into_inner();
        xs.sort_by(f64::total_cmp);
        xs.dedup();
        let style = text::Style::new(TICK_SIZE).anchor(text::Along::Middle, text::Across::Top);
        for v in xs {
            let x = chart.backend_coord(&(v, y_lo)).0;
            text::draw(root, &fmt(&v), style, (x, bottom + TICK_GAP))?;
        }
    }

    if !axes.y_desc.is_empty() {
        let style = text::Style::new(DESC_SIZE)
            .anchor(text::Along::Middle, text::Across::Top)
            .up();
        let desc = text::fit(axes.y_desc, DESC_SIZE, bottom - top)?;
        text::draw(
            root,
            &desc,
            style,
            (CHART_MARGIN_LEFT as i32, (top + bottom) / 2),
        )?;
    }
    if !axes.x_desc.is_empty() {
        let style = text::Style::new(DESC_SIZE).anchor(text::Along::Middle, text::Across::Top);
        let desc = text::fit(axes.x_desc, DESC_SIZE, right - left)?;
        let y = bottom + TICK_GAP + TICK_SIZE as i32 + 10;
        text::draw(root, &desc, style, ((left + right) / 2, y))?;
    }
    Ok(())
}

fn series_colour(i: usize) -> RGBColor {
    SERIES_COLOURS[i % SERIES_COLOURS.len()]
}

// ---------------------------------------------------------------------------
// Bar chart
// ---------------------------------------------------------------------------

/// How the category labels are written under the x axis.
struct CategoryLabels {
    texts: Vec<String>,
    rotated: bool,
    /// Only every `step`-th label is written.
    step: usize,
    /// Height of the label area under the axis, in pixels.
    area_height: u32,
}

fn layout_categories(categories: &[String], y_area: u32) -> Result<CategoryLabels, PlotError> {
    let plot_w = f64::from(WIDTH - CHART_MARGIN_LEFT - CHART_MARGIN_RIGHT - y_area);
    let slot = plot_w / categories.len() as f64;
    let mut max_w = 0;
    let mut texts = Vec::with_capacity(categories.len());
    for c in categories {
        let t = text::fit(c, TICK_SIZE, CATEGORY_LABEL_MAX_PX)?;
        max_w = max_w.max(text::width(&t, TICK_SIZE)?);
        texts.push(t);
    }
    let line_h = TICK_SIZE as i32;
    if f64::from(max_w + 10) <= slot {
        return Ok(CategoryLabels {
            texts,
            rotated: false,
            step: 1,
            area_height: (TICK_GAP + line_h + 8) as u32,
        });
    }
    // Rotated labels need about a line height (plus a gap) of axis each;
    // round the step up to 1, 2, 5, 10, 20, 50, … so the labels are regular.
    let needed = (f64::from(line_h + 4) / slot).ceil().max(1.0) as usize;
    let mut step = needed;
    'outer: for magnitude in [1, 10, 100, 1_000, 10_000, 100_000, 1_000_000] {
        for m in [1, 2, 5] {
            if m * magnitude >= needed {
                step = m * magnitude;
                break 'outer;
            }
        }
    }
    let mut shown_w = 0;
    for t in texts.iter().step_by(step) {
        shown_w = shown_w.max(text::width(t, TICK_SIZE)?);
    }
    Ok(CategoryLabels {
        texts,
        rotated: true,
        step,
        area_height: (TICK_GAP + shown_w + 6) as u32,
    })
}

fn render_bar_chart(
    tmp: &Path,
    title: &str,
    y_label: &str,
    categories: &[String],
    series: &[BarSeries<'_>],
    limits: &[Limit<'_>],
    (y_lo, y_hi): (f64, f64),
) -> Result<(), PlotError> {
    let root = BitMapBackend::new(tmp, (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;

    let entries = series
        .iter()
        .enumerate()
        .map(|(i, s)| LegendEntry {
            swatch: Swatch::Bar(series_colour(i)),
            label: s.label.to_owned(),
        })
        .chain(limit_entries(limits))
        .collect();
    let body = draw_header(&root, title, entries)?;
    let fmt = tick_formatter(y_lo, y_hi);
    let y_area = y_label_area(&fmt, (y_lo, y_hi))?;
    let labels = layout_categories(categories, y_area)?;

    let n = categories.len() as f64;
    let mut chart = ChartBuilder::on(&body)
        .margin_left(CHART_MARGIN_LEFT)
        .margin_right(CHART_MARGIN_RIGHT)
        .margin_top(CHART_MARGIN_TOP)
        .margin_bottom(CHART_MARGIN_BOTTOM)
        .x_label_area_size(labels.area_height)
        .y_label_area_size(y_area)
        .build_cartesian_2d(0.0..n, y_lo..y_hi)
        .map_err(draw_err)?;
    draw_axes(
        &root,
        &mut chart,
        &Axes {
            x_ticks: None,
            x_desc: "",
            y_ticks: &fmt,
            y_desc: y_label,
            x_range: (0.0, n),
            y_range: (y_lo, y_hi),
        },
    )?;

    // Bars: each group fills 80 % of its category slot.
    let bar_w = 0.8 / series.len() as f64;
    for (j, s) in series.iter().enumerate() {
        let style = series_colour(j).filled();
        chart
            .draw_series(s.values.iter().enumerate().map(|(i, &v)| {
                let x0 = i as f64 + 0.1 + j as f64 * bar_w;
                Rectangle::new([(x0, 0.0), (x0 + bar_w, v)], style)
            }))
            .map_err(draw_err)?;
    }
    if y_lo < 0.0 {
        chart
            .draw_series(PathLine::new([(0.0, 0.0), (n, 0.0)], BLACK.stroke_width(1)))
            .map_err(draw_err)?;
    }
    draw_limits(&mut chart, limits, (0.0, n))?;

    // Category labels and their ticks, in whole-image pixel coordinates.
    let axis_y = chart.backend_coord(&(0.0, y_lo)).1;
    let style = if labels.rotated {
        // Reading bottom to top, ending just under the tick.
        text::Style::new(TICK_SIZE)
            .anchor(text::Along::End, text::Across::Middle)
            .up()
    } else {
        text::Style::new(TICK_SIZE).anchor(text::Along::Middle, text::Across::Top)
    };
    for (i, label) in labels.texts.iter().enumerate().step_by(labels.step) {
        let x = chart.backend_coord(&(i as f64 + 0.5, y_lo)).0;
        root.draw(&PathElement::new(
            vec![(x, axis_y), (x, axis_y + 5)],
            BLACK.stroke_width(1),
        ))
        .map_err(draw_err)?;
        text::draw(&root, label, style, (x, axis_y + TICK_GAP))?;
    }

    drop(chart);
    root.present().map_err(draw_err)
}

// ---------------------------------------------------------------------------
// Line chart
// ---------------------------------------------------------------------------

#[allow(clippy::too_many_arguments)]
fn render_line_chart(
    tmp: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[LineSeries<'_>],
    limits: &[Limit<'_>],
    (x_lo, x_hi): (f64, f64),
    (y_lo, y_hi): (f64, f64),
) -> Result<(), PlotError> {
    let root = BitMapBackend::new(tmp, (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;

    let entries = series
        .iter()
        .enumerate()
        .map(|(i, s)| LegendEntry {
            swatch: Swatch::Line(series_colour(i), MARKERS[i % MARKERS.len()]),
            label: s.label.to_owned(),
        })
        .chain(limit_entries(limits))
        .collect();
    let body = draw_header(&root, title, entries)?;
    let x_fmt = tick_formatter(x_lo, x_hi);
    let y_fmt = tick_formatter(y_lo, y_hi);
    let y_area = y_label_area(&y_fmt, (y_lo, y_hi))?;
    let x_area = TICK_GAP as u32
        + TICK_SIZE as u32
        + if x_label.is_empty() {
            8
        } else {
            10 + DESC_SIZE as u32 + 6
        };

    let mut chart = ChartBuilder::on(&body)
        .margin_left(CHART_MARGIN_LEFT)
        .margin_right(CHART_MARGIN_RIGHT)
        .margin_top(CHART_MARGIN_TOP)
        .margin_bottom(CHART_MARGIN_BOTTOM)
        .x_label_area_size(x_area)
        .y_label_area_size(y_area)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
        .map_err(draw_err)?;
    draw_axes(
        &root,
        &mut chart,
        &Axes {
            x_ticks: Some(&x_fmt),
            x_desc: x_label,
            y_ticks: &y_fmt,
            y_desc: y_label,
            x_range: (x_lo, x_hi),
            y_range: (y_lo, y_hi),
        },
    )?;

    draw_limits(&mut chart, limits, (x_lo, x_hi))?;
    for (i, s) in series.iter().enumerate() {
        chart
            .draw_series(PathLine::new(
                s.points.iter().copied(),
                series_colour(i).stroke_width(2),
            ))
            .map_err(draw_err)?;
    }
    // Markers last, so lines of later series do not hide them.
    for (i, s) in series.iter().enumerate() {
        let size = if s.points.len() > 200 { 2 } else { 5 };
        for p in s.points {
            let px = chart.backend_coord(p);
            draw_marker(
                &root,
                px,
                MARKERS[i % MARKERS.len()],
                size,
                series_colour(i),
            )?;
        }
    }

    drop(chart);
    root.present().map_err(draw_err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_range_includes_zero_for_bars() {
        let (lo, hi) = padded_range(0.0, 10.0, true, HEADROOM);
        assert_eq!(lo, 0.0);
        assert!((hi - 10.8).abs() < 1e-9);
        let (lo, hi) = padded_range(-2.0, 8.0, true, HEADROOM);
        assert!(lo < -2.0 && hi > 8.0);
        let (lo, hi) = padded_range(-4.0, 0.0, true, HEADROOM);
        assert!(lo < -4.0 && hi == 0.0);
    }

    #[test]
    fn padded_range_degenerate() {
        assert_eq!(padded_range(0.0, 0.0, true, HEADROOM), (0.0, 1.0));
        let (lo, hi) = padded_range(5.0, 5.0, false, HEADROOM);
        assert!(lo < 5.0 && hi > 5.0);
        let (lo, hi) = padded_range(0.0, 0.0, false, HEADROOM);
        assert!(lo < 0.0 && hi > 0.0);
    }

    #[test]
    fn tick_formatter_decimals() {
        let f = tick_formatter(0.0, 1.0);
        assert_eq!(f(&0.3), "0.3");
        let f = tick_formatter(0.0, 0.01);
        assert_eq!(f(&0.005), "0.005");
        assert_eq!(f(&-0.00001), "0.000");
        let f = tick_formatter(0.0, 500.0);
        assert_eq!(f(&250.0), "250");
    }
}

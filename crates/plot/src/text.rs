//! Text layout and rasterisation with the embedded DejaVu Sans.
//!
//! plotters 0.3.7's `ab_glyph` text path drops every glyph's left side
//! bearing (so letters collide: "hole" reads as "hdle") and places the
//! baseline off its layout box, which makes small labels hard to read and
//! rotated labels drift off their ticks. Text is therefore laid out here with
//! `ab_glyph` directly (the same rasteriser plotters uses) and blended into
//! the image pixel by pixel; plotters draws only shapes.

use std::sync::OnceLock;

use ab_glyph::{Font, FontRef, Glyph, GlyphId, PxScale, ScaleFont, point};
use plotters::prelude::*;

use crate::{Area, PlotError, draw_err};

/// Where the anchor point lies along the text's reading direction.
#[derive(Clone, Copy)]
pub(crate) enum Along {
    /// At the start of the text.
    Start,
    /// At the middle of the text.
    Middle,
    /// At the end of the text.
    End,
}

/// Where the anchor point lies across the text's reading direction.
#[derive(Clone, Copy)]
pub(crate) enum Across {
    /// At the top of the line (the font's ascent).
    Top,
    /// Halfway up the capitals: the visual centre of most labels.
    Middle,
}

/// Reading direction.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Direction {
    /// Left to right.
    Horizontal,
    /// Bottom to top (rotated 90° counter-clockwise).
    Up,
}

/// How one piece of text is drawn.
#[derive(Clone, Copy)]
pub(crate) struct Style {
    pub size: f32,
    pub colour: RGBColor,
    pub along: Along,
    pub across: Across,
    pub direction: Direction,
}

impl Style {
    /// Black, horizontal, anchored at its top left corner.
    pub(crate) fn new(size: f64) -> Self {
        Self {
            size: size as f32,
            colour: BLACK,
            along: Along::Start,
            across: Across::Top,
            direction: Direction::Horizontal,
        }
    }

    /// The same style with another anchor.
    pub(crate) fn anchor(self, along: Along, across: Across) -> Self {
        Self {
            along,
            across,
            ..self
        }
    }

    /// The same style reading bottom to top.
    pub(crate) fn up(self) -> Self {
        Self {
            direction: Direction::Up,
            ..self
        }
    }
}

fn face() -> Result<&'static FontRef<'static>, PlotError> {
    static FACE: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FACE.get_or_init(|| FontRef::try_from_slice(dejavu::sans::regular()).ok())
        .as_ref()
        .ok_or_else(|| PlotError::Draw("the embedded DejaVu Sans font could not be parsed".into()))
}

/// Glyphs of `text` positioned on a baseline at `y = ascent`, starting at
/// `x = 0`, and the total advance width.
fn layout(font: &FontRef<'static>, text: &str, size: f32) -> (Vec<Glyph>, f32) {
    let scaled = font.as_scaled(PxScale::from(size));
    let ascent = scaled.ascent();
    let mut caret = 0.0_f32;
    let mut prev: Option<GlyphId> = None;
    let mut glyphs = Vec::with_capacity(text.len());
    for c in text.chars() {
        if c.is_control() {
            continue;
        }
        let id = scaled.glyph_id(c);
        if let Some(p) = prev {
            caret += scaled.kern(p, id);
        }
        glyphs.push(id.with_scale_and_position(size, point(caret, ascent)));
        caret += scaled.h_advance(id);
        prev = Some(id);
    }
    (glyphs, caret)
}

/// Advance width of `text` at `size`, in pixels (rounded up).
pub(crate) fn width(text: &str, size: f64) -> Result<i32, PlotError> {
    let (_, w) = layout(face()?, text, size as f32);
    Ok(w.ceil() as i32)
}

/// Draws `text` so that its anchor (see [`Style`]) lands on `at`, a pixel of
/// `area`.
pub(crate) fn draw(
    area: &Area<'_>,
    text: &str,
    style: Style,
    at: (i32, i32),
) -> Result<(), PlotError> {
    let font = face()?;
    let (glyphs, w) = layout(font, text, style.size);
    let scaled = font.as_scaled(PxScale::from(style.size));
    let ascent = scaled.ascent();
    // Capital height, for visually centring labels on ticks and swatches.
    let cap = font
        .outline_glyph(scaled.scaled_glyph('H'))
        .map_or(ascent * 0.75, |g| g.px_bounds().height());
    let ax = match style.along {
        Along::Start => 0.0,
        Along::Middle => w / 2.0,
        Along::End => w,
    };
    let ay = match style.across {
        Across::Top => 0.0,
        Across::Middle => ascent - cap / 2.0,
    };
    let (x0, y0) = (at.0 as f32, at.1 as f32);
    // Local text coordinates (lx along the text, ly downwards) to image ones.
    let to_image = |lx: f32, ly: f32| -> (i32, i32) {
        let (dx, dy) = (lx - ax, ly - ay);
        let (x, y) = match style.direction {
            Direction::Horizontal => (x0 + dx, y0 + dy),
            Direction::Up => (x0 + dy, y0 - dx),
        };
        (x.round() as i32, y.round() as i32)
    };
    let mut result = Ok(());
    for glyph in glyphs {
        let Some(outline) = font.outline_glyph(glyph) else {
            continue; // e.g. a space
        };
        let bounds = outline.px_bounds();
        outline.draw(|gx, gy, coverage| {
            if result.is_err() || coverage <= 0.0 {
                return;
            }
            let p = to_image(bounds.min.x + gx as f32, bounds.min.y + gy as f32);
            let colour = style.colour.mix(f64::from(coverage.min(1.0)));
            result = area.draw_pixel(p, &colour).map_err(draw_err);
        });
        if result.is_err() {
            break;
        }
    }
    result
}

/// Shortens `text` with a trailing "…" until it is at most `max_px` wide.
pub(crate) fn fit(text: &str, size: f64, max_px: i32) -> Result<String, PlotError> {
    if width(text, size)? <= max_px {
        return Ok(text.to_owned());
    }
    let mut chars: Vec<char> = text.chars().collect();
    while !chars.is_empty() {
        chars.pop();
        let candidate = chars.iter().collect::<String>().trim_end().to_owned() + "…";
        if width(&candidate, size)? <= max_px {
            return Ok(candidate);
        }
    }
    Ok("…".to_owned())
}

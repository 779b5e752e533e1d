//! The robot's document, sent by the controller every cycle:
//! `<Rob Type="KUKA">` with the Cartesian actual and setpoint poses (`RIst`,
//! `RSol`), the axis actual and setpoint values (`AIPos`, `ASPos`) and the
//! external axes' (`EIPos`, `ESPos`), the late-answer count (`Delay D`), the
//! configured extra elements, and the cycle's timestamp `IPOC`.
//!
//! Decoded into a caller's [`RobotDoc`] (reused every cycle, no allocation)
//! and encoded into a caller's buffer (the simulated controller needs the
//! encoder). What the controller sends is what the Ethernet object's SEND
//! list in its configuration names (`robot/kuka/TandemRsi.xml`); the built-in
//! `DEF_RIst`, `DEF_RSol`, `DEF_AIPos`, `DEF_ASPos`, `DEF_EIPos`, `DEF_ESPos`
//! and `DEF_Delay` are the elements here, any other SEND element is kept in
//! [`Extras`] by name with its attributes and text.

use geom::frame::Kuka;

use crate::error::RsiError;
use crate::extras::Extras;
use crate::label::Label;
use crate::out::Out;
use crate::scan::{self, Scanner, StartTag};

/// The attribute names of a Cartesian frame (mm and degrees).
pub const CARTESIAN: [&str; 6] = ["X", "Y", "Z", "A", "B", "C"];
/// The attribute names of the robot's six axes (degrees).
pub const AXES: [&str; 6] = ["A1", "A2", "A3", "A4", "A5", "A6"];
/// The attribute names of the external axes (mm for a linear unit, degrees
/// for a rotary one); `E1` is the rail.
pub const EXTERNAL: [&str; 6] = ["E1", "E2", "E3", "E4", "E5", "E6"];

/// The root element's name.
pub const ROOT: &str = "Rob";

/// The elements this codec reads from the robot's document, besides
/// [`Extras`], in the order the encoder writes them. The Ethernet
/// configuration's SEND list names each as `DEF_<name>`.
pub const ELEMENTS: [&str; 8] = [
    "RIst", "RSol", "AIPos", "ASPos", "EIPos", "ESPos", "Delay", "IPOC",
];

/// One cycle's robot document. Every element but `IPOC` is optional: the
/// controller sends what its configuration lists.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RobotDoc {
    /// `RIst`: the actual Cartesian pose of the TCP in the base (mm, deg).
    pub r_ist: Option<Kuka>,
    /// `RSol`: the setpoint Cartesian pose (mm, deg).
    pub r_sol: Option<Kuka>,
    /// `AIPos`: the actual axis values A1..A6 (deg).
    pub ai_pos: Option<[f64; 6]>,
    /// `ASPos`: the setpoint axis values A1..A6 (deg).
    pub as_pos: Option<[f64; 6]>,
    /// `EIPos`: the actual external axis values E1..E6.
    pub ei_pos: Option<[f64; 6]>,
    /// `ESPos`: the setpoint external axis values E1..E6.
    pub es_pos: Option<[f64; 6]>,
    /// `Delay D`: the answers the controller counted as late.
    pub delay: Option<u64>,
    /// `IPOC`: the cycle's timestamp, to be echoed in the answer.
    pub ipoc: u64,
    /// Any other element, by name with its attributes and text.
    pub extras: Extras,
}

/// A frame's six values as `X Y Z A B C`.
pub(crate) fn kuka_values(k: &Kuka) -> [f64; 6] {
    k.values()
}

/// `X Y Z A B C` as a frame.
pub(crate) fn kuka_from(v: [f64; 6]) -> Kuka {
    Kuka::from_values(v)
}

/// The six named attributes of `tag`, each required, no other allowed.
pub(crate) fn six(tag: &StartTag<'_>, names: &[&'static str; 6]) -> Result<[f64; 6], RsiError> {
    let mut values = [0.0; 6];
    let mut seen = [false; 6];
    for attr in tag.attrs() {
        let Some(i) = names
            .iter()
            .position(|n| scan::same(n.as_bytes(), attr.name))
        else {
            return Err(RsiError::UnknownAttribute {
                offset: attr.at,
                element: Label::lossy(tag.name),
                attribute: Label::lossy(attr.name),
            });
        };
        values[i] = scan::number(tag.name, &attr)?;
        seen[i] = true;
    }
    if let Some(i) = seen.iter().position(|s| !s) {
        return Err(RsiError::MissingAttribute {
            offset: tag.at,
            element: Label::lossy(tag.name),
            attribute: names[i],
        });
    }
    Ok(values)
}

/// Stores `value` in `slot` unless the element was given before.
pub(crate) fn once<T>(slot: &mut Option<T>, value: T, tag: &StartTag<'_>) -> Result<(), RsiError> {
    if slot.is_some() {
        return Err(RsiError::DuplicateElement {
            offset: tag.at,
            element: Label::lossy(tag.name),
        });
    }
    *slot = Some(value);
    Ok(())
}

/// The end of an element that holds attributes only: `/>`, or whitespace
/// up to its end tag.
pub(crate) fn no_text(s: &mut Scanner<'_>, tag: &StartTag<'_>) -> Result<(), RsiError> {
    if tag.empty {
        return Ok(());
    }
    let content = s.content(tag)?;
    if scan::is_blank(content.text) {
        Ok(())
    } else {
        Err(RsiError::BadValue {
            offset: content.at,
            element: Label::lossy(tag.name),
            attribute: Label::lossy(b"text"),
            text: Label::lossy(content.text),
            expected: "empty (the values are attributes)",
        })
    }
}

/// The unsigned integer text of an element such as `<IPOC>123</IPOC>`.
pub(crate) fn text_unsigned(s: &mut Scanner<'_>, tag: &StartTag<'_>) -> Result<u64, RsiError> {
    if tag.empty {
        return Err(RsiError::BadValue {
            offset: tag.at,
            element: Label::lossy(tag.name),
            attribute: Label::lossy(b"text"),
            text: Label::default(),
            expected: "an unsigned integer",
        });
    }
    let content = s.content(tag)?;
    scan::unsigned(tag.name, b"text", content.text, content.at)
}

/// The root's `Type` attribute (`TYPE` is read as well).
pub(crate) fn root_type<'a>(
    tag: &StartTag<'a>,
    root: &'static str,
) -> Result<scan::Attr<'a>, RsiError> {
    let mut found = None;
    for attr in tag.attrs() {
        if attr.name == b"Type" || attr.name == b"TYPE" {
            if found.is_some() {
                return Err(RsiError::DuplicateAttribute {
                    offset: attr.at,
                    element: Label::lossy(tag.name),
                    attribute: Label::lossy(attr.name),
                });
            }
            found = Some(attr);
        } else {
            return Err(RsiError::UnknownAttribute {
                offset: attr.at,
                element: Label::lossy(tag.name),
                attribute: Label::lossy(attr.name),
            });
        }
    }
    found.ok_or_else(|| RsiError::MissingAttribute {
        offset: tag.at,
        element: Label::lossy(root.as_bytes()),
        attribute: "Type",
    })
}

/// The root start tag, checked to be `root`.
pub(crate) fn open_root<'a>(
    s: &mut Scanner<'a>,
    root: &'static str,
) -> Result<StartTag<'a>, RsiError> {
    s.prolog()?;
    let tag = s.start_tag()?;
    if tag.name != root.as_bytes() {
        return Err(RsiError::WrongRoot {
            offset: tag.at,
            expected: root,
            found: Label::lossy(tag.name),
        });
    }
    Ok(tag)
}

impl RobotDoc {
    /// Empties the document (no element present, `IPOC` 0), keeping its storage.
    pub fn clear(&mut self) {
        self.r_ist = None;
        self.r_sol = None;
        self.ai_pos = None;
        self.as_pos = None;
        self.ei_pos = None;
        self.es_pos = None;
        self.delay = None;
        self.ipoc = 0;
        self.extras.clear();
    }

    /// Decodes one document into `self` (cleared first). On an error the
    /// contents are unspecified and must not be used.
    pub fn decode(&mut self, bytes: &[u8]) -> Result<(), RsiError> {
        self.clear();
        let mut s = Scanner::new(bytes);
        let root = open_root(&mut s, ROOT)?;
        let ty = root_type(&root, ROOT)?;
        if ty.value != b"KUKA" {
            return Err(RsiError::BadValue {
                offset: ty.value_at,
                element: Label::lossy(root.name),
                attribute: Label::lossy(ty.name),
                text: Label::lossy(ty.value),
                expected: "\"KUKA\"",
            });
        }
        let mut ipoc = None;
        if !root.empty {
            while !s.at_end_tag() {
                let tag = s.start_tag()?;
                match tag.name {
                    b"RIst" => once(&mut self.r_ist, kuka_from(six(&tag, &CARTESIAN)?), &tag)?,
                    b"RSol" => once(&mut self.r_sol, kuka_from(six(&tag, &CARTESIAN)?), &tag)?,
                    b"AIPos" => once(&mut self.ai_pos, six(&tag, &AXES)?, &tag)?,
                    b"ASPos" => once(&mut self.as_pos, six(&tag, &AXES)?, &tag)?,
                    b"EIPos" => once(&mut self.ei_pos, six(&tag, &EXTERNAL)?, &tag)?,
                    b"ESPos" => once(&mut self.es_pos, six(&tag, &EXTERNAL)?, &tag)?,
                    b"Delay" => once(&mut self.delay, delay(&tag)?, &tag)?,
                    b"IPOC" => {
                        let v = text_unsigned(&mut s, &tag)?;
                        once(&mut ipoc, v, &tag)?;
                        continue;
                    }
                    _ => {
                        self.extras.push_scanned(&mut s, &tag)?;
                        continue;
                    }
                }
                no_text(&mut s, &tag)?;
            }
            s.end_tag(root.name)?;
        }
        s.finish()?;
        self.ipoc = ipoc.ok_or(RsiError::MissingElement {
            parent: ROOT,
            element: "IPOC",
        })?;
        Ok(())
    }

    /// Encodes the document into `buf`; returns the length written.
    pub fn encode(&self, buf: &mut [u8]) -> Result<usize, RsiError> {
        let mut o = Out::new(buf);
        o.text("<Rob Type=\"KUKA\">");
        if let Some(k) = &self.r_ist {
            o.six("RIst", &CARTESIAN, &kuka_values(k))?;
        }
        if let Some(k) = &self.r_sol {
            o.six("RSol", &CARTESIAN, &kuka_values(k))?;
        }
        for (name, names, v) in [
            ("AIPos", &AXES, &self.ai_pos),
            ("ASPos", &AXES, &self.as_pos),
            ("EIPos", &EXTERNAL, &self.ei_pos),
            ("ESPos", &EXTERNAL, &self.es_pos),
        ] {
            if let Some(v) = v {
                o.six(name, names, v)?;
            }
        }
        if let Some(d) = self.delay {
            o.text("<Delay D=\"");
            o.unsigned(d);
            o.text("\"/>");
        }
        self.extras.write(&mut o);
        o.text("<IPOC>");
        o.unsigned(self.ipoc);
        o.text("</IPOC></Rob>");
        o.finish()
    }
}

fn delay(tag: &StartTag<'_>) -> Result<u64, RsiError> {
    let mut d = None;
    for attr in tag.attrs() {
        if attr.name != b"D" {
            return Err(RsiError::UnknownAttribute {
                offset: attr.at,
                element: Label::lossy(tag.name),
                attribute: Label::lossy(attr.name),
            });
        }
        d = Some(scan::unsigned(
            tag.name,
            attr.name,
            attr.value,
            attr.value_at,
        )?);
    }
    d.ok_or_else(|| RsiError::MissingAttribute {
        offset: tag.at,
        element: Label::lossy(tag.name),
        attribute: "D",
    })
}

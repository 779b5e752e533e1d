//! Holes and hole programs: the data every part of the cell passes around.
//!
//! Coordinates are in the panel (part) frame, mm, as a CAD hole list gives
//! them; the cell maps them into the world through the panel's nominal
//! placement and corrects them by referencing. `side` is the robot whose side
//! of the panel drills the hole (the master for that hole); the other robot
//! clamps from the opposite side (the slave).

use geom::{Point3, Vector3};
use nalgebra::Unit;
use serde::{Deserialize, Serialize};

/// A robot of the cell (robot 1 owns BASE1): the one robot identity type.
pub use cellid::RobotId;

/// One hole of a program.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hole {
    /// Unique id within the program.
    pub id: String,
    /// Position on the drilling side's skin surface, panel frame (mm).
    pub position: Point3,
    /// Unit surface normal pointing out of the drilling side, panel frame.
    pub normal: Unit<Vector3>,
    /// Hole diameter (mm).
    pub diameter_mm: f64,
    /// Fastener part number (from [`FASTENERS`]).
    pub fastener: String,
    /// Stack thickness (mm).
    pub stack_mm: f64,
    /// The robot whose side drills.
    pub side: RobotId,
    /// A datum hole, measured to reference the panel, not drilled.
    pub reference: bool,
}

/// A hole program.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Program {
    /// Where it came from (file name), for messages.
    pub source: String,
    /// The holes, in file order.
    pub holes: Vec<Hole>,
}

impl Program {
    /// The datum holes.
    pub fn reference_holes(&self) -> impl Iterator<Item = &Hole> {
        self.holes.iter().filter(|h| h.reference)
    }

    /// The holes to drill.
    pub fn production_holes(&self) -> impl Iterator<Item = &Hole> {
        self.holes.iter().filter(|h| !h.reference)
    }
}

/// A fastener the cell knows: part number, nominal hole diameter range (mm),
/// grip range (stack thickness, mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fastener {
    /// Part number.
    pub part: &'static str,
    /// Smallest hole diameter it fits (mm).
    pub hole_min_mm: f64,
    /// Largest hole diameter it fits (mm).
    pub hole_max_mm: f64,
    /// Smallest grip (mm).
    pub grip_min_mm: f64,
    /// Largest grip (mm).
    pub grip_max_mm: f64,
}

/// The fastener catalogue: solid rivets (NAS1097 / MS20470, 5/32 and 3/16 in)
/// and a lockbolt, with their hole and grip ranges.
pub const FASTENERS: &[Fastener] = &[
    Fastener {
        part: "NAS1097AD5",
        hole_min_mm: 4.0,
        hole_max_mm: 4.2,
        grip_min_mm: 1.0,
        grip_max_mm: 8.0,
    },
    Fastener {
        part: "NAS1097AD6",
        hole_min_mm: 4.8,
        hole_max_mm: 5.0,
        grip_min_mm: 1.5,
        grip_max_mm: 10.0,
    },
    Fastener {
        part: "MS20470AD5",
        hole_min_mm: 4.0,
        hole_max_mm: 4.2,
        grip_min_mm: 1.0,
        grip_max_mm: 8.0,
    },
    Fastener {
        part: "MS20470AD6",
        hole_min_mm: 4.8,
        hole_max_mm: 5.0,
        grip_min_mm: 1.5,
        grip_max_mm: 10.0,
    },
    Fastener {
        part: "HL10V6",
        hole_min_mm: 4.8,
        hole_max_mm: 4.9,
        grip_min_mm: 2.0,
        grip_max_mm: 12.0,
    },
];

/// The catalogue entry of a part number.
pub fn fastener(part: &str) -> Option<&'static Fastener> {
    FASTENERS.iter().find(|f| f.part == part)
}

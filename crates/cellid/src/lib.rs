//! The identity of the cell's two robots: [`RobotId`], one type for the
//! journal, the planner, the devices, the runner and the link; and a
//! robot's operating mode as its controller reports it ([`mode`]).
//!
//! Robot 1 and robot 2 are positions in the cell, not roles: either may be
//! the drilling master of a hole. The crate owns the identity and its
//! spellings (the number 1 or 2, the index 0 or 1 of a per-robot array, the
//! cell protocol's address code) and [`OperatingMode`]; it owns no other type, so every crate,
//! down to the ones with no other dependency of ours (`journal`, `devices`),
//! can use it without pulling anything in but serde.
//!
//! Its serde form is the number, 1 or 2, as the journal's `master` column,
//! the plan's JSON and the HMI have it; any other number is refused.
//!
//! ```
//! use cellid::RobotId;
//!
//! let r = RobotId::from_number(2).expect("robot 2");
//! assert_eq!(r.index(), 1);
//! assert_eq!(r.other(), RobotId::One);
//! assert_eq!(r.to_string(), "robot 2");
//! assert_eq!(serde_json::to_string(&r).unwrap(), "2");
//! assert!(serde_json::from_str::<RobotId>("3").is_err());
//! ```

pub mod mode;

pub use mode::OperatingMode;

use std::fmt;

use serde::de::{self, Deserializer, Unexpected, Visitor};
use serde::{Deserialize, Serialize, Serializer};

/// One of the cell's two robots.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RobotId {
    /// Robot 1.
    One,
    /// Robot 2.
    Two,
}

impl RobotId {
    /// Both robots, in order.
    pub const ALL: [RobotId; 2] = [RobotId::One, RobotId::Two];

    /// One-based number (1 or 2), as in signal names, the journal and the
    /// plan.
    pub const fn number(self) -> u8 {
        match self {
            RobotId::One => 1,
            RobotId::Two => 2,
        }
    }

    /// Zero-based index (0 or 1), for per-robot arrays.
    pub const fn index(self) -> usize {
        match self {
            RobotId::One => 0,
            RobotId::Two => 1,
        }
    }

    /// The robot with one-based `number`, if it is 1 or 2.
    pub const fn from_number(number: u8) -> Option<RobotId> {
        match number {
            1 => Some(RobotId::One),
            2 => Some(RobotId::Two),
            _ => None,
        }
    }

    /// The robot at zero-based `index`, if it is 0 or 1.
    pub const fn from_index(index: usize) -> Option<RobotId> {
        match index {
            0 => Some(RobotId::One),
            1 => Some(RobotId::Two),
            _ => None,
        }
    }

    /// The other robot.
    pub const fn other(self) -> RobotId {
        match self {
            RobotId::One => RobotId::Two,
            RobotId::Two => RobotId::One,
        }
    }

    /// The robot's address code in the cell protocol (`proto::msg::Address`):
    /// its number.
    pub const fn address(self) -> u16 {
        self.number() as u16
    }

    /// The robot with address code `address`, if it is one of the two
    /// robots' (1 or 2). Other codes exist on the wire (the server's, a
    /// broadcast's) and name no robot.
    pub const fn from_address(address: u16) -> Option<RobotId> {
        match address {
            1 => Some(RobotId::One),
            2 => Some(RobotId::Two),
            _ => None,
        }
    }
}

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "robot {}", self.number())
    }
}

impl Serialize for RobotId {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_u8(self.number())
    }
}

impl<'de> Deserialize<'de> for RobotId {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<RobotId, D::Error> {
        deserializer.deserialize_u64(NumberVisitor)
    }
}

/// Accepts the numbers 1 and 2, in whichever integer type the format gives.
struct NumberVisitor;

const EXPECTED: &str = "a robot number, 1 or 2";

impl Visitor<'_> for NumberVisitor {
    type Value = RobotId;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(EXPECTED)
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<RobotId, E> {
        u8::try_from(v)
            .ok()
            .and_then(RobotId::from_number)
            .ok_or_else(|| E::invalid_value(Unexpected::Unsigned(v), &EXPECTED))
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<RobotId, E> {
        u8::try_from(v)
            .ok()
            .and_then(RobotId::from_number)
            .ok_or_else(|| E::invalid_value(Unexpected::Signed(v), &EXPECTED))
    }
}

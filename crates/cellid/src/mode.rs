//! A robot's operating mode, one type from the robot's status report (the
//! KUKA controller's `$MODE_OP`: T1, T2, AUT, EXT) to the operator
//! interfaces (the OPC UA Robotics specification's `OperationalMode`
//! names).
//!
//! ```
//! use cellid::OperatingMode;
//!
//! let m = OperatingMode::from_kuka("T1").expect("a KUKA mode");
//! assert_eq!(m.opcua_name(), "MANUAL_REDUCED_SPEED");
//! assert!(!m.is_automatic());
//! assert!(OperatingMode::AutomaticExternal.is_automatic());
//! assert_eq!(serde_json::to_string(&m).unwrap(), "\"MANUAL_REDUCED_SPEED\"");
//! ```

use std::fmt;

use serde::{Deserialize, Serialize};

/// The operating mode of a robot controller, as OPC 40010-1 names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum OperatingMode {
    /// Manual at reduced speed (KUKA T1, 250 mm/s at most).
    ManualReducedSpeed,
    /// Manual at high speed (KUKA T2).
    ManualHighSpeed,
    /// Automatic, the program started at the controller (KUKA AUT).
    Automatic,
    /// Automatic, started by a host such as this cell (KUKA EXT).
    AutomaticExternal,
}

impl OperatingMode {
    /// Every mode.
    pub const ALL: [OperatingMode; 4] = [
        OperatingMode::ManualReducedSpeed,
        OperatingMode::ManualHighSpeed,
        OperatingMode::Automatic,
        OperatingMode::AutomaticExternal,
    ];

    /// The OPC UA Robotics name (`OperationalModeEnumeration`).
    pub fn opcua_name(self) -> &'static str {
        match self {
            OperatingMode::ManualReducedSpeed => "MANUAL_REDUCED_SPEED",
            OperatingMode::ManualHighSpeed => "MANUAL_HIGH_SPEED",
            OperatingMode::Automatic => "AUTOMATIC",
            OperatingMode::AutomaticExternal => "AUTOMATIC_EXTERNAL",
        }
    }

    /// The KUKA name, as the robot's status carries it (`T1`, `T2`, `AUT`,
    /// `EXT`).
    pub fn kuka_name(self) -> &'static str {
        match self {
            OperatingMode::ManualReducedSpeed => "T1",
            OperatingMode::ManualHighSpeed => "T2",
            OperatingMode::Automatic => "AUT",
            OperatingMode::AutomaticExternal => "EXT",
        }
    }

    /// The mode of a KUKA name; `None` for any other text.
    pub fn from_kuka(name: &str) -> Option<OperatingMode> {
        OperatingMode::ALL
            .into_iter()
            .find(|m| m.kuka_name() == name)
    }

    /// Whether the cell may run its program in this mode (AUTOMATIC or
    /// AUTOMATIC_EXTERNAL; manual modes are for an operator at the robot
    /// with an enabling switch).
    pub fn is_automatic(self) -> bool {
        matches!(
            self,
            OperatingMode::Automatic | OperatingMode::AutomaticExternal
        )
    }
}

impl fmt::Display for OperatingMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({})", self.opcua_name(), self.kuka_name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_mode_has_its_names_both_ways() {
        for m in OperatingMode::ALL {
            assert_eq!(OperatingMode::from_kuka(m.kuka_name()), Some(m));
            let json = serde_json::to_string(&m).unwrap_or_default();
            assert_eq!(json, format!("\"{}\"", m.opcua_name()));
        }
        assert_eq!(OperatingMode::from_kuka("INVALID"), None);
        assert_eq!(OperatingMode::from_kuka("t1"), None);
        assert_eq!(
            OperatingMode::ManualHighSpeed.to_string(),
            "MANUAL_HIGH_SPEED (T2)"
        );
    }
}

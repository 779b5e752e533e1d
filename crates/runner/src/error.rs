//! The runner's typed error: what stopped the hole cycle, with the fields an
//! operator and a log need (robot, device operation, journal, process step).

use cell::hole::RobotId;
use cell::layout::GeometryError;
use cell::process::ProcessError;
use devices::DeviceError;
use journal::JournalError;
use proto::msg::Address;

/// Why the hole cycle stopped.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunnerError {
    /// A robot reported an error for a command.
    #[error("robot {address}: {text}")]
    Robot {
        /// The robot's address code.
        address: Address,
        /// Its error text.
        text: String,
    },
    /// A robot's link was lost.
    #[error("robot {address} lost: {reason}")]
    RobotLost {
        /// The robot's address code.
        address: Address,
        /// Why the server declared it lost.
        reason: String,
    },
    /// Robots did not acknowledge a command in time.
    #[error("robots {missing:?} did not acknowledge the command")]
    NoAck {
        /// Their address codes.
        missing: Vec<Address>,
    },
    /// Robots did not report their moves done in time.
    #[error("robots did not finish their moves within {timeout_s} s")]
    MoveTimeout {
        /// The time allowed (s).
        timeout_s: u64,
    },
    /// A robot did not report a move done in time.
    #[error("robot {address}: move {move_id} not done within {timeout_s} s")]
    RobotTimeout {
        /// The robot's address code.
        address: Address,
        /// The move.
        move_id: u32,
        /// The time allowed (s).
        timeout_s: f64,
    },
    /// A coordinated move's master target is not a LIN.
    #[error("robot {address}: a coordinated move leads with a LIN")]
    NotLin {
        /// The master's address code.
        address: Address,
    },
    /// An RSI endpoint could not run.
    #[error("{operation}: {source}")]
    Rsi {
        /// What the cell was doing.
        operation: String,
        /// The endpoint's error.
        #[source]
        source: rsi::EndpointError,
    },
    /// The robot link itself failed (server gone, event stream closed).
    #[error("robot link: {0}")]
    Link(String),
    /// A device operation failed (fault, timeout, bus error).
    #[error("{operation}: {source}")]
    Device {
        /// What the cell was doing, e.g. `clamp` or `robot 1 lasers`.
        operation: String,
        /// The device layer's error.
        #[source]
        source: DeviceError,
    },
    /// The journal could not be written or read.
    #[error("journal: {0}")]
    Journal(#[from] JournalError),
    /// The process geometry refused (referencing, normal).
    #[error("{0}")]
    Process(#[from] ProcessError),
    /// The cell geometry is unusable (for example no calibration).
    #[error("{0}")]
    Geometry(#[from] GeometryError),
    /// A pose a robot cannot reach within its joint limits.
    #[error("{robot} cannot reach {what} from E1 = {e1_mm:.0} mm")]
    Unreachable {
        /// The robot.
        robot: RobotId,
        /// What it was to reach.
        what: String,
        /// The rail position tried (mm).
        e1_mm: f64,
    },
    /// The plan and the program disagree.
    #[error("hole {id} of the plan is not in the program")]
    NotInProgram {
        /// The hole's id.
        id: String,
    },
    /// The world around the controller failed (on the twin: a simulated
    /// sensor or robot mirror).
    #[error("{0}")]
    World(String),
}

impl RunnerError {
    /// The safety circuit's state when this error is a safety stop
    /// ([`DeviceError::SafetyStop`] during a device operation).
    pub fn safety_stop(&self) -> Option<devices::SafetyStatus> {
        match self {
            RunnerError::Device {
                source:
                    DeviceError::SafetyStop {
                        emergency_stop,
                        guard_open,
                    },
                ..
            } => Some(devices::SafetyStatus {
                emergency_stop: *emergency_stop,
                guard_open: *guard_open,
            }),
            _ => None,
        }
    }

    /// A device error during `operation`.
    pub fn device(operation: impl Into<String>) -> impl FnOnce(DeviceError) -> RunnerError {
        let operation = operation.into();
        move |source| RunnerError::Device { operation, source }
    }
}

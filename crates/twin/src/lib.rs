//! The digital twin as the hole cycle's world: [`TwinWorld`] implements
//! [`runner::World`] on a [`sim::twin::Twin`] and the simulated device bus.
//! Every move the controller commands is mirrored on the twin's robots (the
//! truth), the bus is fed what the moved robot's laser sensors and line
//! scanner now see (the controller reads them from the bus, as on a real
//! cell), holes are scored against the truth, and faults are injected before
//! chosen holes for the tests of the fault reactions.
//!
//! Used by `tandem demo` and by the runner's in-process tests.

pub mod trial;

use cell::hole::Hole;
use devices::{Devices, Robot};
use devices_sim::{Fault, Noise, SimBus};
use runner::{Move, RunnerError, Score, ToolScore, World};
use sim::twin::Twin;

/// A fault to inject before a hole.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Injection {
    /// A device fault on the simulated bus.
    Device(Fault),
    /// Robot 2's controller is lost (the twin calls the robot-lost hook).
    RobotLost,
}

/// The twin as the runner's world.
pub struct TwinWorld {
    /// The twin.
    pub twin: Twin,
    injections: Vec<(usize, Injection)>,
    robot_lost: Box<dyn FnMut() + Send>,
}

impl TwinWorld {
    /// The world of `twin`, with faults to inject before the given holes of
    /// a run (0-based) and what losing robot 2 means (for example killing
    /// its process).
    pub fn new(
        twin: Twin,
        injections: Vec<(usize, Injection)>,
        robot_lost: Box<dyn FnMut() + Send>,
    ) -> TwinWorld {
        TwinWorld {
            twin,
            injections,
            robot_lost,
        }
    }

    /// Feeds robot `k`'s sensors into the bus, exactly as the twin's sensor
    /// models read them (their noise is the twin's): lasers that miss the
    /// panel or are out of range read invalid, a scanner with no datum hole
    /// in its field finds none, as real sensors would.
    fn feed(&mut self, k: usize, devices: &mut Devices<SimBus>) -> Result<(), RunnerError> {
        let robot = if k == 0 { Robot::One } else { Robot::Two };
        let lasers = self.twin.laser_distances(k).ok().map(|d| d.map(Some));
        let centre = self.twin.scanner_in_view(k).map(|(x, y)| [x, y]);
        let bus = devices.backend_mut();
        let feed = |e| RunnerError::World(format!("robot {} sensors: {e}", k + 1));
        bus.set_laser_distances(robot, lasers.unwrap_or([None; 4]), Noise::Off)
            .map_err(feed)?;
        bus.set_scanner_reading(robot, centre, Noise::Off)
            .map_err(feed)
    }
}

impl World<SimBus> for TwinWorld {
    fn moved(&mut self, m: &Move, devices: &mut Devices<SimBus>) -> Result<f64, RunnerError> {
        let linear = m.motion == proto::msg::MotionType::Lin;
        let t = self
            .twin
            .move_robot(m.k, &m.flange_in_world, m.e1_mm, linear, Some(m.config))
            .map_err(|e| RunnerError::World(format!("robot {} twin: {e}", m.k + 1)))?;
        self.feed(m.k, devices)?;
        Ok(t)
    }

    fn before_hole(&mut self, n: usize, devices: &mut Devices<SimBus>) {
        let due: Vec<Injection> = self
            .injections
            .iter()
            .filter(|(at, _)| *at == n)
            .map(|(_, what)| *what)
            .collect();
        for what in due {
            match what {
                Injection::Device(f) => devices.backend_mut().inject(f),
                Injection::RobotLost => (self.robot_lost)(),
            }
        }
    }

    fn score(&mut self, master: usize, hole: &Hole) -> Result<Option<Score>, RunnerError> {
        let s = self
            .twin
            .score_pair(master, hole)
            .map_err(|e| RunnerError::World(format!("twin truth: {e}")))?;
        let tool = |t: sim::twin::HoleScore| ToolScore {
            position_mm: t.position_mm,
            normal_deg: t.normal_deg,
        };
        Ok(Some(Score {
            master: tool(s.master),
            slave: tool(s.slave),
            coaxiality_mm: s.coaxiality_mm,
            coaxiality_deg: s.coaxiality_deg,
        }))
    }
}

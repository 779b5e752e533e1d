//! The digital twin as the hole cycle's world: [`TwinWorld`] implements
//! [`runner::World`] on a [`sim::twin::Twin`] and the simulated device bus.
//! Every move the controller commands is mirrored on the twin's robots (the
//! truth), the bus is fed what the moved robot's laser sensors and line
//! scanner now see (the controller reads them from the bus, as on a real
//! cell), holes are scored against the truth, and faults are injected before
//! chosen holes for the tests of the fault reactions.
//!
//! The twin knows what the cell does to it through the same bus: the force
//! each pressure foot pushes with is read from the simulated bus after
//! every move and before every score and loads the twin's robot and skin
//! ([`sim::twin::Twin::set_tool_load`]); the twin's clock is the cell's
//! modelled time (each set of moves and each process step, through
//! [`World::elapsed`]). Each mirrored move's absolute error (where the
//! nominal model believes the flange is against where it truly is) is kept
//! in an [`AccuracyLog`].
//!
//! Used by `tandem demo` and by the runner's in-process tests.

pub mod trial;

use std::sync::{Arc, Mutex};

use cell::hole::Hole;
use devices::{Devices, RobotId};
use devices_sim::{Fault, Noise, SimBus};
use nalgebra::{Isometry3, Point3};
use runner::{Move, RunnerError, Score, ToolScore, Tracker, World};
use sim::guidance::HoleTrackers;
use sim::twin::Twin;

/// A fault to inject before a hole.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Injection {
    /// A device fault on the simulated bus.
    Device(Fault),
    /// Robot 2's controller is lost (the twin calls the robot-lost hook).
    RobotLost,
}

/// The absolute error of every commanded move, per robot: the distance
/// (mm) between the flange where the nominal model and straight rail put it
/// and the true flange (without repeatability noise). A handle: clones share
/// the log, so it can be read after the world has gone into the runner.
#[derive(Debug, Clone, Default)]
pub struct AccuracyLog(Arc<Mutex<[Vec<f64>; 2]>>);

/// The mean and largest of a robot's absolute errors (mm) over its moves.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ErrorStats {
    /// Mean (mm); 0 without moves.
    pub mean: f64,
    /// Largest (mm); 0 without moves.
    pub max: f64,
    /// Moves counted.
    pub count: usize,
}

impl AccuracyLog {
    fn push(&self, k: usize, error_mm: f64) {
        if let Ok(mut log) = self.0.lock()
            && let Some(v) = log.get_mut(k)
        {
            v.push(error_mm);
        }
    }

    /// Robot 1's and robot 2's statistics.
    pub fn summary(&self) -> [ErrorStats; 2] {
        let Ok(log) = self.0.lock() else {
            return [ErrorStats::default(); 2];
        };
        let stats = |v: &Vec<f64>| {
            if v.is_empty() {
                return ErrorStats::default();
            }
            ErrorStats {
                mean: v.iter().sum::<f64>() / v.len() as f64,
                max: v.iter().copied().fold(0.0, f64::max),
                count: v.len(),
            }
        };
        [stats(&log[0]), stats(&log[1])]
    }
}

/// The twin as the runner's world.
pub struct TwinWorld {
    /// The twin.
    pub twin: Twin,
    injections: Vec<(usize, Injection)>,
    robot_lost: Box<dyn FnMut() + Send>,
    accuracy: AccuracyLog,
    /// The hole trackers, when the cell is tracker-guided.
    trackers: Option<HoleTrackers>,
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
            accuracy: AccuracyLog::default(),
            trackers: None,
        }
    }

    /// The world with a laser tracker on each side of the panel
    /// ([`sim::guidance`]) for a tracker-guided cycle.
    pub fn with_trackers(mut self) -> TwinWorld {
        self.trackers = Some(HoleTrackers::new(&self.twin));
        self
    }

    /// The log of the mirrored moves' absolute errors (a shared handle).
    pub fn accuracy(&self) -> AccuracyLog {
        self.accuracy.clone()
    }

    /// Loads the twin with the force each pressure foot pushes with now,
    /// as the simulated bus has it.
    fn load_feet(&mut self, devices: &Devices<SimBus>) {
        for robot in RobotId::ALL {
            let force = devices.backend().foot_force_n(robot);
            self.twin.set_tool_load(robot.index(), force);
        }
    }

    /// Feeds `robot`'s sensors into the bus, exactly as the twin's sensor
    /// models read them (their noise is the twin's): lasers that miss the
    /// panel or are out of range read invalid, a scanner with no datum hole
    /// in its field finds none, as real sensors would.
    fn feed(&mut self, robot: RobotId, devices: &mut Devices<SimBus>) -> Result<(), RunnerError> {
        let k = robot.index();
        let lasers = self.twin.laser_distances(k).ok().map(|d| d.map(Some));
        let centre = self.twin.scanner_in_view(k).map(|(x, y)| [x, y]);
        let bus = devices.backend_mut();
        let feed = |e| RunnerError::World(format!("{robot} sensors: {e}"));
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
            .move_robot(
                m.robot.index(),
                &m.flange_in_world,
                m.e1_mm,
                linear,
                Some(m.config),
            )
            .map_err(|e| RunnerError::World(format!("{} twin: {e}", m.robot)))?;
        self.load_feet(devices);
        let robot = &self.twin.robots[m.robot.index()];
        let error = robot.nominal_flange_in_world().translation.vector
            - robot.flange_in_world_exact().translation.vector;
        self.accuracy.push(m.robot.index(), error.norm());
        self.feed(m.robot, devices)?;
        Ok(t)
    }

    fn tracker(&mut self) -> Option<&mut dyn Tracker> {
        if self.trackers.is_some() {
            Some(self)
        } else {
            None
        }
    }

    fn elapsed(&mut self, modelled_s: f64) {
        self.twin.advance_clock(modelled_s);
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

    fn score(
        &mut self,
        master: RobotId,
        hole: &Hole,
        devices: &mut Devices<SimBus>,
    ) -> Result<Option<Score>, RunnerError> {
        self.load_feet(devices);
        let s = self
            .twin
            .score_pair(master.index(), hole)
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

impl Tracker for TwinWorld {
    fn datum_holes(
        &mut self,
        side: RobotId,
        ids: &[String],
    ) -> Result<Vec<(String, Point3<f64>)>, RunnerError> {
        let trackers = self
            .trackers
            .as_mut()
            .ok_or_else(|| RunnerError::World("the twin has no trackers".into()))?;
        ids.iter()
            .map(|id| {
                trackers
                    .datum_hole(&self.twin, side.index(), id)
                    .map(|p| (id.clone(), p))
                    .map_err(|e| RunnerError::World(format!("tracker {}: {e}", side.number())))
            })
            .collect()
    }

    fn tool(&mut self, k: RobotId) -> Result<Isometry3<f64>, RunnerError> {
        let trackers = self
            .trackers
            .as_mut()
            .ok_or_else(|| RunnerError::World("the twin has no trackers".into()))?;
        Ok(trackers.tool(&self.twin, k.index()))
    }
}

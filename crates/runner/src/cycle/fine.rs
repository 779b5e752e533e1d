//! Fine corrections at a hole: the small moves the cell makes once a robot
//! stands at the hole (the normal correction, the tracker's correction).
//! A robot with an RSI port ([`Runner::with_rsi`]) makes them over RSI (the
//! protocol's `Correct`, served by a [`coord::FineCorrection`]); one
//! without, or whose correction is beyond the RSI context's limits, or
//! whose correction over RSI fails (an RSI call failing, the controller
//! ending it, the target not shown), makes the same move as an EKI LIN.
//! After [`GIVE_UP_AFTER`] failures in a row over RSI (its RSI network down,
//! its RSI object misconfigured) a robot's fine corrections are EKI moves
//! for the rest of the run: each failure costs the controller's late limit.
//! Every fine correction is counted by how it was made ([`FineCounts`]),
//! with the reasons of the fallbacks.
//!
//! The twin mirrors a correction made over RSI to the pose the robot's last
//! document reported (`RSol`, the controller's corrected set-point), as it
//! mirrors an EKI move to the pose the link carried.

use std::time::Duration;

use coord::{CorrectionConfig, FineCorrection, RsiPort};
use devices::Backend;
use geom::frame::Kuka;
use proto::msg::{Command, FollowCommand, MotionType, RsiFailure, Section};

use super::{Move, Runner};
use crate::{RunnerError, World};

/// How long a correction over RSI may take from its acknowledgement to its
/// Done: its ramp (at most 0.4 s within the context's limits), 0.4 s to
/// settle and the endpoint's stop, with room for a loaded cell PC.
const CORRECT_TIMEOUT: Duration = Duration::from_secs(5);

/// The most fallback reasons an outcome keeps.
const MAX_REASONS: usize = 20;

/// Failures over RSI in a row after which a robot's fine corrections are
/// EKI moves for the rest of the run.
pub const GIVE_UP_AFTER: u32 = 3;

/// How one robot's fine corrections were made.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FineCounts {
    /// Made over RSI.
    pub rsi: u64,
    /// Made as EKI moves because the robot has no RSI port.
    pub eki: u64,
    /// Made as EKI moves because they were beyond the RSI context's limits
    /// or changed the rail position.
    pub beyond_rsi: u64,
    /// Tried over RSI and then made as EKI moves.
    pub fallback: u64,
    /// Made as EKI moves because RSI failed [`GIVE_UP_AFTER`] times in a
    /// row before.
    pub given_up: u64,
    /// The corrections over RSI: RSI cycles answered, in all.
    pub rsi_cycles: u64,
    /// Those cycles' time on the controller, in all (s).
    pub rsi_controller_s: f64,
    /// The longest correction over RSI, from the command to its Done (ms).
    pub rsi_max_ms: f64,
    /// The corrections over RSI, command to Done, in all (ms).
    pub rsi_total_ms: f64,
    /// The same corrections as the world models them as LIN moves, in
    /// all (s; the twin's motion model, 0 on a real cell).
    pub lin_modelled_s: f64,
}

impl FineCounts {
    /// Every fine correction counted.
    pub fn total(&self) -> u64 {
        self.rsi + self.eki + self.beyond_rsi + self.fallback + self.given_up
    }
}

/// Both robots' fine corrections (robot 1 first) and why some fell back.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FineReport {
    /// Per robot.
    pub counts: [FineCounts; 2],
    /// The first fallbacks' reasons, each naming the robot.
    pub fallbacks: Vec<String>,
    /// Each robot's failures over RSI in a row, up to now.
    failures_in_a_row: [u32; 2],
}

/// What a correction over RSI came to.
enum Tried {
    /// Reached: the pose the robot reported (in its base), the cycles.
    Reached { pose: Kuka, cycles: u64 },
    /// Not made over RSI, why.
    Failed(String),
}

impl<B: Backend, W: World<B>> Runner<'_, B, W> {
    /// The runner making robot `k`'s fine corrections over RSI through
    /// `ports[k]` where it has one (see the module documentation).
    pub fn with_rsi(mut self, ports: [Option<RsiPort>; 2]) -> Self {
        self.rsi = ports;
        self
    }

    /// How the fine corrections of this run were made so far.
    pub fn fine_report(&self) -> &FineReport {
        &self.fine
    }

    /// A fine correction: `mv` from where its robot was last commanded
    /// (see the module documentation). Returns the modelled duration.
    pub(super) async fn fine_move(&mut self, mv: Move) -> Result<f64, RunnerError> {
        let k = mv.robot;
        let Some(port) = self.rsi[k.index()].clone() else {
            self.fine.counts[k.index()].eki += 1;
            return self.move_robots(&[mv]).await;
        };
        if self.fine.failures_in_a_row[k.index()] >= GIVE_UP_AFTER {
            self.fine.counts[k.index()].given_up += 1;
            return self.move_robots(&[mv]).await;
        }
        let base = self.geometry.world_from_base(k.index(), mv.e1_mm);
        // The target as the link would carry it.
        let target = Kuka::from_isometry(&(base.inverse() * mv.flange_in_world));
        let config = CorrectionConfig::new(target.to_isometry(), port.cycle());
        let within = self.commanded[k.index()].is_some_and(|c| {
            let offset = (base.inverse() * c.flange_in_world).inverse() * config.target_in_base;
            c.e1_mm == mv.e1_mm
                && offset.translation.vector.amax() <= config.limit_mm
                && offset.rotation.angle().to_degrees() <= config.limit_deg
        });
        if !within {
            self.fine.counts[k.index()].beyond_rsi += 1;
            return self.move_robots(&[mv]).await;
        }
        let cycle_s = port.cycle().duration().as_secs_f64();
        let started = std::time::Instant::now();
        match self.correct_over_rsi(&port, &mv, config).await? {
            Tried::Reached { pose, cycles } => {
                let ms = started.elapsed().as_secs_f64() * 1000.0;
                let c = &mut self.fine.counts[k.index()];
                c.rsi += 1;
                self.fine.failures_in_a_row[k.index()] = 0;
                c.rsi_cycles += cycles;
                c.rsi_controller_s += cycles as f64 * cycle_s;
                c.rsi_total_ms += ms;
                c.rsi_max_ms = c.rsi_max_ms.max(ms);
                let exact = Move {
                    flange_in_world: base * pose.to_isometry(),
                    motion: MotionType::Lin,
                    ..mv
                };
                let as_lin = self.world.moved(&exact, &mut self.devices)?;
                self.fine.counts[k.index()].lin_modelled_s += as_lin;
                self.commanded[k.index()] = Some(exact);
                // The time the controller took: its cycles.
                let modelled = cycles as f64 * cycle_s;
                self.hub.publish(|s| {
                    if let Some(r) = s.robots.get_mut(k.index()) {
                        r.moving = false;
                        r.e1_mm = exact.e1_mm;
                        r.joints_deg = exact.joints_deg;
                    }
                });
                self.modelled_s += modelled;
                self.world.elapsed(modelled);
                Ok(modelled)
            }
            Tried::Failed(why) => {
                self.fine.counts[k.index()].fallback += 1;
                let failures = &mut self.fine.failures_in_a_row[k.index()];
                *failures += 1;
                let given_up = *failures == GIVE_UP_AFTER;
                if self.fine.fallbacks.len() < MAX_REASONS {
                    self.fine.fallbacks.push(format!("{k}: {why}"));
                }
                if given_up {
                    self.fine.fallbacks.push(format!(
                        "{k}: {GIVE_UP_AFTER} failures over RSI in a row: EKI moves for the rest of the run"
                    ));
                }
                self.move_robots(&[mv]).await
            }
        }
    }

    /// Serves `config` on `port` while robot `mv.robot` is told to
    /// `Correct`, and waits for its Done.
    async fn correct_over_rsi(
        &mut self,
        port: &RsiPort,
        mv: &Move,
        config: CorrectionConfig,
    ) -> Result<Tried, RunnerError> {
        let k = mv.robot;
        let live = match port.start(FineCorrection::new(config)) {
            Ok(l) => l,
            Err(e) => return Ok(Tried::Failed(format!("the RSI endpoint: {e}"))),
        };
        self.next_move += 1;
        let id = self.next_move;
        let address = k.address();
        self.hub.publish(|s| {
            if let Some(r) = s.robots.get_mut(k.index()) {
                r.moving = true;
            }
        });
        let section = Section {
            address,
            command: Command::Correct(FollowCommand {
                move_id: id,
                start_at_us: 0,
            }),
        };
        let acks = self.send(vec![section]).await?;
        self.hub.publish(|s| s.push_responses(acks));
        let refused = self
            .wait_done(vec![(address, id)], CORRECT_TIMEOUT, |code| {
                RsiFailure::from_code(code).is_some()
            })
            .await?
            .map(|(code, text)| format!("robot error {code}: {text}"));
        let finished = tokio::task::spawn_blocking(move || live.finish())
            .await
            .map_err(|e| RunnerError::World(format!("the RSI endpoint's thread: {e}")))?;
        let (outcome, _report) = match finished {
            Ok(f) => f,
            Err(e) => return Ok(Tried::Failed(format!("the RSI endpoint: {e}"))),
        };
        if let Some(why) = refused {
            return Ok(Tried::Failed(why));
        }
        match (outcome.result, outcome.pose_in_base) {
            (Ok(()), Some(pose)) => Ok(Tried::Reached {
                pose,
                cycles: outcome.cycles,
            }),
            (Err(why), _) => Ok(Tried::Failed(why.to_string())),
            (Ok(()), None) => Ok(Tried::Failed("no pose reported".into())),
        }
    }
}

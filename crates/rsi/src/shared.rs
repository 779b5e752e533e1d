//! `LatestPose`: the newest pose of one robot, published by one thread each
//! cycle and read by others without a lock or an allocation (a sequence
//! lock over atomics). Meant for driving one robot from the other: the
//! master's endpoint publishes its `RIst` (with its axes and when the
//! document arrived), the slave's corrector reads it.

use std::sync::atomic::{AtomicU64, Ordering, fence};

use geom::frame::Kuka;

/// One published sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// The pose (`RIst`).
    pub pose: Kuka,
    /// The axes (`AIPos`), when the document had them.
    pub axes: Option<[f64; 6]>,
    /// The document's `IPOC`.
    pub ipoc: u64,
    /// When the document arrived, on the publisher's clock (s; NaN when not
    /// given).
    pub arrival_s: f64,
}

/// Values kept: six of the pose, six axes, the arrival.
const VALUES: usize = 13;

/// The newest published sample.
#[derive(Debug, Default)]
pub struct LatestPose {
    seq: AtomicU64,
    values: [AtomicU64; VALUES],
    ipoc: AtomicU64,
}

impl LatestPose {
    /// Nothing published yet.
    pub fn new() -> Self {
        LatestPose::default()
    }

    /// Publishes `pose` of the cycle `ipoc`. One thread publishes.
    pub fn publish(&self, pose: &Kuka, ipoc: u64) {
        self.publish_sample(&Sample {
            pose: *pose,
            axes: None,
            ipoc,
            arrival_s: f64::NAN,
        });
    }

    /// Publishes a whole sample. One thread publishes.
    pub fn publish_sample(&self, sample: &Sample) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        fence(Ordering::Release);
        let axes = sample.axes.unwrap_or([f64::NAN; 6]);
        let values = sample
            .pose
            .values()
            .into_iter()
            .chain(axes)
            .chain([sample.arrival_s]);
        for (slot, v) in self.values.iter().zip(values) {
            slot.store(v.to_bits(), Ordering::Relaxed);
        }
        self.ipoc.store(sample.ipoc, Ordering::Relaxed);
        self.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// The newest pose and its `IPOC`, or `None` before the first publish.
    pub fn read(&self) -> Option<(Kuka, u64)> {
        self.read_sample().map(|s| (s.pose, s.ipoc))
    }

    /// The newest sample, or `None` before the first publish.
    pub fn read_sample(&self) -> Option<Sample> {
        loop {
            let s1 = self.seq.load(Ordering::Acquire);
            if s1 == 0 {
                return None;
            }
            if s1 % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let mut v = [0.0; VALUES];
            for (x, slot) in v.iter_mut().zip(&self.values) {
                *x = f64::from_bits(slot.load(Ordering::Relaxed));
            }
            let ipoc = self.ipoc.load(Ordering::Relaxed);
            fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == s1 {
                let mut pose = [0.0; 6];
                pose.copy_from_slice(&v[..6]);
                let mut axes = [0.0; 6];
                axes.copy_from_slice(&v[6..12]);
                return Some(Sample {
                    pose: Kuka::from_values(pose),
                    axes: (!axes.iter().any(|a| a.is_nan())).then_some(axes),
                    ipoc,
                    arrival_s: v[12],
                });
            }
        }
    }
}

//! The time base of timestamps and `start_at`: microseconds of the system
//! clock since the Unix epoch, shifted by a per-process offset (a simulated
//! robot can be given one to exercise the clock synchronisation).

use std::sync::atomic::{AtomicI64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

static OFFSET_US: AtomicI64 = AtomicI64::new(0);

/// Shifts this process's clock by `offset_us` (for simulated robots).
pub fn set_offset_us(offset_us: i64) {
    OFFSET_US.store(offset_us, Ordering::Relaxed);
}

/// Now, in microseconds (system clock plus this process's offset).
pub fn now_us() -> u64 {
    let base = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as i64)
        .unwrap_or(0);
    (base + OFFSET_US.load(Ordering::Relaxed)).max(0) as u64
}

/// One NTP-style clock sample: server send `t0`, robot receive `t1`, robot
/// send `t2`, server receive `t3`. Returns `(offset_us, round_trip_us)` with
/// `robot_clock = server_clock + offset`.
pub fn offset_sample(t0: u64, t1: u64, t2: u64, t3: u64) -> (i64, i64) {
    let (t0, t1, t2, t3) = (t0 as i64, t1 as i64, t2 as i64, t3 as i64);
    let offset = ((t1 - t0) + (t2 - t3)) / 2;
    let rtt = (t3 - t0) - (t2 - t1);
    (offset, rtt)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_of_a_symmetric_link() {
        // Robot clock 5000 us ahead, 100 us each way, 20 us in the robot.
        let (o, rtt) = offset_sample(1_000, 1_000 + 100 + 5_000, 1_000 + 120 + 5_000, 1_220);
        assert_eq!(o, 5_000);
        assert_eq!(rtt, 200);
    }
}

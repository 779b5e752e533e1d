//! [`ClockMap`]: where a controller's clock stands on the cell PC's.
//!
//! A controller stamps each RSI document with `IPOC`, its interpolation
//! clock in ms; the PC notes when each document arrives. The arrival is the
//! controller's tick plus the network's and the PC's delays, never less than
//! their least. So the least `arrival - IPOC` over recent documents is the
//! clocks' offset plus that least delay (a minimum filter: jitter only ever
//! adds). The minimum is kept over two windows of documents, so the map
//! follows the slow drift of two quartz clocks (tens of ppm) and forgets a
//! step of the offset within two windows.

/// The map of one controller's clock onto the PC's.
#[derive(Debug, Clone, PartialEq)]
pub struct ClockMap {
    window: u32,
    in_window: u32,
    current: f64,
    previous: f64,
    one_way_s: f64,
}

impl ClockMap {
    /// A map that takes the minimum over windows of `window` documents (at
    /// least 1) and assumes the least one-way delay from the controller's
    /// tick to the document's arrival is `one_way_s`.
    pub fn new(window: u32, one_way_s: f64) -> Self {
        ClockMap {
            window: window.max(1),
            in_window: 0,
            current: f64::INFINITY,
            previous: f64::INFINITY,
            one_way_s,
        }
    }

    /// Takes a document stamped `ipoc_ms` that arrived at `arrival_s`.
    pub fn observe(&mut self, ipoc_ms: u64, arrival_s: f64) {
        let offset = arrival_s - ms_to_s(ipoc_ms);
        if !offset.is_finite() {
            return;
        }
        if self.in_window == self.window {
            self.previous = self.current;
            self.current = f64::INFINITY;
            self.in_window = 0;
        }
        self.current = self.current.min(offset);
        self.in_window += 1;
    }

    /// The least `arrival - IPOC` seen recently (s), `None` before a document.
    pub fn offset_s(&self) -> Option<f64> {
        let m = self.current.min(self.previous);
        m.is_finite().then_some(m)
    }

    /// When the controller's tick `ipoc_ms` is (or was) on the PC's clock.
    pub fn local_s(&self, ipoc_ms: u64) -> Option<f64> {
        self.offset_s()
            .map(|o| ms_to_s(ipoc_ms) + o - self.one_way_s)
    }

    /// The controller's clock (s) at the PC's time `local_s`.
    pub fn controller_s(&self, local_s: f64) -> Option<f64> {
        self.offset_s().map(|o| local_s - o + self.one_way_s)
    }
}

/// `IPOC` ms as seconds.
pub fn ms_to_s(ms: u64) -> f64 {
    ms as f64 / 1000.0
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn nothing_is_known_before_a_document() {
        let c = ClockMap::new(10, 0.0);
        assert_eq!(c.offset_s(), None);
        assert_eq!(c.local_s(4), None);
        assert_eq!(c.controller_s(1.0), None);
    }

    proptest! {
        /// Whatever the jitter, the map is off by no more than the least
        /// delay seen in the window less the one assumed.
        #[test]
        fn the_least_delay_is_found(
            offset in -1.0e3..1.0e3f64,
            jitter in proptest::collection::vec(0.0..2.0e-3f64, 20..200),
        ) {
            let base = 1.0e-4;
            let mut c = ClockMap::new(500, base);
            for (k, j) in jitter.iter().enumerate() {
                let ipoc = 1_000 + 4 * k as u64;
                c.observe(ipoc, ms_to_s(ipoc) + offset + base + j);
            }
            let least = jitter.iter().copied().fold(f64::INFINITY, f64::min);
            let tick = c.local_s(2_000).unwrap();
            let truth = 2.0 + offset;
            prop_assert!((tick - truth - least).abs() < 1e-9);
            prop_assert!((c.controller_s(truth).unwrap() - 2.0 + least).abs() < 1e-9);
        }
    }

    #[test]
    fn a_step_of_the_offset_is_forgotten_within_two_windows() {
        let mut c = ClockMap::new(5, 0.0);
        for k in 0..5u64 {
            c.observe(k * 4, ms_to_s(k * 4) + 0.010);
        }
        // The clocks step 2 ms apart (the controller's clock was set).
        for k in 5..15u64 {
            c.observe(k * 4, ms_to_s(k * 4) + 0.012);
        }
        assert!((c.offset_s().unwrap() - 0.012).abs() < 1e-12);
    }

    #[test]
    fn non_finite_arrivals_are_ignored() {
        let mut c = ClockMap::new(5, 0.0);
        c.observe(4, f64::NAN);
        assert_eq!(c.offset_s(), None);
    }
}

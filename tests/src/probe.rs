//! What the machine gives a 1 kHz loop: the yardstick of the tests that assert the daemon's
//! control rate through the real binaries.
//!
//! CI's 2-core virtual machine is at times short of CPU for a second or more (the host's other
//! guests, the kernel's reclaim): a normal-priority 1 kHz loop then loses ticks whatever it
//! does, and an absolute bound (say 900 ticks/s) fails a daemon that did nothing wrong. A
//! [`TickProbe`] runs the daemon control thread's schedule (absolute 1 ms deadlines, restarted
//! from now after an overrun, normal priority) in the test process over the same window, so a
//! test can ask whether the daemon kept the rate *the machine allowed*, which is what separates
//! a control thread held up by the daemon's own work (the vision step, a refused connection)
//! from a starved machine.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use vservo_proto::now_us;

/// A running probe; [`TickProbe::finish`] stops it and gives its ticks.
pub struct TickProbe {
    quit: Arc<AtomicBool>,
    thread: JoinHandle<Vec<u64>>,
}

/// The ticks of a finished probe (`vservo_proto::now_us` times, the telemetry's time base).
#[derive(Debug, Clone)]
pub struct ProbeTicks {
    ticks_us: Vec<u64>,
}

impl TickProbe {
    /// Starts a 1 kHz loop on its own thread. Its tick times are kept in a buffer reserved for
    /// an hour up front (no allocation while it runs; untouched pages take no memory).
    #[must_use]
    pub fn start() -> Self {
        let quit = Arc::new(AtomicBool::new(false));
        let stop = Arc::clone(&quit);
        let thread = std::thread::Builder::new()
            .name("tick-probe".into())
            .spawn(move || {
                let period = Duration::from_millis(1);
                let mut ticks = Vec::with_capacity(3_600_000);
                let mut next = Instant::now();
                while !stop.load(Ordering::Acquire) && ticks.len() < ticks.capacity() {
                    ticks.push(now_us());
                    next += period;
                    let now = Instant::now();
                    if next > now {
                        std::thread::sleep(next - now);
                    } else {
                        next = now;
                    }
                }
                ticks
            })
            .expect("spawn the tick probe");
        Self { quit, thread }
    }

    /// Stops the loop and gives its ticks.
    ///
    /// # Panics
    /// If the probe's thread panicked.
    #[must_use]
    pub fn finish(self) -> ProbeTicks {
        self.quit.store(true, Ordering::Release);
        ProbeTicks {
            ticks_us: self.thread.join().expect("the tick probe panicked"),
        }
    }
}

impl ProbeTicks {
    /// Ticks per second in `[from_us, to_us)`.
    #[must_use]
    pub fn rate(&self, from_us: u64, to_us: u64) -> f64 {
        let n = self
            .ticks_us
            .iter()
            .filter(|t| (from_us..to_us).contains(t))
            .count();
        n as f64 / (to_us.saturating_sub(from_us).max(1) as f64 * 1e-6)
    }

    /// The longest gap between consecutive ticks in `[from_us, to_us)`, µs.
    #[must_use]
    pub fn max_gap_us(&self, from_us: u64, to_us: u64) -> u64 {
        let inside: Vec<u64> = self
            .ticks_us
            .iter()
            .copied()
            .filter(|t| (from_us..to_us).contains(t))
            .collect();
        inside.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0)
    }

    /// The least control rate a 1 kHz loop that is not held up by its own work must reach in
    /// `[from_us, to_us)`: 900 ticks/s, or 95 % of what the probe reached when the machine gave
    /// it less. A control thread that waited on a 0.2 s vision step, or on a connection, would
    /// lose far more than the 5 %.
    ///
    /// # Panics
    /// If the probe itself reached under 600 ticks/s: the machine was too starved in that
    /// window for a rate to say anything about the daemon.
    #[must_use]
    pub fn rate_floor(&self, from_us: u64, to_us: u64) -> f64 {
        let probe = self.rate(from_us, to_us);
        assert!(
            probe >= 600.0,
            "the machine gave a 1 kHz loop only {probe:.0} ticks/s (longest gap {} µs) in this \
             window: too starved to judge the daemon's control rate",
            self.max_gap_us(from_us, to_us)
        );
        900.0_f64.min(0.95 * probe)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_probe_ticks_at_about_1_khz_and_reports_its_window() {
        let probe = TickProbe::start();
        std::thread::sleep(Duration::from_millis(100));
        let from = now_us();
        std::thread::sleep(Duration::from_millis(500));
        let to = now_us();
        let ticks = probe.finish();
        let rate = ticks.rate(from, to);
        assert!((300.0..=1100.0).contains(&rate), "{rate:.0} ticks/s");
        assert!(ticks.rate(to + 1_000_000, to + 2_000_000) == 0.0);
        assert!(
            ticks.max_gap_us(from, to) >= 900,
            "ticks closer than the period"
        );
        let floor = 900.0_f64.min(0.95 * rate);
        if rate >= 600.0 {
            assert!((ticks.rate_floor(from, to) - floor).abs() < 1e-9);
        }
    }
}

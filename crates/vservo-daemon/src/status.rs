//! What the daemon tells about itself: one [`Snapshot`] per control tick, published by the
//! control thread through a single-slot lock-free handoff ([`SnapshotBoard`]), and the
//! [`Summary`] of a whole run.
//!
//! Every field of a snapshot comes from the same tick ([`Snapshot::tick`]): `vservo ctl status`,
//! the readiness check and the service layer read whole snapshots, never fields one by one.

use std::sync::{Mutex, PoisonError};

use crate::control::{LostReason, State};
use crate::handoff::Mailbox;
use crate::stats::{Buckets, Percentiles};

/// Camera frame counters as of one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameCounts {
    /// Frames handed to the vision thread.
    pub received: u64,
    /// Frames registered.
    pub processed: u64,
    /// Frames replaced before the vision thread got to them: the vision step was slower than
    /// the camera (see `vision.extra-delay-s` to provoke it).
    pub skipped: u64,
    /// Frames that could not be registered.
    pub vision_errors: u64,
    /// Frames whose reference frame was not prepared in advance (its key was set on the
    /// latency path, costing about one registration).
    pub late_key_sets: u64,
    /// Frames measured from a warm start (`vision.warm-start`: rotation and scale from the
    /// previous frame's tracking error, Algorithm 1's Steps 1-3 skipped).
    pub warm_starts: u64,
}

/// The robot link as of one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStatus {
    /// Whether the link is up (handshake done, connection alive).
    pub up: bool,
    /// Whether a first connection attempt has finished (connected, or failed and retrying).
    pub tried: bool,
    /// Successful handshakes so far.
    pub connects: u64,
    /// Last heartbeat round trip, µs (0 before the first).
    pub rtt_us: u64,
}

/// The run's latency figures so far, as of one tick (the exit summary's, live). Each is
/// recorded when the first command computed from a frame is handed to the link, in 1 µs bins
/// up to 0.5 s (capture) and 50 ms (arrival); a percentile beyond reads as the maximum. Only
/// frames taken while running count: a frame taken before a start (or while stopped, lost or
/// down) waits for the operator, not for the daemon.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Latency {
    /// The frame's capture (the camera's timestamp, on the daemon's clock) to that command.
    pub capture_to_command: Percentiles,
    /// The frame's arrival at the daemon to that command.
    pub arrival_to_command: Percentiles,
}

/// The run's latency histograms so far in Prometheus' buckets, as of one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Histograms {
    /// Lateness of the control thread's wake-ups against their schedule (one per slot; not
    /// the measurements' ticks between slots).
    pub tick_lateness: Buckets,
    /// A frame's capture to the first command computed from it (one per frame).
    pub capture_to_command: Buckets,
}

/// Entries into `Lost` so far, by reason: index [`LostReason::code`] (0 unused).
pub type LostCounts = [u64; LostReason::CODES as usize + 1];

/// The daemon's state after one control tick: everything `vservo ctl status` reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Snapshot {
    /// The tick that produced this snapshot (1 for the first; 0 before the first tick).
    pub tick: u64,
    /// The state machine's state.
    pub state: State,
    /// The robot link.
    pub link: LinkStatus,
    /// Whether a measurement has been used yet (`error`, `xi_c`, `peak`, `relay` are zeros
    /// before).
    pub measured: bool,
    /// e = ξ_c − ξ_ref of the newest measurement (ξx px, ξy px, 1/κ, θ rad).
    pub error: [f64; 4],
    /// The newest measured ξ_c.
    pub xi_c: [f64; 4],
    /// Its POC peak (0..1).
    pub peak: f64,
    /// Its registration confidence (0..1, `vservo_vision::Registration::confidence`).
    pub confidence: f64,
    /// The reference frame it was registered against (0 = the key frame).
    pub relay: usize,
    /// Reference time, s (paused while not moving; 0 before the first start).
    pub t_ref_s: f64,
    /// `Z0` in use, m.
    pub z0_m: f64,
    /// `Θ0` in use, rad.
    pub theta0_rad: f64,
    /// The camera's estimated tilt off the plane normal, degrees (NaN before the first
    /// estimate; `vservo_vision::Registration::mount_tilt_deg`, the median of the recent
    /// confident frames).
    pub tilt_deg: f64,
    /// `vision.max-tilt-deg`: above it the 4-DOF model's assumption is off.
    pub max_tilt_deg: f64,
    /// Why tracking was last lost (until the next start).
    pub lost: Option<LostReason>,
    /// Whether a start would be accepted now (link up, fresh measurement with a good peak,
    /// not stopped for good).
    pub can_start: bool,
    /// Whether the state is the final `Stopped` (the run is over; no start resumes).
    pub stopped_for_good: bool,
    /// Camera frame counters.
    pub frames: FrameCounts,
    /// The newest operator request ([`crate::Controller`]) the control thread has applied
    /// (requests are numbered from 1).
    pub requests_applied: u64,
    /// Capture and arrival to command so far.
    pub latency: Latency,
    /// Tick lateness and capture to command so far, bucketed.
    pub histograms: Histograms,
    /// Commands and stops handed to the link so far.
    pub commands_sent: u64,
    /// Entries into `Lost` so far, by reason.
    pub lost_events: LostCounts,
}

/// The newest [`Snapshot`], written by the control thread, read by anyone.
///
/// The control thread's side is the lock-free single-slot [`Mailbox`] the frames use
/// ([`SnapshotBoard::publish`]: never blocks, never allocates). Readers take the newest
/// snapshot from the slot into a cache shared among readers only, so several readers see the
/// same newest value and the control thread never waits for one.
#[derive(Debug, Default)]
pub struct SnapshotBoard {
    slot: Mailbox<Snapshot>,
    latest: Mutex<Snapshot>,
}

impl SnapshotBoard {
    /// Publishes the tick's snapshot (control thread). Lock-free, allocation-free.
    pub fn publish(&self, snapshot: Snapshot) {
        self.slot.publish(snapshot);
    }

    /// The newest snapshot (the default, tick 0, before the first tick).
    #[must_use]
    pub fn latest(&self) -> Snapshot {
        let mut latest = self.latest.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(s) = self.slot.take() {
            *latest = s;
        }
        *latest
    }
}

/// What a run did, returned by [`crate::DaemonHandle::wait`].
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Control ticks run.
    pub ticks: u64,
    /// Telemetry rows written (0 without telemetry).
    pub telemetry_rows: u64,
    /// Telemetry rows dropped because the queue was full.
    pub telemetry_dropped: u64,
    /// Camera frames handed to the vision thread.
    pub frames_received: u64,
    /// Frames registered.
    pub frames_processed: u64,
    /// Frames replaced before the vision thread got to them.
    pub frames_skipped: u64,
    /// Frames that could not be registered.
    pub vision_errors: u64,
    /// Frames whose reference frame was not prepared in advance (its key was set on the
    /// latency path, costing about one registration).
    pub late_key_sets: u64,
    /// Frames measured from a warm start (`vision.warm-start`: rotation and scale from the
    /// previous frame's tracking error, Algorithm 1's Steps 1-3 skipped).
    pub warm_starts: u64,
    /// Commands and stops handed to the link.
    pub commands: u64,
    /// Successful link handshakes.
    pub connects: u64,
    /// Lateness of the control thread's wake-ups against their schedule (tick jitter).
    pub tick_lateness: Percentiles,
    /// Publish (vision) to use (control) of measurements: the control thread's wake-up (a
    /// measurement gets its tick at once, not at the next slot).
    pub handoff: Percentiles,
    /// Frame capture to the first command computed from it.
    pub capture_to_command: Percentiles,
    /// Frame arrival to the first command computed from it.
    pub arrival_to_command: Percentiles,
    /// The state at the end.
    pub final_state: State,
    /// `Z0` in use at the end, m.
    pub z0_m: f64,
    /// `Θ0` in use at the end, rad.
    pub theta0_rad: f64,
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;

    #[test]
    #[allow(clippy::float_cmp, reason = "the fields are exact copies of one value")]
    fn readers_see_the_newest_whole_snapshot_and_never_an_older_one() {
        let board = Arc::new(SnapshotBoard::default());
        assert_eq!(board.latest().tick, 0);
        let writer = {
            let board = board.clone();
            std::thread::spawn(move || {
                for tick in 1..=50_000u64 {
                    let t = tick as f64;
                    board.publish(Snapshot {
                        tick,
                        error: [t; 4],
                        xi_c: [t; 4],
                        peak: t,
                        t_ref_s: t,
                        requests_applied: tick,
                        ..Snapshot::default()
                    });
                }
            })
        };
        let mut last = 0;
        while last < 50_000 {
            let s = board.latest();
            assert!(s.tick >= last, "went back from {last} to {}", s.tick);
            let t = s.tick as f64;
            assert!(s.error == [t; 4] && s.xi_c == [t; 4] && s.peak == t && s.t_ref_s == t);
            assert_eq!(s.requests_applied, s.tick);
            last = s.tick;
        }
        writer.join().unwrap();
    }
}

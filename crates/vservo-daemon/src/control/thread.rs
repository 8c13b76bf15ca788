//! The control thread: one [`ControlCore::tick`] per `control.period-s` on an absolute
//! schedule, and one more as soon as the vision thread publishes a measurement between two
//! slots (so that a frame's command does not wait up to a period for the next slot), fed by
//! the vision thread's newest measurement, the link's newest robot state and the operator's
//! requests; its commands go to the link, its row to the telemetry, its [`Snapshot`] to the
//! [`SnapshotBoard`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::Receiver;
use tracing::warn;
use vservo_proto::Stop;

use super::{Command, ControlCore, LostReason, Measurement, State, TickInput, TickOutput};
use crate::camera::FrameSink;
use crate::clock::now_us;
use crate::controller::{Numbered, Request};
use crate::error::DaemonError;
use crate::handoff::Mailbox;
use crate::link::{LinkShared, Outgoing, velocity_command};
use crate::stats::{Histogram, Percentiles};
use crate::status::{
    FrameCounts, Histograms, Latency, LinkStatus, LostCounts, Snapshot, SnapshotBoard,
};
use crate::telemetry::TelemetrySink;
use crate::threads;
use crate::vision::VisionShared;

/// A hook called at the end of every control tick with the tick's output, on the control
/// thread (e.g. to feed a service watchdog). It must not block or allocate.
pub type TickHook = Box<dyn FnMut(&TickOutput) + Send>;

/// What the control thread reads and writes besides its core.
pub(crate) struct Wiring {
    pub(crate) requests: Receiver<Numbered>,
    pub(crate) board: Arc<SnapshotBoard>,
    pub(crate) vision: Arc<VisionShared>,
    pub(crate) frames: Arc<FrameSink>,
    pub(crate) link: Arc<LinkShared>,
    pub(crate) telemetry: Option<Arc<TelemetrySink>>,
    pub(crate) quit: Arc<AtomicBool>,
    pub(crate) hook: Option<TickHook>,
}

/// The control thread's figures at the end of a run.
#[derive(Debug, Clone)]
pub(crate) struct ControlReport {
    pub(crate) ticks: u64,
    pub(crate) tick_lateness: Percentiles,
    pub(crate) handoff: Percentiles,
    pub(crate) capture_to_command: Percentiles,
    pub(crate) arrival_to_command: Percentiles,
    pub(crate) final_state: State,
    pub(crate) z0_m: f64,
    pub(crate) theta0_rad: f64,
}

/// Starts the control thread at SCHED_FIFO `priority` (0: normal).
///
/// # Errors
/// [`DaemonError::Thread`].
pub(crate) fn spawn(
    mut core: ControlCore,
    mut wiring: Wiring,
    (priority, period, ttl_ms): (u8, Duration, u32),
) -> Result<JoinHandle<ControlReport>, DaemonError> {
    threads::spawn("control", move || {
        threads::set_priority("control", priority);
        run(&mut core, &mut wiring, period, ttl_ms)
    })
}

/// Link state as one tick sees it.
#[derive(Debug, Default)]
struct LinkWatch {
    /// Whether the link has ever been up: before that, LinkDown is "waiting", not a loss.
    seen: bool,
    last_connects: u64,
    prev_up: bool,
    /// The connection the TTL rule refused (logged once per connection).
    refused: u64,
}

impl LinkWatch {
    /// Whether the link is up for this tick. A drop and reconnect between two ticks must
    /// still look like a link loss (a new start is needed after one): a new connection since
    /// the last tick counts as down.
    ///
    /// A robot whose command watchdog is shorter than the command TTL (`ttl_ms`) is never
    /// "up": a command would outlive the robot's own guard (rule ttl-within-robot-watchdog).
    fn up(&mut self, link: &LinkShared, ttl_ms: u32) -> bool {
        let connects = link.connects.load(Ordering::Acquire);
        let reconnected = self.prev_up && connects != self.last_connects;
        self.last_connects = connects;
        let mut up = link.up.load(Ordering::Acquire) && !reconnected;
        let watchdog = link.robot_watchdog_ms.load(Ordering::Acquire);
        if up && watchdog > 0 && ttl_ms > watchdog {
            up = false;
            if self.refused != connects {
                self.refused = connects;
                ttl_refused(ttl_ms, watchdog);
            }
        }
        self.prev_up = up;
        self.seen |= up;
        up
    }
}

fn run(core: &mut ControlCore, w: &mut Wiring, period: Duration, ttl_ms: u32) -> ControlReport {
    let mut lateness = Histogram::new();
    let mut handoff = Histogram::new();
    // A camera's own latency (exposure, readout, transfer; sim-robot's rendering) comes on
    // top of the daemon's: up to half a second in 1 µs bins (2 MB).
    let mut capture_to_command = Histogram::with_span_us(500_000);
    let mut to_command = Histogram::new();
    let mut latency = Latency::default();
    let mut lost_events: LostCounts = [0; LostReason::CODES as usize + 1];
    let mut late = false;
    let mut faults_seen = w.link.faults.load(Ordering::Acquire);
    // (capture, arrival) of the newest measurement not yet followed by a command.
    let mut pending: Option<(u64, u64)> = None;
    let mut prev_state = core.state();
    let mut watch = LinkWatch::default();
    let mut stop_requested = false;
    let mut requests_applied = 0u64;
    let mut next = Instant::now();
    // Whether this tick is a measurement's, between two slots of the schedule.
    let mut early = false;
    if !w.vision.measurements.set_consumer(std::thread::current()) {
        warn!("another thread waits for the measurements: commands wait for the tick's slot");
    }
    loop {
        let mut start = false;
        while let Ok(r) = w.requests.try_recv() {
            match r.request {
                Request::Start => start = true,
                Request::Halt => core.halt(),
                Request::Stop => stop_requested = true,
            }
            requests_applied = r.id;
        }
        let now = now_us();
        let measurement = w.vision.measurements.take();
        if let Some(m) = &measurement {
            handoff.record(now.saturating_sub(m.published_us));
            pending = Some((m.capture_us, m.arrival_us));
        }
        let link_up = watch.up(&w.link, ttl_ms);
        let faults = w.link.faults.load(Ordering::Acquire);
        let robot_fault = faults != faults_seen;
        faults_seen = faults;
        let input = TickInput {
            now_us: now,
            link_up,
            start,
            stop: stop_requested,
            measurement,
            robot_state: w.link.states.take(),
            robot_fault,
            late,
            extra: early,
        };
        core.set_controller_cycle_us(w.link.controller_cycle_us.load(Ordering::Relaxed));
        let out = core.tick(&input);
        if out.state != State::Running {
            // No command follows a frame taken while the robot may not move: the first one
            // of a start is computed from it after the operator's wait, which is not the
            // daemon's latency (it read as one frame of ~100 ms in every run's maximum).
            pending = None;
        }
        let seq = out.seq;
        match out.command {
            Command::Velocity(v) => {
                w.link
                    .send(Outgoing::Command(velocity_command(seq, now, &v, ttl_ms)));
                // A held command re-sent was not computed from the frame waiting here.
                if let Some((capture, arrival)) = pending.take_if(|_| !out.held) {
                    let sent = now_us();
                    capture_to_command.record(sent.saturating_sub(capture));
                    to_command.record(sent.saturating_sub(arrival));
                    // Once per frame; a quantile reads about a hundred bins.
                    latency = Latency {
                        capture_to_command: capture_to_command.percentiles(),
                        arrival_to_command: to_command.percentiles(),
                    };
                }
            }
            Command::Stop => {
                w.link.send(Outgoing::Stop(Stop { seq, time_us: now }));
            }
            Command::None => {}
        }
        if out.state != prev_state {
            log_transition(prev_state, core, link_up, watch.seen);
            if out.state == State::Lost {
                let code = core.lost_reason().map_or(0, |r| r.code());
                if let Some(n) = lost_events.get_mut(usize::from(code)) {
                    *n += 1;
                }
            }
            prev_state = out.state;
        }
        if core.t0_us() != 0 {
            w.vision.t0_us.store(core.t0_us(), Ordering::Release);
        }
        let mut snap = snapshot(core, w, &out, now, link_up, requests_applied);
        snap.latency = latency;
        snap.histograms = Histograms {
            tick_lateness: lateness.buckets(),
            capture_to_command: capture_to_command.buckets(),
        };
        snap.lost_events = lost_events;
        w.board.publish(snap);
        if let Some(t) = &w.telemetry {
            t.push(out.row);
        }
        if let Some(h) = w.hook.as_mut() {
            h(&out);
        }
        if core.finished() || (core.is_final() && !link_up) || w.quit.load(Ordering::Acquire) {
            break;
        }
        // Absolute schedule; after an overrun, start again from now rather than bursting. A
        // measurement published before the next slot gets its tick at once (the vision thread
        // unparks this one): a frame's command never waits for the slot. That extra tick
        // leaves the schedule, the lateness figures and the late-tick count alone
        // (`TickInput::extra`).
        if !early {
            next += period;
        }
        let now_i = Instant::now();
        early = false;
        let late_by = if next <= now_i {
            let by = now_i - next;
            next = now_i;
            Some(by)
        } else if park_until(next, &w.vision.measurements) {
            early = true;
            None
        } else {
            Some(next.elapsed())
        };
        if let Some(by) = late_by {
            lateness.record(by.as_micros() as u64);
            // The next tick starts more than a whole period after its slot: the loop overran.
            late = by > period;
        }
    }
    ControlReport {
        ticks: core.ticks(),
        tick_lateness: lateness.percentiles(),
        handoff: handoff.percentiles(),
        capture_to_command: capture_to_command.percentiles(),
        arrival_to_command: to_command.percentiles(),
        final_state: core.state(),
        z0_m: core.z0_m(),
        theta0_rad: core.theta0_rad(),
    }
}

/// Parks the thread until `deadline` or until `measurements` holds one (its publisher unparks
/// this thread); true for a measurement before the deadline (once it has passed, the slot's
/// tick takes the measurement). Allocates nothing.
fn park_until(deadline: Instant, measurements: &Mailbox<Measurement>) -> bool {
    loop {
        let now = Instant::now();
        if now >= deadline {
            return false;
        }
        if measurements.is_full() {
            return true;
        }
        std::thread::park_timeout(deadline - now);
    }
}

/// The tick's snapshot: every field from this tick.
fn snapshot(
    core: &ControlCore,
    w: &Wiring,
    out: &TickOutput,
    now: u64,
    link_up: bool,
    requests_applied: u64,
) -> Snapshot {
    let r = &out.row;
    Snapshot {
        tick: core.ticks(),
        state: out.state,
        link: LinkStatus {
            up: link_up,
            tried: w.link.tried.load(Ordering::Acquire),
            connects: w.link.connects.load(Ordering::Relaxed),
            rtt_us: w.link.rtt_us.load(Ordering::Relaxed),
        },
        measured: r.capture_us != 0,
        error: r.error,
        xi_c: r.xi_c,
        peak: r.peak,
        confidence: core.confidence(),
        relay: r.relay,
        t_ref_s: r.t_ref_s,
        z0_m: r.z0_m,
        theta0_rad: r.theta0_rad,
        tilt_deg: w.vision.tilt_deg(),
        max_tilt_deg: w.vision.max_tilt_deg,
        lost: core.lost_reason(),
        can_start: core.can_start(now, link_up),
        stopped_for_good: core.is_final(),
        frames: FrameCounts {
            received: w.frames.published(),
            processed: w.vision.processed.load(Ordering::Relaxed),
            skipped: w.frames.skipped(),
            vision_errors: w.vision.errors.load(Ordering::Relaxed),
            late_key_sets: w.vision.late_key_sets.load(Ordering::Relaxed),
            warm_starts: w.vision.warm_starts.load(Ordering::Relaxed),
        },
        requests_applied,
        latency: Latency::default(),
        histograms: Histograms::default(),
        commands_sent: w.link.sent.load(Ordering::Relaxed),
        lost_events: [0; LostReason::CODES as usize + 1],
    }
}

#[cold]
fn ttl_refused(ttl_ms: u32, watchdog_ms: u32) {
    tracing::error!(
        "rule ttl-within-robot-watchdog: control.command-ttl-ms = {ttl_ms} ms exceeds the \
         robot's command watchdog ({watchdog_ms} ms); the link stays unusable (no motion)"
    );
}

/// Logs a state change, every one a warning (an operator filtering the journal at warning sees
/// every change; the safety stops `Lost` and `LinkDown` with their reason).
#[cold]
fn log_transition(from: State, core: &ControlCore, link_up: bool, link_seen: bool) {
    let (from, to) = (from.as_str(), core.state());
    match to {
        State::Lost => match core.lost_reason() {
            Some(r) => warn!(
                reason = LostReason::code_name(r.code()),
                "state {from} -> Lost: {r}; zero velocity until a new start"
            ),
            None => warn!("state {from} -> Lost; zero velocity until a new start"),
        },
        State::LinkDown if !link_seen => {
            warn!("state {from} -> LinkDown: waiting for the robot link");
        }
        State::LinkDown => warn!(
            z0_m = core.z0_m(),
            theta0_rad = core.theta0_rad(),
            "state {from} -> LinkDown: robot link lost; no commands until it is back and a new \
             start; pose history, depth anchor and estimators reset to the prior"
        ),
        State::Stopped if core.is_final() => warn!("state {from} -> Stopped (final)"),
        State::Stopped => warn!("state {from} -> Stopped (halted; a start resumes)"),
        State::Idle if from == "LinkDown" && link_up => {
            warn!("state {from} -> Idle: link back; waiting for a start");
        }
        _ => warn!("state {from} -> {}", to.as_str()),
    }
}

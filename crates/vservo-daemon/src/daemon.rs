//! Starting, running and stopping the daemon's threads in-process.

use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tracing::{info, warn};
use vservo_proto::{Stop, now_us};
use vservo_reference::Reference;

use crate::camera::{self, FrameSink, Replay, v4l2};
use crate::config::{CameraSource, Config};
use crate::control::{Command, ControlCore, LostReason, Measurement, State, TickInput, TickOutput};
use crate::error::DaemonError;
use crate::handoff::Mailbox;
use crate::link::{self, LinkShared, Outgoing, velocity_command};
use crate::stats::{Histogram, Percentiles};
use crate::telemetry::{TelemetrySink, TelemetryWriter};
use crate::vision::{ReferenceFrames, VisionStep};

/// A hook called at the end of every control tick with the tick's output, on the control
/// thread (e.g. to feed a service watchdog). It must not block or allocate.
pub type TickHook = Box<dyn FnMut(&TickOutput) + Send>;

/// Optional extras for [`Daemon::start`].
#[derive(Default)]
pub struct Options {
    /// Called after every control tick (see [`TickHook`]). Default none.
    pub on_tick: Option<TickHook>,
    /// A reference already in memory, used instead of loading `reference.file`. Default none.
    pub reference: Option<Reference>,
    /// Reference frames already in memory, used instead of loading `reference.frames`.
    /// Default none.
    pub frames: Option<ReferenceFrames>,
}

impl std::fmt::Debug for Options {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Options")
            .field("on_tick", &self.on_tick.is_some())
            .field("reference", &self.reference.as_ref().map(Reference::len))
            .field("frames", &self.frames.as_ref().map(ReferenceFrames::len))
            .finish()
    }
}

/// Shared between the control thread, the vision thread and the handle.
#[derive(Debug, Default)]
struct Shared {
    measurements: Mailbox<Measurement>,
    state: AtomicU8,
    start: AtomicBool,
    stop: AtomicBool,
    halt: AtomicBool,
    quit: AtomicBool,
    /// Bumped by the control thread after every tick that consumed the start/halt flags.
    requests_seen: AtomicU64,
    /// Whether the last tick would have accepted a start.
    can_start: AtomicBool,
    /// Whether the state is the final `Stopped`.
    final_stop: AtomicBool,
    /// The last tick's e = ξ_c − ξ_ref, f64 bits.
    error_bits: [AtomicU64; 4],
    /// The last tick's ξ_c, f64 bits.
    xi_c_bits: [AtomicU64; 4],
    peak_bits: AtomicU64,
    relay: AtomicU64,
    t_ref_bits: AtomicU64,
    measured: AtomicBool,
    theta0_bits: AtomicU64,
    /// [`LostReason`] as atomics: code (0 none), then its numbers.
    lost_code: AtomicU8,
    lost_a_bits: AtomicU64,
    lost_b_bits: AtomicU64,
    lost_frames: AtomicU64,
    /// Reference start (t_ref = 0) in µs; 0 while not running.
    t0_us: AtomicU64,
    ticks: AtomicU64,
    vision_errors: AtomicU64,
    processed: AtomicU64,
    late_key_sets: AtomicU64,
    z0_bits: AtomicU64,
}

/// What a run did, returned by [`DaemonHandle::wait`].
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
    /// Commands and stops handed to the link.
    pub commands: u64,
    /// Successful link handshakes.
    pub connects: u64,
    /// Lateness of the control thread's wake-ups against their schedule (tick jitter).
    pub tick_lateness: Percentiles,
    /// Publish (vision) to use (control) of measurements, including the wait for the tick.
    pub handoff: Percentiles,
    /// Frame arrival to the first command computed from it.
    pub arrival_to_command: Percentiles,
    /// The state at the end.
    pub final_state: State,
    /// `Z0` in use at the end, m.
    pub z0_m: f64,
    /// `Θ0` in use at the end, rad.
    pub theta0_rad: f64,
}

/// A fuller snapshot than [`Status`], for `vservo ctl status`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snapshot {
    /// The state, link, tick and frame counts and `Z0`.
    pub status: Status,
    /// Successful link handshakes so far.
    pub connects: u64,
    /// Last heartbeat round trip, µs (0 before the first).
    pub rtt_us: u64,
    /// Whether a measurement has been used yet (`error`, `xi_c`, `peak`, `relay` are zeros
    /// before).
    pub measured: bool,
    /// e = ξ_c − ξ_ref of the newest measurement (ξx px, ξy px, 1/κ, θ rad).
    pub error: [f64; 4],
    /// The newest measured ξ_c.
    pub xi_c: [f64; 4],
    /// Its POC peak (0..1).
    pub peak: f64,
    /// The reference frame it was registered against (0 = the key frame).
    pub relay: u64,
    /// Reference time, s (paused while not moving; 0 before the first start).
    pub t_ref_s: f64,
    /// `Θ0` in use, rad.
    pub theta0_rad: f64,
    /// Why tracking was last lost (until the next start).
    pub lost: Option<LostReason>,
    /// Whether a start would be accepted now (link up, fresh measurement with a good peak,
    /// not stopped for good).
    pub can_start: bool,
    /// Whether the state is the final `Stopped` (the run is over; no start resumes).
    pub stopped_for_good: bool,
}

/// Camera frame counters so far, for `vservo ctl status` ([`Controller::frames`]).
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
}

/// A snapshot for status displays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    /// The state machine's state.
    pub state: State,
    /// Whether the robot link is up.
    pub link_up: bool,
    /// Control ticks so far.
    pub ticks: u64,
    /// Frames registered so far.
    pub frames_processed: u64,
    /// `Z0` in use, m.
    pub z0_m: f64,
}

struct ControlReport {
    ticks: u64,
    tick_lateness: Percentiles,
    handoff: Percentiles,
    arrival_to_command: Percentiles,
    final_state: State,
    z0_m: f64,
    theta0_rad: f64,
}

/// A cheap, cloneable remote control of a running daemon (start, halt, stop, status), for
/// the `vservo ctl` socket and other threads; obtained from [`DaemonHandle::controller`].
#[derive(Debug, Clone)]
pub struct Controller {
    shared: Arc<Shared>,
    link: Arc<LinkShared>,
    frames: Arc<FrameSink>,
}

impl Controller {
    /// As [`DaemonHandle::start`].
    pub fn start(&self) {
        self.shared.start.store(true, Ordering::Release);
    }

    /// As [`DaemonHandle::halt`].
    pub fn halt(&self) {
        self.shared.halt.store(true, Ordering::Release);
    }

    /// As [`DaemonHandle::stop`].
    pub fn stop(&self) {
        self.shared.stop.store(true, Ordering::Release);
    }

    /// As [`DaemonHandle::status`].
    #[must_use]
    pub fn status(&self) -> Status {
        Status {
            state: State::from_code(self.shared.state.load(Ordering::Acquire)),
            link_up: self.link.up.load(Ordering::Acquire),
            ticks: self.shared.ticks.load(Ordering::Relaxed),
            frames_processed: self.shared.processed.load(Ordering::Relaxed),
            z0_m: f64::from_bits(self.shared.z0_bits.load(Ordering::Relaxed)),
        }
    }

    /// The camera frame counters so far.
    #[must_use]
    pub fn frames(&self) -> FrameCounts {
        FrameCounts {
            received: self.frames.published(),
            processed: self.shared.processed.load(Ordering::Relaxed),
            skipped: self.frames.skipped(),
            vision_errors: self.shared.vision_errors.load(Ordering::Relaxed),
        }
    }

    /// As [`DaemonHandle::snapshot`].
    #[must_use]
    pub fn snapshot(&self) -> Snapshot {
        let sh = &self.shared;
        let f = |a: &AtomicU64| f64::from_bits(a.load(Ordering::Relaxed));
        let four = |a: &[AtomicU64; 4]| [f(&a[0]), f(&a[1]), f(&a[2]), f(&a[3])];
        let lost = match sh.lost_code.load(Ordering::Acquire) {
            1 => Some(LostReason::LowPeak {
                peak: f(&sh.lost_a_bits),
                threshold: f(&sh.lost_b_bits),
                frames: u32::try_from(sh.lost_frames.load(Ordering::Relaxed)).unwrap_or(u32::MAX),
            }),
            2 => Some(LostReason::Stale {
                age_s: f(&sh.lost_a_bits),
                max_age_s: f(&sh.lost_b_bits),
            }),
            _ => None,
        };
        Snapshot {
            status: self.status(),
            connects: self.link.connects.load(Ordering::Relaxed),
            rtt_us: self.link.rtt_us.load(Ordering::Relaxed),
            measured: sh.measured.load(Ordering::Relaxed),
            error: four(&sh.error_bits),
            xi_c: four(&sh.xi_c_bits),
            peak: f(&sh.peak_bits),
            relay: sh.relay.load(Ordering::Relaxed),
            t_ref_s: f(&sh.t_ref_bits),
            theta0_rad: f(&sh.theta0_bits),
            lost,
            can_start: sh.can_start.load(Ordering::Relaxed),
            stopped_for_good: sh.final_stop.load(Ordering::Relaxed),
        }
    }

    /// Waits (up to `timeout`) until the control thread has run a tick that saw the start,
    /// halt and stop requests made before this call; false on timeout (control thread gone or
    /// stalled).
    #[must_use]
    pub fn wait_applied(&self, timeout: Duration) -> bool {
        // Two ticks: the one running now may have read the flags before they were set.
        let target = self.shared.requests_seen.load(Ordering::Acquire) + 2;
        let deadline = Instant::now() + timeout;
        while self.shared.requests_seen.load(Ordering::Acquire) < target {
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
        true
    }
}

/// The daemon: construct with [`Daemon::start`].
#[derive(Debug)]
pub struct Daemon;

/// A running daemon.
pub struct DaemonHandle {
    shared: Arc<Shared>,
    link: Arc<LinkShared>,
    frames: Arc<FrameSink>,
    control: Option<JoinHandle<ControlReport>>,
    others: Vec<(&'static str, JoinHandle<()>)>,
    source_stop: Arc<AtomicBool>,
    telemetry: Option<(TelemetryWriter, Arc<TelemetrySink>)>,
}

impl std::fmt::Debug for DaemonHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DaemonHandle")
            .field("status", &self.status())
            .finish_non_exhaustive()
    }
}

fn set_priority(name: &str, prio: u8) {
    if prio == 0 {
        return;
    }
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let result = ThreadPriorityValue::try_from(prio)
        .map_err(|e| format!("{e:?}"))
        .and_then(|v| {
            set_thread_priority_and_policy(
                thread_native_id(),
                ThreadPriority::Crossplatform(v),
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
            )
            .map_err(|e| format!("{e:?}"))
        });
    match result {
        Ok(()) => info!("{name} thread: SCHED_FIFO priority {prio}"),
        Err(e) => warn!(
            "{name} thread: SCHED_FIFO priority {prio} not permitted ({e}); running at normal \
             priority (grant CAP_SYS_NICE or LimitRTPRIO)"
        ),
    }
}

fn spawn<T: Send + 'static>(
    name: &'static str,
    body: impl FnOnce() -> T + Send + 'static,
) -> Result<JoinHandle<T>, DaemonError> {
    std::thread::Builder::new()
        .name(format!("vservo-{name}"))
        .spawn(body)
        .map_err(|source| DaemonError::Thread { name, source })
}

impl Daemon {
    /// Loads the reference (and its frames), plans the registration, and starts the link,
    /// vision, camera, control and telemetry threads. Motion starts according to
    /// `control.start`.
    ///
    /// # Errors
    /// Anything that prevents a start: a file that cannot be read, a bad setting, a camera
    /// that cannot be opened, a thread that cannot be spawned.
    pub fn start(cfg: Config, mut options: Options) -> Result<DaemonHandle, DaemonError> {
        cfg.validate()?;
        let reference = match options.reference.take() {
            Some(r) => r,
            None => Reference::load(&cfg.reference.file)?,
        };
        let reference = Arc::new(reference);
        let ref_frames = match options.frames.take() {
            Some(f) => Some(f),
            None => match &cfg.reference.frames {
                Some(dir) => Some(ReferenceFrames::load(dir, cfg.camera.size_px)?),
                None => None,
            },
        };
        if let Some(fr) = &ref_frames
            && fr.len() != reference.len()
        {
            warn!(
                "reference.frames holds {} images for {} reference rows; frames beyond the \
                 shorter are not used",
                fr.len(),
                reference.len()
            );
        }
        let mut step = VisionStep::new(&cfg, reference.clone(), ref_frames)?;
        let mut core = ControlCore::new(&cfg, reference.clone())?;
        let replay = match cfg.camera.source {
            CameraSource::Replay => {
                let dir = cfg
                    .camera
                    .replay
                    .as_ref()
                    .ok_or_else(|| DaemonError::Camera("camera.replay is not set".into()))?;
                Some(Replay::load(
                    dir,
                    cfg.camera.period_s,
                    cfg.camera.replay_loop,
                )?)
            }
            _ => None,
        };
        let device = match cfg.camera.source {
            CameraSource::V4l2 => Some(v4l2::Device::open(
                &cfg.camera.device,
                cfg.camera.capture_width_px,
                cfg.camera.capture_height_px,
                cfg.camera.pixel_format,
            )?),
            _ => None,
        };

        let shared = Arc::new(Shared::default());
        shared
            .z0_bits
            .store(cfg.depth.z0_m.to_bits(), Ordering::Relaxed);
        let link = link::shared();
        let frames = Arc::new(FrameSink::default());
        let source_stop = Arc::new(AtomicBool::new(false));
        let telemetry = match &cfg.telemetry.path {
            Some(path) => {
                let sink = Arc::new(TelemetrySink::new(cfg.telemetry.queue_rows));
                Some((TelemetryWriter::start(path, sink.clone())?, sink))
            }
            None => None,
        };
        let mut others = Vec::new();

        // Link.
        {
            let (lcfg, link, frames) = (cfg.link.clone(), link.clone(), frames.clone());
            let sim = cfg.camera.source == CameraSource::Sim;
            others.push((
                "link",
                spawn("link", move || {
                    link::run(&lcfg, &link, sim.then_some(&*frames));
                })?,
            ));
        }

        // Vision.
        {
            let (shared, sink) = (shared.clone(), frames.clone());
            let (prio, period_s) = (cfg.realtime.vision_priority, cfg.camera.period_s);
            let extra_delay = Duration::from_secs_f64(cfg.vision.extra_delay_s);
            if !extra_delay.is_zero() {
                warn!(
                    "vision.extra-delay-s = {} s: every registration is delayed on purpose \
                     (fault injection; not for a robot)",
                    cfg.vision.extra_delay_s
                );
            }
            let vision = spawn("vision", move || {
                set_priority("vision", prio);
                vision_loop(&mut step, &shared, &sink, period_s, extra_delay);
            })?;
            frames.set_consumer(vision.thread().clone());
            others.push(("vision", vision));
        }

        // Camera source.
        if let Some(replay) = replay {
            let (frames, stop) = (frames.clone(), source_stop.clone());
            others.push((
                "replay",
                camera::spawn("replay", move || replay.run(&frames, &stop))?,
            ));
        }
        if let Some(dev) = device {
            let (frames, stop) = (frames.clone(), source_stop.clone());
            let size = cfg.camera.size_px;
            let period = Duration::from_secs_f64(cfg.camera.period_s);
            others.push((
                "v4l2",
                camera::spawn("v4l2", move || dev.run(&frames, size, period, &stop))?,
            ));
        }

        // Control.
        let control = {
            let (shared, link) = (shared.clone(), link.clone());
            let sink = telemetry.as_ref().map(|(_, s)| s.clone());
            let period = Duration::from_secs_f64(cfg.control.period_s);
            let ttl_ms = cfg.control.command_ttl_ms;
            let prio = cfg.realtime.control_priority;
            let mut hook = options.on_tick.take();
            spawn("control", move || {
                set_priority("control", prio);
                control_loop(
                    &mut core,
                    &shared,
                    &link,
                    sink.as_deref(),
                    period,
                    ttl_ms,
                    hook.as_mut(),
                )
            })?
        };
        info!(
            mode = ?cfg.control.mode,
            source = ?cfg.camera.source,
            robot = %cfg.link.robot,
            reference_s = reference.duration(),
            "vservo daemon started"
        );
        Ok(DaemonHandle {
            shared,
            link,
            frames,
            control: Some(control),
            others,
            source_stop,
            telemetry,
        })
    }
}

fn vision_loop(
    step: &mut VisionStep,
    shared: &Shared,
    frames: &FrameSink,
    period_s: f64,
    extra_delay: Duration,
) {
    while !shared.quit.load(Ordering::Acquire) {
        let Some(frame) = frames.take() else {
            std::thread::park_timeout(Duration::from_millis(20));
            continue;
        };
        let t0 = shared.t0_us.load(Ordering::Acquire);
        let t_ref = if t0 == 0 {
            0.0
        } else {
            (frame.capture_us as f64 - t0 as f64) * 1e-6
        };
        match step.key_from_first_frame(&frame) {
            Ok(true) => info!("no reference frames: the first camera frame is the key"),
            Ok(false) => {}
            Err(e) => warn!("cannot use the first frame as the key: {e}"),
        }
        let result = step.process(&frame, t_ref);
        if !extra_delay.is_zero() {
            // `vision.extra-delay-s`: a slower vision step, for overload tests.
            std::thread::sleep(extra_delay);
        }
        match result {
            Ok(mut m) => {
                m.published_us = now_us();
                shared.measurements.publish(m);
                shared.processed.fetch_add(1, Ordering::Relaxed);
                shared
                    .late_key_sets
                    .store(step.late_key_sets(), Ordering::Relaxed);
            }
            Err(e) => {
                let n = shared.vision_errors.fetch_add(1, Ordering::Relaxed);
                if n < 5 || n.is_multiple_of(100) {
                    warn!(frame = frame.seq, "frame not registered: {e}");
                }
                // An unregistrable frame (e.g. a covered lens without texture) counts towards
                // `control.lost-frames` like a low peak: a NaN measurement is never used to steer.
                shared.measurements.publish(Measurement {
                    feature: vservo_control::Feature::new(f64::NAN, f64::NAN, f64::NAN, f64::NAN),
                    capture_us: frame.capture_us,
                    arrival_us: frame.arrival_us,
                    published_us: now_us(),
                    peak: f64::NAN,
                    relay: 0,
                    frame_seq: frame.seq,
                });
            }
        }
        if let Err(e) = step.prepare(t_ref + period_s) {
            warn!("cannot prepare the next reference frame: {e}");
        }
    }
}

fn control_loop(
    core: &mut ControlCore,
    shared: &Shared,
    link: &LinkShared,
    telemetry: Option<&TelemetrySink>,
    period: Duration,
    ttl_ms: u32,
    mut hook: Option<&mut TickHook>,
) -> ControlReport {
    let mut lateness = Histogram::new();
    let mut handoff = Histogram::new();
    let mut to_command = Histogram::new();
    let mut seq = 0u64;
    let mut pending_arrival: Option<u64> = None;
    let mut prev_state = core.state();
    // Whether the link has ever been up: before that, LinkDown is "waiting", not a loss.
    let mut link_seen = false;
    let mut last_connects = 0u64;
    let mut prev_link_up = false;
    let mut next = Instant::now();
    loop {
        if shared.halt.swap(false, Ordering::AcqRel) {
            core.halt();
        }
        let now = now_us();
        let measurement = shared.measurements.take();
        if let Some(m) = &measurement {
            handoff.record(now.saturating_sub(m.published_us));
            pending_arrival = Some(m.arrival_us);
        }
        // A drop and reconnect between two ticks must still look like a link loss (a new
        // start is needed after one): a new connection since the last tick counts as down.
        let connects = link.connects.load(Ordering::Acquire);
        let reconnected = prev_link_up && connects != last_connects;
        last_connects = connects;
        let link_up = link.up.load(Ordering::Acquire) && !reconnected;
        prev_link_up = link_up;
        link_seen |= link_up;
        let input = TickInput {
            now_us: now,
            link_up,
            start: shared.start.swap(false, Ordering::AcqRel),
            stop: shared.stop.load(Ordering::Acquire),
            measurement,
            robot_state: link.states.take(),
        };
        let out = core.tick(&input);
        match out.command {
            Command::Velocity(v) => {
                seq += 1;
                link.send(Outgoing::Command(velocity_command(seq, now, &v, ttl_ms)));
                if let Some(arrival) = pending_arrival.take() {
                    to_command.record(now_us().saturating_sub(arrival));
                }
            }
            Command::Stop => {
                seq += 1;
                link.send(Outgoing::Stop(Stop { seq, time_us: now }));
            }
            Command::None => {}
        }
        if out.state != prev_state {
            log_transition(prev_state, core, link_up, link_seen);
            publish_lost(shared, core.lost_reason());
            prev_state = out.state;
        }
        if core.t0_us() != 0 {
            shared.t0_us.store(core.t0_us(), Ordering::Release);
        }
        publish_row(shared, &out);
        shared
            .can_start
            .store(core.can_start(now, link_up), Ordering::Relaxed);
        shared.final_stop.store(core.is_final(), Ordering::Relaxed);
        shared.state.store(out.state as u8, Ordering::Release);
        shared.requests_seen.fetch_add(1, Ordering::AcqRel);
        shared.ticks.store(core.ticks(), Ordering::Relaxed);
        shared
            .z0_bits
            .store(core.z0_m().to_bits(), Ordering::Relaxed);
        if let Some(t) = telemetry {
            t.push(out.row);
        }
        if let Some(h) = hook.as_mut() {
            h(&out);
        }
        if core.finished() || (core.is_final() && !link_up) || shared.quit.load(Ordering::Acquire) {
            break;
        }
        // Absolute schedule; after an overrun, start again from now rather than bursting.
        next += period;
        let now_i = Instant::now();
        if next > now_i {
            std::thread::sleep(next - now_i);
            lateness.record(next.elapsed().as_micros() as u64);
        } else {
            lateness.record((now_i - next).as_micros() as u64);
            next = now_i;
        }
    }
    ControlReport {
        ticks: core.ticks(),
        tick_lateness: lateness.percentiles(),
        handoff: handoff.percentiles(),
        arrival_to_command: to_command.percentiles(),
        final_state: core.state(),
        z0_m: core.z0_m(),
        theta0_rad: core.theta0_rad(),
    }
}

/// Logs a state change: the safety stops (`Lost`, `LinkDown`) as warnings with the reason.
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
            info!("state {from} -> LinkDown: waiting for the robot link");
        }
        State::LinkDown => warn!(
            "state {from} -> LinkDown: robot link lost; no commands until it is back and a new \
             start"
        ),
        State::Stopped if core.is_final() => info!("state {from} -> Stopped (final)"),
        State::Stopped => info!("state {from} -> Stopped (halted; a start resumes)"),
        State::Idle if from == "LinkDown" && link_up => {
            info!("state {from} -> Idle: link back; waiting for a start");
        }
        _ => info!("state {from} -> {}", to.as_str()),
    }
}

fn publish_lost(shared: &Shared, lost: Option<LostReason>) {
    let (code, a, b, n) = match lost {
        None => (0, 0.0, 0.0, 0),
        Some(LostReason::LowPeak {
            peak,
            threshold,
            frames,
        }) => (1, peak, threshold, u64::from(frames)),
        Some(LostReason::Stale { age_s, max_age_s }) => (2, age_s, max_age_s, 0),
    };
    shared.lost_a_bits.store(a.to_bits(), Ordering::Relaxed);
    shared.lost_b_bits.store(b.to_bits(), Ordering::Relaxed);
    shared.lost_frames.store(n, Ordering::Relaxed);
    shared.lost_code.store(code, Ordering::Release);
}

/// The tick's status values, as atomics (no lock, no allocation).
fn publish_row(shared: &Shared, out: &TickOutput) {
    let r = &out.row;
    for k in 0..4 {
        shared.error_bits[k].store(r.error[k].to_bits(), Ordering::Relaxed);
        shared.xi_c_bits[k].store(r.xi_c[k].to_bits(), Ordering::Relaxed);
    }
    shared.peak_bits.store(r.peak.to_bits(), Ordering::Relaxed);
    shared.relay.store(r.relay as u64, Ordering::Relaxed);
    shared
        .t_ref_bits
        .store(r.t_ref_s.to_bits(), Ordering::Relaxed);
    shared
        .theta0_bits
        .store(r.theta0_rad.to_bits(), Ordering::Relaxed);
    shared.measured.store(r.capture_us != 0, Ordering::Relaxed);
}

impl DaemonHandle {
    /// Opens the start gate (`control.start = "command"`; also resumes after `Lost`, a link
    /// loss or a halt). Ignored by a tick that cannot start (no link, no fresh good
    /// measurement; see [`Snapshot::can_start`]).
    pub fn start(&self) {
        self.shared.start.store(true, Ordering::Release);
    }

    /// Halts: the control thread sends one Stop and goes to `Stopped`, but the run goes on and
    /// a new [`DaemonHandle::start`] resumes (`vservo ctl stop`).
    pub fn halt(&self) {
        self.shared.halt.store(true, Ordering::Release);
    }

    /// A remote control for other threads (the `vservo ctl` socket).
    #[must_use]
    pub fn controller(&self) -> Controller {
        Controller {
            shared: self.shared.clone(),
            link: self.link.clone(),
            frames: self.frames.clone(),
        }
    }

    /// A fuller snapshot than [`DaemonHandle::status`].
    #[must_use]
    pub fn snapshot(&self) -> Snapshot {
        self.controller().snapshot()
    }

    /// Waits (up to `timeout`) until every thread is up: the control thread has ticked and the
    /// link has connected or failed its first attempt and is retrying. The moment to tell
    /// systemd `READY=1`. False on timeout.
    #[must_use]
    pub fn wait_ready(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            let ticked = self.shared.ticks.load(Ordering::Acquire) > 0;
            if ticked && self.link.tried.load(Ordering::Acquire) {
                return true;
            }
            if Instant::now() >= deadline || self.is_finished() {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Asks for a stop: the control thread sends a Stop and the run ends
    /// ([`DaemonHandle::wait`] returns).
    pub fn stop(&self) {
        self.shared.stop.store(true, Ordering::Release);
    }

    /// A snapshot of the state.
    #[must_use]
    pub fn status(&self) -> Status {
        self.controller().status()
    }

    /// Whether the control thread has ended (stopped, or the reference is over with
    /// `at-end = "stop"`).
    #[must_use]
    pub fn is_finished(&self) -> bool {
        self.control.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Waits for the run to end (after [`DaemonHandle::stop`] or with `at-end = "stop"`),
    /// then shuts the other threads down, flushes the telemetry and reports.
    ///
    /// # Errors
    /// [`DaemonError::Panicked`] if a thread panicked, a telemetry I/O error.
    pub fn wait(mut self) -> Result<Summary, DaemonError> {
        let report = match self.control.take() {
            Some(c) => c.join().map_err(|_| DaemonError::Panicked("control"))?,
            None => return Err(DaemonError::Panicked("control")),
        };
        self.finish(report)
    }

    /// [`DaemonHandle::stop`], then [`DaemonHandle::wait`].
    ///
    /// # Errors
    /// As [`DaemonHandle::wait`].
    pub fn shutdown(self) -> Result<Summary, DaemonError> {
        self.stop();
        self.wait()
    }

    fn finish(&mut self, report: ControlReport) -> Result<Summary, DaemonError> {
        self.link.shutdown();
        self.shared.quit.store(true, Ordering::Release);
        self.source_stop.store(true, Ordering::Release);
        let panicked = Mutex::new(None);
        for (name, t) in self.others.drain(..) {
            t.thread().unpark();
            if t.join().is_err() {
                *panicked.lock().unwrap_or_else(PoisonError::into_inner) = Some(name);
            }
        }
        if let Some(name) = panicked
            .into_inner()
            .unwrap_or_else(PoisonError::into_inner)
        {
            return Err(DaemonError::Panicked(name));
        }
        let (telemetry_rows, telemetry_dropped) = match self.telemetry.take() {
            Some((writer, sink)) => (writer.finish()?, sink.dropped()),
            None => (0, 0),
        };
        let summary = Summary {
            ticks: report.ticks,
            telemetry_rows,
            telemetry_dropped,
            frames_received: self.frames.published(),
            frames_processed: self.shared.processed.load(Ordering::Relaxed),
            frames_skipped: self.frames.skipped(),
            vision_errors: self.shared.vision_errors.load(Ordering::Relaxed),
            late_key_sets: self.shared.late_key_sets.load(Ordering::Relaxed),
            commands: self.link.sent.load(Ordering::Relaxed),
            connects: self.link.connects.load(Ordering::Relaxed),
            tick_lateness: report.tick_lateness,
            handoff: report.handoff,
            arrival_to_command: report.arrival_to_command,
            final_state: report.final_state,
            z0_m: report.z0_m,
            theta0_rad: report.theta0_rad,
        };
        info!(?summary, "vservo daemon stopped");
        Ok(summary)
    }
}

impl Drop for DaemonHandle {
    fn drop(&mut self) {
        if let Some(c) = self.control.take() {
            self.shared.quit.store(true, Ordering::Release);
            c.join().ok();
            self.link.shutdown();
            self.source_stop.store(true, Ordering::Release);
            for (_, t) in self.others.drain(..) {
                t.thread().unpark();
                t.join().ok();
            }
        }
    }
}

//! Starting, running and stopping the daemon's threads in-process.

use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tracing::{info, warn};
use vservo_control::nalgebra::Vector4;
use vservo_proto::{Stop, Twist, VelocityCommand, now_us};
use vservo_reference::Reference;

use crate::camera::{self, FrameSink, Replay, v4l2};
use crate::config::{CameraSource, Config};
use crate::control::{Command, ControlCore, Measurement, State, TickInput, TickOutput};
use crate::error::DaemonError;
use crate::handoff::Mailbox;
use crate::link::{self, LinkShared, Outgoing};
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
    quit: AtomicBool,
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
            let vision = spawn("vision", move || {
                set_priority("vision", prio);
                vision_loop(&mut step, &shared, &sink, period_s);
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

fn vision_loop(step: &mut VisionStep, shared: &Shared, frames: &FrameSink, period_s: f64) {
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
        match step.process(&frame, t_ref) {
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
    let mut next = Instant::now();
    loop {
        let now = now_us();
        let measurement = shared.measurements.take();
        if let Some(m) = &measurement {
            handoff.record(now.saturating_sub(m.published_us));
            pending_arrival = Some(m.arrival_us);
        }
        let link_up = link.up.load(Ordering::Acquire);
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
                link.send(Outgoing::Command(command(seq, now, &v, ttl_ms)));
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
            info!("state {} -> {}", prev_state.as_str(), out.state.as_str());
            if out.state == State::Running {
                shared.t0_us.store(now, Ordering::Release);
            }
            prev_state = out.state;
        }
        shared.state.store(out.state as u8, Ordering::Release);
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
        let stopped = out.state == State::Stopped;
        if (stopped && (core.finished() || !link_up)) || shared.quit.load(Ordering::Acquire) {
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

fn command(seq: u64, now: u64, v: &Vector4<f64>, ttl_ms: u32) -> VelocityCommand {
    VelocityCommand {
        seq,
        send_time_us: now,
        twist: Twist {
            vx: v[0],
            vy: v[1],
            vz: v[2],
            wz: v[3],
        },
        ttl_ms,
    }
}

impl DaemonHandle {
    /// Opens the start gate (`control.start = "command"`; also resumes after `Lost`).
    pub fn start(&self) {
        self.shared.start.store(true, Ordering::Release);
    }

    /// Asks for a stop: the control thread sends a Stop and the run ends
    /// ([`DaemonHandle::wait`] returns).
    pub fn stop(&self) {
        self.shared.stop.store(true, Ordering::Release);
    }

    /// A snapshot of the state.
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

//! Starting, running and stopping the daemon's threads in-process: the wiring and the
//! lifecycle. Each thread's loop lives with the state it drives: [`crate::vision`],
//! [`crate::control`] (its `thread` module), [`crate::link`], [`crate::telemetry`] and the
//! camera sources of [`crate::camera`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tracing::{info, warn};
use vservo_reference::Reference;

use crate::camera::{FrameSink, Replay, v4l2};
use crate::config::{CameraSource, Config, LinkKind};
use crate::control::ControlCore;
use crate::control::TickHook;
use crate::control::thread::{self as control_thread, ControlReport, Wiring};
use crate::controller::Controller;
use crate::error::DaemonError;
use crate::link::{self, LinkShared};
use crate::status::{SnapshotBoard, Summary};
use crate::telemetry::{TelemetrySink, TelemetryWriter};
use crate::threads;
use crate::ur_link;
use crate::vision::{self, ReferenceFrames, ViewBoard, VisionInputs, VisionShared, VisionStep};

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

/// The daemon: construct with [`Daemon::start`].
#[derive(Debug)]
pub struct Daemon;

/// A running daemon: its threads and their lifecycle. Operator requests and status go through
/// its [`Controller`] ([`DaemonHandle::controller`]).
pub struct DaemonHandle {
    controller: Controller,
    link: Arc<LinkShared>,
    /// With `link.kind = "ur-rtde"` and the `sim` camera: the vservo-protocol connection that
    /// only brings the camera frames.
    camera_link: Option<Arc<LinkShared>>,
    frames: Arc<FrameSink>,
    vision: Arc<VisionShared>,
    quit: Arc<AtomicBool>,
    control: Option<JoinHandle<ControlReport>>,
    others: Vec<(&'static str, JoinHandle<()>)>,
    telemetry: Option<(TelemetryWriter, Arc<TelemetrySink>)>,
}

impl std::fmt::Debug for DaemonHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DaemonHandle")
            .field("snapshot", &self.controller.snapshot())
            .finish_non_exhaustive()
    }
}

impl Daemon {
    /// Loads the reference (and its frames), plans the registration, and starts the link,
    /// vision, camera, control and telemetry threads. Motion starts according to
    /// `control.start`.
    ///
    /// # Errors
    /// Anything that prevents a start: a file that cannot be read, a bad setting, a camera
    /// that cannot be opened, a thread that cannot be spawned.
    pub fn start(mut cfg: Config, mut options: Options) -> Result<DaemonHandle, DaemonError> {
        cfg.validate()?;
        let inputs = VisionInputs::load(&cfg)?;
        if let Some(fx) = inputs.fx {
            info!(
                fx,
                focal_length_px = cfg.camera.focal_length_px,
                "camera.calibration: its fx replaces camera.focal-length-px in the Jacobian and \
                 the depth estimation"
            );
            cfg.camera.focal_length_px = fx;
        }
        if let Some(mask) = &cfg.vision.mask {
            info!(mask = %mask.display(), "vision.mask: its pixels are ignored");
        }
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
        let step = VisionStep::with_inputs(&cfg, reference.clone(), ref_frames, inputs)?;
        let core = ControlCore::new(&cfg, reference.clone())?;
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
                cfg.camera.frame_rate_hz,
            )?),
            _ => None,
        };

        let board = Arc::new(SnapshotBoard::default());
        let (controller, requests) = Controller::new(board.clone());
        let link = link::shared();
        let frames = Arc::new(FrameSink::default());
        let vision_shared = Arc::new(VisionShared {
            views: cfg
                .service
                .web_listen
                .is_some()
                .then(|| ViewBoard::new(cfg.camera.size_px)),
            max_tilt_deg: cfg.vision.max_tilt_deg,
            ..VisionShared::default()
        });
        let quit = Arc::new(AtomicBool::new(false));
        let telemetry = match &cfg.telemetry.path {
            Some(path) => {
                let sink = Arc::new(TelemetrySink::new(cfg.telemetry.queue_rows));
                Some((TelemetryWriter::start(path, sink.clone())?, sink))
            }
            None => None,
        };
        let mut others = Vec::new();
        let sim_frames = (cfg.camera.source == CameraSource::Sim).then(|| frames.clone());
        let mut camera_link = None;
        match cfg.link.kind {
            LinkKind::Vservo => others.push((
                "link",
                link::spawn(cfg.link.clone(), link.clone(), sim_frames)?,
            )),
            LinkKind::UrRtde => {
                let map = cfg.ur_plane_map()?;
                others.push((
                    "ur-link",
                    ur_link::spawn(cfg.link.clone(), cfg.ur.clone(), map, link.clone())?,
                ));
                // The camera is not part of RTDE: the sim camera's frames still come over
                // vservo's protocol from link.robot, on a connection that never commands.
                if let Some(sink) = sim_frames {
                    let camera = link::shared();
                    others.push((
                        "camera-link",
                        link::spawn(cfg.link.clone(), camera.clone(), Some(sink))?,
                    ));
                    camera_link = Some(camera);
                }
            }
        }

        let extra_delay = Duration::from_secs_f64(cfg.vision.extra_delay_s);
        if !extra_delay.is_zero() {
            warn!(
                "vision.extra-delay-s = {} s: every registration is delayed on purpose \
                 (fault injection; not for a robot)",
                cfg.vision.extra_delay_s
            );
        }
        let timing = (
            cfg.realtime.vision_priority,
            cfg.camera.period_s,
            extra_delay,
        );
        let vision = vision::spawn(
            step,
            frames.clone(),
            vision_shared.clone(),
            quit.clone(),
            timing,
        )?;
        others.push(("vision", vision));

        if let Some(replay) = replay {
            let (frames, quit) = (frames.clone(), quit.clone());
            others.push((
                "replay",
                threads::spawn("replay", move || replay.run(&frames, &quit))?,
            ));
        }
        if let Some(dev) = device {
            let (frames, quit) = (frames.clone(), quit.clone());
            // With a calibration the vision step undistorts the whole frame's window.
            let crop = (cfg.camera.size_px, cfg.camera.calibration.is_some());
            let period = Duration::from_secs_f64(cfg.camera.period_s);
            others.push((
                "v4l2",
                threads::spawn("v4l2", move || dev.run(&frames, crop, period, &quit))?,
            ));
        }

        let wiring = Wiring {
            requests,
            board,
            vision: vision_shared.clone(),
            frames: frames.clone(),
            link: link.clone(),
            telemetry: telemetry.as_ref().map(|(_, s)| s.clone()),
            quit: quit.clone(),
            hook: options.on_tick.take(),
        };
        let timing = (
            cfg.realtime.control_priority,
            Duration::from_secs_f64(cfg.control.period_s),
            cfg.control.command_ttl_ms,
        );
        let control = control_thread::spawn(core, wiring, timing)?;
        info!(
            mode = ?cfg.control.mode,
            source = ?cfg.camera.source,
            link = ?cfg.link.kind,
            robot = %cfg.link.robot,
            reference_s = reference.duration(),
            "vservo daemon started"
        );
        Ok(DaemonHandle {
            controller,
            link,
            camera_link,
            frames,
            vision: vision_shared,
            quit,
            control: Some(control),
            others,
            telemetry,
        })
    }
}

impl DaemonHandle {
    /// The remote control: start, halt, stop and the newest snapshot.
    #[must_use]
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// What the vision thread shares: its counters and, with `service.web-listen`, the web
    /// view's frames ([`VisionShared::views`]).
    #[must_use]
    pub fn vision(&self) -> Arc<VisionShared> {
        self.vision.clone()
    }

    /// Waits (up to `timeout`) until every thread is up: the control thread has ticked and the
    /// link has connected or failed its first attempt and is retrying. The moment to tell
    /// systemd `READY=1`. False on timeout.
    #[must_use]
    pub fn wait_ready(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            let s = self.controller.snapshot();
            if s.tick > 0 && s.link.tried {
                return true;
            }
            if Instant::now() >= deadline || self.is_finished() {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Whether the control thread has ended (stopped, or the reference is over with
    /// `at-end = "stop"`).
    #[must_use]
    pub fn is_finished(&self) -> bool {
        self.control.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Waits for the run to end (after [`Controller::stop`] or with `at-end = "stop"`),
    /// then shuts the other threads down, flushes the telemetry and reports.
    ///
    /// # Errors
    /// [`DaemonError::Panicked`] if a thread panicked, a telemetry I/O error.
    pub fn wait(mut self) -> Result<Summary, DaemonError> {
        let report = match self.control.take() {
            Some(c) => c.join().map_err(|_| DaemonError::Panicked("control"))?,
            None => return Err(DaemonError::Panicked("control")),
        };
        self.finish(&report)
    }

    /// [`Controller::stop`], then [`DaemonHandle::wait`].
    ///
    /// # Errors
    /// As [`DaemonHandle::wait`].
    pub fn shutdown(self) -> Result<Summary, DaemonError> {
        // A full request queue still ends the run: `quit` stops the control thread too.
        if self.controller.stop().is_none() {
            self.quit.store(true, Ordering::Release);
        }
        self.wait()
    }

    /// Tells every thread but control to end and joins them; the first that panicked.
    fn join_others(&mut self) -> Option<&'static str> {
        self.link.shutdown();
        if let Some(c) = &self.camera_link {
            c.shutdown();
        }
        self.quit.store(true, Ordering::Release);
        let mut panicked = None;
        for (name, t) in self.others.drain(..) {
            t.thread().unpark();
            if t.join().is_err() {
                panicked.get_or_insert(name);
            }
        }
        panicked
    }

    fn finish(&mut self, report: &ControlReport) -> Result<Summary, DaemonError> {
        if let Some(name) = self.join_others() {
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
            frames_processed: self.vision.processed.load(Ordering::Relaxed),
            frames_skipped: self.frames.skipped(),
            vision_errors: self.vision.errors.load(Ordering::Relaxed),
            late_key_sets: self.vision.late_key_sets.load(Ordering::Relaxed),
            warm_starts: self.vision.warm_starts.load(Ordering::Relaxed),
            commands: self.link.sent.load(Ordering::Relaxed),
            connects: self.link.connects.load(Ordering::Relaxed),
            tick_lateness: report.tick_lateness,
            handoff: report.handoff,
            capture_to_command: report.capture_to_command,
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
            self.quit.store(true, Ordering::Release);
            c.join().ok();
            self.join_others();
        }
    }
}

//! The vision step: register a camera frame against the reference, publish ξ_c.
//!
//! # Which image a frame is registered against
//! The reference file has no images, so the config names the teaching video's frames too
//! (`reference.frames`, one image per reference row, frame 0 = the key frame). They are loaded
//! and centre-cropped once at start. A camera frame captured at reference time t is registered
//! against the reference frame j nearest in time (`Reference::nearest_index`), and the result
//! is composed with that frame's ξ_ref (DESIGN.md §1):
//! `ξ_c = ξ_ref[j] ∘ ξ(j → current)`, so the overlap with the image registered against stays
//! large even far from the key. When that registration's peak is below
//! `vision.key-fallback-peak` or its confidence below `vservo_vision::CONFIDENCE_THRESHOLD`,
//! the frame is also registered against the key and the more confident registration wins.
//!
//! # Reference frames prepared ahead
//! Setting a registrar's key costs about one registration, so it is kept off the latency
//! path: after publishing a measurement at reference time t, the step asks for the reference
//! frames the next capture may need (the two reference samples around the expected capture
//! time t + Δ, Δ the last capture interval, and the two around t itself, for a reference clock
//! paused while not moving), and a preparer thread ([`VisionStep::start_preparer`]) sets their
//! keys in spare registrars while the vision thread waits for the next frame. The next frame
//! then costs one registration; a frame whose reference frame is not ready has its key set on
//! the latency path and is counted ([`VisionStep::late_key_sets`]).
//!
//! Memory bound: [`PREPARED_FRAMES`] prepared registrars, one in use and the key frame's, so
//! `PREPARED_FRAMES + 2` registrars whatever the reference's length (13.7 MB each at 256², 69
//! MB in all, as the `prepared_frames` test prints and checks), plus the reference frames
//! themselves, loaded at start (`size²` bytes each: 31 MB for 60 s at 8 frames/s and 256²).
//! Without a preparer thread (tests, benchmarks) the caller's [`VisionStep::prepare`] sets the
//! keys itself.
//!
//! Limit: while the clock is paused, the frames up to one capture interval ahead are prepared
//! (a start may come at any moment); a reference sampled more than twice per capture interval
//! has more of them than [`PREPARED_FRAMES`] covers, and the first capture after a start may
//! then set its key late.
//!
//! Without `reference.frames` (or with `vision.use-reference-frames = false`) every frame is
//! registered against the key; without frames the key is the first camera frame.
//!
//! # Warm start
//! With `vision.warm-start` (default), a frame whose predecessor registered confidently is
//! registered from it ([`Registrar::register_near`]): the predecessor's tracking error
//! `e = ξ_ref(t_prev)⁻¹ ∘ ξ_c(prev)` carried to this capture, `ξ_ref(t) ∘ e`, gives the θ and
//! 1/κ of Algorithm 1 Step 4 in place of the log-polar estimate of Steps 1-3, and Step 4's
//! translation POC and the refinement run as ever. A result below the confidence threshold is
//! registered again from scratch, so a wrong prior (a jump, a relay far off) costs time, not
//! a measurement. The prior lapses after a frame below the threshold and after a gap of 0.5 s
//! between captures.
//!
//! Nothing here allocates per frame ([`VisionStep::process`]).
//!
//! # The vision thread
//! `spawn` runs the step on its own thread: it waits for the newest camera frame
//! ([`FrameSink`](crate::camera::FrameSink)), registers it at the reference time the control thread's clock gives
//! ([`VisionShared::t0_us`]), publishes the [`Measurement`] (newest wins) and prepares the next
//! reference frame, and with the live web view on, its copies of the frame and the reference
//! frame for the view ([`ViewBoard`]).

use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::{Receiver, Sender};
use vservo_control::{Feature, unwrap_near};
use vservo_reference::Reference;
use vservo_vision::{
    CONFIDENCE_THRESHOLD, Config as RegConfig, ImageView, Lens, Registrar, Registration,
    Undistorter,
};

use crate::camera::Frame;
use crate::config::Config;
use crate::control::Measurement;
use crate::error::{ConfigError, DaemonError};
use crate::threads;

mod frames;
mod inputs;
mod thread;
mod view;

pub use frames::ReferenceFrames;
pub use inputs::VisionInputs;
pub use thread::VisionShared;
pub(crate) use thread::spawn;
pub use view::{VIEW_BUFFERS, View, ViewBoard};

/// Reference frames whose keys are prepared ahead of the vision thread: spare registrars besides
/// the one in use and the key frame's (see the module docs' memory bound).
pub const PREPARED_FRAMES: usize = 3;

/// The reference frames wanted next, by priority: at most the prepared ones and the one in use.
const WANTED: usize = PREPARED_FRAMES + 1;

/// A tracking error older than this (µs between captures) is no prior for a warm start.
const WARM_START_MAX_GAP_US: u64 = 500_000;

/// A registrar on its way to, or back from, the preparer: the reference frame whose key it
/// is to hold, and whether setting it worked.
struct Job {
    index: usize,
    reg: Registrar,
    ok: bool,
}

/// The preparer thread's ends of its two channels.
struct PreparerLink {
    jobs: Sender<Job>,
    done: Receiver<Job>,
    thread: JoinHandle<()>,
}

/// The spare registrars and where each one is.
struct Pool {
    /// Keyed, ready to use (index = its reference frame).
    ready: Vec<Job>,
    /// Without a useful key.
    idle: Vec<Registrar>,
    /// Reference frames being prepared by the preparer thread.
    in_flight: Vec<usize>,
    /// The preparer thread, when started ([`VisionStep::start_preparer`]).
    preparer: Option<PreparerLink>,
}

/// The planned-once vision step.
pub struct VisionStep {
    reference: Arc<Reference>,
    frames: Option<Arc<ReferenceFrames>>,
    size: usize,
    fallback_peak: f64,
    key: Registrar,
    /// The key frame's pixels (`size²`), for the web view ([`VisionStep::reference_image`]).
    key_image: Vec<u8>,
    relay: Registrar,
    relay_index: Option<usize>,
    pool: Pool,
    /// Reference time and daemon time (µs) of the last capture registered.
    last: Option<(f64, u64)>,
    /// Reference time from the capture before the last to the last, s (0: paused).
    advance_s: f64,
    /// Time between captures, s, smoothed (`camera.period-s` before two captures).
    capture_interval_s: f64,
    processed: u64,
    late_key_sets: u64,
    /// `vision.warm-start`: register from [`VisionStep::tracking`] when there is one.
    warm_start: bool,
    /// The last confident measurement's tracking error, ξ_c relative to ξ_ref at its capture
    /// (`ξ_ref(t)⁻¹ ∘ ξ_c`), with its capture time (µs): the next frame's prior is
    /// `ξ_ref(t_next) ∘ error`, seen from the image it is registered against.
    tracking: Option<(Feature, u64)>,
    /// Frames whose measurement came from a warm start (no fallback).
    warm_starts: u64,
    /// `camera.calibration`: the registration window's remap table and the window it fills.
    undistort: Option<(Undistorter, Vec<u8>)>,
    /// The registration of the last frame measured, when it was confident (for the tilt).
    last_confident: Option<Registration>,
    /// The mount tilt's recent estimates ([`VisionStep::update_tilt`]).
    tilts: TiltWindow,
    /// The focal length of the tilt, px (`camera.focal-length-px` or the calibration's fx).
    focal_px: f64,
    /// `vision.max-tilt-deg`, and whether the log has warned since the tilt last was below.
    max_tilt_deg: f64,
    tilt_warned: bool,
}

/// The last [`TILT_WINDOW`] estimates of the mount tilt, degrees, in a fixed ring.
#[derive(Debug, Clone, Copy)]
struct TiltWindow {
    values: [f64; TILT_WINDOW],
    len: usize,
    next: usize,
}

/// Estimates the daemon's tilt is the median of.
pub const TILT_WINDOW: usize = 15;

impl TiltWindow {
    fn push(&mut self, v: f64) {
        self.values[self.next] = v;
        self.next = (self.next + 1) % TILT_WINDOW;
        self.len = (self.len + 1).min(TILT_WINDOW);
    }

    /// The median (`None` before the first estimate). Allocates nothing.
    fn median(&self) -> Option<f64> {
        if self.len == 0 {
            return None;
        }
        let mut v = [0.0; TILT_WINDOW];
        v[..self.len].copy_from_slice(&self.values[..self.len]);
        let v = &mut v[..self.len];
        v.sort_unstable_by(f64::total_cmp);
        let k = self.len / 2;
        Some(if self.len % 2 == 1 {
            v[k]
        } else {
            0.5 * (v[k - 1] + v[k])
        })
    }
}

impl std::fmt::Debug for VisionStep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VisionStep")
            .field("size", &self.size)
            .field("frames", &self.frames.as_ref().map(|f| f.len()))
            .field("relay_index", &self.relay_index)
            .field("prepared", &self.prepared_indices().collect::<Vec<_>>())
            .field("processed", &self.processed)
            .finish_non_exhaustive()
    }
}

impl VisionStep {
    /// Plans the registrars (all allocation happens here: the key frame's, the one in use and,
    /// with reference frames, [`PREPARED_FRAMES`] spares) and sets the key from the reference
    /// frames when given.
    ///
    /// # Errors
    /// [`DaemonError::Vision`] for a size the registrar refuses or a textureless key.
    pub fn new(
        cfg: &Config,
        reference: Arc<Reference>,
        frames: Option<ReferenceFrames>,
    ) -> Result<Self, DaemonError> {
        Self::with_inputs(cfg, reference, frames, VisionInputs::load(cfg)?)
    }

    /// As [`VisionStep::new`], with `camera.calibration` and `vision.mask` already read
    /// ([`VisionInputs::load`]): every registrar ignores the mask's pixels, and every frame's
    /// registration window is undistorted with the calibration.
    ///
    /// # Errors
    /// As [`VisionStep::new`]; [`ConfigError::BadFile`] for a mask that leaves too little of
    /// the view.
    pub fn with_inputs(
        cfg: &Config,
        reference: Arc<Reference>,
        frames: Option<ReferenceFrames>,
        inputs: VisionInputs,
    ) -> Result<Self, DaemonError> {
        let n = cfg.camera.size_px;
        let mut rc = RegConfig::new(n, n);
        rc.refine_iterations = cfg.vision.refine_iterations;
        // The lens (issue 16): frames undistorted with the calibration have none left; an
        // uncalibrated camera takes the k that its teaching video's extraction fixed (the same
        // camera), or estimates it in every registration when the reference has none.
        // k is relative to half the window's side: the reference's window may be another size
        // (both are centre crops at the camera's pixel scale).
        let meta = reference.metadata();
        let to_window = (n as f64 / meta.width.min(meta.height) as f64).powi(2);
        let lens = match (&inputs.undistort, meta.lens_k) {
            (Some(_), _) => Lens::Known(0.0),
            (None, Some(k)) => Lens::Known(k * to_window),
            (None, None) => Lens::PerRegistration,
        };
        if let (None, Lens::Known(k)) = (&inputs.undistort, lens) {
            tracing::info!(
                k,
                "reference lens_k: the uncalibrated lens that the extraction fixed, applied and \
                 not estimated"
            );
        }
        let plan = || -> Result<Registrar, DaemonError> {
            let mut r = Registrar::new(rc.clone())?;
            r.set_lens(lens).map_err(|e| ConfigError::BadFile {
                key: "reference.file".into(),
                path: cfg.reference.file.display().to_string(),
                message: format!("lens_k: {e}"),
            })?;
            if let (Some(mask), Some(path)) = (&inputs.mask, &cfg.vision.mask) {
                r.set_mask(Some(&ImageView::new(n, n, mask)?))
                    .map_err(|e| ConfigError::BadFile {
                        key: "vision.mask".into(),
                        path: path.display().to_string(),
                        message: e.to_string(),
                    })?;
            }
            Ok(r)
        };
        let mut key = plan()?;
        let relay = plan()?;
        let mut key_image = vec![0; n * n];
        // Frame 0 is the key frame whether or not the relays are used.
        if let Some(fr) = &frames {
            key.set_key(&fr.view(0)?)?;
            key_image.copy_from_slice(&fr.images()[0]);
        }
        let frames = frames
            .filter(|_| cfg.vision.use_reference_frames)
            .map(Arc::new);
        let spares = if frames.is_some() { PREPARED_FRAMES } else { 0 };
        let mut idle = Vec::with_capacity(PREPARED_FRAMES);
        for _ in 0..spares {
            idle.push(plan()?);
        }
        Ok(Self {
            reference,
            frames,
            size: n,
            fallback_peak: cfg.vision.key_fallback_peak,
            key,
            key_image,
            relay,
            relay_index: None,
            pool: Pool {
                ready: Vec::with_capacity(PREPARED_FRAMES),
                idle,
                in_flight: Vec::with_capacity(PREPARED_FRAMES),
                preparer: None,
            },
            last: None,
            advance_s: 0.0,
            capture_interval_s: cfg.camera.period_s,
            processed: 0,
            late_key_sets: 0,
            warm_start: cfg.vision.warm_start,
            tracking: None,
            warm_starts: 0,
            undistort: inputs.undistort.map(|t| (t, vec![0; n * n])),
            last_confident: None,
            tilts: TiltWindow {
                values: [0.0; TILT_WINDOW],
                len: 0,
                next: 0,
            },
            focal_px: inputs.fx.unwrap_or(cfg.camera.focal_length_px),
            max_tilt_deg: cfg.vision.max_tilt_deg,
            tilt_warned: false,
        })
    }

    /// Starts the preparer thread: from now on [`VisionStep::prepare`] hands the keys to set
    /// to it and returns at once. Without reference frames there is nothing to prepare and no
    /// thread is started.
    ///
    /// # Errors
    /// [`DaemonError::Thread`].
    pub fn start_preparer(&mut self) -> Result<(), DaemonError> {
        let Some(frames) = self.frames.clone() else {
            return Ok(());
        };
        if self.pool.preparer.is_some() {
            return Ok(());
        }
        // Never full: at most PREPARED_FRAMES jobs exist.
        let (jobs, todo) = crossbeam_channel::bounded::<Job>(PREPARED_FRAMES);
        let (finished, done) = crossbeam_channel::bounded::<Job>(PREPARED_FRAMES);
        let thread = threads::spawn("prepare", move || {
            // Normal priority on purpose: the vision and control threads come first.
            for mut job in todo {
                job.ok = match frames.view(job.index) {
                    Ok(view) => job.reg.set_key(&view).is_ok(),
                    Err(_) => false,
                };
                if finished.send(job).is_err() {
                    break;
                }
            }
        })?;
        self.pool.preparer = Some(PreparerLink { jobs, done, thread });
        Ok(())
    }

    /// Stops the preparer thread (if started) and waits for it.
    pub fn stop_preparer(&mut self) {
        if let Some(PreparerLink { jobs, done, thread }) = self.pool.preparer.take() {
            drop(jobs);
            drop(done);
            thread.join().ok();
        }
    }

    /// Uses `frame` (centre-cropped) as the key image when no key was set from the reference
    /// frames. Returns whether it did.
    ///
    /// # Errors
    /// [`DaemonError::Vision`] for a frame smaller than the registration size or textureless.
    pub fn key_from_first_frame(&mut self, frame: &Frame) -> Result<bool, DaemonError> {
        if self.key.has_key() {
            return Ok(false);
        }
        undistort_frame(&mut self.undistort, frame)?;
        let view = window(&self.undistort, self.size, frame)?;
        self.key.set_key(&view)?;
        for r in 0..self.size {
            self.key_image[r * self.size..(r + 1) * self.size].copy_from_slice(view.row(r));
        }
        Ok(true)
    }

    /// The pixels (`size²`) of reference frame `j` (0 = the key frame, also when it was the
    /// first camera frame).
    #[must_use]
    pub fn reference_image(&self, j: usize) -> &[u8] {
        match &self.frames {
            Some(fr) if j > 0 && j < fr.len() => &fr.images()[j],
            _ => &self.key_image,
        }
    }

    /// The registration window of the frame last processed: its centre crop, or with a
    /// calibration its undistorted window.
    fn crop<'a>(&'a self, frame: &'a Frame) -> Result<ImageView<'a>, DaemonError> {
        window(&self.undistort, self.size, frame)
    }

    /// The reference frame a capture at reference time `t_s` is registered against: the one
    /// nearest in time, or 0 (the key) without reference frames.
    #[must_use]
    pub fn target_index(&self, t_s: f64) -> usize {
        match &self.frames {
            Some(fr) => self.reference.nearest_index(t_s).min(fr.len() - 1),
            None => 0,
        }
    }

    /// The two reference frames around `t_s`: the nearest, then its neighbour on `t_s`'s side
    /// (a capture a little later or earlier than expected lands on one of them).
    fn bracket(&self, t_s: f64) -> [usize; 2] {
        let near = self.target_index(t_s);
        let last = self.frames.as_ref().map_or(0, |f| f.len() - 1);
        let samples = self.reference.samples();
        let other = if samples.get(near).is_some_and(|s| t_s < s.t) {
            near.saturating_sub(1)
        } else {
            (near + 1).min(last).min(samples.len().saturating_sub(1))
        };
        [near, other]
    }

    /// The reference frames wanted for a capture expected at `t_s`, by priority, without the
    /// key frame (its own registrar) or repeats.
    ///
    /// While the reference clock runs, the pair around `t_s`, then the pair around the last
    /// capture's time (for a halt). While it is paused (the last capture's reference time did
    /// not advance: before the first start, or halted), the frame the last capture used and
    /// then every frame up to the pair around `t_s`, since a start may come at any moment
    /// before the next capture.
    fn wanted(&self, t_s: f64) -> ([usize; WANTED], usize) {
        let mut out = [0; WANTED];
        let mut len = 0;
        let mut push = |j: usize| {
            if j != 0 && len < WANTED && !out[..len].contains(&j) {
                out[len] = j;
                len += 1;
            }
        };
        let [a, b] = self.bracket(t_s);
        match self.last {
            Some((t, _)) if self.advance_s < 0.5 * self.capture_interval_s => {
                let [c, d] = self.bracket(t);
                push(c);
                push(a);
                push(b);
                for j in c.min(a)..c.max(a) {
                    push(j);
                }
                push(d);
            }
            last => {
                push(a);
                push(b);
                let [c, d] = last.map_or([0, 0], |(t, _)| self.bracket(t));
                push(c);
                push(d);
            }
        }
        (out, len)
    }

    /// Notes a registered capture: its reference time, how far the reference clock advanced
    /// since the last one, and the capture interval (smoothed).
    fn note_capture(&mut self, t_s: f64, capture_us: u64) {
        if let Some((t_prev, prev_us)) = self.last {
            let dt = capture_us.saturating_sub(prev_us) as f64 * 1e-6;
            self.capture_interval_s = 0.8 * self.capture_interval_s + 0.2 * dt;
            self.advance_s = t_s - t_prev;
        }
        self.last = Some((t_s, capture_us));
    }

    /// Takes back the registrars the preparer has finished with. Never blocks.
    fn collect(&mut self) {
        while let Some(job) = (self.pool.preparer.as_ref()).and_then(|l| l.done.try_recv().ok()) {
            self.returned(job);
        }
    }

    /// Files a registrar back from the preparer: ready, or idle when its key could not be set
    /// or its frame was meanwhile set late in the registrar in use.
    fn returned(&mut self, job: Job) {
        self.pool.in_flight.retain(|&j| j != job.index);
        if job.ok && self.relay_index != Some(job.index) {
            self.pool.ready.push(job);
        } else {
            self.pool.idle.push(job.reg);
        }
    }

    /// Waits (at most `timeout`) until the preparer thread has finished the work handed over,
    /// as the time between two camera frames normally allows; returns whether it has. Without
    /// the thread there is nothing to wait for. For tests and benchmarks: the vision thread
    /// never waits.
    pub fn wait_prepared(&mut self, timeout: Duration) -> bool {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            self.collect();
            if self.pool.in_flight.is_empty() || self.pool.preparer.is_none() {
                return true;
            }
            if std::time::Instant::now() > deadline {
                return false;
            }
            // Polling, not a blocking receive: a channel's first blocking wait on a thread
            // allocates, and this runs inside allocation-counting tests.
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// Prepares the reference frames a capture expected at reference time `t_s` may need (call
    /// after publishing, off the latency path). With the preparer thread running
    /// ([`VisionStep::start_preparer`]) this only hands the work over; without it, the keys are
    /// set here. Allocates nothing.
    ///
    /// # Errors
    /// [`DaemonError::Vision`] for a textureless reference frame (without the preparer thread;
    /// with it, such a frame is simply not prepared and its key is set late).
    pub fn prepare(&mut self, t_s: f64) -> Result<(), DaemonError> {
        if self.frames.is_none() {
            return Ok(());
        }
        self.collect();
        let (want, len) = self.wanted(t_s);
        let want = &want[..len];
        // Free what is no longer wanted.
        let mut k = 0;
        while k < self.pool.ready.len() {
            if want.contains(&self.pool.ready[k].index) {
                k += 1;
            } else {
                let job = self.pool.ready.swap_remove(k);
                self.pool.idle.push(job.reg);
            }
        }
        for &j in want {
            let have = self.relay_index == Some(j)
                || self.pool.ready.iter().any(|p| p.index == j)
                || self.pool.in_flight.contains(&j);
            if have {
                continue;
            }
            let Some(mut reg) = self.pool.idle.pop() else {
                break;
            };
            match &self.pool.preparer {
                Some(link) => {
                    self.pool.in_flight.push(j);
                    let job = Job {
                        index: j,
                        reg,
                        ok: false,
                    };
                    if let Err(e) = link.jobs.try_send(job) {
                        // Cannot happen (the channel holds every spare); keep the registrar.
                        self.pool.in_flight.pop();
                        self.pool.idle.push(e.into_inner().reg);
                    }
                }
                None => {
                    let view = Self::frame_view(self.frames.as_ref(), j)?;
                    match reg.set_key(&view) {
                        Ok(()) => self.pool.ready.push(Job {
                            index: j,
                            reg,
                            ok: true,
                        }),
                        Err(e) => {
                            self.pool.idle.push(reg);
                            return Err(e.into());
                        }
                    }
                }
            }
        }
        Ok(())
    }

    fn frame_view(
        frames: Option<&Arc<ReferenceFrames>>,
        j: usize,
    ) -> Result<ImageView<'_>, DaemonError> {
        match frames {
            Some(fr) => fr.view(j),
            None => Err(DaemonError::Camera("no reference frames".into())),
        }
    }

    /// Makes `self.relay` hold reference frame `j`'s key: the one in use already, a prepared
    /// one, or (late, on the latency path) set now.
    fn use_relay(&mut self, j: usize) -> Result<(), DaemonError> {
        if self.relay_index == Some(j) {
            return Ok(());
        }
        self.collect();
        if let Some(k) = self.pool.ready.iter().position(|p| p.index == j) {
            let mut job = self.pool.ready.swap_remove(k);
            std::mem::swap(&mut self.relay, &mut job.reg);
            match self.relay_index.replace(j) {
                // The registrar that was in use keeps its key: still a prepared frame.
                Some(previous) => self.pool.ready.push(Job {
                    index: previous,
                    ..job
                }),
                None => self.pool.idle.push(job.reg),
            }
            return Ok(());
        }
        // Not prepared in advance: the key change costs latency now.
        self.late_key_sets += 1;
        self.relay_index = None;
        let view = Self::frame_view(self.frames.as_ref(), j)?;
        self.relay.set_key(&view)?;
        self.relay_index = Some(j);
        Ok(())
    }

    /// The reference frames whose keys are ready beside the one in use (at most
    /// [`PREPARED_FRAMES`]).
    pub fn prepared_indices(&self) -> impl Iterator<Item = usize> + '_ {
        self.pool.ready.iter().map(|p| p.index)
    }

    /// What the registrars take of the camera's lens: none left with `camera.calibration`
    /// (the frames are undistorted), else the reference's `lens_k` (the uncalibrated lens that
    /// the teaching video's extraction fixed), else k estimated in every registration.
    #[must_use]
    pub fn lens(&self) -> Lens {
        self.key.lens()
    }

    /// Registrars this step owns: the key frame's, the one in use, and the spares (prepared,
    /// idle or at the preparer). Constant after [`VisionStep::new`].
    #[must_use]
    pub fn registrars(&self) -> usize {
        2 + self.pool.ready.len() + self.pool.idle.len() + self.pool.in_flight.len()
    }

    /// The reference time the capture after one at `t_s` is expected at: `t_s` plus the
    /// capture interval smoothed over the last few captures (`camera.period-s` at first; at
    /// most `4 * period_s`). Smoothed, a capture's jitter moves the prediction by about its own
    /// size, well within the half sample spacing that the prepared pair around it covers.
    #[must_use]
    pub fn next_capture_t(&self, t_s: f64, period_s: f64) -> f64 {
        t_s + self.capture_interval_s.min(4.0 * period_s)
    }

    /// Registers `frame`, captured at reference time `t_s`, and returns the measurement
    /// (`published_us` is left for the caller to stamp). Allocates nothing.
    ///
    /// # Errors
    /// [`DaemonError::Vision`] for a frame of the wrong size or without texture (e.g. an
    /// occluded lens), or before a key is set.
    pub fn process(&mut self, frame: &Frame, t_s: f64) -> Result<Measurement, DaemonError> {
        let j = self.target_index(t_s);
        if j != 0 {
            self.use_relay(j)?;
        }
        undistort_frame(&mut self.undistort, frame)?;
        let view = window(&self.undistort, self.size, frame)?;
        let samples = self.reference.samples();
        let at_capture = self.reference.evaluate(t_s).xi;
        // The prior of a warm start: the last tracking error carried to this capture's ξ_ref,
        // unless its capture is more than WARM_START_MAX_GAP_US before this one.
        let predicted = self
            .tracking
            .filter(|&(_, us)| {
                self.warm_start && frame.capture_us.saturating_sub(us) <= WARM_START_MAX_GAP_US
            })
            .map(|(error, _)| at_capture.compose(&error));
        let (mut feature, mut peak, mut confidence, mut relay) = (Feature::KEY, 0.0, 0.0, 0);
        let mut warm = false;
        let mut chosen = None;
        if j != 0 {
            let r = match predicted {
                Some(p) => self
                    .relay
                    .register_near(&view, &p.relative_to(&samples[j].xi))?,
                None => self.relay.register(&view)?,
            };
            // ξ_c = ξ_ref[j] ∘ ξ(j → current), DESIGN.md §1.
            feature = samples[j].xi.compose(&r.feature);
            (peak, confidence, warm) = (r.peak, r.confidence, r.from_prior);
            relay = j;
            chosen = Some(r);
        }
        if j == 0 || peak < self.fallback_peak || confidence < CONFIDENCE_THRESHOLD {
            // Against the key, the prior only when the key is the image of choice (j = 0): a
            // fallback follows a doubtful registration, which may have come from the prior.
            let r = match predicted.filter(|_| j == 0) {
                Some(p) => self.key.register_near(&view, &p)?,
                None => self.key.register(&view)?,
            };
            // The more confident registration wins (the peak is fooled by what does not move
            // with the scene: a gripper in view, a large occluder).
            if j == 0 || r.confidence > confidence {
                feature = r.feature;
                (peak, confidence, warm) = (r.peak, r.confidence, r.from_prior);
                relay = 0;
                chosen = Some(r);
            }
        }
        // θ of a key registration is wrapped; keep it continuous with the unwrapped reference.
        feature.0[3] = unwrap_near(feature.0[3], at_capture.theta());
        self.tracking = (confidence >= CONFIDENCE_THRESHOLD)
            .then(|| (feature.relative_to(&at_capture), frame.capture_us));
        self.last_confident = chosen.filter(|_| confidence >= CONFIDENCE_THRESHOLD);
        self.processed += 1;
        self.warm_starts += u64::from(warm);
        self.note_capture(t_s, frame.capture_us);
        Ok(Measurement {
            feature,
            capture_us: frame.capture_us,
            arrival_us: frame.arrival_us,
            published_us: 0,
            peak,
            confidence,
            relay,
            frame_seq: frame.seq,
        })
    }

    /// Adds the last frame's estimate of the mount tilt (when its registration was confident
    /// and its motion against its reference frame shows one) and returns the median of the
    /// recent estimates, degrees. Off the latency path: the vision thread calls it after
    /// publishing the measurement. Allocates nothing.
    pub fn update_tilt(&mut self) -> Option<f64> {
        let n = self.size;
        if let Some(t) = self
            .last_confident
            .take()
            .and_then(|r| r.mount_tilt_deg(n, n, self.focal_px))
        {
            self.tilts.push(t);
        }
        self.tilts.median()
    }

    /// Frames processed so far.
    #[must_use]
    pub fn processed(&self) -> u64 {
        self.processed
    }

    /// Frames measured from a warm start so far (`vision.warm-start`; see the module docs).
    #[must_use]
    pub fn warm_starts(&self) -> u64 {
        self.warm_starts
    }

    /// Frames whose reference frame had not been prepared ([`VisionStep::prepare`]), so its
    /// key was set on the latency path.
    #[must_use]
    pub fn late_key_sets(&self) -> u64 {
        self.late_key_sets
    }
}

/// With a calibration, undistorts `frame`'s registration window into the buffer. Allocates
/// nothing.
fn undistort_frame(
    undistort: &mut Option<(Undistorter, Vec<u8>)>,
    frame: &Frame,
) -> Result<(), DaemonError> {
    if let Some((table, window)) = undistort {
        let full = ImageView::new(frame.width, frame.height, &frame.pixels)?;
        table.undistort(&full, window).map_err(|e| {
            DaemonError::Camera(format!(
                "frame {} ({}x{}) cannot be undistorted: {e}",
                frame.seq, frame.width, frame.height
            ))
        })?;
    }
    Ok(())
}

/// The registration window of `frame`: the undistorted window (filled by
/// [`undistort_frame`]) with a calibration, its centre crop without.
fn window<'a>(
    undistort: &'a Option<(Undistorter, Vec<u8>)>,
    size: usize,
    frame: &'a Frame,
) -> Result<ImageView<'a>, DaemonError> {
    match undistort {
        Some((_, window)) => Ok(ImageView::new(size, size, window)?),
        None => {
            let full = ImageView::new(frame.width, frame.height, &frame.pixels)?;
            Ok(full.centre_crop(size, size)?)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tilt_window_is_the_median_of_the_last_estimates() {
        let mut w = TiltWindow {
            values: [0.0; TILT_WINDOW],
            len: 0,
            next: 0,
        };
        assert_eq!(w.median(), None);
        for v in [3.0, 1.0, 2.0] {
            w.push(v);
        }
        assert_eq!(w.median(), Some(2.0));
        w.push(10.0);
        assert_eq!(w.median(), Some(2.5));
        // Older estimates leave the window: after TILT_WINDOW of 0.5, only those count.
        for _ in 0..TILT_WINDOW {
            w.push(0.5);
        }
        assert_eq!(w.median(), Some(0.5));
    }
}

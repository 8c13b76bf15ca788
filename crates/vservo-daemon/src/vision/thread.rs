//! The vision thread: waits for the newest frame, registers it, publishes the measurement and
//! prepares the next reference frames.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use tracing::{info, warn};
use vservo_control::Feature;

use crate::camera::{Frame, FrameSink};
use crate::clock::now_us;
use crate::control::Measurement;
use crate::error::DaemonError;
use crate::handoff::Mailbox;
use crate::threads;

use super::{ViewBoard, VisionStep};

/// What the vision thread shares with the control thread.
#[derive(Debug, Default)]
pub struct VisionShared {
    /// The newest measurement (newest wins).
    pub measurements: Mailbox<Measurement>,
    /// The reference clock's origin, µs on the daemon's clock (set by the control thread; 0
    /// before the first start).
    pub t0_us: AtomicU64,
    /// Frames registered.
    pub processed: AtomicU64,
    /// Frames that could not be registered.
    pub errors: AtomicU64,
    /// Frames whose reference frame had not been prepared ([`VisionStep::late_key_sets`]).
    pub late_key_sets: AtomicU64,
    /// Frames measured from a warm start ([`VisionStep::warm_starts`]).
    pub warm_starts: AtomicU64,
    /// The camera's estimated tilt ([`VisionStep::update_tilt`]), as `f64` bits; 0 before the
    /// first estimate ([`VisionShared::tilt_deg`]).
    pub tilt_deg_bits: AtomicU64,
    /// `vision.max-tilt-deg`, for the status.
    pub max_tilt_deg: f64,
    /// The web view's copies of each frame and its reference frame (`service.web-listen`
    /// only).
    pub views: Option<ViewBoard>,
}

impl VisionShared {
    /// The camera's estimated tilt off the plane normal, degrees (NaN before the first
    /// estimate).
    pub fn tilt_deg(&self) -> f64 {
        match self.tilt_deg_bits.load(Ordering::Relaxed) {
            0 => f64::NAN,
            b => f64::from_bits(b),
        }
    }

    fn set_tilt_deg(&self, t: f64) {
        // An exact 0 would read as "none yet".
        self.tilt_deg_bits
            .store(t.max(1e-9).to_bits(), Ordering::Relaxed);
    }
}

/// Starts the vision thread (and its preparer, [`VisionStep::start_preparer`]): registers every
/// frame `frames` hands over until `quit` is set.
/// `extra_delay` slows every registration down on purpose (`vision.extra-delay-s`, fault
/// injection).
///
/// # Errors
/// [`DaemonError::Thread`].
pub(crate) fn spawn(
    mut step: VisionStep,
    frames: Arc<FrameSink>,
    shared: Arc<VisionShared>,
    quit: Arc<AtomicBool>,
    (priority, period_s, extra_delay): (u8, f64, Duration),
) -> Result<JoinHandle<()>, DaemonError> {
    let sink = frames.clone();
    step.start_preparer()?;
    let thread = threads::spawn("vision", move || {
        threads::set_priority("vision", priority);
        while !quit.load(Ordering::Acquire) {
            let Some(frame) = sink.take() else {
                std::thread::park_timeout(Duration::from_millis(20));
                continue;
            };
            step.run_one(&frame, &shared, period_s, extra_delay);
        }
        step.stop_preparer();
    })?;
    if !frames.set_consumer(thread.thread().clone()) {
        warn!("another thread waits for the camera frames: each frame waits up to 20 ms");
    }
    Ok(thread)
}

impl VisionStep {
    /// Warns once when the tilt estimate passes `vision.max-tilt-deg`, again only after it
    /// fell below 0.8 of it.
    fn warn_tilt(&mut self, t: f64) {
        if t > self.max_tilt_deg && !self.tilt_warned {
            warn!(
                tilt_deg = t,
                bound_deg = self.max_tilt_deg,
                "the camera is tilted {t:.1}° off the plane normal (vision.max-tilt-deg {}°): \
                 the 4-DOF model assumes it looks straight at the plane, and the scale varies \
                 across the view; square the camera to the plane",
                self.max_tilt_deg
            );
            self.tilt_warned = true;
        } else if t < 0.8 * self.max_tilt_deg {
            self.tilt_warned = false;
        }
    }

    /// One frame of the vision thread: register, publish, prepare the next reference frame.
    fn run_one(
        &mut self,
        frame: &Frame,
        shared: &VisionShared,
        period_s: f64,
        extra_delay: Duration,
    ) {
        let t0 = shared.t0_us.load(Ordering::Acquire);
        let t_ref = if t0 == 0 {
            0.0
        } else {
            (frame.capture_us as f64 - t0 as f64) * 1e-6
        };
        match self.key_from_first_frame(frame) {
            Ok(true) => info!("no reference frames: the first camera frame is the key"),
            Ok(false) => {}
            Err(e) => warn!("cannot use the first frame as the key: {e}"),
        }
        let result = self.process(frame, t_ref);
        if !extra_delay.is_zero() {
            std::thread::sleep(extra_delay);
        }
        match result {
            Ok(mut m) => {
                m.published_us = now_us();
                let (seq, relay, peak) = (m.frame_seq, m.relay, m.peak);
                shared.measurements.publish(m);
                // After the measurement: the copies never delay a command.
                if let (Some(views), Ok(crop)) = (&shared.views, self.crop(frame)) {
                    views.publish(&crop, self.reference_image(relay), (seq, relay, peak));
                }
                shared.processed.fetch_add(1, Ordering::Relaxed);
                shared
                    .late_key_sets
                    .store(self.late_key_sets(), Ordering::Relaxed);
                shared
                    .warm_starts
                    .store(self.warm_starts(), Ordering::Relaxed);
                if let Some(t) = self.update_tilt() {
                    shared.set_tilt_deg(t);
                    self.warn_tilt(t);
                }
            }
            Err(e) => {
                let n = shared.errors.fetch_add(1, Ordering::Relaxed);
                if n < 5 || n.is_multiple_of(100) {
                    warn!(frame = frame.seq, "frame not registered: {e}");
                }
                // An unregistrable frame (e.g. a covered lens without texture) counts towards
                // `control.lost-frames` like a low peak: a NaN measurement is never used to steer.
                shared.measurements.publish(Measurement {
                    feature: Feature::new(f64::NAN, f64::NAN, f64::NAN, f64::NAN),
                    capture_us: frame.capture_us,
                    arrival_us: frame.arrival_us,
                    published_us: now_us(),
                    peak: f64::NAN,
                    confidence: f64::NAN,
                    relay: 0,
                    frame_seq: frame.seq,
                });
            }
        }
        let next = self.next_capture_t(t_ref, period_s);
        if let Err(e) = self.prepare(next) {
            warn!("cannot prepare the next reference frames: {e}");
        }
    }
}

//! Camera sources (config `camera.source`): `sim` frames arrive over the robot link (see
//! [`crate::link`]); `replay` plays a folder of images at the camera period; `v4l2` reads a
//! Video4Linux2 device ([`v4l2`]). Every source hands frames to the vision thread through a
//! [`FrameSink`]: newest frame wins, never blocking the source.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::clock::now_us;
use vservo_reference::{FrameSource, GrayFrame};

use crate::error::DaemonError;
use crate::handoff::Mailbox;

pub mod v4l2;

/// One camera frame as it reaches the daemon.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    /// The camera's sequence number.
    pub seq: u64,
    /// When the frame was exposed, µs (link time base).
    pub capture_us: u64,
    /// When the frame reached the daemon, µs.
    pub arrival_us: u64,
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Row-major 8-bit gray, `width·height` bytes.
    pub pixels: Vec<u8>,
}

/// Where camera sources put frames: a single-slot mailbox that wakes its consumer.
#[derive(Debug, Default)]
pub struct FrameSink {
    mailbox: Mailbox<Frame>,
}

impl FrameSink {
    /// Registers the thread to wake on each new frame (the vision thread); false when another
    /// was registered before (it stays).
    pub fn set_consumer(&self, thread: std::thread::Thread) -> bool {
        self.mailbox.set_consumer(thread)
    }

    /// Hands over a frame, replacing an unprocessed one, and wakes the consumer.
    pub fn publish(&self, frame: Frame) {
        self.mailbox.publish(frame);
    }

    /// The newest unprocessed frame.
    pub fn take(&self) -> Option<Frame> {
        self.mailbox.take()
    }

    /// Frames handed over so far.
    pub fn published(&self) -> u64 {
        self.mailbox.published()
    }

    /// Frames replaced before the vision thread took them (skipped frames).
    pub fn skipped(&self) -> u64 {
        self.mailbox.overwritten()
    }
}

/// Every frame of a folder of images, a Y4M file or a video (through `vservo-reference`'s
/// [`FrameSource`]), as 8-bit luma.
///
/// # Errors
/// [`DaemonError::Reference`] naming the file or frame.
pub fn read_frames(path: &Path) -> Result<Vec<GrayFrame>, DaemonError> {
    let mut source = FrameSource::open(path)?;
    let mut frames = Vec::with_capacity(source.len_hint().unwrap_or(0));
    loop {
        let mut f = GrayFrame::default();
        if !source.next_frame(&mut f)? {
            break;
        }
        frames.push(f);
    }
    Ok(frames)
}

/// The `replay` source: plays a folder of images (or a video) at a fixed period, stamping each frame
/// with the time it is handed over (capture = arrival).
#[derive(Debug)]
pub struct Replay {
    frames: Vec<GrayFrame>,
    period: Duration,
    looping: bool,
}

impl Replay {
    /// Decodes every frame of `path` now (so playback does no disk I/O).
    ///
    /// # Errors
    /// [`DaemonError::Reference`] naming the file or frame; [`DaemonError::Camera`] when there
    /// is no frame.
    pub fn load(path: &Path, period_s: f64, looping: bool) -> Result<Self, DaemonError> {
        let frames = read_frames(path)?;
        if frames.is_empty() {
            return Err(DaemonError::Camera(format!(
                "{}: no frame to replay",
                path.display()
            )));
        }
        Ok(Self {
            frames,
            period: Duration::from_secs_f64(period_s),
            looping,
        })
    }

    /// Plays into `sink` until `stop` is set (or the frames run out without looping).
    pub fn run(self, sink: &FrameSink, stop: &AtomicBool) {
        let mut next = Instant::now();
        let mut seq = 0u64;
        'outer: loop {
            for f in &self.frames {
                if stop.load(Ordering::Acquire) {
                    break 'outer;
                }
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                }
                next += self.period;
                seq += 1;
                let t = now_us();
                sink.publish(Frame {
                    seq,
                    capture_us: t,
                    arrival_us: t,
                    width: f.width,
                    height: f.height,
                    pixels: f.data.clone(),
                });
            }
            if !self.looping {
                break;
            }
        }
    }
}

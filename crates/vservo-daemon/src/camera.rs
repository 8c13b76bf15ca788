//! Camera sources (config `camera.source`): `sim` frames arrive over the robot link (see
//! [`crate::link`]); `replay` plays a folder of images at the camera period; `v4l2` reads a
//! Video4Linux2 device ([`v4l2`]). Every source hands frames to the vision thread through a
//! [`FrameSink`]: newest frame wins, never blocking the source.

use std::path::Path;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use vservo_proto::now_us;
use vservo_reference::{FrameSource, GrayFrame};

use crate::error::DaemonError;
use crate::handoff::Mailbox;
use crate::vision::Frame;

pub mod v4l2;

/// Where camera sources put frames: a single-slot mailbox plus a wake-up of the consumer.
#[derive(Debug, Default)]
pub struct FrameSink {
    mailbox: Mailbox<Frame>,
    consumer: OnceLock<std::thread::Thread>,
}

impl FrameSink {
    /// Registers the thread to wake on each new frame (the vision thread).
    pub fn set_consumer(&self, thread: std::thread::Thread) {
        self.consumer.set(thread).ok();
    }

    /// Hands over a frame, replacing an unprocessed one, and wakes the consumer.
    pub fn publish(&self, frame: Frame) {
        self.mailbox.publish(frame);
        if let Some(t) = self.consumer.get() {
            t.unpark();
        }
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

/// The centred `size×size` crop of a `w×h` gray image (copied).
///
/// # Errors
/// A message when the image is smaller than the crop.
pub fn centre_crop(px: &[u8], w: usize, h: usize, size: usize) -> Result<Vec<u8>, String> {
    if w < size || h < size || px.len() < w * h {
        return Err(format!(
            "image is {w}×{h}, smaller than the {size}×{size} crop"
        ));
    }
    let (x0, y0) = ((w - size) / 2, (h - size) / 2);
    let mut out = Vec::with_capacity(size * size);
    for r in 0..size {
        let start = (y0 + r) * w + x0;
        out.extend_from_slice(&px[start..start + size]);
    }
    Ok(out)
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

/// Starts a source thread for `replay` or `v4l2` (the `sim` source needs none).
///
/// # Errors
/// [`DaemonError::Thread`].
pub(crate) fn spawn(
    name: &'static str,
    body: impl FnOnce() + Send + 'static,
) -> Result<std::thread::JoinHandle<()>, DaemonError> {
    std::thread::Builder::new()
        .name(format!("vservo-{name}"))
        .spawn(body)
        .map_err(|source| DaemonError::Thread { name, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_crop_takes_the_middle() {
        let (w, h) = (6, 4);
        let px: Vec<u8> = (0..(w * h) as u8).collect();
        let c = centre_crop(&px, w, h, 2).unwrap();
        // x0 = 2, y0 = 1: rows 1 and 2, columns 2 and 3.
        assert_eq!(c, vec![8, 9, 14, 15]);
        assert!(centre_crop(&px, w, h, 5).is_err());
    }
}

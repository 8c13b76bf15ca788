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
//! `vision.key-fallback-peak`, the frame is also registered against the key and the higher
//! peak wins. Setting a registrar's key costs about one registration, so after publishing a
//! measurement the step prepares the reference frame nearest to the *next* expected capture
//! time ([`VisionStep::prepare`]); the next frame then usually costs one registration only.
//!
//! Without `reference.frames` (or with `vision.use-reference-frames = false`) every frame is
//! registered against the key; without frames the key is the first camera frame.
//!
//! Nothing here allocates per frame ([`VisionStep::process`]).

use std::path::Path;
use std::sync::Arc;

use vservo_control::{Feature, unwrap_near};
use vservo_reference::Reference;
use vservo_vision::{Config as RegConfig, ImageView, Registrar, Registration};

use crate::config::Config;
use crate::control::Measurement;
use crate::error::DaemonError;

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

/// The teaching video's frames, centre-cropped to the registration size.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceFrames {
    size: usize,
    images: Vec<Vec<u8>>,
}

impl ReferenceFrames {
    /// Frames already in memory, each `size×size` (cropped).
    ///
    /// # Errors
    /// [`DaemonError::Camera`] when an image has the wrong size or there is none.
    pub fn new(size: usize, images: Vec<Vec<u8>>) -> Result<Self, DaemonError> {
        if images.is_empty() {
            return Err(DaemonError::Camera("no reference frames".into()));
        }
        if let Some(i) = images.iter().position(|im| im.len() != size * size) {
            return Err(DaemonError::Camera(format!(
                "reference frame {i} holds {} bytes, expected {size}×{size}",
                images[i].len()
            )));
        }
        Ok(Self { size, images })
    }

    /// Loads every frame of `path` (a folder of images, a Y4M file or a video) and
    /// centre-crops it to `size×size`.
    ///
    /// # Errors
    /// [`DaemonError::Reference`] / [`DaemonError::Camera`] naming the file or frame.
    pub fn load(path: &Path, size: usize) -> Result<Self, DaemonError> {
        let frames = crate::camera::read_frames(path)?;
        let mut images = Vec::with_capacity(frames.len());
        for (i, f) in frames.iter().enumerate() {
            images.push(
                crate::camera::centre_crop(&f.data, f.width, f.height, size).map_err(|e| {
                    DaemonError::Camera(format!("{} frame {i}: {e}", path.display()))
                })?,
            );
        }
        Self::new(size, images)
    }

    /// Number of frames.
    #[must_use]
    pub fn len(&self) -> usize {
        self.images.len()
    }

    /// Whether there is no frame (never, once built).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    fn view(&self, i: usize) -> Result<ImageView<'_>, DaemonError> {
        Ok(ImageView::new(self.size, self.size, &self.images[i])?)
    }
}

fn to_feature(r: &Registration) -> Feature {
    let f = r.feature;
    Feature::new(f.xi_x, f.xi_y, f.inv_kappa, f.theta)
}

/// The planned-once vision step.
pub struct VisionStep {
    reference: Arc<Reference>,
    frames: Option<ReferenceFrames>,
    size: usize,
    fallback_peak: f64,
    key: Registrar,
    relay: Registrar,
    relay_index: Option<usize>,
    processed: u64,
    late_key_sets: u64,
}

impl std::fmt::Debug for VisionStep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VisionStep")
            .field("size", &self.size)
            .field("frames", &self.frames.as_ref().map(ReferenceFrames::len))
            .field("relay_index", &self.relay_index)
            .field("processed", &self.processed)
            .finish_non_exhaustive()
    }
}

impl VisionStep {
    /// Plans the registrars (all allocation happens here) and sets the key from the reference
    /// frames when given.
    ///
    /// # Errors
    /// [`DaemonError::Vision`] for a size the registrar refuses or a textureless key.
    pub fn new(
        cfg: &Config,
        reference: Arc<Reference>,
        frames: Option<ReferenceFrames>,
    ) -> Result<Self, DaemonError> {
        let n = cfg.camera.size_px;
        let mut rc = RegConfig::new(n, n);
        rc.refine_iterations = cfg.vision.refine_iterations;
        let mut key = Registrar::new(rc.clone())?;
        let relay = Registrar::new(rc)?;
        // Frame 0 is the key frame whether or not the relays are used.
        if let Some(fr) = &frames {
            key.set_key(&fr.view(0)?)?;
        }
        let frames = frames.filter(|_| cfg.vision.use_reference_frames);
        Ok(Self {
            reference,
            frames,
            size: n,
            fallback_peak: cfg.vision.key_fallback_peak,
            key,
            relay,
            relay_index: None,
            processed: 0,
            late_key_sets: 0,
        })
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
        let view = self.crop(frame)?;
        self.key.set_key(&view)?;
        Ok(true)
    }

    fn crop<'a>(&self, frame: &'a Frame) -> Result<ImageView<'a>, DaemonError> {
        let full = ImageView::new(frame.width, frame.height, &frame.pixels)?;
        Ok(full.centre_crop(self.size, self.size)?)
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

    /// Prepares the relay registrar for a capture expected at reference time `t_s` (call after
    /// publishing, off the latency path).
    ///
    /// # Errors
    /// [`DaemonError::Vision`] for a textureless reference frame.
    pub fn prepare(&mut self, t_s: f64) -> Result<(), DaemonError> {
        let j = self.target_index(t_s);
        if j == 0 || self.relay_index == Some(j) {
            return Ok(());
        }
        if let Some(fr) = &self.frames {
            self.relay.set_key(&fr.view(j)?)?;
            self.relay_index = Some(j);
        }
        Ok(())
    }

    /// Registers `frame`, captured at reference time `t_s`, and returns the measurement
    /// (`published_us` is left for the caller to stamp). Allocates nothing.
    ///
    /// # Errors
    /// [`DaemonError::Vision`] for a frame of the wrong size or without texture (e.g. an
    /// occluded lens), or before a key is set.
    pub fn process(&mut self, frame: &Frame, t_s: f64) -> Result<Measurement, DaemonError> {
        let j = self.target_index(t_s);
        if j != 0 && self.relay_index != Some(j) {
            // Not prepared in advance: the key change costs latency now.
            self.late_key_sets += 1;
            self.prepare(t_s)?;
        }
        let view = self.crop(frame)?;
        let samples = self.reference.samples();
        let (mut feature, mut peak, mut relay) = (Feature::KEY, 0.0, 0);
        if j != 0 {
            let r = self.relay.register(&view)?;
            // ξ_c = ξ_ref[j] ∘ ξ(j → current), DESIGN.md §1.
            feature = samples[j].xi.compose(&to_feature(&r));
            peak = r.peak;
            relay = j;
        }
        if j == 0 || peak < self.fallback_peak {
            let r = self.key.register(&view)?;
            if j == 0 || r.peak > peak {
                feature = to_feature(&r);
                peak = r.peak;
                relay = 0;
            }
        }
        // θ of a key registration is wrapped; keep it continuous with the unwrapped reference.
        let near = self.reference.evaluate(t_s).xi.theta();
        feature.0[3] = unwrap_near(feature.0[3], near);
        self.processed += 1;
        Ok(Measurement {
            feature,
            capture_us: frame.capture_us,
            arrival_us: frame.arrival_us,
            published_us: 0,
            peak,
            relay,
            frame_seq: frame.seq,
        })
    }

    /// Frames processed so far.
    #[must_use]
    pub fn processed(&self) -> u64 {
        self.processed
    }

    /// Frames whose reference frame had not been prepared ([`VisionStep::prepare`]), so its
    /// key was set on the latency path.
    #[must_use]
    pub fn late_key_sets(&self) -> u64 {
        self.late_key_sets
    }
}

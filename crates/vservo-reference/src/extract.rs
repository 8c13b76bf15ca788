//! The extraction itself: key frame, relay images and composition (paper §3.2, §3.3).

use vservo_control::{Feature, unwrap_near};
use vservo_vision::{ImageView, Lens, Registrar, Registration, Undistorter};

use crate::ReferenceError;
use crate::file::{Metadata, Reference, Sample};
use crate::smooth::{self, Filter};
use crate::source::{FrameSource, GrayFrame};

/// Default relay threshold on the POC peak (paper §3.3). The peak falls for two reasons: the
/// view drifts away from the key (a relay is due), or something degrades the frame (a hand in
/// the view, blur, the light), and a relay taken then is a degraded frame whose error every
/// later frame inherits. The confidence rule ([`ExtractConfig::relay_confidence`]) and the
/// jump rule see the first reason; the peak rule is kept as the paper's safety net for very low
/// peaks. Measured (session 7): on `bank-realism/videos/workshop` 0.3 took 13 relays, 10 of
/// them under the hand (max 0.68 px off), 0.15 none (0.18 px); on the bank's long video
/// (`examples/sweep.rs`) every value from 0.05 to 0.7 works (0.03-0.12 px, 4 to 10 relays;
/// 0.15: 0.055 px, 4 relays); at 0.05 the peak-only rule once
/// accepted a wrong match (598 px) before the confidence rule existed, so 0.15 keeps 3x over it.
pub const DEFAULT_RELAY_THRESHOLD: f64 = 0.15;
/// Default floor on the POC peak below which a frame is unregistrable: wrong matches on the
/// bank peak near 0.05, neighbouring frames at 0.66 or more.
pub const DEFAULT_PEAK_FLOOR: f64 = 0.1;
/// Default minimum predicted overlap with the key/relay before a relay is forced.
pub const DEFAULT_MIN_OVERLAP: f64 = 0.0;

/// Settings of an extraction. Every field states its default ([`ExtractConfig::new`]).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct ExtractConfig {
    /// Registration size N: frames are centre-cropped to N x N pixels (default 256, §6).
    pub size: usize,
    /// Frame period in seconds (default 0.125, the paper's 125 ms): the time between frames
    /// pushed with [`Extractor::push`], and the reference's nominal period.
    pub period_s: f64,
    /// Relay rule 1 (paper §3.3): when the POC peak against the current key/relay falls below
    /// this, the previous good frame becomes the relay. Default [`DEFAULT_RELAY_THRESHOLD`].
    pub relay_threshold: f64,
    /// A frame whose peak stays below this even against the previous frame cannot be
    /// registered (default [`DEFAULT_PEAK_FLOOR`]).
    pub peak_floor: f64,
    /// Relay rule 1 on the confidence (issue 14): when the registration's confidence
    /// (`vservo_vision::Registration::confidence`) against the current key/relay falls below
    /// this, the previous confidently registered frame becomes the relay, as for a low peak;
    /// and only frames registered at least this confidently become relay candidates, so no
    /// relay is taken while a hand covers the view. Default
    /// [`vservo_vision::CONFIDENCE_THRESHOLD`].
    pub relay_confidence: f64,
    /// Relay rule 2 (beyond the paper): switch to a relay when the view's predicted overlap
    /// with the key/relay image, computed from ξ, falls below this fraction (0..1; default
    /// [`DEFAULT_MIN_OVERLAP`], i.e. off).
    pub min_overlap: f64,
    /// Relay rule 3 (beyond the paper): when ξ jumps away from its linear prediction from the
    /// two previous frames by more than this many pixels (any image corner), the frame is
    /// re-registered against the previous frame as a relay (default 8 px).
    pub max_jump_px: f64,
    /// Derivative filter (default the paper's 10-point moving average, §6.1).
    pub filter: Filter,
    /// Camera focal length in pixels, stored as metadata when known (default none).
    pub focal_px: Option<f64>,
    /// Interpolate unregistrable frames and mark them instead of failing (default false).
    pub skip_bad: bool,
    /// Register a frame from the linear prediction of the previous good frames when the last
    /// frame registered confidently (`vservo_vision::Registrar::register_near`: rotation and
    /// scale from the prediction instead of the log-polar POC, the full registration when the
    /// result is not confident; the POC peak of the relay rule is Step 4's either way).
    /// Default true.
    pub warm_start: bool,
    /// Registration settings; their size is overwritten by `size`.
    pub registration: vservo_vision::Config,
    /// The camera's calibration (default none): each frame's registration window is
    /// undistorted through a remap table built at the first frame (which must have the
    /// calibration's size, when it names one), and fx is the reference's focal length unless
    /// `focal_px` is given.
    pub calibration: Option<vservo_vision::Calibration>,
    /// [`extract`]: a video's own frame times ([`FrameSource::frame_time`], ffmpeg's pts) in
    /// place of `index · period_s` when the video has them (default true): a phone's variable
    /// frame rate keeps its real times.
    pub use_frame_times: bool,
    /// The camera's lens (beyond the paper; with `registration.radial_distortion`): its
    /// coefficient k is estimated with each of the first `lens_frames` confident
    /// registrations whose motion shows it (`vservo_vision::Registration::observed_lens_k`),
    /// then fixed at their median for the rest of the video
    /// (`vservo_vision::Registrar::set_lens`, `Lens::Known`); 0 estimates it in every
    /// registration. With a calibration the frames are undistorted, and k is 0 from the start.
    /// Default [`DEFAULT_LENS_FRAMES`].
    ///
    /// Why: a lens is the camera's, not a pair of frames'. Estimated with every homography, k
    /// and the projective terms trade off along a weakly determined direction and the fine
    /// level takes twice the steps (the bank's spiral, issue 16). At most [`MAX_LENS_FRAMES`].
    pub lens_frames: usize,
}

/// Default [`ExtractConfig::lens_frames`].
pub const DEFAULT_LENS_FRAMES: usize = 8;

/// The largest [`ExtractConfig::lens_frames`]: the estimates are held until k is fixed.
pub const MAX_LENS_FRAMES: usize = 1000;

impl ExtractConfig {
    /// The defaults for N x N registration.
    #[must_use]
    pub fn new(size: usize) -> Self {
        Self {
            size,
            period_s: 0.125,
            relay_threshold: DEFAULT_RELAY_THRESHOLD,
            peak_floor: DEFAULT_PEAK_FLOOR,
            relay_confidence: vservo_vision::CONFIDENCE_THRESHOLD,
            min_overlap: DEFAULT_MIN_OVERLAP,
            max_jump_px: 8.0,
            filter: Filter::paper(),
            focal_px: None,
            skip_bad: false,
            warm_start: true,
            registration: vservo_vision::Config::new(size, size),
            calibration: None,
            use_frame_times: true,
            lens_frames: DEFAULT_LENS_FRAMES,
        }
    }

    /// The naive chain (for comparison): every frame is registered against its predecessor
    /// and composed, i.e. a relay at every frame.
    #[must_use]
    pub fn naive_chain(mut self) -> Self {
        self.relay_threshold = f64::INFINITY;
        self.relay_confidence = 0.0;
        self.max_jump_px = f64::INFINITY;
        self.min_overlap = 0.0;
        self
    }

    fn validate(&self) -> Result<(), ReferenceError> {
        let bad =
            |what: &'static str, value: String| Err(ReferenceError::BadConfig { what, value });
        if !(self.period_s.is_finite() && self.period_s > 0.0) {
            return bad("period_s", self.period_s.to_string());
        }
        if self.peak_floor.is_nan() || self.relay_threshold.is_nan() {
            return bad("relay_threshold/peak_floor", "NaN".into());
        }
        if self.max_jump_px.is_nan() || self.max_jump_px <= 0.0 {
            return bad("max_jump_px", self.max_jump_px.to_string());
        }
        if !(0.0..=1.0).contains(&self.min_overlap) {
            return bad("min_overlap", self.min_overlap.to_string());
        }
        if !(0.0..=1.0).contains(&self.relay_confidence) {
            return bad("relay_confidence", self.relay_confidence.to_string());
        }
        if self.lens_frames > MAX_LENS_FRAMES {
            return bad("lens_frames", self.lens_frames.to_string());
        }
        self.filter
            .validate()
            .map_err(|e| ReferenceError::BadConfig {
                what: "filter",
                value: e,
            })
    }
}

impl Default for ExtractConfig {
    /// 256 x 256, the paper's size.
    fn default() -> Self {
        Self::new(256)
    }
}

/// Why a frame became a relay (for reports and plots).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum RelayReason {
    /// The peak fell below [`ExtractConfig::relay_threshold`] (paper §3.3).
    LowPeak,
    /// The confidence fell below [`ExtractConfig::relay_confidence`].
    LowConfidence,
    /// The predicted overlap fell below [`ExtractConfig::min_overlap`].
    LowOverlap,
    /// ξ jumped from its prediction by more than [`ExtractConfig::max_jump_px`].
    Jump,
}

/// A relay switch: frame `relay` became the reference image for frame `at`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelaySwitch {
    /// The frame that was being registered.
    pub at: usize,
    /// The frame that became the relay.
    pub relay: usize,
    /// Why.
    pub reason: RelayReason,
}

/// The result of an extraction: the reference plus what a report or plot needs.
#[derive(Debug, Clone)]
pub struct Extraction {
    /// The reference trajectory (what is saved).
    pub reference: Reference,
    /// The raw finite-difference derivative the filter was applied to (Fig. 11).
    pub raw_dxi: Vec<Feature>,
    /// Every relay switch, in order.
    pub relays: Vec<RelaySwitch>,
    /// Registrations performed (≥ frames − 1; more when relays were tried).
    pub registrations: usize,
    /// Of those, the ones kept from the warm start's prior ([`ExtractConfig::warm_start`]).
    pub warm_starts: usize,
    /// The camera's tilt off the plane normal, degrees (`vservo_vision::Registration::
    /// mount_tilt_deg`): the median over the confident registrations whose motion shows it;
    /// `None` without a focal length ([`ExtractConfig::focal_px`] or a calibration) or when no
    /// registration showed one. The 4-DOF control assumes none.
    pub mount_tilt_deg: Option<f64>,
    /// Registrations the tilt's median is taken over.
    pub tilt_estimates: usize,
    /// The lens coefficient k fixed for the video ([`ExtractConfig::lens_frames`]; 0 with a
    /// calibration); `None` when it was estimated with every registration (too few
    /// registrations showed it, or `lens_frames` 0, or no lens term).
    pub lens_k: Option<f64>,
    /// Registrations the lens's median was taken over (0 with a calibration).
    pub lens_estimates: usize,
}

/// Streaming extractor: feed frames in order with [`Extractor::push`], then
/// [`Extractor::finish`]. Holds two frame buffers (the previous good frame and the crop of the
/// current one) and one [`Registrar`]; per frame it allocates only the output sample.
pub struct Extractor {
    cfg: ExtractConfig,
    reg: Registrar,
    /// Crop of the previous good frame (candidate relay).
    prev: Vec<u8>,
    prev_index: Option<usize>,
    /// Crop of the current frame.
    cur: Vec<u8>,
    /// Frame index of the current key/relay and ξ of that frame.
    anchor: usize,
    anchor_xi: Feature,
    /// Each frame's time, s, and the time of the frame being pushed.
    t: Vec<f64>,
    next_t: f64,
    xi: Vec<Feature>,
    peak: Vec<f64>,
    confidence: Vec<f64>,
    relay_of: Vec<usize>,
    bad: Vec<bool>,
    relays: Vec<RelaySwitch>,
    registrations: usize,
    warm_starts: usize,
    frame_size: Option<(usize, usize)>,
    /// The registration window's undistortion ([`ExtractConfig::calibration`]), built at the
    /// first frame.
    undistort: Option<Undistorter>,
    /// The mount tilt estimated from each confident registration that shows one, degrees.
    tilts: Vec<f64>,
    /// The lens's k from each confident registration that shows it, until
    /// [`ExtractConfig::lens_frames`] of them fix it.
    lenses: Vec<f64>,
}

impl std::fmt::Debug for Extractor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Extractor")
            .field("cfg", &self.cfg)
            .field("frames", &self.xi.len())
            .field("anchor", &self.anchor)
            .finish_non_exhaustive()
    }
}

impl Extractor {
    /// Plans the registration for `cfg.size`.
    ///
    /// # Errors
    /// [`ReferenceError::BadConfig`] for inconsistent settings, [`ReferenceError::Vision`]
    /// (index 0) when the registration cannot be planned (e.g. size below 32).
    pub fn new(cfg: ExtractConfig) -> Result<Self, ReferenceError> {
        cfg.validate()?;
        let mut rc = cfg.registration.clone();
        rc.width = cfg.size;
        rc.height = cfg.size;
        let vision = |source| ReferenceError::Vision {
            path: Default::default(),
            index: 0,
            source,
        };
        let mut reg = Registrar::new(rc).map_err(vision)?;
        if cfg.calibration.is_some() {
            // Undistorted frames: no lens left to estimate.
            reg.set_lens(Lens::Known(0.0)).map_err(vision)?;
        }
        let lenses = Vec::with_capacity(cfg.lens_frames);
        let n = cfg.size * cfg.size;
        Ok(Self {
            cfg,
            reg,
            prev: vec![0; n],
            prev_index: None,
            cur: vec![0; n],
            anchor: 0,
            anchor_xi: Feature::KEY,
            t: Vec::new(),
            next_t: 0.0,
            xi: Vec::new(),
            peak: Vec::new(),
            confidence: Vec::new(),
            relay_of: Vec::new(),
            bad: Vec::new(),
            relays: Vec::new(),
            registrations: 0,
            warm_starts: 0,
            frame_size: None,
            undistort: None,
            tilts: Vec::new(),
            lenses,
        })
    }

    /// Frames pushed so far.
    #[must_use]
    pub fn frames(&self) -> usize {
        self.xi.len()
    }

    /// The settings.
    #[must_use]
    pub fn config(&self) -> &ExtractConfig {
        &self.cfg
    }

    /// Registers the next frame (any size ≥ N x N, the same for every frame; it is
    /// centre-cropped) and returns its ξ relative to the key frame. Frame 0 becomes the key.
    ///
    /// # Errors
    /// [`ReferenceError::FrameSizeMismatch`], [`ReferenceError::FrameTooSmall`] (path empty:
    /// the caller knows the file), [`ReferenceError::Unregistrable`] without `skip_bad`,
    /// [`ReferenceError::Vision`] for a textureless frame. After an error the extractor should
    /// be dropped.
    pub fn push(&mut self, frame: &ImageView<'_>) -> Result<Feature, ReferenceError> {
        let t = self.xi.len() as f64 * self.cfg.period_s;
        self.push_at(frame, t)
    }

    /// As [`Extractor::push`], for a frame taken `t_s` seconds after the first (a video's own
    /// frame times); the times must increase.
    ///
    /// # Errors
    /// As [`Extractor::push`]; [`ReferenceError::TimeNotIncreasing`] for a time not after the
    /// previous frame's.
    pub fn push_at(&mut self, frame: &ImageView<'_>, t_s: f64) -> Result<Feature, ReferenceError> {
        let index = self.xi.len();
        let previous = self.t.last().copied();
        if !t_s.is_finite() || previous.is_some_and(|p| t_s <= p) {
            return Err(ReferenceError::TimeNotIncreasing {
                index,
                t: t_s,
                previous: previous.unwrap_or(f64::NAN),
            });
        }
        self.next_t = t_s;
        let (w, h) = (frame.width(), frame.height());
        match self.frame_size {
            None => self.frame_size = Some((w, h)),
            Some((ew, eh)) if (ew, eh) != (w, h) => {
                return Err(ReferenceError::FrameSizeMismatch {
                    path: Default::default(),
                    index,
                    width: w,
                    height: h,
                    expected_width: ew,
                    expected_height: eh,
                });
            }
            Some(_) => {}
        }
        let n = self.cfg.size;
        if w < n || h < n {
            return Err(ReferenceError::FrameTooSmall {
                path: Default::default(),
                index,
                width: w,
                height: h,
                size: n,
            });
        }
        let vision = |source| ReferenceError::Vision {
            path: Default::default(),
            index,
            source,
        };
        let calibration = |source| ReferenceError::Calibration {
            path: Default::default(),
            index,
            source,
        };
        if self.undistort.is_none()
            && let Some(cal) = &self.cfg.calibration
        {
            self.undistort = Some(Undistorter::centre_crop(cal, w, h, n, n).map_err(calibration)?);
        }
        match &self.undistort {
            Some(table) => table.undistort(frame, &mut self.cur).map_err(calibration)?,
            None => {
                let crop = frame.centre_crop(n, n).map_err(vision)?;
                for r in 0..n {
                    self.cur[r * n..(r + 1) * n].copy_from_slice(crop.row(r));
                }
            }
        }
        if index == 0 {
            let view = ImageView::new(n, n, &self.cur).map_err(vision)?;
            self.reg.set_key(&view).map_err(vision)?;
            std::mem::swap(&mut self.prev, &mut self.cur);
            self.prev_index = Some(0);
            self.record(Feature::KEY, 1.0, 1.0, 0, false);
            return Ok(Feature::KEY);
        }

        let prior = self.prior();
        let first = self.register_cur(index, prior)?;
        let mut used = first;
        let mut chosen = (self.compose(first), first.peak, first.confidence);
        let mut reason = None;
        if first.peak < self.cfg.relay_threshold {
            reason = Some(RelayReason::LowPeak);
        } else if first.confidence < self.cfg.relay_confidence {
            reason = Some(RelayReason::LowConfidence);
        } else if self.cfg.min_overlap > 0.0 && overlap(&first.feature, n) < self.cfg.min_overlap {
            reason = Some(RelayReason::LowOverlap);
        } else if self.jump_px(&chosen.0) > self.cfg.max_jump_px {
            reason = Some(RelayReason::Jump);
        }
        if let Some(reason) = reason {
            let prev = self.prev_index.unwrap_or(0);
            if prev != self.anchor {
                // The previous good frame becomes the relay (§3.3); its ξ is already known.
                let view = ImageView::new(n, n, &self.prev).map_err(vision)?;
                self.reg.set_key(&view).map_err(vision)?;
                let relay_xi = self.xi[prev];
                self.relays.push(RelaySwitch {
                    at: index,
                    relay: prev,
                    reason,
                });
                self.anchor = prev;
                self.anchor_xi = relay_xi;
                let second = self.register_cur(index, prior)?;
                used = second;
                chosen = (self.compose(second), second.peak, second.confidence);
            }
        }
        let (xi, peak, confidence) = chosen;
        if peak < self.cfg.peak_floor {
            if !self.cfg.skip_bad {
                return Err(ReferenceError::Unregistrable {
                    path: Default::default(),
                    index,
                    peak,
                    floor: self.cfg.peak_floor,
                    relay: self.anchor,
                });
            }
            // Filled in by `finish`; the previous good frame stays the relay candidate.
            let last = self.xi[index - 1];
            self.record(last, 0.0, 0.0, self.anchor, true);
            return Ok(last);
        }
        // Only a confidently registered frame may become the relay candidate: one taken while a
        // hand covers the view would carry its error into every later frame (issue 14).
        if confidence >= self.cfg.relay_confidence {
            std::mem::swap(&mut self.prev, &mut self.cur);
            self.prev_index = Some(index);
            if let Some(t) = self.focal_px().and_then(|f| used.mount_tilt_deg(n, n, f)) {
                self.tilts.push(t);
            }
            if !matches!(self.reg.lens(), Lens::Known(_))
                && self.lenses.len() < self.cfg.lens_frames
                && let Some(k) = used.observed_lens_k(n, n)
            {
                // Carried to the next registration, then fixed at the median.
                self.lenses.push(k);
                let lens = if self.lenses.len() == self.cfg.lens_frames {
                    Lens::Known(median(&mut self.lenses))
                } else {
                    Lens::EstimateFrom(k)
                };
                self.reg.set_lens(lens).map_err(vision)?;
            }
        }
        self.record(xi, peak, confidence, self.anchor, false);
        Ok(xi)
    }

    /// The focal length: [`ExtractConfig::focal_px`], else the calibration's fx.
    fn focal_px(&self) -> Option<f64> {
        self.cfg
            .focal_px
            .or(self.cfg.calibration.as_ref().map(|c| c.fx))
    }

    /// Registers the current crop against the key/relay; from `prior` (key←current) when given.
    fn register_cur(
        &mut self,
        index: usize,
        prior: Option<Feature>,
    ) -> Result<Registration, ReferenceError> {
        let n = self.cfg.size;
        let vision = |source| ReferenceError::Vision {
            path: Default::default(),
            index,
            source,
        };
        let view = ImageView::new(n, n, &self.cur).map_err(vision)?;
        self.registrations += 1;
        let r = match prior {
            Some(p) => self
                .reg
                .register_near(&view, &p.relative_to(&self.anchor_xi)),
            None => self.reg.register(&view),
        }
        .map_err(vision)?;
        self.warm_starts += usize::from(r.from_prior);
        Ok(r)
    }

    /// The warm start's prior ([`ExtractConfig::warm_start`]): the linear prediction from the
    /// two previous good frames (the last one alone after the first), when the last frame was
    /// registered confidently.
    fn prior(&self) -> Option<Feature> {
        let last = self.xi.len().checked_sub(1)?;
        let usable = self.cfg.warm_start
            && !self.bad[last]
            && self.confidence[last] >= vservo_vision::CONFIDENCE_THRESHOLD;
        usable.then(|| self.prediction().unwrap_or(self.xi[last]))
    }

    /// The linear prediction of this frame's ξ from the two previous good frames.
    fn prediction(&self) -> Option<Feature> {
        let mut good = (0..self.xi.len()).rev().filter(|&i| !self.bad[i]);
        let (g0, g1) = (good.next()?, good.next()?);
        let (a, b) = (self.xi[g0], self.xi[g1]);
        let s = (self.next_t - self.t[g0]) / (self.t[g0] - self.t[g1]);
        Some(Feature(a.0 + (a.0 - b.0) * s))
    }

    /// key←anchor ∘ anchor←current (DESIGN.md §1), θ unwrapped near the last frame's.
    fn compose(&self, r: Registration) -> Feature {
        let mut xi = self.anchor_xi.compose(&r.feature);
        let near = self.xi.last().map_or(0.0, Feature::theta);
        xi.0[3] = unwrap_near(xi.0[3], near);
        xi
    }

    /// Largest displacement (px, over the image corners) between `xi` and its linear
    /// prediction from the two previous good frames.
    fn jump_px(&self, xi: &Feature) -> f64 {
        self.prediction()
            .map_or(0.0, |pred| corner_distance(&pred, xi, self.cfg.size))
    }

    fn record(&mut self, xi: Feature, peak: f64, confidence: f64, relay: usize, bad: bool) {
        self.t.push(self.next_t);
        self.xi.push(xi);
        self.peak.push(peak);
        self.confidence.push(confidence.clamp(0.0, 1.0));
        self.relay_of.push(relay);
        self.bad.push(bad);
    }

    /// Interpolates marked frames, differentiates and smooths (§6.1) and builds the reference.
    ///
    /// # Errors
    /// [`ReferenceError::NoFrames`] (path empty) without frames,
    /// [`ReferenceError::TrailingBadFrames`] when the last frames are unregistrable.
    pub fn finish(mut self, source: Option<String>) -> Result<Extraction, ReferenceError> {
        let n = self.xi.len();
        if n == 0 {
            return Err(ReferenceError::NoFrames {
                path: Default::default(),
            });
        }
        // Linear interpolation over runs of bad frames, between the good frames around them.
        let mut i = 0;
        while i < n {
            if !self.bad[i] {
                i += 1;
                continue;
            }
            let start = i;
            while i < n && self.bad[i] {
                i += 1;
            }
            if i == n {
                return Err(ReferenceError::TrailingBadFrames {
                    first: start,
                    last: n - 1,
                });
            }
            let (a, b) = (self.xi[start - 1], self.xi[i]);
            let span = (i - (start - 1)) as f64;
            for j in start..i {
                let w = (j - (start - 1)) as f64 / span;
                self.xi[j] = Feature(a.0 + (b.0 - a.0) * w);
            }
        }
        let t = std::mem::take(&mut self.t);
        let mut raw = vec![Feature::new(0.0, 0.0, 0.0, 0.0); n];
        let mut smoothed = raw.clone();
        for c in 0..4 {
            let x: Vec<f64> = self.xi.iter().map(|f| f.0[c]).collect();
            let d = smooth::raw_derivative(self.cfg.filter, &t, &x);
            let s = smooth::smooth(self.cfg.filter, &d);
            for k in 0..n {
                raw[k].0[c] = d[k];
                smoothed[k].0[c] = s[k];
            }
        }
        let samples = (0..n)
            .map(|k| Sample {
                t: t[k],
                xi: self.xi[k],
                dxi: smoothed[k],
                peak: self.peak[k],
                confidence: Some(self.confidence[k]),
                relay: self.relay_of[k],
                interpolated: self.bad[k],
            })
            .collect();
        let mut meta = Metadata::new(self.cfg.size, self.cfg.size, self.cfg.period_s);
        meta.focal_px = self
            .cfg
            .focal_px
            .or(self.cfg.calibration.as_ref().map(|c| c.fx));
        meta.filter = self.cfg.filter;
        meta.source = source;
        meta.extra.push((
            "relay_threshold".into(),
            self.cfg.relay_threshold.to_string(),
        ));
        meta.extra
            .push(("peak_floor".into(), self.cfg.peak_floor.to_string()));
        meta.extra
            .push(("min_overlap".into(), self.cfg.min_overlap.to_string()));
        meta.extra
            .push(("max_jump_px".into(), self.cfg.max_jump_px.to_string()));
        let lens_k = match self.reg.lens() {
            Lens::Known(k) => Some(k),
            _ => None,
        };
        // The uncalibrated lens, for tracking with the same camera (a calibration describes
        // the lens itself).
        meta.lens_k = lens_k.filter(|_| self.cfg.calibration.is_none());
        let relay_list: Vec<String> = self.relays.iter().map(|r| r.relay.to_string()).collect();
        meta.extra
            .push(("relay_frames".into(), relay_list.join(",")));
        let reference = Reference::new(meta, samples)?;
        let tilt_estimates = self.tilts.len();
        let mount_tilt_deg = (tilt_estimates > 0).then(|| median(&mut self.tilts));
        Ok(Extraction {
            reference,
            raw_dxi: raw,
            relays: self.relays,
            registrations: self.registrations,
            warm_starts: self.warm_starts,
            mount_tilt_deg,
            tilt_estimates,
            lens_k,
            lens_estimates: if lens_k.is_some() {
                self.lenses.len()
            } else {
                0
            },
        })
    }
}

/// The median of a non-empty slice (sorts it).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let k = v.len() / 2;
    if v.len() % 2 == 1 {
        v[k]
    } else {
        0.5 * (v[k - 1] + v[k])
    }
}

/// Maps a centred pixel of the current view into the key/anchor image: `q = ξxy + (1/κ)R(−θ)p`.
fn map(xi: &Feature, p: (f64, f64)) -> (f64, f64) {
    let (s, c) = (-xi.theta()).sin_cos();
    let k = xi.inv_kappa();
    (
        xi.xi_x() + k * (c * p.0 - s * p.1),
        xi.xi_y() + k * (s * p.0 + c * p.1),
    )
}

fn corners(n: usize) -> [(f64, f64); 4] {
    let h = (n as f64 - 1.0) / 2.0;
    [(-h, -h), (h, -h), (h, h), (-h, h)]
}

/// Largest distance between where two features map the image corners.
fn corner_distance(a: &Feature, b: &Feature, n: usize) -> f64 {
    corners(n)
        .iter()
        .map(|&p| {
            let (pa, pb) = (map(a, p), map(b, p));
            (pa.0 - pb.0).hypot(pa.1 - pb.1)
        })
        .fold(0.0, f64::max)
}

/// Fraction of the anchor image covered by the current view, predicted from the relative ξ:
/// the current image's footprint (a rotated, scaled square) clipped to the anchor's square
/// (Sutherland-Hodgman), area over the anchor's area.
#[must_use]
pub fn overlap(rel: &Feature, n: usize) -> f64 {
    let mut poly: Vec<(f64, f64)> = corners(n).iter().map(|&p| map(rel, p)).collect();
    let h = (n as f64 - 1.0) / 2.0;
    // Clip against x ≥ −h, x ≤ h, y ≥ −h, y ≤ h.
    let planes: [(f64, f64, f64); 4] =
        [(1.0, 0.0, h), (-1.0, 0.0, h), (0.0, 1.0, h), (0.0, -1.0, h)];
    for (a, b, c) in planes {
        let inside = |p: (f64, f64)| a * p.0 + b * p.1 + c >= 0.0;
        let mut out = Vec::with_capacity(poly.len() + 4);
        for i in 0..poly.len() {
            let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
            let (dp, dq) = (a * p.0 + b * p.1 + c, a * q.0 + b * q.1 + c);
            if inside(p) {
                out.push(p);
            }
            if (dp >= 0.0) != (dq >= 0.0) {
                let s = dp / (dp - dq);
                out.push((p.0 + s * (q.0 - p.0), p.1 + s * (q.1 - p.1)));
            }
        }
        poly = out;
        if poly.is_empty() {
            return 0.0;
        }
    }
    let area: f64 = (0..poly.len())
        .map(|i| {
            let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
            p.0 * q.1 - q.0 * p.1
        })
        .sum::<f64>()
        .abs()
        / 2.0;
    area / (2.0 * h).powi(2)
}

/// Extracts a reference from every frame of `source` (paper §3.2-§3.3, §6.1), calling
/// `progress(frames_done)` after each frame. Each frame's time is the video's own
/// ([`FrameSource::frame_time`]) with [`ExtractConfig::use_frame_times`] when it has them,
/// else `index · cfg.period_s`; callers that want the video's nominal rate set `period_s` from
/// [`FrameSource::period_s`] first.
///
/// # Errors
/// Every [`ReferenceError`] of [`FrameSource::next_frame`], [`Extractor::push`] and
/// [`Extractor::finish`], with the frame's file (folder) or the video filled in.
pub fn extract(
    source: &mut FrameSource,
    cfg: ExtractConfig,
    mut progress: impl FnMut(usize),
) -> Result<Extraction, ReferenceError> {
    let own_times = cfg.use_frame_times && source.has_frame_times();
    let period = cfg.period_s;
    let mut ex = Extractor::new(cfg)?;
    let mut frame = GrayFrame::default();
    while source.next_frame(&mut frame)? {
        let index = ex.frames();
        let t = if own_times {
            source
                .frame_time(index)
                .ok_or_else(|| ReferenceError::BadFrame {
                    path: source.path().to_path_buf(),
                    index,
                    message: "ffmpeg decoded more frames than the video lists times for".into(),
                })?
        } else {
            index as f64 * period
        };
        let view = frame.view().map_err(|e| ReferenceError::Vision {
            path: Default::default(),
            index,
            source: e,
        });
        let pushed = view.and_then(|v| ex.push_at(&v, t));
        pushed.map_err(|e| e.with_path(source.frame_path(index)))?;
        progress(ex.frames());
    }
    let name = source.path().display().to_string();
    ex.finish(Some(name))
        .map_err(|e| e.with_path(source.path()))
}

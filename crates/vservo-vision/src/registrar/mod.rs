//! The planned-once registration engine (paper Algorithm 1 plus a Gauss-Newton refinement).
//!
//! [`Registrar`] is planned here and runs Steps 1-3; one rotation-scale candidate's Step 4 and
//! refinement live in `candidate`, the masks in `mask`, the log-polar map in `log_polar`, the
//! translation-only POC in `translate`.

mod candidate;
mod config;
mod log_polar;
mod mask;
mod step4;
mod translate;
mod window;

pub use config::{Config, Robustness};

use std::f64::consts::PI;

use rustfft::num_complex::{Complex32, Complex64};
use vservo_geometry::Feature;

use crate::fft2::RealFft2;
use crate::filter::HighPass;
use crate::poc::{Peak, Second, cross_power, find_peak, find_peaks, gaussian_weights};
use crate::refine::{self, KeyLevel, Scratch, Warp};
use crate::warp::warp_bilinear;
use crate::{ImageView, VisionError};
use log_polar::LogPolarMap;
use step4::Step4;
use window::{hann, hann_at_len, separable, tukey, window_into, window_separable_into};

/// Smallest accepted image side, in pixels.
pub const MIN_SIZE: usize = 32;
/// Largest accepted image side, in pixels (the refinement stores pixel coordinates as 16 bits
/// and indices as 32).
pub const MAX_SIZE: usize = 16384;

/// The [`Registration::confidence`] below which a registration is not to be trusted: the
/// daemon's lost-tracking rule and the extraction's relay rule use it. Chosen on both banks:
/// every failed pair scores below it and at least 99 % of the successes above it
/// (tests/confidence.rs).
pub const CONFIDENCE_THRESHOLD: f64 = 0.5;

/// Width (px) of the taper between a mask ([`Registrar::set_mask`]) and the unmasked view in
/// the POC window.
pub const MASK_TAPER_PX: usize = 8;

/// [`Registrar::register_near`] leaves the current image as it is for Step 4 (a copy in
/// place of a bilinear warp) when the prior's rotation and scale move the corners of Step 4's
/// view, the half level (`step4`), by less than this, px; the refinement starts from the
/// prior's rotation and scale all the same. Step 4 needs them undone only well enough for the
/// translation POC to find its peak. Measured on rendered pairs (issue 16, session 19, then at
/// full resolution): at 1 px at the corners of a 256² view the unwarped Step 4's peak is
/// 0.93-0.99 of the exactly warped one's and 0.96-1.0 of [`Registrar::register`]'s (which
/// undoes its own log-polar estimate, cells of 0.70° and 3 % of scale), and the refined result
/// is the same to 1e-4 px; at 2 px the peak falls to ~0.8. Why: a tracking loop's prior is its
/// last tracking error, whose rotation and scale settle, run by run, below 0.5 px or at 0.5-1
/// px (the daemon against sim-robot); there the full-resolution warp took ~510 µs of a ~2.8 ms
/// registration, the copy ~40 µs.
pub const NEAR_IDENTITY_PX: f64 = 1.0;

/// The pixel spacing at which [`Config::zoom_in_pass`] samples the current image.
const ZOOM_IN_SPACING: f64 = 2.0;
/// Refinements [`Config::zoom_in_pass`] may spend (its Step 4's θ, θ + π and shift aliases).
const ZOOM_IN_TRIES: usize = 4;
/// The key windows of [`Config::zoom_in_pass`]: a 3x3 grid of centres.
const ZOOM_IN_KEY_WINDOWS: usize = 9;
/// Their spacing, a fraction of the side (48 px at 256: a window of half the side still fits).
const ZOOM_IN_KEY_SHIFT: f64 = 0.1875;

/// The centre of key window `k` of [`Config::zoom_in_pass`], relative to the image centre.
fn zoom_in_key_shift(k: usize, w: usize, h: usize) -> (f64, f64) {
    let step = |i: usize| i as f64 - 1.0;
    (
        step(k % 3) * ZOOM_IN_KEY_SHIFT * w as f64,
        step(k / 3) * ZOOM_IN_KEY_SHIFT * h as f64,
    )
}

/// Smallest gray-level standard deviation accepted as texture.
pub const MIN_STD_DEV: f64 = 0.5;
/// Result of [`Registrar::register`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    /// The measured feature ξ (DESIGN.md §1: `g(p) ≈ f(ξxy + (1/κ)·R(−θ)·p)`, θ in (−π, π]).
    pub feature: Feature,
    /// Height of the translation POC peak of the chosen θ candidate (Algorithm 1 Step 4, at
    /// half resolution unless the view is zoomed out by more than √2: see `registrar::step4`),
    /// in 0..1: the confidence of the match. Identical images give 1, unrelated images ~0.
    pub peak: f64,
    /// Height of the log-polar POC peak (rotation and scale, Step 3), in 0..1; 0 from
    /// [`Registrar::register_near`], which takes rotation and scale from its prior.
    pub rotation_peak: f64,
    /// Confidence of the registration, in [0, 1]: the median over 4x4 blocks of the key view of
    /// the zero-mean normalised correlation between the key and the current image aligned by
    /// [`Registration::feature`]; blocks the overlap or the mask leaves (nearly) empty count as
    /// 0, so a small overlap, however well aligned, is not trusted (measured: counting only the
    /// covered blocks let a 53 px failure of the realism bank score 0.54). Below [`CONFIDENCE_THRESHOLD`] the feature is not to be
    /// trusted. Unlike [`Registration::peak`] it is not fooled by a pattern fixed in the view or
    /// one large occluder, and it does not drop with a blur that the refinement sees through.
    pub confidence: f64,
    /// Gauss-Newton steps taken by the refinement (both levels).
    pub refine_iterations: usize,
    /// Photometric model of the refinement on the intensities, `key ≈ gain·current + offset`
    /// (1 and 0 when [`Config::photometric`] is off). When the full-resolution level compares
    /// high-passed images ([`Config::refine_highpass_sigma_px`]), the half-resolution level's
    /// model, which is in gray levels.
    pub gain: f64,
    /// Offset of the photometric model, gray levels.
    pub offset: f64,
    /// Zero-mean normalised correlation of the key and the aligned current image over their
    /// overlap, in [−1, 1].
    pub zncc: f64,
    /// Fraction of the key's pixels that the aligned current image covers.
    pub overlap: f64,
    /// Whether [`Registrar::register_near`] kept the result from its prior (Steps 1-3
    /// skipped) rather than registering from scratch.
    pub from_prior: bool,
    /// The homography key → current of the projective refinement ([`Config::projective`]),
    /// row-major in centred pixels with `h[8] = 1`, between the ideal points of the radial
    /// lens term; `None` without it or when its refinement was rejected.
    pub homography: Option<[f64; 9]>,
    /// The radial lens coefficient k between the views' ideal points
    /// ([`Config::radial_distortion`]): the refinement's estimate, or the k known from
    /// [`Registrar::set_lens`]. `None` without the lens term (a known k of 0 included) or
    /// without a homography.
    pub lens_k: Option<f64>,
}

/// Least motion between two views, in px of the 9x9 grid per degree of tilt, for
/// [`Registration::mount_tilt_deg`] to report a tilt: a homography known to a few hundredths
/// of a pixel then gives the tilt to about a tenth of a degree.
pub const MIN_TILT_SENSITIVITY_PX_PER_DEG: f64 = 0.25;

/// What the projective refinement takes of the camera's lens, the radial model of
/// [`Config::radial_distortion`] ([`Registrar::set_lens`]).
///
/// A lens belongs to the camera, not to a pair of views. Estimated from 0 with every
/// homography, k and the projective terms trade off along a weakly determined direction: the
/// fine level takes about twice the steps (the bank's spiral), and a registration of a small
/// motion leaves k short of the lens's (it barely shows in the mapping). Over a video, k is
/// better carried from frame to frame ([`Lens::EstimateFrom`]) and then fixed
/// ([`Lens::Known`]), as the extraction does.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Lens {
    /// As [`Config::radial_distortion`] says: k estimated in each registration from 0, or no
    /// lens term (the default).
    #[default]
    PerRegistration,
    /// k estimated in each registration from this value (a running estimate), with
    /// [`Config::projective`].
    EstimateFrom(f64),
    /// k known (estimated once per camera, or 0 for frames undistorted with a
    /// [`crate::Calibration`]): applied to both views and not estimated, with
    /// [`Config::projective`]; 0 leaves the lens term out.
    Known(f64),
}

/// The largest |k| of the lens model ([`Lens`], [`Config::radial_distortion`]). `U` must be
/// one-to-one out to the view's corners (|p|² = 2R²): `1 + 3k·2 > 0`, k > −1/6; 0.12 keeps a
/// margin and moves a corner by a quarter of its radius, beyond a lens that the 4-DOF control
/// could use uncalibrated (the realism bank's reach ±0.08).
pub const MAX_LENS_K: f64 = 0.12;

/// Least motion between two views, in px at the view's corners per 0.01 of the lens
/// coefficient k, for [`Registration::observed_lens_k`] to report k: with no motion, or a
/// rotation about the centre, every k gives the same mapping (the lens is symmetric), so the
/// estimate says nothing about the lens.
pub const MIN_LENS_SENSITIVITY_PX: f64 = 1.0;

impl Registration {
    /// The lens coefficient k ([`Registration::lens_k`]) when the motion between the
    /// `width x height` views shows it ([`MIN_LENS_SENSITIVITY_PX`]), for an estimate of the
    /// camera's lens over many registrations (the extraction's).
    ///
    /// The sensitivity is that of the mapping `q = U⁻¹(ξ + a·U(p))` to k to first order,
    /// `|a·p·|p|² − q·|q|²| / R²` (a = (1/κ)·e^(−iθ), R half the shorter side), largest over
    /// the view's corners and the middles of its sides: a translation t gives about 6·|t| px
    /// per unit k at a corner, a scale s about 2.8·R·|s − s³|.
    #[must_use]
    pub fn observed_lens_k(&self, width: usize, height: usize) -> Option<f64> {
        let k = self.lens_k?;
        (self.lens_sensitivity_px(width, height) >= MIN_LENS_SENSITIVITY_PX).then_some(k)
    }

    /// How much this registration's motion shows the lens: px at the `width x height` view's
    /// corners (or the middles of its sides) per 0.01 of k ([`Registration::observed_lens_k`]).
    #[must_use]
    pub fn lens_sensitivity_px(&self, width: usize, height: usize) -> f64 {
        let f = &self.feature;
        let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
        let r2 = (width.min(height) as f64 / 2.0).powi(2);
        let a = Complex64::from_polar(f.inv_kappa(), -f.theta());
        let t = Complex64::new(f.xi_x(), f.xi_y());
        let mut most = 0.0f64;
        for (x, y) in [
            (-cx, -cy),
            (cx, -cy),
            (-cx, cy),
            (cx, cy),
            (0.0, -cy),
            (0.0, cy),
            (-cx, 0.0),
            (cx, 0.0),
        ] {
            let p = Complex64::new(x, y);
            let q = t + a * p;
            most = most.max((a * p * p.norm_sqr() - q * q.norm_sqr()).norm() / r2);
        }
        most * 0.01
    }

    /// The tilt of the camera's optical axis off the plane normal, degrees, for a rigid mount
    /// (the same tilt in both views) and a pinhole camera of focal length `focal_px` with its
    /// principal point at the centre of the `width x height` view: the homography's nearest
    /// `T·S·T⁻¹` (S the untilted camera's similarity, T the tilt's rotation `K·R·K⁻¹`).
    ///
    /// `None` without a homography, or when the motion between the views is too small to
    /// show a tilt ([`MIN_TILT_SENSITIVITY_PX_PER_DEG`]: with no motion, every tilt gives
    /// the identity). The 4-DOF control assumes no tilt; a few degrees make the scale vary
    /// across the view (±4 % at 5°, f = 300 px).
    pub fn mount_tilt_deg(&self, width: usize, height: usize, focal_px: f64) -> Option<f64> {
        if !(focal_px.is_finite() && focal_px > 0.0) {
            return None;
        }
        let (tilt, px_per_rad) =
            crate::homography::rigid_tilt(self.homography.as_ref()?, width, height, focal_px)?;
        (px_per_rad.to_radians() >= MIN_TILT_SENSITIVITY_PX_PER_DEG).then_some(tilt.to_degrees())
    }
}

/// Result of [`Registrar::translate`]: translation-only POC (Eq. (4)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Translation {
    /// ξx in pixels: `g(p) ≈ f(p + ξ)`.
    pub xi_x: f64,
    /// ξy in pixels.
    pub xi_y: f64,
    /// POC peak height, 0..1.
    pub peak: f64,
}

/// Registration engine planned once for one image size: FFT plans, windows, the log-polar map
/// and every scratch buffer are built by [`Registrar::new`]; [`Registrar::set_key`] precomputes
/// the key's spectra; [`Registrar::register`] then allocates nothing.
pub struct Registrar {
    cfg: Config,
    w: usize,
    h: usize,
    fft: RealFft2,
    lp_fft: RealFft2,
    /// The translation POC's first pass at half resolution ([`Registrar::translate`]): its
    /// transform, Hann window (and times the mask's taper, as `masked_hann`), spectral weight,
    /// the key's windowed spectrum and scratch.
    half_fft: RealFft2,
    half_hann: Vec<f32>,
    half_masked_hann: Vec<f32>,
    half_weight: Vec<f32>,
    key_spec_half: Vec<Complex32>,
    half_real: Vec<f32>,
    half_spec: Vec<Complex32>,
    half_spec2: Vec<Complex32>,
    /// Algorithm 1 Step 4 at half resolution (`step4`).
    step4: Step4,
    /// Separable Hann window, `w * h`, symmetric about the pixel centre (N−1)/2 so that a
    /// 180° rotation about the centre commutes with windowing.
    hann: Vec<f32>,
    /// Its factors along x and y (Steps 1-3 without a mask: `window_separable_into`).
    hann_x: Vec<f32>,
    hann_y: Vec<f32>,
    /// `hann` times the taper of the caller's mask ([`Registrar::set_mask`]); `hann` without.
    masked_hann: Vec<f32>,
    /// A Hann window over the central `1/ZOOM_IN_SPACING` of each side, zero outside: the
    /// window of [`Config::zoom_in_pass`], where only that part of the resampled image is valid.
    zoom_hann: Vec<f32>,
    /// The flat-topped window of Step 4 ([`Config::translation_taper`]), and times the mask.
    taper: Vec<f32>,
    masked_taper: Vec<f32>,
    /// 1 away from the mask, 0 on it, a ramp over [`MASK_TAPER_PX`] px in between.
    keep: Vec<f32>,
    keep_tmp: Vec<f32>,
    /// The mask of the current image frame (`true` = usable), full and half resolution.
    cur_usable: Vec<bool>,
    cur_usable_half: Vec<bool>,
    has_mask: bool,
    /// Refinements left to the candidates of this frame ([`Config::candidate_budget`]).
    tries_left: usize,
    /// The lens setting ([`Registrar::set_lens`]).
    lens: Lens,
    /// The mask of this frame: the caller's and the static pattern's.
    frame_usable: Vec<bool>,
    static_tmp: Vec<f32>,
    /// The mask's taper sampled at the rotated-and-scaled current pixels (Step 4), and where
    /// those lie in the image (scratch: the same as `mask`).
    warped_keep: Vec<f32>,
    keep_inside: Vec<bool>,
    weight: Vec<f32>,
    lp_weight: Vec<f32>,
    /// `e^{-i2π(kx/w + ky/h)}`: the spectrum of a 180°-rotated image (Step 4).
    phase_rot180: Vec<Complex32>,
    /// The log-polar resampling of Algorithm 1 Step 2.
    lp_map: LogPolarMap,
    // Key.
    key_set: bool,
    /// Full- and half-resolution key levels of the refinement.
    levels: [KeyLevel; 2],
    /// What the refinement compares of the current image (`cur` high-passed, see
    /// [`Config::refine_highpass_sigma_px`]), and its half-resolution level.
    cur_r: Vec<f32>,
    /// The σ `cur_r` was filtered with (NaN: not yet for this image).
    cur_r_sigma: f64,
    cur_half: Vec<f32>,
    /// Whether `cur_half` is the half level of `cur` (`false` after each [`Registrar::load`]).
    cur_half_ready: bool,
    /// Scratch of the high-pass filter.
    high_pass: HighPass,
    windowed: Vec<f32>,
    scratch: Scratch,
    key_spec: Vec<Complex32>,
    /// The key's spectrum under `masked_taper` (Step 4 of [`Registrar::register`]).
    key_spec_t: Vec<Complex32>,
    key_lp_spec: Vec<Complex32>,
    /// The key's log-polar spectra under the [`ZOOM_IN_KEY_WINDOWS`] windows of
    /// [`Config::zoom_in_pass`], one after the other; computed on first use for each key.
    key_lp_zoom: Vec<Complex32>,
    key_lp_zoom_ready: bool,
    // Scratch.
    cur: Vec<f32>,
    real: Vec<f32>,
    spec: Vec<Complex32>,
    spec2: Vec<Complex32>,
    logmag: Vec<f32>,
    lp_real: Vec<f32>,
    lp_spec: Vec<Complex32>,
    lp_spec2: Vec<Complex32>,
    mask: Vec<bool>,
    win_x: Vec<f32>,
    win_y: Vec<f32>,
    moved_window: Vec<f32>,
}
impl std::fmt::Debug for Registrar {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Registrar")
            .field("config", &self.cfg)
            .field("key_set", &self.key_set)
            .finish_non_exhaustive()
    }
}
impl Registrar {
    /// Plans a registrar for `cfg.width x cfg.height` images.
    ///
    /// # Errors
    /// [`VisionError::TooSmall`] below 32x32, [`VisionError::BadConfig`] for a side above
    /// [`MAX_SIZE`], a band cut outside
    /// the spectrum, fewer than 8 log-polar rows or columns, or a non-positive weighting width.
    pub fn new(cfg: Config) -> Result<Self, VisionError> {
        let (w, h) = (cfg.width, cfg.height);
        if w < MIN_SIZE || h < MIN_SIZE {
            return Err(VisionError::TooSmall {
                width: w,
                height: h,
                min: MIN_SIZE,
            });
        }
        let bad = |what, value| Err(VisionError::BadConfig { what, value });
        if w > MAX_SIZE {
            return bad("width", w as f64);
        }
        if h > MAX_SIZE {
            return bad("height", h as f64);
        }
        let n = w.min(h) as f64;
        let r_min = n.powf(cfg.l_min / n);
        let r_max = n.powf(cfg.l_max / n);
        if !(cfg.l_min.is_finite() && cfg.l_min >= 0.0) {
            return bad("l_min", cfg.l_min);
        }
        if !(cfg.l_max.is_finite() && cfg.l_max > cfg.l_min && r_max <= n / 2.0 - 1.5) {
            return bad("l_max", cfg.l_max);
        }
        if cfg.log_polar_rows < 8 {
            return bad("log_polar_rows", cfg.log_polar_rows as f64);
        }
        if cfg.log_polar_cols < 8 {
            return bad("log_polar_cols", cfg.log_polar_cols as f64);
        }
        if !(cfg.translation_sigma_px > 0.0 && cfg.translation_sigma_px.is_finite()) {
            return bad("translation_sigma_px", cfg.translation_sigma_px);
        }
        if !(cfg.log_polar_sigma_px > 0.0 && cfg.log_polar_sigma_px.is_finite()) {
            return bad("log_polar_sigma_px", cfg.log_polar_sigma_px);
        }
        if !(cfg.translation_taper > 0.0 && cfg.translation_taper <= 1.0) {
            return bad("translation_taper", cfg.translation_taper);
        }
        if cfg.refine_stride == 0 {
            return bad("refine_stride", 0.0);
        }
        let gf = cfg.refine_gradient_fraction;
        if !(gf > 0.0 && gf <= 1.0) {
            return bad("refine_gradient_fraction", gf);
        }
        if cfg.refine_tolerance_px.is_nan() || cfg.refine_tolerance_px < 0.0 {
            return bad("refine_tolerance_px", cfg.refine_tolerance_px);
        }
        let ct = cfg.refine_coarse_tolerance_px;
        if ct.is_nan() || ct < 0.0 {
            return bad("refine_coarse_tolerance_px", ct);
        }
        // 0 (off), or a blur between half a pixel and a quarter of the view: a smaller one
        // leaves (nearly) nothing of the images, a larger one is wider than the view.
        let hp = cfg.refine_highpass_sigma_px;
        if !(hp == 0.0 || (hp >= 0.5 && hp <= n / 4.0)) {
            return bad("refine_highpass_sigma_px", hp);
        }
        // 0 (off), or at most a tenth of the view (the band left must hold texture).
        let lp = cfg.refine_lowpass_sigma_px;
        if !(lp == 0.0 || (lp > 0.0 && lp <= n / 10.0)) {
            return bad("refine_lowpass_sigma_px", lp);
        }
        let (lr, lc) = (cfg.log_polar_rows, cfg.log_polar_cols);
        let fft = RealFft2::new(w, h);
        let lp_fft = RealFft2::new(lc, lr);
        let spec_len = fft.spec_len();
        let lp_spec_len = lp_fft.spec_len();

        let win = separable(&hann(w), &hann(h));
        let (w2, h2) = (w / 2, h / 2);
        let half_hann = separable(&hann(w2), &hann(h2));
        let half_fft = RealFft2::new(w2, h2);
        let half_spec_len = half_fft.spec_len();
        let mut zoom_hann = vec![0.0f32; w * h];
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let (zw, zh) = (w as f64 / ZOOM_IN_SPACING, h as f64 / ZOOM_IN_SPACING);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (
                    x as f64 - cx + (zw - 1.0) / 2.0,
                    y as f64 - cy + (zh - 1.0) / 2.0,
                );
                zoom_hann[y * w + x] = (hann_at_len(u, zw) * hann_at_len(v, zh)) as f32;
            }
        }
        let taper = separable(
            &tukey(w, cfg.translation_taper),
            &tukey(h, cfg.translation_taper),
        );

        let wc = w / 2 + 1;
        let mut phase = vec![Complex32::new(0.0, 0.0); spec_len];
        for kx in 0..wc {
            for ky in 0..h {
                let a = -2.0 * PI * (kx as f64 / w as f64 + ky as f64 / h as f64);
                phase[kx * h + ky] = Complex32::new(a.cos() as f32, a.sin() as f32);
            }
        }

        let lp_map = LogPolarMap::new(w, h, r_min, r_max, lr, lc);
        let grid = refine::grid_pixels(w, h, cfg.refine_stride);

        Ok(Self {
            weight: gaussian_weights(w, h, cfg.translation_sigma_px),
            lp_weight: gaussian_weights(lc, lr, cfg.log_polar_sigma_px),
            half_weight: gaussian_weights(w2, h2, cfg.translation_sigma_px),
            half_masked_hann: half_hann.clone(),
            half_hann,
            half_fft,
            key_spec_half: vec![Complex32::new(0.0, 0.0); half_spec_len],
            half_real: vec![0.0; w2 * h2],
            half_spec: vec![Complex32::new(0.0, 0.0); half_spec_len],
            half_spec2: vec![Complex32::new(0.0, 0.0); half_spec_len],
            step4: Step4::new(
                w,
                h,
                cfg.translation_taper,
                cfg.translation_sigma_px,
                half_spec_len,
            ),
            cfg,
            w,
            h,
            fft,
            lp_fft,
            masked_hann: win.clone(),
            zoom_hann,
            masked_taper: taper.clone(),
            taper,
            hann: win,
            hann_x: hann(w).into_iter().map(|v| v as f32).collect(),
            hann_y: hann(h).into_iter().map(|v| v as f32).collect(),
            keep: vec![1.0; w * h],
            keep_tmp: vec![1.0; w * h],
            cur_usable: vec![true; w * h],
            cur_usable_half: vec![true; (w / 2) * (h / 2)],
            has_mask: false,
            tries_left: 0,
            lens: Lens::PerRegistration,
            frame_usable: vec![true; w * h],
            static_tmp: vec![0.0; w * h],
            warped_keep: vec![1.0; w * h],
            keep_inside: vec![false; w * h],
            phase_rot180: phase,
            lp_map,
            key_set: false,
            levels: [KeyLevel::new(w, h, grid), KeyLevel::new(w / 2, h / 2, 0)],
            cur_r: vec![0.0; w * h],
            cur_r_sigma: f64::NAN,
            cur_half: vec![0.0; (w / 2) * (h / 2)],
            cur_half_ready: false,
            high_pass: HighPass::new(w, h),
            windowed: vec![0.0; w * h],
            scratch: Scratch::new(w, h, grid),
            key_spec: vec![Complex32::new(0.0, 0.0); spec_len],
            key_spec_t: vec![Complex32::new(0.0, 0.0); spec_len],
            key_lp_spec: vec![Complex32::new(0.0, 0.0); lp_spec_len],
            key_lp_zoom: vec![Complex32::new(0.0, 0.0); ZOOM_IN_KEY_WINDOWS * lp_spec_len],
            key_lp_zoom_ready: false,
            cur: vec![0.0; w * h],
            real: vec![0.0; w * h],
            spec: vec![Complex32::new(0.0, 0.0); spec_len],
            spec2: vec![Complex32::new(0.0, 0.0); spec_len],
            logmag: vec![0.0; spec_len],
            lp_real: vec![0.0; lr * lc],
            lp_spec: vec![Complex32::new(0.0, 0.0); lp_spec_len],
            lp_spec2: vec![Complex32::new(0.0, 0.0); lp_spec_len],
            mask: vec![false; w * h],
            win_x: vec![0.0; w],
            win_y: vec![0.0; h],
            moved_window: vec![0.0; w * h],
        })
    }

    /// The configuration this registrar was planned with.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// What the projective refinement takes of the camera's lens ([`Lens`]; the default
    /// [`Lens::PerRegistration`]). [`Lens::EstimateFrom`] and [`Lens::Known`] apply whatever
    /// [`Config::radial_distortion`] says. It stays through [`Registrar::set_key`].
    ///
    /// # Errors
    /// [`VisionError::BadConfig`] for a k that is not finite or beyond ±[`MAX_LENS_K`] (the
    /// refinement's reach, where the undistortion stops being one-to-one in the view's
    /// corners); the previous setting is kept.
    pub fn set_lens(&mut self, lens: Lens) -> Result<(), VisionError> {
        if let Lens::EstimateFrom(k) | Lens::Known(k) = lens
            && !(k.is_finite() && k.abs() <= MAX_LENS_K)
        {
            return Err(VisionError::BadConfig {
                what: "lens k",
                value: k,
            });
        }
        self.lens = lens;
        Ok(())
    }

    /// The lens setting of [`Registrar::set_lens`].
    #[must_use]
    pub fn lens(&self) -> Lens {
        self.lens
    }

    /// Sets the key image `f` and precomputes its spectrum, its log-polar magnitude spectrum and
    /// the refinement's gradients.
    ///
    /// # Errors
    /// [`VisionError::SizeMismatch`] when the view is not the planned size (crop it first with
    /// [`ImageView::centre_crop`]); [`VisionError::NoTexture`] for a (nearly) constant image.
    /// On error the previous key, if any, is kept.
    pub fn set_key(&mut self, key: &ImageView<'_>) -> Result<(), VisionError> {
        self.load(key)?;
        std::mem::swap(&mut self.levels[0].key, &mut self.cur);
        // Step 1-2 for f.
        self.prepare_key();
        self.key_set = true;
        Ok(())
    }
    /// Steps 1-2 and the refinement's gradients for the key in `levels[0].key`.
    fn prepare_key(&mut self) {
        self.key_lp_zoom_ready = false;
        window_into(&self.levels[0].key, None, &self.masked_hann, &mut self.real);
        // All of it: the translation-only POC (`translate`) correlates with it.
        self.fft.forward(&mut self.real, &mut self.key_spec);
        self.log_polar_spectrum(true);
        window_into(
            &self.levels[0].key,
            None,
            &self.masked_taper,
            &mut self.real,
        );
        self.fft.forward(&mut self.real, &mut self.key_spec_t);
        let [full, coarse] = &mut self.levels;
        let sigma = self.cfg.refine_highpass_sigma_px;
        let usable = self.has_mask.then_some(&self.cur_usable[..]);
        self.high_pass.apply(
            &full.key,
            usable,
            &mut full.rkey,
            sigma,
            self.cfg.refine_lowpass_sigma_px,
        );
        refine::half(&full.key, self.w, self.h, &mut coarse.key);
        window_into(
            &coarse.key,
            None,
            &self.half_masked_hann,
            &mut self.half_real,
        );
        self.half_fft
            .forward(&mut self.half_real, &mut self.key_spec_half);
        // The coarse level compares intensities (see `refine_from`).
        coarse.rkey.copy_from_slice(&coarse.key);
        full.compute_gradients();
        coarse.compute_gradients();
        full.keep_strongest(
            self.cfg.refine_gradient_fraction,
            self.cfg.refine_stride,
            sigma.ceil() as usize,
        );
        self.prepare_step4_key();
    }

    /// Whether a key image has been set.
    pub fn has_key(&self) -> bool {
        self.key_set
    }

    /// Registers the current image `g` against the key: Algorithm 1 (log-polar POC for θ and κ,
    /// both θ candidates, translation POC on the corrected image) followed by the Gauss-Newton
    /// refinement of [`Config::refine_iterations`] steps. Allocates nothing.
    ///
    /// # Errors
    /// [`VisionError::NoKey`] before [`Registrar::set_key`], [`VisionError::SizeMismatch`],
    /// [`VisionError::NoTexture`] for a (nearly) constant image.
    pub fn register(&mut self, current: &ImageView<'_>) -> Result<Registration, VisionError> {
        if !self.key_set {
            return Err(VisionError::NoKey);
        }
        self.load(current)?;
        self.cur_r_sigma = f64::NAN;
        // Steps 1-3: log-polar POC of the log magnitude spectra.
        if self.has_mask {
            window_into(&self.cur, None, &self.masked_hann, &mut self.real);
        } else {
            // The window's two factors: the 2-D window is not read.
            window_separable_into(&self.cur, &self.hann_x, &self.hann_y, &mut self.real);
        }
        // Only the columns the log-polar map reads: nothing after it reads this spectrum.
        let columns = self.lp_map.columns();
        self.fft
            .forward_columns(&mut self.real, &mut self.spec, columns);
        self.log_polar_spectrum(false);
        cross_power(
            &self.key_lp_spec,
            &self.lp_spec,
            Second::Conj,
            &self.lp_weight,
            &mut self.lp_spec2,
        );
        let (lc, lr) = (self.cfg.log_polar_cols, self.cfg.log_polar_rows);
        self.lp_fft.inverse(&mut self.lp_spec2, &mut self.lp_real);
        let lp_peak = find_peak(&self.lp_real, lc, lr);
        self.tries_left = self.cfg.candidate_budget;
        let mut best = self.register_candidate(lp_peak);
        // A low confidence: an occluder, a blur or the static part of the view may have
        // outweighed the true log-polar peak; the next local maxima are the candidates, and the
        // most confident result wins. Frames that register well pay nothing for this.
        if best.confidence < self.cfg.candidate_confidence && self.cfg.candidates > 1 {
            let mut more = [lp_peak; 8];
            let k = self.cfg.candidates.min(more.len());
            find_peaks(&self.lp_real, lc, lr, &mut more[..k]);
            for &lp in more[1..k].iter().filter(|p| p.height > 0.0) {
                if self.tries_left == 0 {
                    break;
                }
                self.tries_left -= 1;
                let r = self.register_candidate(lp);
                if preferred(&r, &best, self.cfg.candidate_confidence) {
                    best = r;
                    if best.confidence >= self.cfg.candidate_confidence {
                        break;
                    }
                }
            }
        }
        if best.confidence < self.cfg.candidate_confidence && self.cfg.zoom_in_pass {
            let lp = self.zoom_in_log_polar_peak();
            self.tries_left = ZOOM_IN_TRIES;
            let r = self.register_candidate(lp);
            if preferred(&r, &best, self.cfg.candidate_confidence) {
                best = r;
            }
        }
        Ok(best)
    }

    /// Registers `current` against the key starting from `prior`, the registration of a
    /// nearby frame against the same key (in a video or a tracking loop, the previous frame's,
    /// or a prediction from it): Algorithm 1 Step 4 and the refinement at the prior's θ and
    /// 1/κ, in place of the log-polar estimate of Steps 1-3 and the θ + π candidate. The
    /// translation still comes from Step 4's POC, so [`Registration::peak`] means what it
    /// means for [`Registrar::register`]; [`Registration::rotation_peak`] is 0 (no Step 3).
    /// A prior whose rotation and scale move the corners by less than [`NEAR_IDENTITY_PX`]
    /// leaves the current image unwarped for Step 4.
    ///
    /// When that result's confidence is below [`Config::candidate_confidence`] (the prior was
    /// wrong, the view changed), the frame is registered from scratch by
    /// [`Registrar::register`] and the more trustworthy of the two results is returned: a
    /// wrong prior costs the attempt's time, never the measurement. A prior that is not
    /// finite or whose 1/κ lies outside `[1/4, 4]` goes straight to [`Registrar::register`].
    /// Allocates nothing.
    ///
    /// # Errors
    /// As [`Registrar::register`].
    pub fn register_near(
        &mut self,
        current: &ImageView<'_>,
        prior: &Feature,
    ) -> Result<Registration, VisionError> {
        let usable =
            prior.0.iter().all(|v| v.is_finite()) && (0.25..=4.0).contains(&prior.inv_kappa());
        if !self.key_set || !usable {
            return self.register(current);
        }
        self.load(current)?;
        self.cur_r_sigma = f64::NAN;
        let (theta, inv_kappa) = (prior.theta(), prior.inv_kappa());
        let mut b = Complex64::from_polar(1.0 / inv_kappa, theta);
        // Half the diagonal of the half level, where Step 4 runs near the identity.
        let half_diagonal = 0.25 * (self.w as f64).hypot(self.h as f64);
        if (b - 1.0).norm() * half_diagonal < NEAR_IDENTITY_PX {
            // Step 4 only needs the rotation and scale out of the way of the translation peak.
            b = Complex64::new(1.0, 0.0);
        }
        let level = self.step4_spectrum(b);
        let mut peak = self.step4_peak(level, false);
        // The POC surface is periodic: of a shift's aliases, the one nearest the prior's.
        let nearest = |d: f64, prior: f64, n: usize| {
            let n = n as f64;
            d + n * ((prior - d) / n).round()
        };
        peak.dx = nearest(peak.dx, prior.xi_x(), self.w);
        peak.dy = nearest(peak.dy, prior.xi_y(), self.h);
        let no_step_3 = Peak {
            dx: 0.0,
            dy: 0.0,
            height: 0.0,
        };
        let near = Registration {
            from_prior: true,
            ..self.refine_from(no_step_3, (peak, theta, inv_kappa))
        };
        if near.confidence >= self.cfg.candidate_confidence {
            return Ok(near);
        }
        let full = self.register(current)?;
        Ok(if preferred(&near, &full, self.cfg.candidate_confidence) {
            near
        } else {
            full
        })
    }

    /// [`Config::zoom_in_pass`]: Steps 1-3 on `g_s(q) = g(ZOOM_IN_SPACING·q)`, which shows a
    /// current image zoomed in by that factor at about the key's scale; returns the log-polar
    /// peak with that factor put back into its scale, for the original image's Step 4.
    fn zoom_in_log_polar_peak(&mut self) -> Peak {
        let (w, h) = (self.w, self.h);
        let lp_len = self.key_lp_spec.len();
        // The key under the same window: a window of another size would give its magnitude
        // spectrum another speckle, which the log-polar POC would not match. Nine windows, at
        // the centre and shifted by a `ZOOM_IN_KEY_SHIFT` of the side: the view zoomed in may
        // show any part of the key (a translation up to a quarter of the side).
        if !self.key_lp_zoom_ready {
            let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
            let (zw, zh) = (w as f64 / ZOOM_IN_SPACING, h as f64 / ZOOM_IN_SPACING);
            for k in 0..ZOOM_IN_KEY_WINDOWS {
                let (sx, sy) = zoom_in_key_shift(k, w, h);
                for y in 0..h {
                    let v = y as f64 - cy - sy + (zh - 1.0) / 2.0;
                    let wy = hann_at_len(v, zh);
                    for x in 0..w {
                        let u = x as f64 - cx - sx + (zw - 1.0) / 2.0;
                        let keep = if self.has_mask {
                            self.keep[y * w + x]
                        } else {
                            1.0
                        };
                        self.moved_window[y * w + x] = (hann_at_len(u, zw) * wy) as f32 * keep;
                    }
                }
                window_into(
                    &self.levels[0].key,
                    None,
                    &self.moved_window,
                    &mut self.windowed,
                );
                self.fft.forward(&mut self.windowed, &mut self.spec);
                self.lp_map
                    .resample(&self.spec, &mut self.logmag, &mut self.lp_real);
                self.lp_fft.forward(
                    &mut self.lp_real,
                    &mut self.key_lp_zoom[k * lp_len..(k + 1) * lp_len],
                );
            }
            self.key_lp_zoom_ready = true;
        }
        self.warp_current(Warp {
            b: Complex64::new(ZOOM_IN_SPACING, 0.0),
            c: Complex64::new(0.0, 0.0),
        });
        self.window_warped(WarpedWindow::ZoomIn);
        self.fft.forward(&mut self.windowed, &mut self.spec);
        self.log_polar_spectrum(false);
        let (lc, lr) = (self.cfg.log_polar_cols, self.cfg.log_polar_rows);
        let mut best = Peak {
            dx: 0.0,
            dy: 0.0,
            height: f64::NEG_INFINITY,
        };
        for k in 0..ZOOM_IN_KEY_WINDOWS {
            cross_power(
                &self.key_lp_zoom[k * lp_len..(k + 1) * lp_len],
                &self.lp_spec,
                Second::Conj,
                &self.lp_weight,
                &mut self.lp_spec2,
            );
            self.lp_fft.inverse(&mut self.lp_spec2, &mut self.lp_real);
            let p = find_peak(&self.lp_real, lc, lr);
            if p.height > best.height {
                best = p;
            }
        }
        let p = best;
        // 1/κ = (1/κ_s)/ZOOM_IN_SPACING and 1/κ = exp(−dy·dlog) (`undo_rotation_scale`).
        Peak {
            dy: p.dy + ZOOM_IN_SPACING.ln() / self.lp_map.dlog,
            ..p
        }
    }

    /// Step 4's translation POC at full resolution between the key's spectrum under the taper
    /// and `self.spec`, against the current image rotated by 180° when `rotated`; leaves
    /// `self.spec` intact.
    fn translation_peak(&mut self, rotated: bool) -> Peak {
        let second = if rotated {
            Second::Rotated180(&self.phase_rot180)
        } else {
            Second::Conj
        };
        cross_power(
            &self.key_spec_t,
            &self.spec,
            second,
            &self.weight,
            &mut self.spec2,
        );
        self.fft.inverse(&mut self.spec2, &mut self.real);
        find_peak(&self.real, self.w, self.h)
    }
    /// Copies the view into `self.cur` as f32 after checking size and texture.
    fn load(&mut self, img: &ImageView<'_>) -> Result<(), VisionError> {
        self.cur_half_ready = false;
        if img.width() != self.w || img.height() != self.h {
            return Err(VisionError::SizeMismatch {
                expected_width: self.w,
                expected_height: self.h,
                width: img.width(),
                height: img.height(),
            });
        }
        let (mut s, mut s2) = (0u64, 0u64);
        for y in 0..self.h {
            let row = img.row(y);
            let out = &mut self.cur[y * self.w..(y + 1) * self.w];
            let (rs, rs2) = load_row(row, out);
            s += u64::from(rs);
            s2 += u64::from(rs2);
        }
        let n = (self.w * self.h) as f64;
        let mean = s as f64 / n;
        let var = (s2 as f64 / n - mean * mean).max(0.0);
        let std_dev = var.sqrt();
        if std_dev < MIN_STD_DEV {
            return Err(VisionError::NoTexture {
                std_dev,
                min_std_dev: MIN_STD_DEV,
            });
        }
        Ok(())
    }
    /// `cur_half` = the half level of `cur`, made once per [`Registrar::load`].
    pub(super) fn ensure_cur_half(&mut self) {
        if !self.cur_half_ready {
            refine::half(&self.cur, self.w, self.h, &mut self.cur_half);
            self.cur_half_ready = true;
        }
    }

    /// Log-polar resampling of `log(|S|+1)` (Algorithm 1 Steps 1-2) of `self.key_spec` (key)
    /// or `self.spec` (current), radially windowed, transformed into `key_lp_spec`/`lp_spec`.
    fn log_polar_spectrum(&mut self, key: bool) {
        let spec = if key { &self.key_spec } else { &self.spec };
        self.lp_map
            .resample(spec, &mut self.logmag, &mut self.lp_real);
        let out = if key {
            &mut self.key_lp_spec
        } else {
            &mut self.lp_spec
        };
        self.lp_fft.forward(&mut self.lp_real, out);
    }

    /// `self.windowed` = the warped current image of [`Registrar::warp_current`] (`real`,
    /// valid where `mask`) under `which` window, times the caller's mask taper carried along
    /// by the warp (`warped_keep`) when there is one.
    fn window_warped(&mut self, which: WarpedWindow) {
        let window = match which {
            WarpedWindow::Taper => &self.taper,
            WarpedWindow::ZoomIn => &self.zoom_hann,
        };
        let window = if self.has_mask {
            for ((o, &a), &k) in self
                .moved_window
                .iter_mut()
                .zip(window)
                .zip(&self.warped_keep)
            {
                *o = a * k;
            }
            &self.moved_window
        } else {
            window
        };
        window_into(&self.real, Some(&self.mask), window, &mut self.windowed);
    }

    /// `cur_r`: the current image band-passed at [`Config::refine_highpass_sigma_px`] and
    /// [`Config::refine_lowpass_sigma_px`] times the
    /// scale `kappa` (= 1/(1/κ)) of the warp, so that both images lose the same band of the
    /// scene (a filter of fixed width in pixels would take another band from a zoomed view and
    /// pull the scale). Kept while the scale changes the width by less than 0.5 %.
    pub(super) fn prepare_cur_r(&mut self, kappa: f64) {
        let sigma = self.cfg.refine_highpass_sigma_px * kappa;
        if (sigma - self.cur_r_sigma).abs() <= 0.005 * sigma {
            return;
        }
        let usable = self.has_mask.then_some(&self.cur_usable[..]);
        self.high_pass.apply(
            &self.cur,
            usable,
            &mut self.cur_r,
            sigma,
            self.cfg.refine_lowpass_sigma_px * kappa,
        );
        self.cur_r_sigma = sigma;
    }

    /// Bilinear warp of `self.cur` into `self.real`: `real(q) = cur(b·q + c)`, with `mask`
    /// marking the pixels whose source lies inside the image.
    fn warp_current(&mut self, warp: Warp) {
        let (w, h) = (self.w, self.h);
        warp_bilinear(
            &self.cur,
            w,
            h,
            warp.b,
            warp.c,
            &mut self.real,
            &mut self.mask,
        );
        if self.has_mask {
            // The taper of the caller's mask, carried by the same warp (its `inside` is `mask`).
            warp_bilinear(
                &self.keep,
                w,
                h,
                warp.b,
                warp.c,
                &mut self.warped_keep,
                &mut self.keep_inside,
            );
        }
    }
}

/// `out = row` as f32, and the row's sum and sum of squares, in u32 (the loop vectorises): a
/// row of [`MAX_SIZE`] pixels sums to at most 255² · 16384 < 2³².
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn load_row(row: &[u8], out: &mut [f32]) -> (u32, u32) {
    let (mut rs, mut rs2) = (0u32, 0u32);
    for (o, &v) in out.iter_mut().zip(row) {
        *o = f32::from(v);
        rs += u32::from(v);
        rs2 += u32::from(v) * u32::from(v);
    }
    (rs, rs2)
}

/// Whether candidate `r` is kept over `best`: the more confident one; while both are below
/// `threshold`, the one whose overlap correlates better (`zncc·√overlap`). The block confidence
/// counts the key's uncovered blocks as 0 (so that a small overlap is never trusted), and so
/// cannot tell a right registration of a small overlap (a zoom in of 2x covers a quarter of the
/// key: confidence 0) from a wrong one of a large overlap; the reported confidence is unchanged.
pub(super) fn preferred(r: &Registration, best: &Registration, threshold: f64) -> bool {
    if r.confidence >= threshold || best.confidence >= threshold {
        return r.confidence > best.confidence;
    }
    let score = |x: &Registration| finite_or(x.zncc, 0.0).max(0.0) * x.overlap.max(0.0).sqrt();
    score(r) > score(best)
}

/// The windows applied to a warped current image ([`Registrar::window_warped`]).
#[derive(Debug, Clone, Copy)]
enum WarpedWindow {
    /// Step 4's translation window ([`Config::translation_taper`]).
    Taper,
    /// [`Config::zoom_in_pass`]'s half-side Hann window.
    ZoomIn,
}

fn finite_or(v: f64, fallback: f64) -> f64 {
    if v.is_finite() { v } else { fallback }
}

/// Wraps an angle to (−π, π].
pub(crate) fn wrap_pi(a: f64) -> f64 {
    let mut a = a.rem_euclid(2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    }
    a
}

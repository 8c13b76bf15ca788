//! The registrar's tunable parameters.

use std::f64::consts::PI;

use super::CONFIDENCE_THRESHOLD;
#[cfg(doc)]
use super::{Registrar, Registration};

/// Tunable parameters of a [`Registrar`]. Start from [`Config::new`] or [`Default`] and change
/// fields; every field states its default.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct Config {
    /// Image width in pixels (default 256; at least 32).
    pub width: usize,
    /// Image height in pixels (default 256; at least 32).
    pub height: usize,
    /// Lower band cut of the log-polar spectrum in the paper's row units (Algorithm 1 Step 2:
    /// radius `r = N^{l/N}` frequency bins, N = min(width, height)). Default `0.4·N`
    /// (r ≈ 9.2 at N = 256). The paper's value `N·log_N(N)/(2π)` is available through
    /// [`Config::with_paper_band`].
    pub l_min: f64,
    /// Upper band cut, same units. Default `0.75·N` (r = 64 at N = 256); the paper's `N/2`
    /// (r = 16) keeps too little of the spectrum on the bank (see [`Config::with_paper_band`]).
    pub l_max: f64,
    /// Radial samples of the log-polar image between the band cuts (default 64).
    pub log_polar_rows: usize,
    /// Angular samples of the log-polar image over [0, π) (default 256: 0.70°/sample). The
    /// magnitude spectrum is point-symmetric, so π covers every direction.
    pub log_polar_cols: usize,
    /// Width (px) of the Gaussian spectral weighting of the translation POC (default 1.0).
    pub translation_sigma_px: f64,
    /// Width (samples) of the Gaussian spectral weighting of the log-polar POC (default 1.0).
    pub log_polar_sigma_px: f64,
    /// Gauss-Newton refinement steps at full resolution after the POC estimate (and after
    /// the coarse level); 0 gives the paper's pure POC result and skips the coarse level too
    /// (default 8; steps stop early once they move no pixel by [`Config::refine_tolerance_px`]:
    /// a clean pair takes 2, a tilted one up to 8).
    pub refine_iterations: usize,
    /// Refinement stops when a step moves no pixel by more than this (px, default 0.01: a
    /// hundredth of a pixel, below the estimates' own scatter; the projective level measures
    /// its step at the view's corners). Measured (issue 16, before that measure): 0.002
    /// took 15.2 steps per realism-bank pair and 10.9 per clean pair, 0.01 takes 12.9 and 7.2,
    /// with the same accuracy on both banks (clean similarity |e_xy| 0.0070 / 0.0296 px against
    /// 0.0070 / 0.0308).
    pub refine_tolerance_px: f64,
    /// The refinement uses every `refine_stride`-th key pixel in each direction (default 3:
    /// a ninth of the pixels, at both levels). Measured: stride 2 costs about 45 % more per
    /// registration than 3 (the robust, projective refinement is most of the time beyond the
    /// POC), for accuracy the banks' targets do not need (clean bank |e_xy| median 0.0042 vs
    /// 0.0062 px, both far below 0.03 px; realism bank 130 of 132 either way).
    pub refine_stride: usize,
    /// Of each block of 4x4 pixels of the full-resolution level's sample grid, the fraction
    /// whose key gradient is strongest is refined (in (0, 1]; default 0.5; 1 is the whole
    /// grid): a pixel's weight in the normal equations is its gradient squared, so the weak
    /// half carries little of it but costs half of each step. At least 2048 grid pixels are
    /// kept (all of a smaller grid: with half of a 128² view's, clean rendered pairs lost
    /// precision in scale and angle). The half-resolution level and the confidence always use
    /// their whole grids.
    ///
    /// Per block, not over the whole grid: session 11 tried one threshold over the grid (off by
    /// default then), and in the closed loop against sim-robot (`tests/tests/ur_link.rs`) the
    /// vservo link's tracking RMS |ξxy| varied 0.043-0.117 px over three runs against
    /// 0.045-0.054 px with the whole grid: the strong pixels can cluster where the texture is
    /// strongest, which conditions scale and rotation worse. Per block they keep the grid's
    /// spread. Measured (session 12, with the radial term and the band-pass): six closed-loop
    /// runs 0.046-0.068 px (whole grid 0.042 px in one run), CB3 and e-Series ratios
    /// 0.68-1.34; realism bank 131 of 132 either way, `mixed` median 0.105 → 0.080 px; clean
    /// bank similarity 0.0034 / 0.0169 → 0.0035 / 0.0176 px (median / p95); the bench pair's
    /// `register` about 0.75 of the whole grid's time (interleaved in one process, min 4094 →
    /// 3019 µs).
    pub refine_gradient_fraction: f64,
    /// Gauss-Newton steps on the half-resolution level before the full one (default 10; 0
    /// skips the coarse level; steps stop early like the full level's). The coarse level widens
    /// the basin of the refinement: blurred pairs and POC starts a pixel or two off. Measured on
    /// the realism bank: 3 steps leave two blurred and occluded pairs short of convergence
    /// (128 of 132 succeed), 10 register 130.
    pub refine_coarse_iterations: usize,
    /// The coarse level stops when a step moves no pixel by more than this (px of the full
    /// view, default 0.04: 0.02 px of the half level), or by [`Config::refine_tolerance_px`]
    /// if that is larger. The coarse level only hands the fine level its start, and the fine
    /// level's first step moves the estimate by the two levels' difference anyway (the bench
    /// pair's: 0.24 px), so a start closer than that to the coarse level's own fixed point is
    /// time spent for nothing. Measured (issue 16, realism bank): the fine level's tolerance
    /// for both levels took 13.16 steps per pair, 0.04 takes 12.04, every condition at 100 %
    /// and its median as before (`mixed` 0.0587 px either way). A looser 0.1 took 10.61, but
    /// stopped the coarse level after its Huber step on pairs whose steps then shrink slowly:
    /// on a defocused pair the fine level, started 0.5 px from the coarse fixed point, drifted
    /// along the lens and tilt and read a mount tilt of 4.9° where there is none.
    pub refine_coarse_tolerance_px: f64,
    /// Weighting of the refinement's residuals (default [`Robustness::Tukey`]): an occluder or a
    /// gripper in view stops pulling the estimate.
    pub robustness: Robustness,
    /// Estimate a gain and an offset between the images with the motion (default true), as the
    /// enhanced correlation coefficient method does: lighting changes do not bias the motion.
    pub photometric: bool,
    /// Refine a homography at full resolution instead of a similarity (default true). The
    /// reported ξ is then the least-squares similarity of that homography over the overlap:
    /// under a camera tilt the scale varies across the view, and a similarity fitted to the
    /// intensities alone weighs that variation by where the texture is (up to 3 % in scale at
    /// 5° of tilt on the realism bank).
    pub projective: bool,
    /// With [`Config::projective`], estimate a radial lens distortion with the homography
    /// (default true): one coefficient k shared by both views, the undistortion polynomial
    /// `p_ideal = p·(1 + k·|p|²/R²)` in centred pixels, R half the shorter side (the realism
    /// bank's model). The reported ξ is then the least-squares similarity of the whole
    /// estimated mapping over the overlap. A calibrated camera is better undistorted before
    /// registration (`Calibration`); this is for the lens nobody calibrated. Over a video the
    /// lens is better estimated once and then known ([`crate::Lens`],
    /// [`crate::Registrar::set_lens`]), as the extraction does.
    ///
    /// Why: a homography cannot follow radial distortion, so its fit to the intensities weighs
    /// the distortion by where the texture is, as a similarity fit does a tilt. Measured
    /// (session 12, realism bank): `distortion` median |e_xy| 0.294 → 0.010 px, `mixed` 0.194
    /// → 0.143 px; clean bank similarity |e_xy| 0.0070 / 0.0296 → 0.0069 / 0.0315 px (one more
    /// unknown).
    pub radial_distortion: bool,
    /// Width σ (px, in the key) of the Gaussian whose blur is subtracted from both images
    /// before the full-resolution refinement compares them (0 = the intensities themselves;
    /// default N/32, 8 px at N = 256). The current image's σ is scaled by the warp's scale, so
    /// both images lose the same band of the scene; the local mean is normalised at the border
    /// and under a mask, and samples within σ of either image's border are left out. The
    /// half-resolution level compares intensities (its basin is the wider), and the confidence
    /// correlates intensities too.
    ///
    /// Why: what a real camera adds at low spatial frequency (vignetting, a light's shading
    /// ramp, a dimming that is not uniform over the view) is not the single gain and offset of
    /// the photometric model, and it pulls the geometry. Measured (session 7, figures and steps
    /// in `docs/measurements.md`): the workshop video's first frames against frame 0 were off by
    /// up to 0.56 px and 0.75 % in scale (the POC alone 0.15 px), 0.05 px and 0.02 % with
    /// σ = 8; realism bank 130 → 131 of 132; clean bank |e_xy| median / p95 0.0062 / 0.015 →
    /// 0.0069 / 0.027 px (its long-wave texture loses some signal), within the first
    /// registration issue's 0.03 / 0.10 px. Cost: one band-pass of the current image per scale
    /// tried, ~125 µs of the bench pair's 1960 µs (its wide blur runs at half resolution; issue
    /// 16).
    pub refine_highpass_sigma_px: f64,
    /// Width σ (px, in the key; the current image's times the warp's scale, as the high-pass's)
    /// of a Gaussian low-pass applied to both images of the full-resolution refinement after
    /// the high-pass (a band-pass; 0 = none; default 1 px).
    ///
    /// Why: the highest frequencies are where the two images of a real camera differ most
    /// (sensor noise, a defocus or motion blur in one of them, JPEG, a rendered or warped view's
    /// interpolation) and carry little of the texture's gradient. Measured (session 12, with
    /// [`Config::radial_distortion`]; σ 0 → 1): realism bank median |e_xy| motion blur 0.068 →
    /// 0.046 px, defocus 0.058 → 0.048, noise 0.029 → 0.009, `mixed` 0.143 → 0.105, 131 of 132
    /// either way; clean bank similarity 0.0069 / 0.0315 → 0.0034 / 0.0169 px (median / p95),
    /// translation set 0.0150 / 0.0272 → 0.0070 / 0.0144. σ 0.7 and 1.5: `mixed` 0.079 and
    /// 0.101 px, clean similarity 0.0041 and 0.0039 px median, motion blur 0.062 and 0.030 px,
    /// illumination 0.014 and 0.018 px (0.014 at 1).
    pub refine_lowpass_sigma_px: f64,
    /// A refinement that moves some pixel farther than this from the POC estimate is rejected
    /// (px, default 16: the coarse level and the robust weights widen the basin well beyond the
    /// POC's own error, so only a gross jump is distrusted).
    pub refine_max_move_px: f64,
    /// Leave out of the full-resolution refinement the patches that the identity explains much
    /// better than the estimated motion: a gripper or a cable fixed in the view that no mask
    /// names, which otherwise pulls the estimate toward no motion. Default false: on the
    /// realism bank it changed two outcomes, one each way (a tool-in-view pair registered, a
    /// distortion pair lost), and it costs a full-resolution pass; a mask
    /// ([`Registrar::set_mask`]) is the reliable remedy.
    pub static_suppression: bool,
    /// With [`Config::projective`], find the occluded blocks of the view once the fine level
    /// has converged (16 px blocks of the key with signal where key and current image do not
    /// correlate, and their neighbours: a hand, a cable, an occluder's soft edge) and refine
    /// again without them, for up to half of [`Config::refine_iterations`] more steps (default
    /// true). Tukey's weights reject the occluder's interior; its soft edge and the texture
    /// around it leave residuals of a few σ that keep their weight and all pull one way.
    ///
    /// Measured (session 13; the realism bank and `CI=true VSERVO_BANK=../shared/bank
    /// VSERVO_REALISM_BANK=../shared/bank-realism cargo test --release -p vservo-vision --
    /// --nocapture`): `mixed`'s r121 (tilt, defocus and an occluder over the strongest
    /// texture) 1.88 px and −1.90 % in scale → 0.78 px and −0.69 %, the realism bank 131 → 132
    /// of 132, `mixed` median 0.081 → 0.098 px (every other condition's median within 0.002
    /// px); clean bank similarity 0.0035 / 0.0176 → 0.0036 / 0.0180 px (median / p95), no block
    /// found in 149 of its 160 pairs. r121 is near the edge of what the rule reaches: 12 px
    /// blocks, or a signal floor of 3.5 σ instead of 2.5, leave it at −1.8 %.
    pub occlusion_blocks: bool,
    /// Tapered fraction of the (Tukey) window of the translation POC of Algorithm 1 Step 4, in
    /// (0, 1] (default 1: the Hann window of Steps 1-2). Measured: a flat top (0.5) keeps more
    /// of what a large translation moves toward the border but lets the border's leakage in;
    /// it changed no realism-bank outcome and lowered the ±64 px range test from 51 % to 35 %.
    pub translation_taper: f64,
    /// Log-polar peaks tried as rotation-scale candidates (default 8, at most 8; 1 is
    /// Algorithm 1's single peak). The extra ones are tried only when the first result's
    /// confidence is below [`Config::candidate_confidence`], so a frame that registers well
    /// pays nothing for them.
    pub candidates: usize,
    /// Most refinements the candidates may add to one frame (default 12): a frame that nothing
    /// registers costs at most about that many times a refinement, plus one Step 4 per
    /// log-polar peak.
    pub candidate_budget: usize,
    /// [`Registration::confidence`] below which the further candidates are tried (default
    /// [`CONFIDENCE_THRESHOLD`]).
    pub candidate_confidence: f64,
    /// When no candidate reaches [`Config::candidate_confidence`], one more log-polar pass on
    /// the current image sampled at twice its pixel spacing (its central half): a zoom in of
    /// nearly 2x (1/κ < 0.6) is beyond what the log-polar band matches reliably, and this pass
    /// sees it as 1/κ near 1, against the key under windows of the same size at nine places
    /// (computed once per key, on first use). Its result has a small overlap, so a low
    /// confidence, and wins only by the overlap score that picks among unconfident candidates.
    /// Default true. Measured on the ±64 px, 1/κ ∈ [0.5, 2] range test (`tests/range.rs`):
    /// natural texture 93 → 100 of 100 (400 of 400 in a longer run), sinusoid texture
    /// 51 → 59; the clean and realism banks unchanged (100 %, 130 of 132).
    pub zoom_in_pass: bool,
}

/// Weighting of the refinement's residuals (iteratively reweighted least squares; the scale is
/// 1.4826 × the median absolute residual of the iteration).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Robustness {
    /// Plain least squares: every pixel pulls with its full residual.
    LeastSquares,
    /// Huber's loss, k = 1.345 σ: large residuals pull linearly, not quadratically.
    Huber,
    /// Tukey's biweight, c = 4.685 σ: residuals beyond c do not pull at all (one least-squares
    /// and one Huber step come first so that a start a pixel off is not rejected as outlier).
    Tukey,
}

impl Config {
    /// Defaults for a `width x height` image.
    pub fn new(width: usize, height: usize) -> Self {
        let n = width.min(height).max(2) as f64;
        Self {
            width,
            height,
            l_min: 0.4 * n,
            l_max: 0.75 * n,
            log_polar_rows: 64,
            log_polar_cols: 256,
            translation_sigma_px: 1.0,
            log_polar_sigma_px: 1.0,
            refine_iterations: 8,
            refine_tolerance_px: 0.01,
            refine_stride: 3,
            refine_gradient_fraction: 0.5,
            refine_coarse_iterations: 10,
            refine_coarse_tolerance_px: 0.04,
            robustness: Robustness::Tukey,
            photometric: true,
            projective: true,
            radial_distortion: true,
            refine_highpass_sigma_px: n / 32.0,
            refine_lowpass_sigma_px: 1.0,
            refine_max_move_px: 16.0,
            static_suppression: false,
            occlusion_blocks: true,
            translation_taper: 1.0,
            candidates: 8,
            candidate_budget: 12,
            candidate_confidence: CONFIDENCE_THRESHOLD,
            zoom_in_pass: true,
        }
    }
}

impl Config {
    /// The paper's band cut (Algorithm 1 Step 2): `l_min = N·log_N(N)/(2π)`,
    /// `l_max = N·log_N(N)/2`, i.e. radii from `N^{1/(2π)}` (2.4 bins at N = 256) to `√N` (16).
    ///
    /// Measured on the bank this low band gets θ and κ right on only 4 of 120 similarity pairs
    /// (the log-polar peak drowns in the window's low-frequency structure), which is why the
    /// default band is higher; kept for comparison with the paper.
    pub fn with_paper_band(mut self) -> Self {
        let n = self.width.min(self.height).max(2) as f64;
        self.l_min = n * n.log(n) / (2.0 * PI);
        self.l_max = n * n.log(n) / 2.0;
        self
    }
}

impl Default for Config {
    /// 256x256, the paper's image size (§6).
    fn default() -> Self {
        Self::new(256, 256)
    }
}

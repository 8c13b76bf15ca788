//! The planned-once registration engine (paper Algorithm 1 plus a Gauss-Newton refinement).

use std::f64::consts::PI;

use rustfft::num_complex::{Complex32, Complex64};

use crate::fft2::RealFft2;
use crate::poc::{Peak, Second, cross_power, find_peak, gaussian_weights};
use crate::refine::{KeyGradients, Warp, refine};
use crate::warp::bilinear;
use crate::{ImageView, VisionError};

/// Smallest accepted image side, in pixels.
pub const MIN_SIZE: usize = 32;

/// Smallest gray-level standard deviation accepted as texture.
pub const MIN_STD_DEV: f64 = 0.5;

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
    /// Gauss-Newton refinement steps after the POC estimate; 0 gives the paper's pure POC
    /// result (default 3; the bank shows no gain beyond).
    pub refine_iterations: usize,
    /// Refinement stops when a step moves no pixel by more than this (px, default 0.002).
    pub refine_tolerance_px: f64,
    /// The refinement uses every `refine_stride`-th key pixel in each direction (default 2:
    /// a quarter of the pixels, 4x faster, still far below the bank's accuracy targets).
    pub refine_stride: usize,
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
            refine_iterations: 3,
            refine_tolerance_px: 0.002,
            refine_stride: 2,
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

/// The feature vector ξ of DESIGN §1: `g(p) ≈ f(ξxy + (1/κ)·R(−θ)·p)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature {
    /// ξx, pixels in the key image's axes.
    pub xi_x: f64,
    /// ξy, pixels in the key image's axes.
    pub xi_y: f64,
    /// 1/κ = Z/Z0, a ratio (> 1: the current view sees more of the plane).
    pub inv_kappa: f64,
    /// θ = Θ0 − Θ, radians in (−π, π].
    pub theta: f64,
}

/// Result of [`Registrar::register`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    /// The measured feature ξ.
    pub feature: Feature,
    /// Height of the translation POC peak of the chosen θ candidate (Algorithm 1 Step 4), in
    /// 0..1: the confidence of the match. Identical images give 1, unrelated images ~0.
    pub peak: f64,
    /// Height of the log-polar POC peak (rotation and scale, Step 3), in 0..1.
    pub rotation_peak: f64,
    /// Gauss-Newton steps taken by the refinement.
    pub refine_iterations: usize,
}

/// Result of [`Registrar::translate`]: translation-only POC (Eq. 4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Translation {
    /// ξx in pixels: `g(p) ≈ f(p + ξ)`.
    pub xi_x: f64,
    /// ξy in pixels.
    pub xi_y: f64,
    /// POC peak height, 0..1.
    pub peak: f64,
}

/// One bilinear tap of the log-polar map into the transposed half spectrum.
#[derive(Debug, Clone, Copy)]
struct Tap {
    idx: [u32; 4],
    wt: [f32; 4],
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
    /// Separable Hann window, `w * h`, symmetric about the pixel centre (N−1)/2 so that a
    /// 180° rotation about the centre commutes with windowing.
    hann: Vec<f32>,
    lp_rad_window: Vec<f32>,
    weight: Vec<f32>,
    lp_weight: Vec<f32>,
    /// `e^{-i2π(kx/w + ky/h)}`: the spectrum of a 180°-rotated image (Step 4).
    phase_rot180: Vec<Complex32>,
    taps: Vec<Tap>,
    lp_bins: Vec<u32>,
    /// log-radius step per log-polar row (natural log units).
    lp_dlog: f64,
    // Key.
    key_set: bool,
    key: Vec<f32>,
    key_spec: Vec<Complex32>,
    key_lp_spec: Vec<Complex32>,
    grads: KeyGradients,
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

fn hann(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| 0.5 - 0.5 * (2.0 * PI * (i as f64 + 0.5) / n as f64).cos())
        .collect()
}

/// The Hann window of [`hann`] as a continuous function of the pixel position `t`, zero
/// outside the image.
fn hann_at(t: f64, n: usize) -> f64 {
    if t < -0.5 || t > n as f64 - 0.5 {
        0.0
    } else {
        0.5 - 0.5 * (2.0 * PI * (t + 0.5) / n as f64).cos()
    }
}

impl Registrar {
    /// Plans a registrar for `cfg.width x cfg.height` images.
    ///
    /// # Errors
    /// [`VisionError::TooSmall`] below 32x32, [`VisionError::BadConfig`] for a band cut outside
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
        let n = w.min(h) as f64;
        let r_min = n.powf(cfg.l_min / n);
        let r_max = n.powf(cfg.l_max / n);
        let bad = |what, value| Err(VisionError::BadConfig { what, value });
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
        if cfg.refine_stride == 0 {
            return bad("refine_stride", 0.0);
        }
        if cfg.refine_tolerance_px.is_nan() || cfg.refine_tolerance_px < 0.0 {
            return bad("refine_tolerance_px", cfg.refine_tolerance_px);
        }
        let (lr, lc) = (cfg.log_polar_rows, cfg.log_polar_cols);
        let fft = RealFft2::new(w, h);
        let lp_fft = RealFft2::new(lc, lr);
        let spec_len = fft.spec_len();
        let lp_spec_len = lp_fft.spec_len();

        let (hx, hy) = (hann(w), hann(h));
        let mut win = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                win[y * w + x] = (hx[x] * hy[y]) as f32;
            }
        }
        let lp_rad_window = hann(lr).into_iter().map(|v| v as f32).collect();

        let wc = w / 2 + 1;
        let mut phase = vec![Complex32::new(0.0, 0.0); spec_len];
        for kx in 0..wc {
            for ky in 0..h {
                let a = -2.0 * PI * (kx as f64 / w as f64 + ky as f64 / h as f64);
                phase[kx * h + ky] = Complex32::new(a.cos() as f32, a.sin() as f32);
            }
        }

        // Log-polar map (Algorithm 1 Step 2): row i at radius r_min·(r_max/r_min)^{i/(rows−1)}
        // in bins of an N-point spectrum, column j at angle πj/cols, bilinear in the half
        // spectrum using |F(−k)| = |F(k)|.
        let lp_dlog = (r_max / r_min).ln() / (lr - 1) as f64;
        let mut taps = Vec::with_capacity(lr * lc);
        let mut used = vec![false; spec_len];
        let to_index = |ix: i64, iy: i64| -> u32 {
            let (ix, iy) = if ix < 0 { (-ix, -iy) } else { (ix, iy) };
            let iy = iy.rem_euclid(h as i64);
            (ix as usize * h + iy as usize) as u32
        };
        for i in 0..lr {
            let r = r_min * (lp_dlog * i as f64).exp();
            for j in 0..lc {
                let phi = PI * j as f64 / lc as f64;
                let kx = r * phi.cos() * w as f64 / n;
                let ky = r * phi.sin() * h as f64 / n;
                let (x0, y0) = (kx.floor(), ky.floor());
                let (tx, ty) = ((kx - x0) as f32, (ky - y0) as f32);
                let (x0, y0) = (x0 as i64, y0 as i64);
                let idx = [
                    to_index(x0, y0),
                    to_index(x0 + 1, y0),
                    to_index(x0, y0 + 1),
                    to_index(x0 + 1, y0 + 1),
                ];
                for &k in &idx {
                    used[k as usize] = true;
                }
                taps.push(Tap {
                    idx,
                    wt: [
                        (1.0 - tx) * (1.0 - ty),
                        tx * (1.0 - ty),
                        (1.0 - tx) * ty,
                        tx * ty,
                    ],
                });
            }
        }
        let lp_bins = (0..spec_len as u32).filter(|&k| used[k as usize]).collect();

        Ok(Self {
            weight: gaussian_weights(w, h, cfg.translation_sigma_px),
            lp_weight: gaussian_weights(lc, lr, cfg.log_polar_sigma_px),
            cfg,
            w,
            h,
            fft,
            lp_fft,
            hann: win,
            lp_rad_window,
            phase_rot180: phase,
            taps,
            lp_bins,
            lp_dlog,
            key_set: false,
            key: vec![0.0; w * h],
            key_spec: vec![Complex32::new(0.0, 0.0); spec_len],
            key_lp_spec: vec![Complex32::new(0.0, 0.0); lp_spec_len],
            grads: KeyGradients::new(w, h),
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

    /// Sets the key image `f` and precomputes its spectrum, its log-polar magnitude spectrum and
    /// the refinement's gradients.
    ///
    /// # Errors
    /// [`VisionError::SizeMismatch`] when the view is not the planned size (crop it first with
    /// [`ImageView::centre_crop`]); [`VisionError::NoTexture`] for a (nearly) constant image.
    /// On error the previous key, if any, is kept.
    pub fn set_key(&mut self, key: &ImageView<'_>) -> Result<(), VisionError> {
        self.load(key)?;
        std::mem::swap(&mut self.key, &mut self.cur);
        // Step 1-2 for f.
        window_into(&self.key, None, &self.hann, &mut self.real);
        self.fft.forward(&mut self.real, &mut self.key_spec);
        self.log_polar_spectrum(true);
        self.grads.compute(&self.key, self.w, self.h);
        self.key_set = true;
        Ok(())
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
        let (w, h) = (self.w, self.h);

        // Steps 1-3: log-polar POC of the log magnitude spectra.
        window_into(&self.cur, None, &self.hann, &mut self.real);
        self.fft.forward(&mut self.real, &mut self.spec);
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
        // G_LP(ρ, φ) = F_LP(ρ − ln(1/κ), φ − θ): the POC peak sits at minus that shift (Eq. 5).
        let theta0 = -lp_peak.dx * PI / lc as f64;
        let inv_kappa0 = (-lp_peak.dy * self.lp_dlog).exp();

        // Step 4: undo scale and rotation, g'(q) = g(κ·R(θ)·q), and try θ and θ+π.
        let b = Complex64::from_polar(1.0 / inv_kappa0, theta0);
        self.warp_current(Warp {
            b,
            c: Complex64::new(0.0, 0.0),
        });
        window_into(&self.real, Some(&self.mask), &self.hann, &mut self.cur);
        // `cur` now holds the windowed corrected image; the raw current image is reloaded for
        // the refinement below.
        self.fft.forward(&mut self.cur, &mut self.spec);
        let p0 = self.translation_peak(Second::Conj);
        let p1 = self.translation_peak(Second::Rotated180(&[]));
        let (peak, theta) = if p1.height > p0.height {
            (p1, theta0 + PI)
        } else {
            (p0, theta0)
        };
        let coarse = Warp::from_feature(peak.dx, peak.dy, inv_kappa0, theta);

        // Beyond the paper: Gauss-Newton on the intensities from the POC estimate.
        self.load(current)?;
        let refined = refine(
            &self.key,
            &self.grads,
            &self.cur,
            w,
            h,
            coarse,
            self.cfg.refine_iterations,
            self.cfg.refine_tolerance_px,
            self.cfg.refine_stride,
        );
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let radius = (cx * cx + cy * cy).sqrt();
        let moved =
            (refined.warp.b - coarse.b).norm() * radius + (refined.warp.c - coarse.c).norm();
        // A refinement that wanders off by more than the POC's own uncertainty has locked onto
        // something else; keep the POC answer.
        let warp = if moved < 4.0 { refined.warp } else { coarse };
        let (xi_x, xi_y, inv_kappa, theta) = warp.to_feature();
        let feature = Feature {
            xi_x: finite_or(xi_x, 0.0),
            xi_y: finite_or(xi_y, 0.0),
            inv_kappa: finite_or(inv_kappa, 1.0),
            theta: wrap_pi(finite_or(theta, 0.0)),
        };
        Ok(Registration {
            feature,
            peak: peak.height,
            rotation_peak: lp_peak.height,
            refine_iterations: refined.iterations,
        })
    }

    /// Translation-only POC (Eq. 4) of the current image against the key, assuming no rotation
    /// and no scale change: a first POC, then a second with g's window moved by the first
    /// estimate (removes the window's pull toward zero shift). Allocates nothing.
    ///
    /// # Errors
    /// As [`Registrar::register`].
    pub fn translate(&mut self, current: &ImageView<'_>) -> Result<Translation, VisionError> {
        if !self.key_set {
            return Err(VisionError::NoKey);
        }
        self.load(current)?;
        window_into(&self.cur, None, &self.hann, &mut self.real);
        self.fft.forward(&mut self.real, &mut self.spec);
        let first = self.translation_peak(Second::Conj);
        // A window fixed in both frames correlates with itself at zero shift and pulls the
        // peak toward 0 (0.1-0.2 px at 128 px). Second pass: window g with the key's window
        // moved along with the content, w(p + ξ), so both windowed images hold the same
        // patch and only the sub-pixel residual remains.
        let (w, h) = (self.w, self.h);
        for (x, v) in self.win_x.iter_mut().enumerate() {
            *v = hann_at(x as f64 + first.dx, w) as f32;
        }
        for (y, v) in self.win_y.iter_mut().enumerate() {
            *v = hann_at(y as f64 + first.dy, h) as f32;
        }
        for y in 0..h {
            for x in 0..w {
                self.moved_window[y * w + x] = self.win_x[x] * self.win_y[y];
            }
        }
        window_into(&self.cur, None, &self.moved_window, &mut self.real);
        self.fft.forward(&mut self.real, &mut self.spec);
        let second = self.translation_peak(Second::Conj);
        // The second pass only corrects a sub-pixel bias; anything larger means it locked on
        // something else.
        let p = if (second.dx - first.dx).hypot(second.dy - first.dy) < 1.0 {
            second
        } else {
            first
        };
        Ok(Translation {
            xi_x: p.dx,
            xi_y: p.dy,
            peak: p.height,
        })
    }

    /// Translation POC between the key spectrum and `self.spec`; leaves `self.spec` intact.
    fn translation_peak(&mut self, second: Second<'_>) -> Peak {
        let second = match second {
            Second::Conj => Second::Conj,
            Second::Rotated180(_) => Second::Rotated180(&self.phase_rot180),
        };
        cross_power(
            &self.key_spec,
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
            for (o, &v) in out.iter_mut().zip(row) {
                *o = f32::from(v);
                s += u64::from(v);
                s2 += u64::from(v) * u64::from(v);
            }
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

    /// Log-polar resampling of `log(|S|+1)` (Algorithm 1 Steps 1-2) of `self.key_spec` (key)
    /// or `self.spec` (current), radially windowed, transformed into `key_lp_spec`/`lp_spec`.
    fn log_polar_spectrum(&mut self, key: bool) {
        let spec = if key { &self.key_spec } else { &self.spec };
        for &k in &self.lp_bins {
            let k = k as usize;
            self.logmag[k] = (spec[k].norm() + 1.0).ln();
        }
        let lc = self.cfg.log_polar_cols;
        let mut sum = 0.0f64;
        for (o, t) in self.lp_real.iter_mut().zip(&self.taps) {
            let mut v = 0.0f32;
            for (&i, &wt) in t.idx.iter().zip(&t.wt) {
                v += wt * self.logmag[i as usize];
            }
            *o = v;
            sum += f64::from(v);
        }
        let mean = (sum / self.lp_real.len() as f64) as f32;
        for (row, &wr) in self.lp_real.chunks_exact_mut(lc).zip(&self.lp_rad_window) {
            for v in row {
                *v = (*v - mean) * wr;
            }
        }
        let out = if key {
            &mut self.key_lp_spec
        } else {
            &mut self.lp_spec
        };
        self.lp_fft.forward(&mut self.lp_real, out);
    }

    /// Bilinear warp of `self.cur` into `self.real`: `real(q) = cur(b·q + c)`, with `mask`
    /// marking the pixels whose source lies inside the image.
    fn warp_current(&mut self, warp: Warp) {
        let (w, h) = (self.w, self.h);
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        for y in 0..h {
            let p0 = warp.b * Complex64::new(-cx, y as f64 - cy) + warp.c;
            let (mut px, mut py) = (p0.re + cx, p0.im + cy);
            for x in 0..w {
                let i = y * w + x;
                match bilinear(&self.cur, w, h, px, py) {
                    Some(v) => {
                        self.real[i] = v;
                        self.mask[i] = true;
                    }
                    None => {
                        self.real[i] = 0.0;
                        self.mask[i] = false;
                    }
                }
                px += warp.b.re;
                py += warp.b.im;
            }
        }
    }
}

/// `out = (img − m)·window` where `m` is the window-weighted mean over the valid pixels
/// (`mask`, all when `None`); invalid pixels become 0 (the mean), so they carry no phase.
fn window_into(img: &[f32], mask: Option<&[bool]>, window: &[f32], out: &mut [f32]) {
    let (mut s, mut sw) = (0.0f64, 0.0f64);
    for (i, (&v, &wt)) in img.iter().zip(window).enumerate() {
        if mask.is_none_or(|m| m[i]) {
            s += f64::from(v * wt);
            sw += f64::from(wt);
        }
    }
    let mean = if sw > 0.0 { (s / sw) as f32 } else { 0.0 };
    for (i, ((o, &v), &wt)) in out.iter_mut().zip(img).zip(window).enumerate() {
        *o = if mask.is_none_or(|m| m[i]) {
            (v - mean) * wt
        } else {
            0.0
        };
    }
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

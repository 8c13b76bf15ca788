//! Algorithm 1 Step 4, the translation POC after rotation and scale are undone, at half
//! resolution where the warp leaves the half level enough detail.
//!
//! Step 4 only has to find the translation well enough for the refinement that follows, whose
//! first level is at half resolution anyway. So the current image's half level (the coarse
//! refinement's) is warped by the rotation and scale to undo, windowed and correlated with the
//! key's half level: a quarter of the pixels of a full-resolution Step 4 (issue 16: the warp,
//! transforms and products of the full-resolution Step 4 were ~40 % of a tracking
//! registration). The peak's shift is returned in full-resolution pixels.
//!
//! A warp that magnifies the current image by more than [`MAX_HALF_LEVEL_ZOOM`] (a view
//! zoomed out by that much against the key) runs at full resolution: its half level would
//! carry too little of the view's detail (range.rs, sinusoid texture: 16 of 24 pairs with
//! 1/κ in [1.41, 2) at half resolution, 17 at full).
//!
//! The spectral weight is the full-resolution POC's, `exp(−2π²σ²|f|²)` with σ =
//! [`super::Config::translation_sigma_px`] full-resolution pixels (σ/2 half pixels): the same
//! frequencies count as at full resolution, up to the half level's Nyquist frequency. On the
//! clean bank (`register`) the peak is 0.81-1.42 times the full-resolution Step 4's (median
//! 1.04 on its similarity pairs, 1.13 on its translations): the half level averages the noise
//! over four pixels, and a peak this narrow is read a little low between pixels. The weight of
//! [`Registrar::translate`]'s first pass (σ half pixels) reads higher peaks, but they tell
//! unrelated images less well from related ones (`registration.rs`'s unrelated pair: 0.14,
//! above its bound of 0.1) and lose 3 of `range.rs`'s 59 sinusoid pairs.

use std::f64::consts::{PI, SQRT_2};

use rustfft::num_complex::{Complex32, Complex64};

use super::window::{separable, tukey, window_into};
use super::{Registrar, WarpedWindow};
use crate::poc::{Peak, Second, cross_power, cross_power_both, find_peak, gaussian_weights};
use crate::refine::Warp;
use crate::warp::warp_bilinear;

/// The largest magnification of the current image (1/κ of the rotation and scale undone) at
/// which Step 4 runs at half resolution.
pub(super) const MAX_HALF_LEVEL_ZOOM: f64 = SQRT_2;

/// The resolution a Step 4 runs at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Level {
    Half,
    Full,
}

impl Level {
    /// Half resolution unless `p = b·q` magnifies by more than [`MAX_HALF_LEVEL_ZOOM`].
    fn for_warp(b: Complex64) -> Self {
        if b.norm() * MAX_HALF_LEVEL_ZOOM >= 1.0 {
            Self::Half
        } else {
            Self::Full
        }
    }
}

/// The windows, spectra and scratch of the half-resolution Step 4, planned for one size.
pub(super) struct Step4 {
    /// [`super::Config::translation_taper`]'s flat-topped window at half resolution, and times
    /// the half-resolution taper of the caller's mask (`keep`).
    taper: Vec<f32>,
    masked_taper: Vec<f32>,
    pub(super) keep: Vec<f32>,
    /// The spectral weight (σ/2 half pixels, see the module docs).
    weight: Vec<f32>,
    /// `e^{-i2π(kx/w + ky/h)}` at half resolution: the spectrum of the half level rotated by
    /// 180° about its centre.
    phase_rot180: Vec<Complex32>,
    /// The key's half level under `masked_taper`, transformed.
    key_spec: Vec<Complex32>,
    /// The cross-power spectrum of the θ + π candidate ([`Registrar::step4_peaks`]).
    rotated_spec: Vec<Complex32>,
    /// The warped current half level, where its source lies in the image, the mask's taper
    /// carried by the same warp and where that lies, and the window of this frame.
    warped: Vec<f32>,
    inside: Vec<bool>,
    warped_keep: Vec<f32>,
    keep_inside: Vec<bool>,
    window: Vec<f32>,
}

impl Step4 {
    /// Plans the buffers for a `w x h` view (half level `w/2 x h/2`, half spectrum of
    /// `spec_len` bins).
    pub(super) fn new(
        w: usize,
        h: usize,
        translation_taper: f64,
        sigma_px: f64,
        spec_len: usize,
    ) -> Self {
        let (w2, h2) = (w / 2, h / 2);
        let taper = separable(&tukey(w2, translation_taper), &tukey(h2, translation_taper));
        let mut phase = vec![Complex32::new(0.0, 0.0); spec_len];
        for kx in 0..w2 / 2 + 1 {
            for ky in 0..h2 {
                let a = -2.0 * PI * (kx as f64 / w2 as f64 + ky as f64 / h2 as f64);
                phase[kx * h2 + ky] = Complex32::new(a.cos() as f32, a.sin() as f32);
            }
        }
        Self {
            masked_taper: taper.clone(),
            taper,
            keep: vec![1.0; w2 * h2],
            weight: gaussian_weights(w2, h2, sigma_px / 2.0),
            phase_rot180: phase,
            key_spec: vec![Complex32::new(0.0, 0.0); spec_len],
            rotated_spec: vec![Complex32::new(0.0, 0.0); spec_len],
            warped: vec![0.0; w2 * h2],
            inside: vec![false; w2 * h2],
            warped_keep: vec![0.0; w2 * h2],
            keep_inside: vec![false; w2 * h2],
            window: vec![0.0; w2 * h2],
        }
    }

    /// No mask: the taper alone.
    pub(super) fn clear_mask(&mut self) {
        self.keep.fill(1.0);
        self.masked_taper.copy_from_slice(&self.taper);
    }

    /// `masked_taper = taper · keep`, once the caller has filled `keep`.
    pub(super) fn apply_mask(&mut self) {
        for ((o, &a), &k) in self
            .masked_taper
            .iter_mut()
            .zip(&self.taper)
            .zip(&self.keep)
        {
            *o = a * k;
        }
    }
}

impl Registrar {
    /// The key's half level (`levels[1].key`) under the half-resolution taper, transformed
    /// (part of preparing a key).
    pub(super) fn prepare_step4_key(&mut self) {
        window_into(
            &self.levels[1].key,
            None,
            &self.step4.masked_taper,
            &mut self.half_real,
        );
        self.half_fft
            .forward(&mut self.half_real, &mut self.step4.key_spec);
    }

    /// The spectrum of the current image warped by `p = b·q` about the centre, under the
    /// taper, and the caller's mask carried by the same warp when there is one, at the level
    /// returned (half: `half_spec`; full: `spec`). Leaves `cur` and `cur_half` intact.
    pub(super) fn step4_spectrum(&mut self, b: Complex64) -> Level {
        let level = Level::for_warp(b);
        if level == Level::Full {
            self.warp_current(Warp {
                b,
                c: Complex64::new(0.0, 0.0),
            });
            self.window_warped(WarpedWindow::Taper);
            self.fft.forward(&mut self.windowed, &mut self.spec);
            return level;
        }
        self.ensure_cur_half();
        let (w2, h2) = (self.w / 2, self.h / 2);
        let zero = Complex64::new(0.0, 0.0);
        let s = &mut self.step4;
        warp_bilinear(
            &self.cur_half,
            w2,
            h2,
            b,
            zero,
            &mut s.warped,
            &mut s.inside,
        );
        let window = if self.has_mask {
            warp_bilinear(
                &s.keep,
                w2,
                h2,
                b,
                zero,
                &mut s.warped_keep,
                &mut s.keep_inside,
            );
            for ((o, &a), &k) in s.window.iter_mut().zip(&s.taper).zip(&s.warped_keep) {
                *o = a * k;
            }
            &s.window
        } else {
            &s.taper
        };
        window_into(&s.warped, Some(&s.inside), window, &mut self.half_real);
        self.half_fft
            .forward(&mut self.half_real, &mut self.half_spec);
        level
    }

    /// The translation POC of [`Registrar::step4_spectrum`]'s spectrum at its `level` against
    /// the key's, or against the key rotated by 180° (`rotated`: the θ + π candidate); leaves
    /// the spectrum intact. The peak's shift is in full-resolution pixels.
    pub(super) fn step4_peak(&mut self, level: Level, rotated: bool) -> Peak {
        if level == Level::Full {
            return self.translation_peak(rotated);
        }
        let s = &self.step4;
        let second = if rotated {
            Second::Rotated180(&s.phase_rot180)
        } else {
            Second::Conj
        };
        cross_power(
            &s.key_spec,
            &self.half_spec,
            second,
            &s.weight,
            &mut self.half_spec2,
        );
        self.half_peak(Spectrum::Plain)
    }

    /// [`Registrar::step4_peak`] for both θ candidates, the plain one first: at half
    /// resolution their cross-power spectra in one pass ([`cross_power_both`]; issue 16: the
    /// θ + π candidate's spectrum −40 % of the second pass).
    pub(super) fn step4_peaks(&mut self, level: Level) -> (Peak, Peak) {
        if level == Level::Full {
            return (self.translation_peak(false), self.translation_peak(true));
        }
        let s = &mut self.step4;
        cross_power_both(
            &s.key_spec,
            &self.half_spec,
            &s.phase_rot180,
            &s.weight,
            (&mut self.half_spec2, &mut s.rotated_spec),
        );
        (
            self.half_peak(Spectrum::Plain),
            self.half_peak(Spectrum::Rotated),
        )
    }

    /// The peak of the half-resolution cross-power spectrum `which` (consumed by the inverse
    /// transform), its shift in full-resolution pixels.
    fn half_peak(&mut self, which: Spectrum) -> Peak {
        let (w2, h2) = (self.w / 2, self.h / 2);
        let spec = match which {
            Spectrum::Plain => &mut self.half_spec2,
            Spectrum::Rotated => &mut self.step4.rotated_spec,
        };
        self.half_fft.inverse(spec, &mut self.half_real);
        let p = find_peak(&self.half_real, w2, h2);
        // Half pixel X averages pixels 2X and 2X + 1: a shift of d px is d/2 half pixels.
        Peak {
            dx: 2.0 * p.dx,
            dy: 2.0 * p.dy,
            ..p
        }
    }
}

/// Which of Step 4's half-resolution cross-power spectra [`Registrar::half_peak`] reads.
#[derive(Clone, Copy)]
enum Spectrum {
    Plain,
    Rotated,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::yardstick::sinusoid_view;
    use crate::{Config, ImageView};

    #[test]
    fn step4_runs_at_half_resolution_up_to_a_magnification_of_sqrt2() {
        assert_eq!(
            Level::for_warp(Complex64::from_polar(1.0, 2.0)),
            Level::Half
        );
        assert_eq!(Level::for_warp(Complex64::new(1.3, 0.0)), Level::Half);
        assert_eq!(Level::for_warp(Complex64::new(1.0 / 1.4, 0.0)), Level::Half);
        assert_eq!(
            Level::for_warp(Complex64::new(1.0 / 1.45, 0.0)),
            Level::Full
        );
    }

    /// Both levels, both θ candidates: with the view's rotation and scale undone (or undone
    /// up to a half turn, which the rotated candidate takes), the peak lies at the shift and
    /// stands out against the other candidate's (a texture of 60 waves: peaks of 0.11-0.17
    /// against 0.05).
    #[test]
    fn step4_finds_the_shift_at_either_level_and_for_either_theta() {
        const N: usize = 256;
        let mut reg = Registrar::new(Config::new(N, N)).expect("plan");
        let key = sinusoid_view(N, (0.0, 0.0), 1.0, 0.0);
        reg.set_key(&ImageView::new(N, N, &key).expect("view"))
            .expect("key");
        let xi = (12.3, -7.8);
        for (inv_kappa, theta, level) in [
            (1.1, 0.4, Level::Half),
            (0.8, -2.9, Level::Half),
            (1.6, 0.3, Level::Full),
        ] {
            let cur = sinusoid_view(N, xi, inv_kappa, theta);
            reg.load(&ImageView::new(N, N, &cur).expect("view"))
                .expect("load");
            for half_turn in [false, true] {
                let t = if half_turn { theta + PI } else { theta };
                let b = Complex64::from_polar(1.0 / inv_kappa, t);
                assert_eq!(reg.step4_spectrum(b), level);
                let p = reg.step4_peak(level, half_turn);
                let other = reg.step4_peak(level, !half_turn);
                // Both candidates in one pass are the two passes, up to f32's rounding.
                let (plain, rotated) = reg.step4_peaks(level);
                let (q, q_other) = if half_turn {
                    (rotated, plain)
                } else {
                    (plain, rotated)
                };
                for (x, y) in [(q, p), (q_other, other)] {
                    assert!(
                        (x.dx - y.dx).hypot(x.dy - y.dy) < 1e-3
                            && (x.height - y.height).abs() < 1e-5,
                        "step4_peaks {x:?} against step4_peak {y:?}"
                    );
                }
                let e = (p.dx - xi.0).hypot(p.dy - xi.1);
                assert!(
                    e < 0.5 && p.height > 2.0 * other.height,
                    "1/κ {inv_kappa} θ {t:.2} at {level:?}: peak {p:?} (the other θ: {other:?})"
                );
            }
        }
    }
}

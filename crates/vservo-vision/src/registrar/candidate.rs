//! One rotation-scale candidate: Algorithm 1 Step 4 (both θ, the translation aliases) and the
//! Gauss-Newton refinement from it.

use std::f64::consts::PI;

use rustfft::num_complex::Complex64;
use vservo_geometry::Feature;

use super::{Lens, Registrar, Registration, Robustness, finite_or, preferred, wrap_pi};
use crate::homography::{LensTerm, from_warp, refine_homography, similarity_of};
use crate::poc::Peak;
use crate::refine::{Params, Quality, Robust, Warp, quality, refine};

/// A start of the refinement from Algorithm 1 Step 4: the translation peak, θ and 1/κ.
type Start = (Peak, f64, f64);

impl Registrar {
    /// Step 4 and the refinement from one log-polar peak; `self.cur` holds the current image.
    ///
    /// Below [`Config::candidate_confidence`](crate::Config::candidate_confidence) the other θ
    /// of Step 4 and the other side of the periodic translation surface (a shift beyond N/4 px
    /// may be its alias N − shift) are refined too, and the most confident result wins.
    pub(super) fn register_candidate(&mut self, lp_peak: Peak) -> Registration {
        let (first, second) = self.undo_rotation_scale(lp_peak);
        let mut best = self.refine_from(lp_peak, first);
        if best.confidence >= self.cfg.candidate_confidence || self.cfg.candidates <= 1 {
            return best;
        }
        let (w, h) = (self.w as f64, self.h as f64);
        let aliases = |s: Start| {
            let (p, t, k) = s;
            let ax = (p.dx.abs() > w / 4.0).then(|| p.dx - p.dx.signum() * w);
            let ay = (p.dy.abs() > h / 4.0).then(|| p.dy - p.dy.signum() * h);
            let with = |dx: f64, dy: f64| Some((Peak { dx, dy, ..p }, t, k));
            [
                ax.and_then(|x| with(x, p.dy)),
                ay.and_then(|y| with(p.dx, y)),
                ax.zip(ay).and_then(|(x, y)| with(x, y)),
            ]
        };
        let [a0, a1, a2] = aliases(first);
        let [b0, b1, b2] = aliases(second);
        for s in [a0, a1, a2, Some(second), b0, b1, b2].into_iter().flatten() {
            if self.tries_left == 0 {
                break;
            }
            self.tries_left -= 1;
            let r = self.refine_from(lp_peak, s);
            if preferred(&r, &best, self.cfg.candidate_confidence) {
                best = r;
                if best.confidence >= self.cfg.candidate_confidence {
                    break;
                }
            }
        }
        best
    }

    /// The refinement from one Step 4 start.
    pub(super) fn refine_from(
        &mut self,
        lp_peak: Peak,
        (peak, theta, inv_kappa0): Start,
    ) -> Registration {
        let (w, h) = (self.w, self.h);
        let coarse = Warp::from_feature(peak.dx, peak.dy, inv_kappa0, theta);

        // Beyond the paper: Gauss-Newton on the intensities from the POC estimate, coarse to
        // fine, then projective.
        let coarse_level = self.cfg.refine_coarse_iterations > 0 && self.cfg.refine_iterations > 0;
        if coarse_level {
            self.ensure_cur_half();
        }
        let robust = match self.cfg.robustness {
            Robustness::LeastSquares => Robust::None,
            Robustness::Huber => Robust::Huber,
            Robustness::Tukey => Robust::Tukey,
        };
        let params = |max_iter, stride, margin| Params {
            max_iter,
            tol_px: self.cfg.refine_tolerance_px,
            stride,
            robust,
            photometric: self.cfg.photometric,
            margin,
            occlusion: self.cfg.occlusion_blocks,
            thin_first_step: false,
        };
        let (mut start, mut gain, mut offset, mut iterations) = (coarse, 1.0, 0.0, 0);
        if coarse_level {
            // The coarse level compares intensities: its basin is wide where the high-pass one's
            // is not, and the fine level removes the bias that the lighting left.
            let r = refine(
                &self.levels[1],
                &self.cur_half,
                self.has_mask.then_some(&self.cur_usable_half[..]),
                coarse.scaled(2.0),
                1.0,
                0.0,
                Params {
                    // In the half level's pixels.
                    tol_px: 0.5
                        * self
                            .cfg
                            .refine_coarse_tolerance_px
                            .max(self.cfg.refine_tolerance_px),
                    ..params(
                        self.cfg.refine_coarse_iterations,
                        self.cfg.refine_stride,
                        (0, 0),
                    )
                },
                &mut self.scratch,
            );
            start = r.warp.scaled(0.5);
            (gain, offset, iterations) = (r.gain, r.offset, r.iterations);
        }
        // The intensity model of the coarse level is what the registration reports; the
        // high-passed images of the fine level have no offset (their local mean is 0).
        let sigma = self.cfg.refine_highpass_sigma_px;
        let high_passed = sigma > 0.0;
        let raw_photometric = (gain, offset);
        let coarse_photometric =
            (self.cfg.refine_coarse_iterations > 0 && high_passed).then_some(raw_photometric);
        if high_passed {
            offset = 0.0;
        }
        // Where the high-pass window was cut by the border, key and current disagree; the
        // current image's window is the key's times the scale.
        let fine_margin = (
            sigma.ceil() as usize,
            (sigma * start.b.norm()).ceil() as usize,
        );
        let fine_params = Params {
            thin_first_step: true,
            ..params(
                self.cfg.refine_iterations,
                self.cfg.refine_stride,
                fine_margin,
            )
        };
        if self.cfg.refine_iterations > 0 {
            self.prepare_cur_r(start.b.norm());
        }
        let static_found = self.cfg.static_suppression
            && self.cfg.refine_iterations > 0
            && self.suppress_static(start, raw_photometric.0, raw_photometric.1);
        let frame_mask = (self.has_mask || static_found).then_some(&self.frame_usable[..]);
        let mut fine = start;
        let mut homography = None;
        let mut lens_k = None;
        if self.cfg.refine_iterations == 0 {
            fine = coarse;
        } else if self.cfg.projective {
            let rh = refine_homography(
                &self.levels[0],
                &self.cur_r,
                frame_mask,
                from_warp(start),
                match self.lens {
                    Lens::Known(0.0) => LensTerm::None,
                    Lens::Known(k) => LensTerm::Fixed(k),
                    Lens::EstimateFrom(k) => LensTerm::Estimate(k),
                    Lens::PerRegistration if self.cfg.radial_distortion => LensTerm::Estimate(0.0),
                    Lens::PerRegistration => LensTerm::None,
                },
                gain,
                offset,
                fine_params,
                &mut self.scratch,
            );
            if let Some(sim) = similarity_of(&rh.h, rh.radial, w, h) {
                fine = sim;
                homography = Some(rh.h);
                lens_k = rh.radial.map(|r| r.k);
                (gain, offset) = (rh.gain, rh.offset);
                iterations += rh.iterations;
            }
        } else {
            let r = refine(
                &self.levels[0],
                &self.cur_r,
                frame_mask,
                start,
                gain,
                offset,
                fine_params,
                &mut self.scratch,
            );
            fine = r.warp;
            (gain, offset) = (r.gain, r.offset);
            iterations += r.iterations;
        }
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let radius = (cx * cx + cy * cy).sqrt();
        let moved = (fine.b - coarse.b).norm() * radius + (fine.c - coarse.c).norm();
        // A refinement that wanders off by more than the POC's own uncertainty has locked onto
        // something else; keep the POC answer.
        let (warp, homography, lens_k) = if moved < self.cfg.refine_max_move_px {
            (fine, homography, lens_k)
        } else {
            (coarse, None, None)
        };
        let q: Quality = quality(
            &self.levels[0],
            &self.cur,
            frame_mask,
            warp,
            4,
            &mut self.scratch,
        );
        if static_found {
            self.levels[0].usable.copy_from_slice(&self.cur_usable);
        }
        if let Some(p) = coarse_photometric {
            (gain, offset) = p;
        }
        let (xi_x, xi_y, inv_kappa, theta) = warp.to_feature();
        let feature = Feature::new(
            finite_or(xi_x, 0.0),
            finite_or(xi_y, 0.0),
            finite_or(inv_kappa, 1.0),
            wrap_pi(finite_or(theta, 0.0)),
        );
        Registration {
            feature,
            peak: peak.height,
            rotation_peak: lp_peak.height,
            confidence: q.block_zncc,
            refine_iterations: iterations,
            gain,
            offset,
            zncc: q.zncc,
            overlap: q.overlap,
            from_prior: false,
            homography,
            lens_k,
        }
    }

    /// Algorithm 1 Step 4 for one log-polar peak: undo scale and rotation,
    /// `g'(q) = g(κ·R(θ)·q)`, and try θ and θ+π. Returns the better translation peak with its θ
    /// and 1/κ, then the other; leaves `self.cur` intact.
    fn undo_rotation_scale(&mut self, lp_peak: Peak) -> (Start, Start) {
        let lc = self.cfg.log_polar_cols;
        // G_LP(ρ, φ) = F_LP(ρ − ln(1/κ), φ − θ): the POC peak sits at minus that shift (Eq. (5)).
        let theta0 = -lp_peak.dx * PI / lc as f64;
        let inv_kappa0 = (-lp_peak.dy * self.lp_map.dlog).exp();
        let b = Complex64::from_polar(1.0 / inv_kappa0, theta0);
        let level = self.step4_spectrum(b);
        let (p0, p1) = self.step4_peaks(level);
        let (a, b) = ((p0, theta0, inv_kappa0), (p1, theta0 + PI, inv_kappa0));
        if p1.height > p0.height {
            (b, a)
        } else {
            (a, b)
        }
    }
}

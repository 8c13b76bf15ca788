//! Translation-only POC (Eq. (4)).

use super::window::{shifted_hann_into, window_into, window_separable_into};
use super::{Registrar, Translation};
use crate::poc::{Peak, Second, cross_power, find_peak, find_peak_in_band};
use crate::{ImageView, VisionError};

/// Largest disagreement (px) of [`Registrar::translate`]'s two passes for which the second is
/// kept.
const FIRST_PASS_TOLERANCE_PX: f64 = 1.5;

/// Rows of the second pass's POC surface computed on each side of the first estimate's row:
/// its peak is searched within one row less (so that each row searched has both neighbours),
/// which covers [`FIRST_PASS_TOLERANCE_PX`] and the rounding of the first estimate.
const BAND_HALF_ROWS: usize = 3;

impl Registrar {
    /// Translation-only POC (Eq. (4)) of the current image against the key, assuming no rotation
    /// and no scale change: a first POC at half resolution, then one at full resolution with
    /// g's window moved by the first estimate (removes the window's pull toward zero shift),
    /// whose POC surface is computed only in the rows around the first estimate.
    /// As at full resolution, a mask ([`Registrar::set_mask`]) windows the key's side of both
    /// passes. When the passes disagree by more than 1.5 px the first is kept, and `peak` is
    /// then its half-resolution height. Allocates nothing.
    ///
    /// # Errors
    /// As [`Registrar::register`].
    pub fn translate(&mut self, current: &ImageView<'_>) -> Result<Translation, VisionError> {
        if !self.key_set {
            return Err(VisionError::NoKey);
        }
        self.load(current)?;
        // First pass at half resolution: only the window's position depends on it, and a
        // quarter of the pixels cost a fifth of the transforms (issue 16).
        let (w2, h2) = (self.w / 2, self.h / 2);
        self.ensure_cur_half();
        window_into(&self.cur_half, None, &self.half_hann, &mut self.half_real);
        self.half_fft
            .forward(&mut self.half_real, &mut self.half_spec);
        cross_power(
            &self.key_spec_half,
            &self.half_spec,
            Second::Conj,
            &self.half_weight,
            &mut self.half_spec2,
        );
        self.half_fft
            .inverse(&mut self.half_spec2, &mut self.half_real);
        let p = find_peak(&self.half_real, w2, h2);
        // Half pixel X averages pixels 2X and 2X + 1: a shift of d px is d/2 half pixels.
        let first = Peak {
            dx: 2.0 * p.dx,
            dy: 2.0 * p.dy,
            ..p
        };
        // A window fixed in both frames correlates with itself at zero shift and pulls the
        // peak toward 0 (0.1-0.2 px at 128 px). Second pass: window g with the key's window
        // moved along with the content, w(p + ξ), so both windowed images hold the same
        // patch and only the sub-pixel residual remains.
        shifted_hann_into(first.dx, &mut self.win_x);
        shifted_hann_into(first.dy, &mut self.win_y);
        window_separable_into(&self.cur, &self.win_x, &self.win_y, &mut self.real);
        self.fft.forward(&mut self.real, &mut self.spec);
        cross_power(
            &self.key_spec,
            &self.spec,
            Second::Conj,
            &self.weight,
            &mut self.spec2,
        );
        // Only the rows around the first estimate: the second peak is kept only within
        // FIRST_PASS_TOLERANCE_PX of it (issue 16: the other rows' transforms were ~20 % of a
        // translation).
        let y0 = (first.dy.round() as i64 - BAND_HALF_ROWS as i64).rem_euclid(self.h as i64);
        let y0 = y0 as usize;
        let band = &mut self.real[..(2 * BAND_HALF_ROWS + 1) * self.w];
        self.fft.inverse_rows(&mut self.spec2, y0, band);
        let second = find_peak_in_band(band, self.w, self.h, y0);
        // The second pass corrects the first's half-pixel resolution and the window's sub-pixel
        // bias; anything larger means it locked on something else.
        let p = if (second.dx - first.dx).hypot(second.dy - first.dy) < FIRST_PASS_TOLERANCE_PX {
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
}

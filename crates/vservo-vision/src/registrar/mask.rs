//! Pixels left out of the registration: the caller's fixed mask and the static-pattern
//! estimate.

use rustfft::num_complex::Complex64;

use super::{MASK_TAPER_PX, Registrar};
use crate::filter::box_blur;
use crate::refine::{self, Warp};
use crate::warp::bicubic;
use crate::{ImageView, VisionError};

impl Registrar {
    /// Sets (`Some`) or clears (`None`) the mask of pixels to ignore, in the image frame: a
    /// gripper or a cable fixed in the camera's view. Pixels whose mask value is not 0 are
    /// ignored by the POC windowing (tapered over [`MASK_TAPER_PX`] px so the mask's edge
    /// adds no spectrum of its own) and by the refinement, in the key and in the current
    /// image alike. A key already set is prepared again.
    ///
    /// # Errors
    /// [`VisionError::SizeMismatch`] when the mask is not the planned size;
    /// [`VisionError::MaskTooLarge`] when it leaves less than a quarter of the image.
    pub fn set_mask(&mut self, mask: Option<&ImageView<'_>>) -> Result<(), VisionError> {
        let (w, h) = (self.w, self.h);
        let Some(m) = mask else {
            self.has_mask = false;
            self.masked_hann.copy_from_slice(&self.hann);
            self.half_masked_hann.copy_from_slice(&self.half_hann);
            self.step4.clear_mask();
            self.masked_taper.copy_from_slice(&self.taper);
            self.keep.fill(1.0);
            self.cur_usable.fill(true);
            self.cur_usable_half.fill(true);
            self.frame_usable.fill(true);
            self.levels[0].usable.fill(true);
            self.levels[1].usable.fill(true);
            if self.key_set {
                self.prepare_key();
            }
            return Ok(());
        };
        if m.width() != w || m.height() != h {
            return Err(VisionError::SizeMismatch {
                expected_width: w,
                expected_height: h,
                width: m.width(),
                height: m.height(),
            });
        }
        let mut kept = 0usize;
        for y in 0..h {
            for (x, &v) in m.row(y).iter().enumerate() {
                let k = v == 0;
                kept += usize::from(k);
                self.cur_usable[y * w + x] = k;
            }
        }
        // A mask that ignores nothing is no mask (the same registration, bit for bit).
        if kept == w * h {
            return self.set_mask(None);
        }
        if kept * 4 < w * h {
            return Err(VisionError::MaskTooLarge {
                masked: w * h - kept,
                pixels: w * h,
            });
        }
        for (k, &u) in self.keep.iter_mut().zip(&self.cur_usable) {
            *k = if u { 1.0 } else { 0.0 };
        }
        // Two box blurs of radius r make a smooth bump of width 4r; 2·blur − 1 clamped is 0 on
        // and next to the mask and reaches 1 about MASK_TAPER_PX px away.
        let r = MASK_TAPER_PX / 2;
        for _ in 0..2 {
            box_blur(&mut self.keep, &mut self.keep_tmp, w, h, r);
        }
        for (k, &u) in self.keep.iter_mut().zip(&self.cur_usable) {
            *k = if u {
                (2.0 * *k - 1.0).clamp(0.0, 1.0)
            } else {
                0.0
            };
        }
        for ((o, &a), &k) in self.masked_hann.iter_mut().zip(&self.hann).zip(&self.keep) {
            *o = a * k;
        }
        // The same at half resolution, for the translation POC's first pass.
        refine::half(&self.keep, w, h, &mut self.keep_tmp);
        for ((o, &a), &k) in self
            .half_masked_hann
            .iter_mut()
            .zip(&self.half_hann)
            .zip(&self.keep_tmp)
        {
            *o = a * k;
        }
        let n2 = self.step4.keep.len();
        self.step4.keep.copy_from_slice(&self.keep_tmp[..n2]);
        self.step4.apply_mask();
        for ((o, &a), &k) in self
            .masked_taper
            .iter_mut()
            .zip(&self.taper)
            .zip(&self.keep)
        {
            *o = a * k;
        }
        refine::half_mask(&self.cur_usable, w, h, &mut self.cur_usable_half);
        // The current image's side of the mask at full resolution (the static-pattern estimate
        // adds to it per frame).
        self.frame_usable.copy_from_slice(&self.cur_usable);
        self.levels[0].usable.copy_from_slice(&self.cur_usable);
        self.levels[1].usable.copy_from_slice(&self.cur_usable_half);
        self.has_mask = true;
        if self.key_set {
            self.prepare_key();
        }
        Ok(())
    }

    /// Static-pattern estimate (a gripper, a cable fixed in the view that no mask names): the
    /// pixels that the identity explains much better than the estimated motion `warp`, in
    /// patches, are left out of the full-resolution refinement on both images, through
    /// `levels[0].usable` (restored by the caller) and `frame_usable`. Returns whether any was
    /// found; does nothing when `warp` moves no pixel by 3 px (static and moving content are
    /// then the same).
    pub(super) fn suppress_static(&mut self, warp: Warp, gain: f64, offset: f64) -> bool {
        let (w, h) = (self.w, self.h);
        // No patch of an earlier frame stays, whatever this one finds.
        self.frame_usable.copy_from_slice(&self.cur_usable);
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let corner = Complex64::new(cx, cy);
        let far = [corner, corner.conj(), -corner, -corner.conj()]
            .iter()
            .map(|&q| (warp.b * q + warp.c - q).norm())
            .fold(0.0, f64::max);
        if far < 3.0 {
            return false;
        }
        let (a, c) = (gain as f32, offset as f32);
        let key = &self.levels[0].key;
        // Residuals at the motion, for their robust scale.
        self.scratch.abs.clear();
        for y in 0..h {
            let p0 = warp.b * Complex64::new(-cx, y as f64 - cy) + warp.c;
            let (mut px, mut py) = (p0.re + cx, p0.im + cy);
            for x in 0..w {
                let i = y * w + x;
                let moving = bicubic(&self.cur, w, h, px, py).map(|v| (key[i] - (a * v + c)).abs());
                let still = (key[i] - (a * self.cur[i] + c)).abs();
                px += warp.b.re;
                py += warp.b.im;
                // keep_tmp: how much better the identity explains the pixel (1 = static).
                self.keep_tmp[i] = match moving {
                    Some(m) if still < 0.5 * m => {
                        if (y + x) % 4 == 0 {
                            self.scratch.abs.push(m);
                        }
                        m
                    }
                    Some(m) => {
                        if (y + x) % 4 == 0 {
                            self.scratch.abs.push(m);
                        }
                        -m
                    }
                    None => 0.0,
                };
            }
        }
        if self.scratch.abs.is_empty() {
            return false;
        }
        let mid = self.scratch.abs.len() / 2;
        let (_, &mut med, _) = self.scratch.abs.select_nth_unstable_by(mid, f32::total_cmp);
        let sigma = 1.4826 * med;
        for v in &mut self.keep_tmp {
            *v = if *v > 3.0 * sigma { 1.0 } else { 0.0 };
        }
        // Patches only: a pixel is static when most of its 7x7 neighbourhood is, and the
        // patch is widened by the blur's second pass.
        box_blur(&mut self.keep_tmp, &mut self.static_tmp, w, h, 3);
        for v in &mut self.keep_tmp {
            *v = if *v > 0.4 { 1.0 } else { 0.0 };
        }
        box_blur(&mut self.keep_tmp, &mut self.static_tmp, w, h, 2);
        let mut found = 0usize;
        for ((u, &user), &st) in self
            .frame_usable
            .iter_mut()
            .zip(&self.cur_usable)
            .zip(&self.keep_tmp)
        {
            let stat = st > 0.0;
            found += usize::from(stat && user);
            *u = user && !stat;
        }
        // Too much "static" means the estimate itself is off; leave everything in.
        if found == 0 || found * 2 > w * h {
            self.frame_usable.copy_from_slice(&self.cur_usable);
            return false;
        }
        self.levels[0].usable.copy_from_slice(&self.frame_usable);
        true
    }
}

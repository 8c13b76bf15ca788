//! Planned 2-D real FFT (realfft along rows, rustfft along columns).
//!
//! The spectrum is kept *transposed*: `spec[kx * h + ky]` with `kx` in `0..=w/2` (the
//! non-redundant half of a real signal's spectrum) and `ky` in `0..h` (FFT order). Every
//! spectral operation in this crate is element-wise, so the transpose back is never needed.

use std::sync::Arc;

use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};

/// A 2-D real-to-complex / complex-to-real FFT of a fixed `w x h` size with all scratch owned.
pub(crate) struct RealFft2 {
    w: usize,
    h: usize,
    wc: usize,
    r2c: Arc<dyn RealToComplex<f32>>,
    c2r: Arc<dyn ComplexToReal<f32>>,
    col_fwd: Arc<dyn Fft<f32>>,
    col_inv: Arc<dyn Fft<f32>>,
    rows: Vec<Complex32>,
    /// One row's half spectrum ([`RealFft2::forward_columns`]).
    row: Vec<Complex32>,
    scratch: Vec<Complex32>,
}

impl RealFft2 {
    /// Plans the transforms for a `w x h` real image.
    pub(crate) fn new(w: usize, h: usize) -> Self {
        let mut rp = RealFftPlanner::<f32>::new();
        let mut cp = FftPlanner::<f32>::new();
        let r2c = rp.plan_fft_forward(w);
        let c2r = rp.plan_fft_inverse(w);
        let col_fwd = cp.plan_fft_forward(h);
        let col_inv = cp.plan_fft_inverse(h);
        let wc = w / 2 + 1;
        let scratch_len = r2c
            .get_scratch_len()
            .max(c2r.get_scratch_len())
            .max(col_fwd.get_inplace_scratch_len())
            .max(col_inv.get_inplace_scratch_len());
        Self {
            w,
            h,
            wc,
            r2c,
            c2r,
            col_fwd,
            col_inv,
            rows: vec![Complex32::new(0.0, 0.0); wc * h],
            row: vec![Complex32::new(0.0, 0.0); wc],
            scratch: vec![Complex32::new(0.0, 0.0); scratch_len],
        }
    }

    /// Number of complex bins of the half spectrum (`(w/2 + 1) * h`).
    pub(crate) fn spec_len(&self) -> usize {
        self.wc * self.h
    }

    /// Forward transform; `input` (`w * h`, row-major) is used as scratch and left as garbage.
    pub(crate) fn forward(&mut self, input: &mut [f32], spec: &mut [Complex32]) {
        let (w, h, wc) = (self.w, self.h, self.wc);
        debug_assert_eq!(input.len(), w * h);
        debug_assert_eq!(spec.len(), wc * h);
        for (row_in, row_out) in input
            .chunks_exact_mut(w)
            .zip(self.rows.chunks_exact_mut(wc))
        {
            // Lengths are fixed at construction, so the only error (wrong length) cannot occur.
            let _ = self
                .r2c
                .process_with_scratch(row_in, row_out, &mut self.scratch);
        }
        // Cache-blocked: an element-by-element transpose was ~12 % of a registration (issue 16).
        transpose::transpose(&self.rows, spec, wc, h);
        self.col_fwd.process_with_scratch(spec, &mut self.scratch);
    }

    /// [`RealFft2::forward`] for the columns `kx < columns` of the spectrum only (at most
    /// `w/2 + 1`): what a caller needs of the low frequencies (the log-polar map's band reads
    /// only them). The other columns of `spec` are left as they were. The row transforms are
    /// the same; the transpose and the column transforms are `columns` of `w/2 + 1`.
    pub(crate) fn forward_columns(
        &mut self,
        input: &mut [f32],
        spec: &mut [Complex32],
        columns: usize,
    ) {
        let (w, h, wc) = (self.w, self.h, self.wc);
        let n = columns.min(wc);
        debug_assert_eq!(input.len(), w * h);
        debug_assert_eq!(spec.len(), wc * h);
        for (row_in, kept) in input.chunks_exact_mut(w).zip(self.rows.chunks_exact_mut(n)) {
            let _ = self
                .r2c
                .process_with_scratch(row_in, &mut self.row, &mut self.scratch);
            kept.copy_from_slice(&self.row[..n]);
        }
        let spec = &mut spec[..n * h];
        transpose::transpose(&self.rows[..n * h], spec, n, h);
        self.col_fwd.process_with_scratch(spec, &mut self.scratch);
    }

    /// Inverse transform (unnormalised: the output is `w * h` times the true inverse);
    /// `spec` is used as scratch and left as garbage.
    pub(crate) fn inverse(&mut self, spec: &mut [Complex32], out: &mut [f32]) {
        let (w, h, wc) = (self.w, self.h, self.wc);
        debug_assert_eq!(out.len(), w * h);
        debug_assert_eq!(spec.len(), wc * h);
        self.col_inv.process_with_scratch(spec, &mut self.scratch);
        transpose::transpose(spec, &mut self.rows, h, wc);
        for row in self.rows.chunks_exact_mut(wc) {
            // A Hermitian spectrum has real DC and Nyquist bins; clear rounding noise so that
            // realfft accepts the row.
            row[0].im = 0.0;
            if w.is_multiple_of(2) {
                row[wc - 1].im = 0.0;
            }
        }
        for (row_in, row_out) in self.rows.chunks_exact_mut(wc).zip(out.chunks_exact_mut(w)) {
            let _ = self
                .c2r
                .process_with_scratch(row_in, row_out, &mut self.scratch);
        }
    }

    /// The rows `y0, y0 + 1, …` (modulo `h`) of the inverse transform, as many as `out` holds
    /// (`out.len()` a multiple of `w`, at most `h` rows), unnormalised as [`RealFft2::inverse`]:
    /// the column transforms in full, then the row transforms of the asked rows only. `spec` is
    /// used as scratch and left as garbage.
    pub(crate) fn inverse_rows(&mut self, spec: &mut [Complex32], y0: usize, out: &mut [f32]) {
        let (w, h, wc) = (self.w, self.h, self.wc);
        debug_assert_eq!(spec.len(), wc * h);
        debug_assert!(out.len().is_multiple_of(w) && out.len() / w <= h);
        self.col_inv.process_with_scratch(spec, &mut self.scratch);
        let row = &mut self.rows[..wc];
        for (k, row_out) in out.chunks_exact_mut(w).enumerate() {
            let y = (y0 + k) % h;
            for (kx, v) in row.iter_mut().enumerate() {
                *v = spec[kx * h + y];
            }
            row[0].im = 0.0;
            if w.is_multiple_of(2) {
                row[wc - 1].im = 0.0;
            }
            let _ = self
                .c2r
                .process_with_scratch(row, row_out, &mut self.scratch);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Naive 2-D DFT, the oracle.
    fn dft(img: &[f32], w: usize, h: usize, kx: usize, ky: usize) -> (f64, f64) {
        let (mut re, mut im) = (0.0, 0.0);
        for y in 0..h {
            for x in 0..w {
                let a = -2.0
                    * std::f64::consts::PI
                    * ((kx * x) as f64 / w as f64 + (ky * y) as f64 / h as f64);
                re += f64::from(img[y * w + x]) * a.cos();
                im += f64::from(img[y * w + x]) * a.sin();
            }
        }
        (re, im)
    }

    /// [`RealFft2::forward_columns`] is [`RealFft2::forward`] on its columns and leaves the
    /// others as they were.
    #[test]
    fn forward_columns_is_forward_on_those_columns() {
        for &(w, h, n) in &[(16usize, 12usize, 5usize), (15, 8, 8), (32, 32, 17)] {
            let img: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 251) as f32).collect();
            let mut fft = RealFft2::new(w, h);
            let mut full = vec![Complex32::new(0.0, 0.0); fft.spec_len()];
            fft.forward(&mut img.clone(), &mut full);
            let marker = Complex32::new(-7.0, 3.0);
            let mut part = vec![marker; fft.spec_len()];
            fft.forward_columns(&mut img.clone(), &mut part, n);
            for (k, (p, f)) in part.iter().zip(&full).enumerate() {
                if k / h < n {
                    assert!(
                        (p - f).norm() <= 1e-3 * f.norm().max(1.0),
                        "{w}x{h} bin {k}"
                    );
                } else {
                    assert_eq!(*p, marker, "{w}x{h} bin {k} beyond the columns");
                }
            }
        }
    }

    #[test]
    fn forward_matches_naive_dft_and_inverse_round_trips_and_inverse_rows_are_its_rows() {
        for &(w, h) in &[(8usize, 6usize), (7, 9), (32, 33)] {
            let img: Vec<f32> = (0..w * h)
                .map(|i| ((i * 7919) % 251) as f32 / 17.0)
                .collect();
            let mut fft = RealFft2::new(w, h);
            let mut spec = vec![Complex32::new(0.0, 0.0); fft.spec_len()];
            let mut input = img.clone();
            fft.forward(&mut input, &mut spec);
            for kx in 0..=w / 2 {
                for ky in 0..h {
                    let (re, im) = dft(&img, w, h, kx, ky);
                    let v = spec[kx * h + ky];
                    assert!(
                        (f64::from(v.re) - re).abs() < 1e-2,
                        "{w}x{h} re at {kx},{ky}"
                    );
                    assert!(
                        (f64::from(v.im) - im).abs() < 1e-2,
                        "{w}x{h} im at {kx},{ky}"
                    );
                }
            }
            let mut out = vec![0.0; w * h];
            let mut spec2 = spec.clone();
            fft.inverse(&mut spec, &mut out);
            for (a, b) in out.iter().zip(&img) {
                assert!((a / (w * h) as f32 - b).abs() < 1e-3);
            }
            // Three rows from the last one on, wrapping: the same rows as the whole inverse.
            let mut band = vec![0.0; 3 * w];
            fft.inverse_rows(&mut spec2, h - 1, &mut band);
            for (k, row) in band.chunks_exact(w).enumerate() {
                let y = (h - 1 + k) % h;
                assert_eq!(row, &out[y * w..(y + 1) * w], "{w}x{h} row {y}");
            }
        }
    }
}

//! Planned 2-D real FFT (rows as packed complex transforms, rustfft along columns).
//!
//! The spectrum is kept *transposed*: `spec[kx * h + ky]` with `kx` in `0..=w/2` (the
//! non-redundant half of a real signal's spectrum) and `ky` in `0..h` (FFT order). Every
//! spectral operation in this crate is element-wise, so the transpose back is never needed.
//!
//! A row of even width `w = 2m` is transformed as the complex row `z[j] = x[2j] + i·x[2j+1]`
//! of `m` points, every row in one rustfft call, and split into its half spectrum here:
//! `X[k] = E[k] + W^k·O[k]` with `E[k] = (Z[k] + conj Z[m−k]) / 2`, `O[k] = (Z[k] − conj
//! Z[m−k]) / 2i`, `W = e^(−2πi/w)` (and joined back the same way before the inverse). That
//! is what realfft does row by row; here the split is one vectorised loop per row and the
//! rows' transforms one batch (issue 16). An odd width goes through realfft row by row.

use std::f64::consts::PI;
use std::sync::Arc;

use num_complex::Complex32;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::{Fft, FftPlanner};

/// How the rows are transformed.
enum Rows {
    /// Even width `2m`: `m`-point complex transforms of the packed rows.
    Packed {
        fwd: Arc<dyn Fft<f32>>,
        inv: Arc<dyn Fft<f32>>,
        /// `W^k / 2`, `k` in `0..m`: the forward split's twiddles.
        half_w: Vec<Complex32>,
        /// `W^−k`, `k` in `0..m`: the inverse join's twiddles.
        w_inv: Vec<Complex32>,
    },
    /// Odd width: realfft's transforms, one row at a time.
    Real {
        r2c: Arc<dyn RealToComplex<f32>>,
        c2r: Arc<dyn ComplexToReal<f32>>,
        /// One row's half spectrum ([`RealFft2::forward_columns`]).
        row: Vec<Complex32>,
    },
}

/// A 2-D real-to-complex / complex-to-real FFT of a fixed `w x h` size with all scratch owned.
pub(crate) struct RealFft2 {
    w: usize,
    h: usize,
    wc: usize,
    rows_fft: Rows,
    col_fwd: Arc<dyn Fft<f32>>,
    col_inv: Arc<dyn Fft<f32>>,
    rows: Vec<Complex32>,
    scratch: Vec<Complex32>,
}

impl RealFft2 {
    /// Plans the transforms for a `w x h` real image.
    pub(crate) fn new(w: usize, h: usize) -> Self {
        let mut cp = FftPlanner::<f32>::new();
        let col_fwd = cp.plan_fft_forward(h);
        let col_inv = cp.plan_fft_inverse(h);
        let wc = w / 2 + 1;
        let mut scratch_len = col_fwd
            .get_inplace_scratch_len()
            .max(col_inv.get_inplace_scratch_len());
        let rows_fft = if w.is_multiple_of(2) {
            let m = w / 2;
            let fwd = cp.plan_fft_forward(m);
            let inv = cp.plan_fft_inverse(m);
            scratch_len = scratch_len
                .max(fwd.get_inplace_scratch_len())
                .max(inv.get_inplace_scratch_len());
            let twiddle = |k: usize| {
                let a = -2.0 * PI * k as f64 / w as f64;
                (a.cos(), a.sin())
            };
            Rows::Packed {
                fwd,
                inv,
                half_w: (0..m)
                    .map(|k| {
                        let (c, s) = twiddle(k);
                        Complex32::new((0.5 * c) as f32, (0.5 * s) as f32)
                    })
                    .collect(),
                w_inv: (0..m)
                    .map(|k| {
                        let (c, s) = twiddle(k);
                        Complex32::new(c as f32, -s as f32)
                    })
                    .collect(),
            }
        } else {
            let mut rp = RealFftPlanner::<f32>::new();
            let r2c = rp.plan_fft_forward(w);
            let c2r = rp.plan_fft_inverse(w);
            scratch_len = scratch_len
                .max(r2c.get_scratch_len())
                .max(c2r.get_scratch_len());
            Rows::Real {
                r2c,
                c2r,
                row: vec![Complex32::new(0.0, 0.0); wc],
            }
        };
        Self {
            w,
            h,
            wc,
            rows_fft,
            col_fwd,
            col_inv,
            rows: vec![Complex32::new(0.0, 0.0); wc * h],
            scratch: vec![Complex32::new(0.0, 0.0); scratch_len],
        }
    }

    /// Number of complex bins of the half spectrum (`(w/2 + 1) * h`).
    pub(crate) fn spec_len(&self) -> usize {
        self.wc * self.h
    }

    /// Forward transform; `input` (`w * h`, row-major) is used as scratch and left as garbage.
    pub(crate) fn forward(&mut self, input: &mut [f32], spec: &mut [Complex32]) {
        self.forward_columns(input, spec, self.wc);
    }

    /// [`RealFft2::forward`] for the columns `kx < columns` of the spectrum only (at most
    /// `w/2 + 1`): what a caller needs of the low frequencies (the log-polar map's band reads
    /// only them). The other columns of `spec` are left as they were. The row transforms are
    /// the same; the split, the transpose and the column transforms are `columns` of `w/2 + 1`.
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
        match &mut self.rows_fft {
            Rows::Packed { fwd, half_w, .. } => {
                let packed: &mut [Complex32] = bytemuck::cast_slice_mut(input);
                fwd.process_with_scratch(packed, &mut self.scratch);
                for (z, kept) in packed
                    .chunks_exact(w / 2)
                    .zip(self.rows.chunks_exact_mut(n))
                {
                    split_row(z, half_w, kept);
                }
            }
            Rows::Real { r2c, row, .. } => {
                for (row_in, kept) in input.chunks_exact_mut(w).zip(self.rows.chunks_exact_mut(n)) {
                    // Lengths are fixed at construction, so the only error (wrong length)
                    // cannot occur.
                    let _ = r2c.process_with_scratch(row_in, row, &mut self.scratch);
                    kept.copy_from_slice(&row[..n]);
                }
            }
        }
        let spec = &mut spec[..n * h];
        // Cache-blocked: an element-by-element transpose was ~12 % of a registration (issue 16).
        transpose::transpose(&self.rows[..n * h], spec, n, h);
        self.col_fwd.process_with_scratch(spec, &mut self.scratch);
    }

    /// Inverse transform (unnormalised: the output is `w * h` times the true inverse);
    /// `spec` is used as scratch and left as garbage. The imaginary parts of the DC and
    /// Nyquist columns, which a Hermitian spectrum does not have, are ignored.
    pub(crate) fn inverse(&mut self, spec: &mut [Complex32], out: &mut [f32]) {
        let (w, h, wc) = (self.w, self.h, self.wc);
        debug_assert_eq!(out.len(), w * h);
        debug_assert_eq!(spec.len(), wc * h);
        self.col_inv.process_with_scratch(spec, &mut self.scratch);
        transpose::transpose(spec, &mut self.rows, h, wc);
        self.rows_inverse(out);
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
        for (k, row) in self
            .rows
            .chunks_exact_mut(wc)
            .take(out.len() / w)
            .enumerate()
        {
            let y = (y0 + k) % h;
            for (kx, v) in row.iter_mut().enumerate() {
                *v = spec[kx * h + y];
            }
        }
        self.rows_inverse(out);
    }

    /// The row transforms of the inverse: `self.rows`' first `out.len() / w` half spectra
    /// into `out`.
    fn rows_inverse(&mut self, out: &mut [f32]) {
        let (w, wc) = (self.w, self.wc);
        match &self.rows_fft {
            Rows::Packed { inv, w_inv, .. } => {
                let packed: &mut [Complex32] = bytemuck::cast_slice_mut(out);
                for (x, z) in self
                    .rows
                    .chunks_exact(wc)
                    .zip(packed.chunks_exact_mut(w / 2))
                {
                    join_row(x, w_inv, z);
                }
                inv.process_with_scratch(packed, &mut self.scratch);
            }
            Rows::Real { c2r, .. } => {
                for (row_in, row_out) in self.rows.chunks_exact_mut(wc).zip(out.chunks_exact_mut(w))
                {
                    // A Hermitian spectrum has a real DC bin; clear rounding noise so that
                    // realfft accepts the row (an odd width has no Nyquist bin).
                    row_in[0].im = 0.0;
                    let _ = c2r.process_with_scratch(row_in, row_out, &mut self.scratch);
                }
            }
        }
    }
}

/// The half spectrum's bins `X[k]`, `k < out.len()` (at most `m + 1`), of a real row of `2m`
/// points from `z`, the `m`-point transform of the row packed as `x[2j] + i·x[2j+1]`;
/// `half_w[k] = W^k / 2`.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn split_row(z: &[Complex32], half_w: &[Complex32], out: &mut [Complex32]) {
    let m = z.len();
    let z0 = z[0];
    out[0] = Complex32::new(z0.re + z0.im, 0.0);
    if out.len() > m {
        out[m] = Complex32::new(z0.re - z0.im, 0.0);
    }
    let n = out.len().min(m);
    if n < 2 {
        return;
    }
    // a = Z[k], b = Z[m − k]: 2E = a + conj b, 2iO = a − conj b.
    let mirrored = z[m + 1 - n..].iter().rev();
    for (((o, a), b), t) in out[1..n]
        .iter_mut()
        .zip(&z[1..n])
        .zip(mirrored)
        .zip(&half_w[1..n])
    {
        let (sr, si) = (a.re + b.re, a.im - b.im);
        let (dr, di) = (a.re - b.re, a.im + b.im);
        *o = Complex32::new(
            0.5 * sr + t.re * di + t.im * dr,
            0.5 * si + t.im * di - t.re * dr,
        );
    }
}

/// The inverse of [`split_row`] times 2: `z[k] = (X[k] + conj X[m−k]) + i·W^−k·(X[k] − conj
/// X[m−k])`, `k < m = z.len()`, from the half spectrum `x` (`m + 1` bins; the imaginary parts
/// of `X[0]` and `X[m]` are not read); `w_inv[k] = W^−k`. The packed row's `m`-point inverse
/// transform is then `w` times the real row.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn join_row(x: &[Complex32], w_inv: &[Complex32], z: &mut [Complex32]) {
    let m = z.len();
    let (x0, xm) = (x[0].re, x[m].re);
    z[0] = Complex32::new(x0 + xm, x0 - xm);
    for (((o, a), b), v) in z[1..]
        .iter_mut()
        .zip(&x[1..m])
        .zip(x[1..m].iter().rev())
        .zip(&w_inv[1..])
    {
        let (sr, si) = (a.re + b.re, a.im - b.im);
        let (dr, di) = (a.re - b.re, a.im + b.im);
        // i·v·d = (−(v.re·di + v.im·dr), v.re·dr − v.im·di).
        *o = Complex32::new(sr - (v.re * di + v.im * dr), si + (v.re * dr - v.im * di));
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

    /// The packed rows' split and join are realfft's transforms of the same rows, at every even
    /// width (the smallest included), to the rounding of f32.
    #[test]
    fn the_packed_rows_are_realfft_rows() {
        for w in [2usize, 4, 6, 10, 64, 256] {
            let h = 3;
            let img: Vec<f32> = (0..w * h)
                .map(|i| ((i * 7919) % 251) as f32 - 125.0)
                .collect();
            let mut fft = RealFft2::new(w, h);
            assert!(matches!(fft.rows_fft, Rows::Packed { .. }), "width {w}");
            let (wc, m) = (w / 2 + 1, w / 2);
            let mut rows = vec![Complex32::new(0.0, 0.0); wc];
            let mut packed = vec![Complex32::new(0.0, 0.0); m];
            let mut rp = RealFftPlanner::<f32>::new();
            let (r2c, c2r) = (rp.plan_fft_forward(w), rp.plan_fft_inverse(w));
            let Rows::Packed {
                fwd,
                inv,
                half_w,
                w_inv,
            } = &fft.rows_fft
            else {
                unreachable!()
            };
            for row in img.chunks_exact(w) {
                let mut want = r2c.make_output_vec();
                r2c.process(&mut row.to_vec(), &mut want).unwrap();
                let scale = want.iter().map(|v| v.norm()).fold(1.0, f32::max);
                packed.copy_from_slice(bytemuck::cast_slice(row));
                fwd.process(&mut packed);
                split_row(&packed, half_w, &mut rows);
                for (k, (a, b)) in rows.iter().zip(&want).enumerate() {
                    assert!(
                        (a - b).norm() <= 1e-6 * scale,
                        "width {w} bin {k}: {a} against {b}"
                    );
                }
                // A DC and a Nyquist bin with imaginary parts: not read.
                let mut spectrum = want.clone();
                rows[0].im = 3.0;
                rows[wc - 1].im = -2.0;
                join_row(&rows, w_inv, &mut packed);
                inv.process(&mut packed);
                let mut back = vec![0.0; w];
                c2r.process(&mut spectrum, &mut back).unwrap();
                let got: &[f32] = bytemuck::cast_slice(&packed);
                for (x, (a, b)) in got.iter().zip(&back).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-6 * scale,
                        "width {w} pixel {x}: {a} against {b}"
                    );
                }
            }
            // The whole transform packs its rows the same way.
            let mut spec = vec![Complex32::new(0.0, 0.0); fft.spec_len()];
            fft.forward(&mut img.clone(), &mut spec);
            let mut out = vec![0.0; w * h];
            fft.inverse(&mut spec, &mut out);
            for (a, b) in out.iter().zip(&img) {
                assert!((a / (w * h) as f32 - b).abs() < 1e-3, "width {w}");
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

//! Bare 2-D FFTs: the yardstick against which the registration stages are timed (issue 3 states
//! its speed targets in multiples of [`ComplexFft2`]; issue 16 asks that it be the fastest plain
//! use of rustfft, so that the ratios mean something).
//!
//! - [`ComplexFft2`]: a complex f32 2-D FFT with natural-order output, the yardstick.
//! - [`RealInputFft2`]: the real-input 2-D transform registration itself runs (each row as a
//!   packed complex row of half its length in one rustfft batch and split into its half
//!   spectrum, rustfft along columns, spectrum left transposed), as a second line.

use std::sync::Arc;

use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};

use crate::fft2::RealFft2;

/// The deterministic pattern the yardsticks start from.
fn pattern(i: usize) -> f32 {
    ((i * 7919) % 251) as f32
}

/// An in-place `width x height` complex f32 2-D FFT with natural-order output: row FFTs,
/// cache-blocked transpose, row FFTs (the columns), cache-blocked transpose back. Planned once,
/// scratch reused; [`ComplexFft2::process`] allocates nothing.
pub struct ComplexFft2 {
    w: usize,
    h: usize,
    row: Arc<dyn Fft<f32>>,
    col: Arc<dyn Fft<f32>>,
    buf: Vec<Complex32>,
    tmp: Vec<Complex32>,
    scratch: Vec<Complex32>,
}

impl std::fmt::Debug for ComplexFft2 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ComplexFft2")
            .field("width", &self.w)
            .field("height", &self.h)
            .finish_non_exhaustive()
    }
}

impl ComplexFft2 {
    /// Plans the transform and fills the buffer with a deterministic pattern.
    pub fn new(width: usize, height: usize) -> Self {
        let mut p = FftPlanner::<f32>::new();
        let row = p.plan_fft_forward(width.max(1));
        let col = p.plan_fft_forward(height.max(1));
        let scratch = row
            .get_inplace_scratch_len()
            .max(col.get_inplace_scratch_len());
        let n = width * height;
        Self {
            w: width,
            h: height,
            row,
            col,
            buf: (0..n).map(|i| Complex32::new(pattern(i), 0.0)).collect(),
            tmp: vec![Complex32::new(0.0, 0.0); n],
            scratch: vec![Complex32::new(0.0, 0.0); scratch],
        }
    }

    /// Transforms the internal buffer in place (its contents are whatever the last call left,
    /// which is all a timing needs) and returns its first bin.
    pub fn process(&mut self) -> Complex32 {
        let (w, h) = (self.w, self.h);
        if w * h == 0 {
            return Complex32::new(0.0, 0.0);
        }
        self.transform();
        // Keep magnitudes bounded across repeated calls.
        let s = 1.0 / (w * h) as f32;
        self.buf[0] *= s;
        self.buf[0]
    }

    /// The 2-D FFT of `input` (`width * height`, row-major) into `output` (same layout, natural
    /// order: `output[ky * width + kx]`), through the internal buffers. For tests; allocates
    /// nothing.
    ///
    /// # Panics
    /// When a slice is not `width * height` long.
    pub fn forward(&mut self, input: &[Complex32], output: &mut [Complex32]) {
        self.buf.copy_from_slice(input);
        if !self.buf.is_empty() {
            self.transform();
        }
        output.copy_from_slice(&self.buf);
    }

    fn transform(&mut self) {
        let (w, h) = (self.w, self.h);
        self.row
            .process_with_scratch(&mut self.buf, &mut self.scratch);
        transpose::transpose(&self.buf, &mut self.tmp, w, h);
        self.col
            .process_with_scratch(&mut self.tmp, &mut self.scratch);
        transpose::transpose(&self.tmp, &mut self.buf, h, w);
    }
}

/// The real-input `width x height` 2-D FFT that registration runs: the rows as packed complex
/// transforms (realfft for an odd width), a cache-blocked transpose, rustfft along columns;
/// the half spectrum stays transposed
/// (`(width/2 + 1) * height` bins). Planned once; [`RealInputFft2::process`] allocates nothing.
pub struct RealInputFft2 {
    fft: RealFft2,
    image: Vec<f32>,
    input: Vec<f32>,
    spec: Vec<Complex32>,
}

impl std::fmt::Debug for RealInputFft2 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RealInputFft2")
            .field("pixels", &self.image.len())
            .finish_non_exhaustive()
    }
}

impl RealInputFft2 {
    /// Plans the transform for a `width x height` image (each at least 1) filled with a
    /// deterministic pattern.
    pub fn new(width: usize, height: usize) -> Self {
        let (w, h) = (width.max(1), height.max(1));
        let fft = RealFft2::new(w, h);
        let spec = vec![Complex32::new(0.0, 0.0); fft.spec_len()];
        let image: Vec<f32> = (0..w * h).map(pattern).collect();
        Self {
            fft,
            input: image.clone(),
            image,
            spec,
        }
    }

    /// Transforms the image (the transform consumes its input, so each call first copies the
    /// image, as registration copies its windowed image) and returns the DC bin.
    pub fn process(&mut self) -> Complex32 {
        self.input.copy_from_slice(&self.image);
        self.fft.forward(&mut self.input, &mut self.spec);
        self.spec[0]
    }
}

/// A synthetic `n x n` view of a smooth texture (60 sinusoids) for timing, sampled with
/// DESIGN §1: `img(p) = tex(ξ + (1/κ)·R(−θ)·p)`. Used by `vservo bench` and the criterion bench.
pub fn sinusoid_view(n: usize, xi: (f64, f64), inv_kappa: f64, theta: f64) -> Vec<u8> {
    let waves: Vec<(f64, f64, f64, f64)> = (0..60)
        .map(|i| {
            let i = f64::from(i);
            let f = 0.01 + 0.29 * (i * 0.618_034).fract();
            let a = i * 2.399_963;
            (f * a.cos(), f * a.sin(), i * 1.7, 6.0 * (0.01 / f).sqrt())
        })
        .collect();
    let (c, s) = (theta.cos(), theta.sin());
    let half = (n as f64 - 1.0) / 2.0;
    let mut out = vec![0u8; n * n];
    for r in 0..n {
        for col in 0..n {
            let (u, v) = (col as f64 - half, r as f64 - half);
            let x = xi.0 + inv_kappa * (c * u + s * v);
            let y = xi.1 + inv_kappa * (-s * u + c * v);
            let val: f64 = waves
                .iter()
                .map(|&(fx, fy, ph, a)| a * (std::f64::consts::TAU * (fx * x + fy * y) + ph).sin())
                .sum();
            out[r * n + col] = (128.0 + val).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Naive complex 2-D DFT, the oracle: `out[ky * w + kx]`.
    fn dft(x: &[Complex32], w: usize, h: usize) -> Vec<(f64, f64)> {
        let mut out = vec![(0.0, 0.0); w * h];
        for ky in 0..h {
            for kx in 0..w {
                let (mut re, mut im) = (0.0, 0.0);
                for y in 0..h {
                    for c in 0..w {
                        let a = -std::f64::consts::TAU
                            * ((kx * c) as f64 / w as f64 + (ky * y) as f64 / h as f64);
                        let v = x[y * w + c];
                        let (vr, vi) = (f64::from(v.re), f64::from(v.im));
                        re += vr * a.cos() - vi * a.sin();
                        im += vr * a.sin() + vi * a.cos();
                    }
                }
                out[ky * w + kx] = (re, im);
            }
        }
        out
    }

    #[test]
    fn complex_yardstick_is_the_2d_dft_in_natural_order() {
        for &(w, h) in &[(8usize, 6usize), (7, 9), (16, 16), (32, 20)] {
            let x: Vec<Complex32> = (0..w * h)
                .map(|i| Complex32::new(pattern(i) / 17.0, pattern(i + 3) / 31.0))
                .collect();
            let mut fft = ComplexFft2::new(w, h);
            let mut out = vec![Complex32::new(0.0, 0.0); w * h];
            // Twice: the second call starts from the first call's dirty buffers.
            for _ in 0..2 {
                fft.forward(&x, &mut out);
                for (i, (&v, &(re, im))) in out.iter().zip(&dft(&x, w, h)).enumerate() {
                    let tol = 1e-4 * (w * h) as f64 * 15.0;
                    assert!(
                        (f64::from(v.re) - re).abs() < tol && (f64::from(v.im) - im).abs() < tol,
                        "{w}x{h} bin {i}: {v} vs ({re}, {im})"
                    );
                }
            }
        }
    }

    #[test]
    fn yardsticks_report_the_dc_bin_of_their_pattern() {
        let (w, h) = (24, 10);
        let sum: f32 = (0..w * h).map(pattern).sum();
        let dc = RealInputFft2::new(w, h).process();
        assert!(
            (dc.re - sum).abs() < 1e-3 * sum && dc.im.abs() < 1e-2,
            "{dc}"
        );
        // The complex yardstick scales its DC bin by 1/(w h) to stay bounded: the mean.
        let dc = ComplexFft2::new(w, h).process();
        assert!((dc.re - sum / (w * h) as f32).abs() < 1e-3, "{dc}");
    }
}

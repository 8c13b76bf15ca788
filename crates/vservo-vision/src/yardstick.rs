//! A bare complex f32 2-D FFT with rustfft: the yardstick against which the registration
//! stages are timed (issue 3 states its speed targets in multiples of this transform).

use std::sync::Arc;

use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};

/// An in-place `width x height` complex f32 2-D FFT with natural-order output: rows, transpose,
/// rows, transpose back. Planned once; [`ComplexFft2::process`] allocates nothing.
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
            buf: (0..n)
                .map(|i| Complex32::new(((i * 7919) % 251) as f32, 0.0))
                .collect(),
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
        self.row
            .process_with_scratch(&mut self.buf, &mut self.scratch);
        for y in 0..h {
            for x in 0..w {
                self.tmp[x * h + y] = self.buf[y * w + x];
            }
        }
        self.col
            .process_with_scratch(&mut self.tmp, &mut self.scratch);
        for x in 0..w {
            for y in 0..h {
                self.buf[y * w + x] = self.tmp[x * h + y];
            }
        }
        // Keep magnitudes bounded across repeated calls.
        let s = 1.0 / (w * h) as f32;
        self.buf[0] *= s;
        self.buf[0]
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

//! The log-polar map of Algorithm 1 Step 2, planned once for one image size.

use std::f64::consts::PI;

use rustfft::num_complex::Complex32;

use super::window::hann;

/// One bilinear tap of the log-polar map into the transposed half spectrum.
#[derive(Debug, Clone, Copy)]
struct Tap {
    idx: [u32; 4],
    wt: [f32; 4],
}

/// Resamples a half spectrum (the transposed layout of `RealFft2`, bin `kx * h + ky`) onto
/// `rows` log-spaced radii by `cols` angles over [0, π).
#[derive(Debug, Clone)]
pub(super) struct LogPolarMap {
    taps: Vec<Tap>,
    /// The spectrum bins some tap reads.
    bins: Vec<u32>,
    /// The columns `kx < columns` of the half spectrum hold them.
    columns: usize,
    /// Hann window over the rows (radii).
    rad_window: Vec<f32>,
    cols: usize,
    /// log-radius step per row (natural log units).
    pub(super) dlog: f64,
}

impl LogPolarMap {
    /// The map of a `w x h` image's spectrum from radius `r_min` to `r_max` (in bins of an
    /// N-point spectrum, N = min(w, h)).
    pub(super) fn new(w: usize, h: usize, r_min: f64, r_max: f64, lr: usize, lc: usize) -> Self {
        let n = w.min(h) as f64;
        let spec_len = (w / 2 + 1) * h;
        // Log-polar map (Algorithm 1 Step 2): row i at radius r_min·(r_max/r_min)^{i/(rows−1)}
        // in bins of an N-point spectrum, column j at angle πj/cols, bilinear in the half
        // spectrum using |F(−k)| = |F(k)|.
        let dlog = (r_max / r_min).ln() / (lr - 1) as f64;
        let mut taps = Vec::with_capacity(lr * lc);
        let mut used = vec![false; spec_len];
        let to_index = |ix: i64, iy: i64| -> u32 {
            let (ix, iy) = if ix < 0 { (-ix, -iy) } else { (ix, iy) };
            let iy = iy.rem_euclid(h as i64);
            (ix as usize * h + iy as usize) as u32
        };
        for i in 0..lr {
            let r = r_min * (dlog * i as f64).exp();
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
        let bins: Vec<u32> = (0..spec_len as u32).filter(|&k| used[k as usize]).collect();
        let columns = bins.last().map_or(0, |&k| k as usize / h + 1);
        Self {
            taps,
            bins,
            columns,
            rad_window: hann(lr).into_iter().map(|v| v as f32).collect(),
            cols: lc,
            dlog,
        }
    }

    /// The columns `kx < columns()` of the half spectrum are all [`LogPolarMap::resample`] reads
    /// (`crate::fft2::RealFft2::forward_columns`).
    pub(super) fn columns(&self) -> usize {
        self.columns
    }

    /// `out = (log(|spec|+1) resampled − its mean)`, radially windowed; `logmag` (spectrum
    /// length) is scratch.
    pub(super) fn resample(&self, spec: &[Complex32], logmag: &mut [f32], out: &mut [f32]) {
        for &k in &self.bins {
            let k = k as usize;
            // |z| as √(re² + im²): `norm()` calls libm's hypot, several times slower.
            logmag[k] = (spec[k].norm_sqr().sqrt() + 1.0).ln();
        }
        let mut sum = 0.0f64;
        for (o, t) in out.iter_mut().zip(&self.taps) {
            let mut v = 0.0f32;
            for (&i, &wt) in t.idx.iter().zip(&t.wt) {
                v += wt * logmag[i as usize];
            }
            *o = v;
            sum += f64::from(v);
        }
        let mean = (sum / out.len() as f64) as f32;
        for (row, &wr) in out.chunks_exact_mut(self.cols).zip(&self.rad_window) {
            for v in row {
                *v = (*v - mean) * wr;
            }
        }
    }
}

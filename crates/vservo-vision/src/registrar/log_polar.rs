//! The log-polar map of Algorithm 1 Step 2, planned once for one image size.

use std::f64::consts::PI;

use rustfft::num_complex::Complex32;

use wide::f32x4;

use super::window::{hann, total};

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
    /// The spectrum bins some tap reads, as runs `start..end` of consecutive bins.
    runs: Vec<(u32, u32)>,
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
        let mut runs: Vec<(u32, u32)> = Vec::new();
        for k in (0..spec_len).filter(|&k| used[k]) {
            match runs.last_mut() {
                Some((_, end)) if *end as usize == k => *end += 1,
                _ => runs.push((k as u32, k as u32 + 1)),
            }
        }
        let columns = runs
            .last()
            .map_or(0, |&(_, end)| (end as usize - 1) / h + 1);
        Self {
            taps,
            runs,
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
        log_magnitudes(spec, &self.runs, logmag);
        let sum = resample_taps(&self.taps, self.cols, logmag, out);
        let mean = (sum / out.len() as f64) as f32;
        for (row, &wr) in out.chunks_exact_mut(self.cols).zip(&self.rad_window) {
            for v in row {
                *v = (*v - mean) * wr;
            }
        }
    }
}

/// `out[t] = Σ wt·logmag[idx]` over each tap's four bins, row by row of `cols` taps; returns
/// `Σ out`. Each row is summed in f32 lanes ([`total`]) and the rows in f64: one f64 running
/// sum over the taps made every tap wait for the addition before it.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn resample_taps(taps: &[Tap], cols: usize, logmag: &[f32], out: &mut [f32]) -> f64 {
    let mut sum = 0.0f64;
    for (row, taps) in out.chunks_exact_mut(cols).zip(taps.chunks_exact(cols)) {
        for (o, t) in row.iter_mut().zip(taps) {
            let [a, b, c, d] = t.idx.map(|i| logmag[i as usize]);
            *o = (f32x4::new([a, b, c, d]) * f32x4::new(t.wt)).reduce_add();
        }
        sum += total(row);
    }
    sum
}

/// `logmag[k] = ln(|spec[k]| + 1)` over the bins of `runs`, in loops over whole runs (they
/// vectorise: |z| as √(re² + im²) and [`ln_at_least_one`]). Measured (issue 16, `perf` of the
/// bench pair): libm's `logf` bin by bin was 2.2 % of a registration, these loops are 0.85 %.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn log_magnitudes(spec: &[Complex32], runs: &[(u32, u32)], logmag: &mut [f32]) {
    for &(start, end) in runs {
        let (start, end) = (start as usize, end as usize);
        for (l, z) in logmag[start..end].iter_mut().zip(&spec[start..end]) {
            *l = ln_at_least_one(z.norm_sqr().sqrt() + 1.0);
        }
    }
}

/// `ln x` for `x ≥ 1` (what `ln(|z| + 1)` takes), within a few f32 ulps, without a call
/// (libm's `logf` is a call per bin, which no loop vectorises): `x = m·2ᵉ` with `m` in
/// `[√½, √2)`, `ln m = 2·atanh(s)`, `s = (m − 1)/(m + 1)` (|s| ≤ 0.172), summed to `s⁹`
/// (the next term is below 1e-9). Not finite: `x` itself.
#[inline(always)]
fn ln_at_least_one(x: f32) -> f32 {
    let bits = x.to_bits();
    let mut e = (bits >> 23) as i32 - 127;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    if m > std::f32::consts::SQRT_2 {
        m *= 0.5;
        e += 1;
    }
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series = 1.0 + s2 * (1.0 / 3.0 + s2 * (1.0 / 5.0 + s2 * (1.0 / 7.0 + s2 * (1.0 / 9.0))));
    let ln = e as f32 * std::f32::consts::LN_2 + 2.0 * s * series;
    if x.is_finite() { ln } else { x }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`ln_at_least_one`] against `f32::ln` from 1 to the largest f32, and at infinity and
    /// NaN.
    #[test]
    fn the_fast_logarithm_is_ln_within_a_few_ulps() {
        let mut x = 1.0f32;
        while x.is_finite() {
            // Either side of the reduction's √2 boundary too.
            let r2 = std::f32::consts::SQRT_2;
            for v in [
                x,
                x * 1.000_123,
                x * r2 * 0.999_999,
                x * r2 * 1.000_001,
                x * 1.732,
            ] {
                if !v.is_finite() {
                    continue;
                }
                let (got, want) = (ln_at_least_one(v), v.ln());
                // A few ulps of ln x, and of ln 2 near x = 1 where ln x → 0.
                let tol = 4.0 * f32::EPSILON * want.abs().max(std::f32::consts::LN_2);
                assert!((got - want).abs() <= tol, "ln {v}: {got} against {want}");
            }
            x *= 1.07;
        }
        assert!(ln_at_least_one(f32::INFINITY).is_infinite());
        assert!(ln_at_least_one(f32::NAN).is_nan());
    }
}

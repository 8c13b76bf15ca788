//! The windows of the POC steps and the windowing itself.

use std::f64::consts::PI;

/// Tukey window: flat over the middle `1 − alpha` of the side, Hann tapers over the rest
/// (`alpha = 1` is [`hann`]).
pub(super) fn tukey(n: usize, alpha: f64) -> Vec<f64> {
    (0..n)
        .map(|i| {
            let t = (i as f64 + 0.5) / n as f64;
            let e = t.min(1.0 - t);
            if e >= alpha / 2.0 {
                1.0
            } else {
                0.5 - 0.5 * (2.0 * PI * e / alpha).cos()
            }
        })
        .collect()
}

pub(super) fn hann(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| 0.5 - 0.5 * (2.0 * PI * (i as f64 + 0.5) / n as f64).cos())
        .collect()
}

/// The 2-D window `wx[x]·wy[y]` of two 1-D windows, row-major.
pub(super) fn separable(wx: &[f64], wy: &[f64]) -> Vec<f32> {
    wy.iter()
        .flat_map(|&vy| wx.iter().map(move |&vx| (vx * vy) as f32))
        .collect()
}

/// The Hann window of [`hann`] over a side of `len` pixels (not necessarily whole) as a
/// continuous function of the pixel position `t`, zero outside the side.
pub(super) fn hann_at_len(t: f64, len: f64) -> f64 {
    if t < -0.5 || t > len - 0.5 {
        0.0
    } else {
        0.5 - 0.5 * (2.0 * PI * (t + 0.5) / len).cos()
    }
}

/// `Σ a·b` over a block or a row (at most [`crate::MAX_SIZE`] pixels of 8-bit range: each
/// lane adds at most 2048 terms, rounding below 10⁻⁴ of the sum) in eight f32 lanes, a vector
/// register's worth: the loop vectorises, an f64 running sum does not. The caller adds the
/// blocks in f64. Inlined always: its callers are compiled for AVX2 as well
/// ([`crate`]'s "Speed"), and a call out of them would run the baseline build.
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f64 {
    const L: usize = 8;
    let mut s = [0.0f32; L];
    let ((ca, ta), (cb, tb)) = (a.as_chunks::<L>(), b.as_chunks::<L>());
    for (x, y) in ca.iter().zip(cb) {
        for l in 0..L {
            s[l] += x[l] * y[l];
        }
    }
    let tail: f64 = ta.iter().zip(tb).map(|(&x, &y)| f64::from(x * y)).sum();
    s.iter().map(|&v| f64::from(v)).sum::<f64>() + tail
}

/// `Σ a` over a block, as [`dot`] (and inlined always, as it is).
#[inline(always)]
pub(super) fn total(a: &[f32]) -> f64 {
    const L: usize = 8;
    let mut s = [0.0f32; L];
    let (ca, ta) = a.as_chunks::<L>();
    for x in ca {
        for l in 0..L {
            s[l] += x[l];
        }
    }
    let tail: f64 = ta.iter().map(|&x| f64::from(x)).sum();
    s.iter().map(|&v| f64::from(v)).sum::<f64>() + tail
}

/// `(Σ a·b, Σ b)` over the pixels where `keep`, at most [`BLOCK`] of them: the kept window
/// (a product with 0 or 1; SSE2 has no blend, and a select of bools stays scalar) formed in a
/// loop of its own, then [`dot`] and [`total`] (issue 16: summed pixel by pixel in f64 behind a
/// branch, the masked window was ~6 % of a tracking registration).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn masked_dot(a: &[f32], b: &[f32], keep: &[bool]) -> (f64, f64) {
    let mut kept = [0.0f32; BLOCK];
    let kept = &mut kept[..b.len().min(BLOCK)];
    for ((o, &y), &k) in kept.iter_mut().zip(b).zip(keep) {
        *o = y * f32::from(u8::from(k));
    }
    (dot(a, kept), total(kept))
}

/// Pixels per block of [`dot`], [`total`] and [`masked_dot`].
const BLOCK: usize = 1024;

/// `out = (img − m)·window` where `m` is the window-weighted mean over the valid pixels
/// (`mask`, all when `None`); invalid pixels become 0 (the mean), so they carry no phase.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(super) fn window_into(img: &[f32], mask: Option<&[bool]>, window: &[f32], out: &mut [f32]) {
    let (mut s, mut sw) = (0.0f64, 0.0f64);
    match mask {
        None => {
            for (a, b) in img.chunks(BLOCK).zip(window.chunks(BLOCK)) {
                s += dot(a, b);
                sw += total(b);
            }
        }
        Some(m) => {
            for ((a, b), k) in img
                .chunks(BLOCK)
                .zip(window.chunks(BLOCK))
                .zip(m.chunks(BLOCK))
            {
                let (ds, dw) = masked_dot(a, b, k);
                s += ds;
                sw += dw;
            }
        }
    }
    let mean = if sw > 0.0 { (s / sw) as f32 } else { 0.0 };
    match mask {
        None => {
            for ((o, &v), &wt) in out.iter_mut().zip(img).zip(window) {
                *o = (v - mean) * wt;
            }
        }
        Some(m) => {
            // As in `masked_dot`, a product with 0 or 1 (the image and window are finite).
            for (((o, &v), &wt), &ok) in out.iter_mut().zip(img).zip(window).zip(m) {
                *o = (v - mean) * (wt * f32::from(u8::from(ok)));
            }
        }
    }
}

/// [`window_into`] without a mask under the separable window `wx[x]·wy[y]` (`img` row-major,
/// `wx.len()` wide), without forming the 2-D window.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(super) fn window_separable_into(img: &[f32], wx: &[f32], wy: &[f32], out: &mut [f32]) {
    let w = wx.len();
    let mut s = 0.0f64;
    for (row, &vy) in img.chunks_exact(w).zip(wy) {
        s += dot(row, wx) * f64::from(vy);
    }
    let sum = |v: &[f32]| v.iter().map(|&v| f64::from(v)).sum::<f64>();
    let sw = sum(wx) * sum(wy);
    let mean = if sw > 0.0 { (s / sw) as f32 } else { 0.0 };
    for ((o, row), &vy) in out.chunks_exact_mut(w).zip(img.chunks_exact(w)).zip(wy) {
        for ((o, &v), &vx) in o.iter_mut().zip(row).zip(wx) {
            *o = (v - mean) * (vx * vy);
        }
    }
}

/// `out[i] = hann_at_len(i + shift, out.len())`: the Hann window moved by `shift` pixels, its
/// cosine by rotation from one pixel to the next (two trigonometric calls in all).
pub(super) fn shifted_hann_into(shift: f64, out: &mut [f32]) {
    let n = out.len() as f64;
    let step = 2.0 * PI / n;
    let (ds, dc) = step.sin_cos();
    let (mut s, mut c) = (step * (shift + 0.5)).sin_cos();
    for (i, o) in out.iter_mut().enumerate() {
        let t = i as f64 + shift;
        *o = if t < -0.5 || t > n - 0.5 {
            0.0
        } else {
            (0.5 - 0.5 * c) as f32
        };
        (s, c) = (s * dc + c * ds, c * dc - s * ds);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shifted_hann_matches_the_continuous_window() {
        for &(n, shift) in &[(256usize, 0.0f64), (256, 12.37), (255, -40.5), (64, 63.9)] {
            let mut out = vec![0.0f32; n];
            shifted_hann_into(shift, &mut out);
            for (i, &v) in out.iter().enumerate() {
                let want = hann_at_len(i as f64 + shift, n as f64);
                assert!(
                    (f64::from(v) - want).abs() < 1e-6,
                    "n {n} shift {shift} i {i}"
                );
            }
        }
    }

    #[test]
    fn separable_windowing_matches_the_formed_window() {
        let (w, h) = (37usize, 23usize);
        let img: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 251) as f32).collect();
        let mut wx = vec![0.0f32; w];
        let mut wy = vec![0.0f32; h];
        shifted_hann_into(3.2, &mut wx);
        shifted_hann_into(-1.7, &mut wy);
        let formed: Vec<f32> = (0..w * h).map(|i| wx[i % w] * wy[i / w]).collect();
        let (mut a, mut b) = (vec![0.0f32; w * h], vec![0.0f32; w * h]);
        window_into(&img, None, &formed, &mut a);
        window_separable_into(&img, &wx, &wy, &mut b);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-3, "{x} vs {y}");
        }
        // The masked path agrees where everything is valid, and zeroes what is not.
        let all = vec![true; w * h];
        let mut c = vec![0.0f32; w * h];
        window_into(&img, Some(&all), &formed, &mut c);
        for (x, y) in a.iter().zip(&c) {
            assert!((x - y).abs() < 1e-3, "{x} vs {y}");
        }
        let mut some = all.clone();
        let mid = (h / 2) * w + w / 2;
        some[mid] = false;
        window_into(&img, Some(&some), &formed, &mut c);
        assert!(c[mid] == 0.0 && a[mid] != 0.0);
        // Half the pixels masked (more than a block, and a tail): the mean is the valid
        // pixels' window-weighted mean, summed directly in f64.
        let half: Vec<bool> = (0..w * h).map(|i| (i / 3) % 2 == 0 && i < 700).collect();
        let (s, sw) = img
            .iter()
            .zip(&formed)
            .zip(&half)
            .filter(|(_, k)| **k)
            .fold((0.0f64, 0.0f64), |(s, sw), ((&v, &wt), _)| {
                (s + f64::from(v) * f64::from(wt), sw + f64::from(wt))
            });
        let mean = (s / sw) as f32;
        window_into(&img, Some(&half), &formed, &mut c);
        for (i, &got) in c.iter().enumerate() {
            let want = if half[i] {
                (img[i] - mean) * formed[i]
            } else {
                0.0
            };
            assert!((got - want).abs() < 1e-3, "pixel {i}: {got} vs {want}");
        }
    }
}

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

/// The Hann window of [`hann`] as a continuous function of the pixel position `t`, zero
/// outside the image.
pub(super) fn hann_at(t: f64, n: usize) -> f64 {
    hann_at_len(t, n as f64)
}

/// [`hann_at`] over a side of `len` pixels, not necessarily whole.
pub(super) fn hann_at_len(t: f64, len: f64) -> f64 {
    if t < -0.5 || t > len - 0.5 {
        0.0
    } else {
        0.5 - 0.5 * (2.0 * PI * (t + 0.5) / len).cos()
    }
}

/// `out = (img − m)·window` where `m` is the window-weighted mean over the valid pixels
/// (`mask`, all when `None`); invalid pixels become 0 (the mean), so they carry no phase.
pub(super) fn window_into(img: &[f32], mask: Option<&[bool]>, window: &[f32], out: &mut [f32]) {
    let (mut s, mut sw) = (0.0f64, 0.0f64);
    for (i, (&v, &wt)) in img.iter().zip(window).enumerate() {
        if mask.is_none_or(|m| m[i]) {
            s += f64::from(v * wt);
            sw += f64::from(wt);
        }
    }
    let mean = if sw > 0.0 { (s / sw) as f32 } else { 0.0 };
    for (i, ((o, &v), &wt)) in out.iter_mut().zip(img).zip(window).enumerate() {
        *o = if mask.is_none_or(|m| m[i]) {
            (v - mean) * wt
        } else {
            0.0
        };
    }
}

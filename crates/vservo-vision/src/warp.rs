//! Image sampling at sub-pixel positions (pixel-index coordinates: pixel (c, r) sits at (c, r)).

/// Bilinear sample of the `w x h` row-major image at `(x, y)`, or `None` outside the image.
#[inline]
pub(crate) fn bilinear(img: &[f32], w: usize, h: usize, x: f64, y: f64) -> Option<f32> {
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f64 && y <= (h - 1) as f64) {
        return None;
    }
    let ix = (x as usize).min(w - 2);
    let iy = (y as usize).min(h - 2);
    let tx = (x - ix as f64) as f32;
    let ty = (y - iy as f64) as f32;
    let i = iy * w + ix;
    let top = img[i] + tx * (img[i + 1] - img[i]);
    let bot = img[i + w] + tx * (img[i + w + 1] - img[i + w]);
    Some(top + ty * (bot - top))
}

/// Keys cubic convolution weights (a = -1/2) for the taps at -1, 0, 1, 2 around `t` in `[0, 1)`.
#[inline]
pub(crate) fn cubic_weights(t: f32) -> [f32; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    [
        -0.5 * t3 + t2 - 0.5 * t,
        1.5 * t3 - 2.5 * t2 + 1.0,
        -1.5 * t3 + 2.0 * t2 + 0.5 * t,
        0.5 * t3 - 0.5 * t2,
    ]
}

/// Bicubic (Keys) sample at `(x, y)`, or `None` where the 4x4 support leaves the image.
#[inline]
pub(crate) fn bicubic(img: &[f32], w: usize, h: usize, x: f64, y: f64) -> Option<f32> {
    if !(x >= 1.0 && y >= 1.0 && x < (w - 2) as f64 && y < (h - 2) as f64) {
        return None;
    }
    let ix = x as usize;
    let iy = y as usize;
    let wx = cubic_weights((x - ix as f64) as f32);
    let wy = cubic_weights((y - iy as f64) as f32);
    let base = (iy - 1) * w + ix - 1;
    let mut acc = 0.0f32;
    for (j, &wyj) in wy.iter().enumerate() {
        let r = &img[base + j * w..base + j * w + 4];
        acc += wyj * (wx[0] * r[0] + wx[1] * r[1] + wx[2] * r[2] + wx[3] * r[3]);
    }
    Some(acc)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolators_reproduce_a_linear_ramp_and_reject_outside_points() {
        let (w, h) = (8usize, 6usize);
        let img: Vec<f32> = (0..w * h)
            .map(|i| (i % w) as f32 * 2.0 + (i / w) as f32 * 3.0)
            .collect();
        for &(x, y) in &[(2.25f64, 3.5f64), (1.0, 1.0), (4.75, 2.125)] {
            let exact = (x * 2.0 + y * 3.0) as f32;
            assert!((bilinear(&img, w, h, x, y).unwrap_or(f32::NAN) - exact).abs() < 1e-4);
            assert!((bicubic(&img, w, h, x, y).unwrap_or(f32::NAN) - exact).abs() < 1e-4);
        }
        assert!(bilinear(&img, w, h, -0.1, 1.0).is_none());
        assert!(bicubic(&img, w, h, 0.5, 1.0).is_none());
        assert!(bicubic(&img, w, h, 2.0, f64::NAN).is_none());
    }
}

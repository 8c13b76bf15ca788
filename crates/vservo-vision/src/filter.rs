//! Separable box filters in O(1) per pixel (running sums), and the high-pass representation of
//! the refinement built on them.

/// What a box filter sees beyond the image's border.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Edge {
    /// The border pixel repeated.
    Clamp,
    /// Zeros (for normalised convolution, where a weight image is filtered alike).
    Zero,
}

/// Box average of radius `r` (a `(2r+1)²` square) of the `w x h` image `img`, in place; `tmp`
/// is scratch of the same size.
pub(crate) fn box_blur(img: &mut [f32], tmp: &mut [f32], w: usize, h: usize, r: usize, edge: Edge) {
    extended_box_blur(img, tmp, w, h, r, 0.0, edge);
}

/// The extended box filter (Gwosdek et al., 2011): weights 1 within radius `r` and `alpha`
/// (in [0, 1)) at radius `r + 1`, normalised, along rows then columns, in place. The fractional
/// ends give any variance, not only those of whole box widths.
fn extended_box_blur(
    img: &mut [f32],
    tmp: &mut [f32],
    w: usize,
    h: usize,
    r: usize,
    alpha: f32,
    edge: Edge,
) {
    let norm = 1.0 / ((2 * r + 1) as f32 + 2.0 * alpha);
    let ri = r as isize;
    let at = |line: &[f32], k: isize, step: usize, n: usize| -> f32 {
        match edge {
            Edge::Clamp => line[k.clamp(0, n as isize - 1) as usize * step],
            Edge::Zero if k < 0 || k >= n as isize => 0.0,
            Edge::Zero => line[k as usize * step],
        }
    };
    // One line (a row, or a column with `step` = w) of `n` samples from `src` into `dst`.
    let line = |src: &[f32], dst: &mut [f32], step: usize, n: usize| {
        let mut s: f32 = (-ri..=ri).map(|k| at(src, k, step, n)).sum();
        for i in 0..n {
            let x = i as isize;
            let ends = at(src, x - ri - 1, step, n) + at(src, x + ri + 1, step, n);
            dst[i * step] = (s + alpha * ends) * norm;
            s += at(src, x + ri + 1, step, n) - at(src, x - ri, step, n);
        }
    };
    for y in 0..h {
        line(&img[y * w..(y + 1) * w], &mut tmp[y * w..(y + 1) * w], 1, w);
    }
    for x in 0..w {
        line(&tmp[x..], &mut img[x..], w, h);
    }
}

/// Radius and end weight of the extended box whose three passes have variance `sigma²`.
fn extended_box_for(sigma: f64) -> (usize, f32) {
    let var = (sigma * sigma / 3.0).max(0.0);
    // A whole box of width 2r + 1 has variance ((2r + 1)² − 1) / 12.
    let r = (((12.0 * var + 1.0).sqrt() - 1.0) / 2.0).floor() as usize;
    let rf = r as f64;
    let whole = rf * (rf + 1.0) * (2.0 * rf + 1.0) / 3.0;
    let alpha = (var * (2.0 * rf + 1.0) - whole) / (2.0 * (rf + 1.0) * (rf + 1.0) - 2.0 * var);
    (r, alpha.clamp(0.0, 1.0) as f32)
}

/// `dst = src − G(src)`, with `G` three extended-box passes approximating a Gaussian of
/// standard deviation `sigma` px, any real value (0 or less: `dst = src`). The local mean is that of the pixels inside the image and, under a
/// `usable` mask (`false` = ignored), of the usable ones only (normalised convolution): a
/// masked gripper does not leak into its neighbourhood, and near the border the mean is not
/// made of repeated border pixels, which the other image sees elsewhere. Masked pixels get 0.
/// `tmp` and `den` are scratch of the image's size.
///
/// Why: the refinement compares intensities, and what a real camera adds over the view at low
/// spatial frequency (vignetting, a light's shading ramp, a dimming that is not uniform) is not
/// the single gain and offset of its photometric model; in the residual it correlates with the
/// low-frequency gradients of the scene and pulls the geometry. POC whitens the spectrum and does
/// not see it; the refinement on the high-passed images does not either.
#[allow(
    clippy::too_many_arguments,
    reason = "internal; the image, its mask and two scratch buffers of one call"
)]
pub(crate) fn high_pass(
    src: &[f32],
    usable: Option<&[bool]>,
    dst: &mut [f32],
    tmp: &mut [f32],
    den: &mut [f32],
    w: usize,
    h: usize,
    sigma: f64,
) {
    if sigma <= 0.0 {
        dst.copy_from_slice(src);
        return;
    }
    // Three passes of width L have variance 3·(L² − 1)/12.
    let (r, alpha) = extended_box_for(sigma);
    let blur3 = |img: &mut [f32], tmp: &mut [f32]| {
        for _ in 0..3 {
            extended_box_blur(img, tmp, w, h, r, alpha, Edge::Zero);
        }
    };
    for (i, ((d, c), &s)) in dst.iter_mut().zip(den.iter_mut()).zip(src).enumerate() {
        (*d, *c) = if usable.is_none_or(|m| m[i]) {
            (s, 1.0)
        } else {
            (0.0, 0.0)
        };
    }
    blur3(dst, tmp);
    blur3(den, tmp);
    for (i, ((d, &c), &s)) in dst.iter_mut().zip(den.iter()).zip(src).enumerate() {
        *d = if usable.is_none_or(|m| m[i]) && c > 1e-3 {
            s - *d / c
        } else {
            0.0
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_blur_matches_the_direct_sum() {
        let (w, h, r) = (13, 9, 3);
        let img: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 11) as f32).collect();
        let mut fast = img.clone();
        let mut tmp = vec![0.0; w * h];
        box_blur(&mut fast, &mut tmp, w, h, r, Edge::Clamp);
        let at = |x: isize, y: isize| {
            img[(y.clamp(0, h as isize - 1) as usize) * w + x.clamp(0, w as isize - 1) as usize]
        };
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut s = 0.0;
                for dy in -3..=3 {
                    for dx in -3..=3 {
                        s += at(x + dx, y + dy);
                    }
                }
                let want = s / 49.0;
                let got = fast[y as usize * w + x as usize];
                assert!((got - want).abs() < 1e-4, "({x}, {y}): {got} vs {want}");
            }
        }
    }

    #[test]
    fn three_extended_boxes_have_the_asked_variance() {
        for sigma in [0.8, 2.0, 7.3, 8.0, 9.99, 12.5] {
            let (w, h) = (129, 1);
            let mut img = vec![0.0f32; w];
            img[64] = 1.0;
            let mut tmp = vec![0.0; w];
            let (r, alpha) = extended_box_for(sigma);
            for _ in 0..3 {
                extended_box_blur(&mut img, &mut tmp, w, h, r, alpha, Edge::Zero);
            }
            // (One row: the column passes only scale it.)
            let mass: f64 = img.iter().map(|&v| f64::from(v)).sum();
            let var: f64 = img
                .iter()
                .enumerate()
                .map(|(i, &v)| f64::from(v) * (i as f64 - 64.0).powi(2))
                .sum::<f64>()
                / mass;
            // Exact to 0.1 % where the refinement uses it (σ of several px), 1 % below.
            let tol = if sigma >= 2.0 { 1e-3 } else { 1e-2 };
            assert!(
                (var.sqrt() - sigma).abs() < tol * sigma,
                "σ {sigma}: {}",
                var.sqrt()
            );
        }
    }

    #[test]
    fn high_pass_removes_a_ramp_and_keeps_fine_texture() {
        let (w, h) = (64, 64);
        let texture = |x: usize, y: usize| {
            if (x + y).is_multiple_of(2) {
                10.0
            } else {
                -10.0
            }
        };
        let src: Vec<f32> = (0..w * h)
            .map(|i| 100.0 + 0.5 * (i % w) as f32 + texture(i % w, i / w))
            .collect();
        let mut dst = vec![0.0; w * h];
        let mut tmp = vec![0.0; w * h];
        let mut den = vec![0.0; w * h];
        high_pass(&src, None, &mut dst, &mut tmp, &mut den, w, h, 4.0);
        // Away from the border, the ramp and the mean are gone, the texture stays (a window cut
        // by the border centres its mean inside: a ramp leaves a bias there).
        for y in 16..48 {
            for x in 16..48 {
                let d = dst[y * w + x] - texture(x, y);
                assert!(d.abs() < 0.5, "({x}, {y}): {d}");
            }
        }
        // A masked bright block does not leak into its neighbourhood's mean.
        let mut blocked = src.clone();
        let usable: Vec<bool> = (0..w * h).map(|i| !(i % w < 8 && i / w < 8)).collect();
        for (b, &u) in blocked.iter_mut().zip(&usable) {
            if !u {
                *b = 1000.0;
            }
        }
        let mut masked = vec![0.0; w * h];
        high_pass(
            &blocked,
            Some(&usable),
            &mut masked,
            &mut tmp,
            &mut den,
            w,
            h,
            4.0,
        );
        for y in 8..24 {
            for x in 8..24 {
                let d = masked[y * w + x] - texture(x, y);
                assert!(d.abs() < 2.0, "({x}, {y}): {d}");
            }
        }
    }
}

//! Image sampling at sub-pixel positions (pixel-index coordinates: pixel (c, r) sits at (c, r)).

use rustfft::num_complex::Complex64;
use wide::f32x4;

/// Bilinear sample of the `w x h` row-major image at `(x, y)`, or `None` outside the image: the
/// oracle of [`warp_bilinear`]'s test.
#[cfg(test)]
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

/// Bilinear warp of the `w x h` image `src` by the similarity `p = b·q + c` (centred
/// coordinates, as complex numbers): `out[q] = src(p)` and `inside[q]` where `p` lies in the
/// image, `out[q] = 0` and `inside[q] = false` elsewhere.
///
/// Per row, the pixels whose source lies inside form one interval, found first; the loop over
/// it has no test per pixel and steps through fixed-point positions (issue 16: a bilinear
/// sample with its own bounds test and float-to-integer conversions per pixel was ~12 % of a
/// registration).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(crate) fn warp_bilinear(
    src: &[f32],
    w: usize,
    h: usize,
    b: Complex64,
    c: Complex64,
    out: &mut [f32],
    inside: &mut [bool],
) {
    if b == Complex64::new(1.0, 0.0) && c == Complex64::new(0.0, 0.0) {
        // The identity: every pixel is its own source.
        out.copy_from_slice(src);
        inside.fill(true);
        return;
    }
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    for (y, (orow, irow)) in out
        .chunks_exact_mut(w)
        .zip(inside.chunks_exact_mut(w))
        .enumerate()
    {
        let p0 = b * Complex64::new(-cx, y as f64 - cy) + c;
        let (px0, py0) = (p0.re + cx, p0.im + cy);
        let (xa, xb) = span(px0, b.re, (w - 1) as f64, w);
        let (ya, yb) = span(py0, b.im, (h - 1) as f64, w);
        let (x0, x1) = (xa.max(ya), xb.min(yb).max(xa.max(ya)));
        orow[..x0].fill(0.0);
        orow[x1..].fill(0.0);
        irow[..x0].fill(false);
        irow[x1..].fill(false);
        irow[x0..x1].fill(true);
        if x1 == x0 {
            continue;
        }
        // Fixed point, 32 fractional bits, advanced by an integer step: no float-to-integer
        // conversion per pixel (drift over a row ≤ w·2⁻³³ px).
        let fixed = |v: f64| (v * ONE).round() as i64;
        let (dx, dy) = (fixed(b.re), fixed(b.im));
        let (mut px, mut py) = (fixed(px0 + x0 as f64 * b.re), fixed(py0 + x0 as f64 * b.im));
        // Clamped to one unit below the last column and row: the top-left tap is then at most
        // (w − 2, h − 2) without a test of its own, and a position on the last column (fraction
        // 1 − 2⁻³², which rounds to 1.0 in f32) samples it exactly as before.
        let (xlim, ylim) = (((w as i64 - 1) << 32) - 1, ((h as i64 - 1) << 32) - 1);
        for o in &mut orow[x0..x1] {
            let (qx, qy) = (px.clamp(0, xlim), py.clamp(0, ylim));
            // Wrapping: a warp of a scale beyond 2³¹ (never a registration's) gives garbage
            // positions, clamped into the image, instead of an overflow.
            px = px.wrapping_add(dx);
            py = py.wrapping_add(dy);
            let tx = (qx & 0xffff_ffff) as f32 * INV_ONE;
            let ty = (qy & 0xffff_ffff) as f32 * INV_ONE;
            let k = (qy >> 32) as usize * w + (qx >> 32) as usize;
            *o = bilinear_taps(src, w, k, (tx, ty));
        }
    }
}

/// 2³², the unit of [`warp_bilinear`]'s fixed-point positions, and its inverse.
const ONE: f64 = 4_294_967_296.0;
const INV_ONE: f32 = 1.0 / 4_294_967_296.0;

/// The columns `x0..x1` of `0..n` where `c0 + x·d` lies in `[0, max]` (empty, `x0 == x1`, for a
/// non-finite line).
fn span(c0: f64, d: f64, max: f64, n: usize) -> (usize, usize) {
    if !(c0.is_finite() && d.is_finite()) {
        return (0, 0);
    }
    if d.abs() < 1e-12 {
        return if (0.0..=max).contains(&c0) {
            (0, n)
        } else {
            (0, 0)
        };
    }
    let (a, b) = (-c0 / d, (max - c0) / d);
    let (lo, hi) = (a.min(b), a.max(b));
    // A guard of 1e-9 px: a column exactly on the border stays inside despite rounding.
    let x0 = (lo - 1e-9).ceil().clamp(0.0, n as f64) as usize;
    let x1 = ((hi + 1e-9).floor() + 1.0).clamp(0.0, n as f64) as usize;
    (x0, x1.max(x0))
}

/// Keys cubic convolution weights (a = −1/2) for the taps at −1, 0, 1, 2 around `t` in
/// `[0, 1)`, as one vector: `((a·t + b)·t + c)·t + d` lane by lane, i.e. −0.5t³ + t² − 0.5t,
/// 1.5t³ − 2.5t² + 1, −1.5t³ + 2t² + 0.5t and 0.5t³ − 0.5t².
#[inline(always)]
fn cubic_weights(t: f32) -> f32x4 {
    const A: f32x4 = f32x4::new([-0.5, 1.5, -1.5, 0.5]);
    const B: f32x4 = f32x4::new([1.0, -2.5, 2.0, -0.5]);
    const C: f32x4 = f32x4::new([-0.5, 0.0, 0.5, 0.0]);
    const D: f32x4 = f32x4::new([0.0, 1.0, 0.0, 0.0]);
    let t = f32x4::splat(t);
    ((A * t + B) * t + C) * t + D
}

/// Bicubic (Keys) sample at `(x, y)`, or `None` where the 4x4 support leaves the image.
#[inline(always)]
pub(crate) fn bicubic(img: &[f32], w: usize, h: usize, x: f64, y: f64) -> Option<f32> {
    if !(x >= 1.0 && y >= 1.0 && x < (w - 2) as f64 && y < (h - 2) as f64) {
        return None;
    }
    // Through i32: x86-64 converts between f64 and i32 in one instruction, and between f64
    // and usize in several (they were ~14 % of the projective refinement; issue 16).
    let (ix, iy) = (x as i32, y as i32);
    Some(bicubic_taps(
        img,
        w,
        (ix, iy),
        ((x - f64::from(ix)) as f32, (y - f64::from(iy)) as f32),
    ))
}

/// The highest column and row [`bicubic_inside`] takes in a `w x h` image, below `side − 2`
/// with a guard of many times f32's rounding at the side (its lowest is 1, exact in f32).
pub(crate) fn bicubic_inside_max(w: usize, h: usize) -> (f64, f64) {
    let guard = 1.0 / 512.0 + w.max(h) as f64 * 1e-6;
    (w as f64 - 2.0 - guard, h as f64 - 2.0 - guard)
}

/// [`bicubic`] in f32 for a point the caller has checked to lie in `[1, w − 2) x [1, h − 2)`
/// (the 4x4 support inside the image; [`bicubic_inside_max`]).
#[inline(always)]
pub(crate) fn bicubic_inside(img: &[f32], w: usize, x: f32, y: f32) -> f32 {
    let (ix, iy) = (x as i32, y as i32);
    bicubic_taps(img, w, (ix, iy), (x - ix as f32, y - iy as f32))
}

/// Bilinear sample at `(x, y)` for a point the caller has checked to lie in `[0, w − 1) x
/// [0, h − 1)` (its 2x2 support inside the image; [`bicubic_inside_max`]'s points are).
#[inline(always)]
pub(crate) fn bilinear_inside(img: &[f32], w: usize, x: f32, y: f32) -> f32 {
    let (ix, iy) = (x as i32, y as i32);
    let (tx, ty) = (x - ix as f32, y - iy as f32);
    bilinear_taps(img, w, iy as usize * w + ix as usize, (tx, ty))
}

/// The 2x2 bilinear interpolation whose top-left tap is `img[k]`, at fractions `(tx, ty)`.
/// One slice for the four taps: one bounds test where four indices took four, and a register
/// less in [`warp_bilinear`]'s loop, which spilled (issue 16: −18 % per warp with its clamp).
#[inline(always)]
fn bilinear_taps(img: &[f32], w: usize, k: usize, (tx, ty): (f32, f32)) -> f32 {
    let taps = &img[k..k + w + 2];
    let top = taps[0] + tx * (taps[1] - taps[0]);
    let bot = taps[w] + tx * (taps[w + 1] - taps[w]);
    top + ty * (bot - top)
}

/// The 4x4 Keys convolution around pixel `(ix, iy)` at fractions `(tx, ty)`, in 4-lane
/// vectors (`wide`: SSE on x86-64, NEON on AArch64): the four rows of the support, each one
/// load, combined with the vertical weights, then with the horizontal ones in one product and
/// a horizontal sum. LLVM does not vectorise the same sums written on `[f32; 4]` (they have no
/// store to start from), and the scalar chains took 16 fused multiply-adds and the weights 8
/// more. Measured (issue 16, `perf` of the bench pair's registration loop): the fine level's
/// and the coarse level's sampling 28.5 → 25.5 % of the loop.
#[inline(always)]
fn bicubic_taps(img: &[f32], w: usize, (ix, iy): (i32, i32), (tx, ty): (f32, f32)) -> f32 {
    let wx = cubic_weights(tx);
    let wy = cubic_weights(ty).to_array();
    let base = (iy as usize - 1) * w + ix as usize - 1;
    let support = &img[base..base + 3 * w + 4];
    let row = |j: usize| {
        let r = &support[j * w..j * w + 4];
        f32x4::new([r[0], r[1], r[2], r[3]])
    };
    let col = row(0) * f32x4::splat(wy[0])
        + row(1) * f32x4::splat(wy[1])
        + row(2) * f32x4::splat(wy[2])
        + row(3) * f32x4::splat(wy[3]);
    (col * wx).reduce_add()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Keys' kernel (a = −1/2) at distance `d`, from its definition.
    fn keys(d: f64) -> f64 {
        let d = d.abs();
        if d < 1.0 {
            1.5 * d.powi(3) - 2.5 * d * d + 1.0
        } else if d < 2.0 {
            -0.5 * d.powi(3) + 2.5 * d * d - 4.0 * d + 2.0
        } else {
            0.0
        }
    }

    /// The vector bicubic, in f32 and from f64 positions, against the 4x4 sum of Keys' kernel
    /// in f64, at points over the whole inside (integer positions and fractions near 1 too).
    #[test]
    fn the_bicubic_is_keys_convolution() {
        let (w, h) = (16usize, 12usize);
        let img: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 251) as f32).collect();
        let oracle = |x: f64, y: f64| -> f64 {
            let (ix, iy) = (x.floor() as i64, y.floor() as i64);
            let mut sum = 0.0;
            for r in iy - 1..=iy + 2 {
                for c in ix - 1..=ix + 2 {
                    let v = f64::from(img[r as usize * w + c as usize]);
                    sum += v * keys(x - c as f64) * keys(y - r as f64);
                }
            }
            sum
        };
        let points = [
            (1.0f32, 1.0f32),
            (3.3, 7.9),
            (12.99, 8.5),
            (7.5, 2.25),
            (5.0, 9.75),
        ];
        for &(x, y) in &points {
            let exact = oracle(f64::from(x), f64::from(y));
            let inside = bicubic_inside(&img, w, x, y);
            let checked = bicubic(&img, w, h, f64::from(x), f64::from(y)).unwrap_or(f32::NAN);
            for v in [inside, checked] {
                assert!(
                    (f64::from(v) - exact).abs() < 1e-3,
                    "({x}, {y}): {v} against {exact}"
                );
            }
        }
    }

    /// The unchecked bilinear is the checked one wherever [`bicubic_inside_max`] lets a caller
    /// take it: integer positions, fractions near 1 and the last column and row it reaches.
    #[test]
    fn the_inside_bilinear_is_the_checked_one() {
        let (w, h) = (16usize, 12usize);
        let img: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 251) as f32).collect();
        let (max_x, max_y) = bicubic_inside_max(w, h);
        let points = [
            (1.0f32, 1.0f32),
            (3.3, 7.9),
            (12.99, 8.5),
            (7.5, 2.25),
            (max_x as f32, max_y as f32),
        ];
        for &(x, y) in &points {
            let want = bilinear(&img, w, h, f64::from(x), f64::from(y)).unwrap_or(f32::NAN);
            let got = bilinear_inside(&img, w, x, y);
            assert!(
                (got - want).abs() < 1e-3,
                "({x}, {y}): {got} against {want}"
            );
        }
    }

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
        // The warp agrees with the per-pixel sampler, inside and out: on the small image, and
        // on a larger one turned by nearly 90° (an output row reads down the source).
        let (w2, h2) = (70usize, 45usize);
        let img2: Vec<f32> = (0..w2 * h2).map(|i| ((i * 7919) % 251) as f32).collect();
        let cases = [
            (
                &img,
                w,
                h,
                Complex64::from_polar(0.93, 0.4),
                Complex64::new(0.7, -1.3),
            ),
            (
                &img2,
                w2,
                h2,
                Complex64::from_polar(1.07, 1.5),
                Complex64::new(-3.2, 2.9),
            ),
            // The identity, copied.
            (
                &img,
                w,
                h,
                Complex64::new(1.0, 0.0),
                Complex64::new(0.0, 0.0),
            ),
        ];
        for (img, w, h, b, c) in cases {
            let (mut out, mut inside) = (vec![9.0f32; w * h], vec![false; w * h]);
            warp_bilinear(img, w, h, b, c, &mut out, &mut inside);
            let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
            for y in 0..h {
                for x in 0..w {
                    let p = b * Complex64::new(x as f64 - cx, y as f64 - cy) + c;
                    let want = bilinear(img, w, h, p.re + cx, p.im + cy);
                    let i = y * w + x;
                    assert_eq!(inside[i], want.is_some(), "{w}x{h}: inside at {x},{y}");
                    assert!(
                        (out[i] - want.unwrap_or(0.0)).abs() < 1e-3,
                        "{w}x{h}: value at {x},{y}"
                    );
                }
            }
            assert!(inside.iter().filter(|&&v| v).count() > w * h / 2);
        }
        assert!(bicubic(&img, w, h, 0.5, 1.0).is_none());
        assert!(bicubic(&img, w, h, 2.0, f64::NAN).is_none());
    }
}

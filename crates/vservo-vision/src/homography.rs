//! Projective refinement for a camera that does not look straight at the plane: the
//! inverse-compositional Gauss-Newton of [`crate::refine`] with the 8 parameters of a
//! homography (plus gain and offset), and the least-squares similarity of that homography over
//! the overlap, the 4-DOF part the control law uses.
//!
//! Why: under a tilt of a few degrees the scale changes across the view (±4 % at 5°, f = 300 px);
//! a similarity fitted to the intensities then weighs that change by where the texture is and
//! misses the geometric best similarity by up to 3 % in scale. Fitting the homography first and
//! then the similarity to its point correspondences removes that texture bias.

use rustfft::num_complex::Complex64;

use crate::refine::{
    KeyLevel, Moments, Params, Robust, Sample, Scratch, Warp, accumulate, flush, robust_sigma,
    solve, weight,
};
use crate::warp::bicubic;

/// A homography key → current in centred pixel coordinates, row-major, `h[8] = 1`.
pub(crate) type Homography = [f64; 9];

/// The similarity warp as a homography.
pub(crate) fn from_warp(w: Warp) -> Homography {
    [
        w.b.re, -w.b.im, w.c.re, w.b.im, w.b.re, w.c.im, 0.0, 0.0, 1.0,
    ]
}

fn mul(a: &Homography, b: &Homography) -> Homography {
    let mut out = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            out[r * 3 + c] = (0..3).map(|k| a[r * 3 + k] * b[k * 3 + c]).sum();
        }
    }
    out
}

/// Inverse normalised to `h[8] = 1`; `None` when singular.
pub(crate) fn invert(m: &Homography) -> Option<Homography> {
    let [a, b, c, d, e, f, g, h, i] = *m;
    let co = [
        e * i - f * h,
        c * h - b * i,
        b * f - c * e,
        f * g - d * i,
        a * i - c * g,
        c * d - a * f,
        d * h - e * g,
        b * g - a * h,
        a * e - b * d,
    ];
    let det = a * co[0] + b * co[3] + c * co[6];
    if !(det.abs() > 1e-12 && det.is_finite()) {
        return None;
    }
    normalise(&co.map(|v| v / det))
}

fn normalise(m: &Homography) -> Option<Homography> {
    let s = m[8];
    (s.abs() > 1e-12 && m.iter().all(|v| v.is_finite())).then(|| m.map(|v| v / s))
}

#[inline]
fn apply(m: &Homography, u: f64, v: f64) -> Option<(f64, f64)> {
    let z = m[6] * u + m[7] * v + m[8];
    (z > 1e-6).then(|| {
        (
            (m[0] * u + m[1] * v + m[2]) / z,
            (m[3] * u + m[4] * v + m[5]) / z,
        )
    })
}

/// Result of [`refine_homography`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct RefinedH {
    pub(crate) h: Homography,
    pub(crate) gain: f64,
    pub(crate) offset: f64,
    pub(crate) iterations: usize,
}

/// As [`crate::refine::refine`], for a homography. `pairs` must hold the robust weighting's
/// state: the σ of the residuals carried over from the similarity levels.
#[allow(
    clippy::too_many_arguments,
    reason = "internal; all plain numbers of one call"
)]
pub(crate) fn refine_homography(
    level: &KeyLevel,
    cur: &[f32],
    cur_usable: Option<&[bool]>,
    start: Homography,
    gain0: f64,
    offset0: f64,
    p: Params,
    scratch: &mut Scratch,
) -> RefinedH {
    let (w, h) = (level.w, level.h);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let radius = (cx * cx + cy * cy).sqrt();
    let l = radius as f32;
    let inv_l = 1.0 / l;
    let mut hm = start;
    let (mut gain, mut offset) = (gain0, offset0);
    let mut iterations = 0;
    let stride = p.stride.max(1);
    for _ in 0..p.max_iter {
        // Sample the current image at H·q.
        scratch.samples.clear();
        let mut total = 0usize;
        let st = stride as f64;
        let m = p.margin.0.clamp(1, w.min(h) / 4);
        let mc = p.margin.1.clamp(1, w.min(h) / 4);
        let (lo, hi_x, hi_y) = (mc as f64, (w - 1 - mc) as f64, (h - 1 - mc) as f64);
        for y in (m..h - m).step_by(stride) {
            let v = y as f64 - cy;
            let u0 = m as f64 - cx;
            // Numerators and denominator of H·q, advanced by `stride` columns per step.
            let mut nx = hm[0] * u0 + hm[1] * v + hm[2];
            let mut ny = hm[3] * u0 + hm[4] * v + hm[5];
            let mut nz = hm[6] * u0 + hm[7] * v + hm[8];
            for x in (m..w - m).step_by(stride) {
                let (ax, ay, az) = (nx, ny, nz);
                nx += hm[0] * st;
                ny += hm[3] * st;
                nz += hm[6] * st;
                let i = y * w + x;
                if level.weak(i, level.min_energy) {
                    continue;
                }
                total += 1;
                if !level.usable[i] || az <= 1e-6 {
                    continue;
                }
                let rz = 1.0 / az;
                let (qx, qy) = (ax * rz + cx, ay * rz + cy);
                if qx < lo || qy < lo || qx > hi_x || qy > hi_y {
                    continue;
                }
                let Some(val) = bicubic(cur, w, h, qx, qy) else {
                    continue;
                };
                if let Some(m) = cur_usable
                    && !m[(qy + 0.5) as i32 as usize * w + (qx + 0.5) as i32 as usize]
                {
                    continue;
                }
                scratch.samples.push(Sample {
                    i: i as u32,
                    x: x as u16,
                    y: y as u16,
                    v: val,
                });
            }
        }
        let n = scratch.samples.len();
        if n < 256 || n < total / 10 {
            break;
        }
        let (gf, of) = (gain as f32, offset as f32);
        let sigma = if p.robust == Robust::None {
            1.0
        } else {
            robust_sigma(level, &scratch.samples, gf, of, &mut scratch.abs).max(1e-3)
        };
        let mut hess = [[0.0f64; 8]; 8];
        let mut rhs = [0.0f64; 8];
        let mut row_h = [[0.0f32; 8]; 8];
        let mut row_b = [0.0f32; 8];
        let mut moments = Moments::default();
        for (k, &Sample { i, x, y, v: val }) in scratch.samples.iter().enumerate() {
            let iu = i as usize;
            let e = gf * val + of - level.rkey[iu];
            let wt = weight(p.robust, e, sigma);
            if wt == 0.0 {
                continue;
            }
            // ∇f from the similarity's steepest-descent images (columns 2, 3 are gx, gy).
            let sd = level.sd[iu];
            let (gx, gy) = (sd[2], sd[3]);
            let u = f32::from(x) - cx as f32;
            let v = f32::from(y) - cy as f32;
            let (un, vn) = (u * inv_l, v * inv_l);
            // ∂W/∂d at identity for ΔH = [[1+d0, d1, d2], [d3, 1+d4, d5], [d6/L, d7/L, 1]].
            let proj = -(gx * u + gy * v);
            let j = [gx * u, gx * v, gx, gy * u, gy * v, gy, proj * un, proj * vn];
            accumulate(&j, wt, e, &mut row_h, &mut row_b);
            moments.add(wt, val, level.rkey[iu]);
            if k % 256 == 255 {
                flush(&mut row_h, &mut row_b, &mut hess, &mut rhs);
            }
        }
        flush(&mut row_h, &mut row_b, &mut hess, &mut rhs);
        let Some(d) = solve::<8, 8>(&hess, &rhs) else {
            break;
        };
        let rl = f64::from(l);
        let dh: Homography = [
            1.0 + d[0],
            d[1],
            d[2],
            d[3],
            1.0 + d[4],
            d[5],
            d[6] / rl,
            d[7] / rl,
            1.0,
        ];
        let Some(next) = invert(&dh).and_then(|inv| normalise(&mul(&hm, &inv))) else {
            break;
        };
        let (g2, o2) = if p.photometric {
            moments.photometric().unwrap_or((gain, offset))
        } else {
            (gain, offset)
        };
        iterations += 1;
        hm = next;
        (gain, offset) = (g2, o2);
        let step = (d[0].abs() + d[1].abs() + d[3].abs() + d[4].abs() + d[6].abs() + d[7].abs())
            * radius
            + d[2].hypot(d[5]);
        if step < p.tol_px {
            break;
        }
    }
    RefinedH {
        h: hm,
        gain,
        offset,
        iterations,
    }
}

/// The least-squares similarity `q ≈ ξ + a·p` (`a = (1/κ)e^{−iθ}`) from current pixels `p` to
/// the key pixels `q = H⁻¹p`, over a grid of the current pixels whose key point lies in the
/// key's view; returned as the key → current [`Warp`]. `None` when H is singular or the
/// overlap holds fewer than 16 grid points.
pub(crate) fn similarity_of(hm: &Homography, w: usize, h: usize) -> Option<Warp> {
    let inv = invert(hm)?;
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (mut n, mut sp, mut sq) = (0.0f64, Complex64::new(0.0, 0.0), Complex64::new(0.0, 0.0));
    let (mut spp, mut sqp) = (0.0f64, Complex64::new(0.0, 0.0));
    let step = 4;
    for y in (0..h).step_by(step) {
        for x in (0..w).step_by(step) {
            let p = Complex64::new(x as f64 - cx, y as f64 - cy);
            let Some((qu, qv)) = apply(&inv, p.re, p.im) else {
                continue;
            };
            if qu.abs() > cx || qv.abs() > cy {
                continue;
            }
            let q = Complex64::new(qu, qv);
            n += 1.0;
            sp += p;
            sq += q;
            spp += p.norm_sqr();
            sqp += q * p.conj();
        }
    }
    if n < 16.0 {
        return None;
    }
    let (mp, mq) = (sp / n, sq / n);
    let var = spp / n - mp.norm_sqr();
    let a = (sqp / n - mq * mp.conj()) / var;
    let xi = mq - a * mp;
    // q = ξ + a·p  ⇔  p = q/a − ξ/a: b = 1/a, c = −ξ/a.
    let b = 1.0 / a;
    let c = -xi * b;
    (b.re.is_finite() && b.im.is_finite() && c.re.is_finite() && c.im.is_finite())
        .then_some(Warp { b, c })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn similarity_of_a_similarity_is_itself() {
        let w = Warp::from_feature(3.0, -5.0, 1.1, 0.4);
        let back = similarity_of(&from_warp(w), 64, 64).expect("fit");
        assert!((back.b - w.b).norm() < 1e-9 && (back.c - w.c).norm() < 1e-9);
    }

    #[test]
    fn inverse_times_matrix_is_identity() {
        let m = [1.1, 0.2, 3.0, -0.1, 0.9, -2.0, 1e-4, -2e-4, 1.0];
        let inv = invert(&m).expect("invertible");
        let id = mul(&m, &inv);
        let id = normalise(&id).expect("finite");
        for (k, v) in id.iter().enumerate() {
            let e = if k % 4 == 0 { 1.0 } else { 0.0 };
            assert!((v - e).abs() < 1e-12, "{id:?}");
        }
    }
}

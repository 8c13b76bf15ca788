//! Gauss-Newton refinement of the four similarity parameters on the image intensities
//! (inverse-compositional Lucas-Kanade), started from the POC estimate of Algorithm 1.
//!
//! This goes beyond the paper: the POC estimate is limited by the log-polar resolution for θ and
//! κ (Eq. 5), while the intensity residual is sensitive to all four parameters at once.
//!
//! The warp maps key pixel `q` (centred coordinates, as a complex number `u + iv`) to current
//! pixel `p = b·q + c`. With DESIGN §1, `g(p) = f(ξ + (1/κ)R(−θ)p)`, so `b = κ·e^{iθ}` and
//! `c = −b·ξ`.

use rustfft::num_complex::Complex64;

use crate::warp::bicubic;

/// The similarity warp key → current: `p = b·q + c` in centred complex coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Warp {
    pub(crate) b: Complex64,
    pub(crate) c: Complex64,
}

impl Warp {
    /// From the feature ξ (DESIGN §1).
    pub(crate) fn from_feature(xi_x: f64, xi_y: f64, inv_kappa: f64, theta: f64) -> Self {
        let b = Complex64::from_polar(1.0 / inv_kappa, theta);
        Self {
            b,
            c: -b * Complex64::new(xi_x, xi_y),
        }
    }

    /// Back to `(xi_x, xi_y, inv_kappa, theta)`.
    pub(crate) fn to_feature(self) -> (f64, f64, f64, f64) {
        let xi = -self.c / self.b;
        (xi.re, xi.im, 1.0 / self.b.norm(), self.b.arg())
    }
}

/// Key-side data of the refinement, built once per key image.
pub(crate) struct KeyGradients {
    /// Steepest-descent images `∇f·∂W/∂(α, β, cx, cy)` per key pixel (zero on the border).
    pub(crate) sd: Vec<[f32; 4]>,
}

impl KeyGradients {
    pub(crate) fn new(w: usize, h: usize) -> Self {
        Self {
            sd: vec![[0.0; 4]; w * h],
        }
    }

    /// Central-difference gradients of the key `f` times the Jacobian of the similarity warp at
    /// identity: `∂W/∂α = (u, v)`, `∂W/∂β = (−v, u)`, `∂W/∂c = I`.
    pub(crate) fn compute(&mut self, key: &[f32], w: usize, h: usize) {
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        for v in &mut self.sd {
            *v = [0.0; 4];
        }
        for y in 1..h - 1 {
            let vv = (y as f64 - cy) as f32;
            for x in 1..w - 1 {
                let uu = (x as f64 - cx) as f32;
                let i = y * w + x;
                let gx = 0.5 * (key[i + 1] - key[i - 1]);
                let gy = 0.5 * (key[i + w] - key[i - w]);
                self.sd[i] = [gx * uu + gy * vv, -gx * vv + gy * uu, gx, gy];
            }
        }
    }
}

/// Result of [`refine`].
pub(crate) struct Refined {
    pub(crate) warp: Warp,
    pub(crate) iterations: usize,
}

/// Runs at most `max_iter` inverse-compositional Gauss-Newton steps over every `stride`-th key
/// pixel in each direction; stops when the largest
/// pixel displacement of a step falls below `tol_px`. Returns the input warp unchanged when the
/// normal equations are singular or too few pixels overlap.
#[allow(
    clippy::too_many_arguments,
    reason = "internal; all plain numbers of one call"
)]
pub(crate) fn refine(
    key: &[f32],
    grads: &KeyGradients,
    cur: &[f32],
    w: usize,
    h: usize,
    start: Warp,
    max_iter: usize,
    tol_px: f64,
    stride: usize,
) -> Refined {
    let stride = stride.max(1);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let radius = (cx * cx + cy * cy).sqrt();
    let mut warp = start;
    let mut iterations = 0;
    for _ in 0..max_iter {
        let mut hess = [0.0f64; 10];
        let mut rhs = [0.0f64; 4];
        let mut n = 0usize;
        let (bx, by) = (warp.b.re, warp.b.im);
        for y in (1..h - 1).step_by(stride) {
            let v = y as f64 - cy;
            let mut row_h = [0.0f32; 10];
            let mut row_b = [0.0f32; 4];
            // p = b·q + c, advanced by `stride·b` per step along the row (pixel-index coords).
            let q0 = Complex64::new(1.0 - cx, v);
            let p0 = warp.b * q0 + warp.c;
            let (mut px, mut py) = (p0.re + cx, p0.im + cy);
            let (sx, sy) = (bx * stride as f64, by * stride as f64);
            for x in (1..w - 1).step_by(stride) {
                let sample = bicubic(cur, w, h, px, py);
                px += sx;
                py += sy;
                let Some(val) = sample else { continue };
                let i = y * w + x;
                let e = val - key[i];
                let s = grads.sd[i];
                n += 1;
                row_b[0] += s[0] * e;
                row_b[1] += s[1] * e;
                row_b[2] += s[2] * e;
                row_b[3] += s[3] * e;
                row_h[0] += s[0] * s[0];
                row_h[1] += s[0] * s[1];
                row_h[2] += s[0] * s[2];
                row_h[3] += s[0] * s[3];
                row_h[4] += s[1] * s[1];
                row_h[5] += s[1] * s[2];
                row_h[6] += s[1] * s[3];
                row_h[7] += s[2] * s[2];
                row_h[8] += s[2] * s[3];
                row_h[9] += s[3] * s[3];
            }
            for (a, b) in hess.iter_mut().zip(row_h) {
                *a += f64::from(b);
            }
            for (a, b) in rhs.iter_mut().zip(row_b) {
                *a += f64::from(b);
            }
        }
        if n < (w * h) / (10 * stride * stride) {
            break;
        }
        let Some(d) = solve4(&hess, &rhs) else { break };
        iterations += 1;
        // Inverse composition: W ← W ∘ W(Δ)⁻¹ with W(Δ)(q) = (1 + α + iβ)·q + (cx + i·cy).
        let dm = Complex64::new(1.0 + d[0], d[1]);
        let dt = Complex64::new(d[2], d[3]);
        let b = warp.b / dm;
        let c = warp.c - b * dt;
        if !(b.re.is_finite() && b.im.is_finite() && c.re.is_finite() && c.im.is_finite()) {
            break;
        }
        warp = Warp { b, c };
        let step = Complex64::new(d[0], d[1]).norm() * radius + dt.norm();
        if step < tol_px {
            break;
        }
    }
    Refined { warp, iterations }
}

/// Solves the symmetric 4x4 system given by its upper triangle (row-major packed) with
/// Gaussian elimination and partial pivoting; `None` when (numerically) singular.
fn solve4(hp: &[f64; 10], b: &[f64; 4]) -> Option<[f64; 4]> {
    let idx = [[0, 1, 2, 3], [1, 4, 5, 6], [2, 5, 7, 8], [3, 6, 8, 9]];
    let mut a = [[0.0f64; 5]; 4];
    for r in 0..4 {
        for c in 0..4 {
            a[r][c] = hp[idx[r][c]];
        }
        a[r][4] = b[r];
    }
    let scale = (0..4).map(|i| a[i][i].abs()).fold(0.0, f64::max);
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    for col in 0..4 {
        let piv = (col..4).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-12 * scale {
            return None;
        }
        a.swap(col, piv);
        let pivot_row = a[col];
        for row in a.iter_mut().skip(col + 1) {
            let f = row[col] / pivot_row[col];
            for (x, &p) in row.iter_mut().zip(&pivot_row).skip(col) {
                *x -= f * p;
            }
        }
    }
    let mut x = [0.0f64; 4];
    for r in (0..4).rev() {
        let mut s = a[r][4];
        for c in r + 1..4 {
            s -= a[r][c] * x[c];
        }
        x[r] = s / a[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warp_round_trips_the_feature() {
        let w = Warp::from_feature(3.5, -7.25, 1.1, 2.0);
        let (x, y, s, t) = w.to_feature();
        assert!((x - 3.5).abs() < 1e-12 && (y + 7.25).abs() < 1e-12);
        assert!((s - 1.1).abs() < 1e-12 && (t - 2.0).abs() < 1e-12);
    }

    #[test]
    fn solve4_solves_and_rejects_singular() {
        // H = diag(2, 3, 4, 5) plus a coupling.
        let hp = [2.0, 0.5, 0.0, 0.0, 3.0, 0.0, 0.0, 4.0, 0.0, 5.0];
        let x = solve4(&hp, &[2.5, 3.5, 8.0, 10.0]).unwrap_or([f64::NAN; 4]);
        let expect = [1.0, 1.0, 2.0, 2.0];
        for (a, b) in x.iter().zip(expect) {
            assert!((a - b).abs() < 1e-12);
        }
        assert!(solve4(&[0.0; 10], &[1.0; 4]).is_none());
    }
}

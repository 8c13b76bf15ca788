//! Projective refinement for a camera that does not look straight at the plane: the
//! inverse-compositional Gauss-Newton of [`crate::refine`] with the 8 parameters of a
//! homography (plus gain and offset), and the least-squares similarity of that homography over
//! the overlap, the 4-DOF part the control law uses.
//!
//! Why: under a tilt of a few degrees the scale changes across the view (±4 % at 5°, f = 300 px);
//! a similarity fitted to the intensities then weighs that change by where the texture is and
//! misses the geometric best similarity by up to 3 % in scale. Fitting the homography first and
//! then the similarity to its point correspondences removes that texture bias.

use std::sync::LazyLock;

use rustfft::num_complex::Complex64;

use crate::refine::{
    BLOCK, GridGeometry, KeyLevel, Moments, Params, Robust, Sample, Scratch, Warp, Weighting,
    add_block, block_weights, grid_bounds, push_reserved, robust_sigma, solve,
};
use crate::warp::{bicubic_inside, bicubic_inside_max};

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

/// Radial lens distortion shared by both views, in centred pixels: the ideal (pinhole) point of
/// a pixel `p` is `U(p) = p·(1 + k·|p|²/R²)`, `R` half the shorter side. The one-parameter
/// undistortion polynomial (the realism bank's own model; a calibrated camera is undistorted
/// before registration, `crate::calibration`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Radial {
    pub(crate) k: f64,
    inv_r2: f64,
    table: &'static RatioTable,
}

/// The largest |k| the refinement keeps ([`crate::MAX_LENS_K`]).
const MAX_RADIAL_K: f64 = crate::MAX_LENS_K;

impl Radial {
    pub(crate) fn new(k: f64, w: usize, h: usize) -> Self {
        let r = w.min(h) as f64 / 2.0;
        Self {
            k: k.clamp(-MAX_RADIAL_K, MAX_RADIAL_K),
            inv_r2: 1.0 / (r * r),
            table: ratio_table(),
        }
    }

    /// `U(p)`: the ideal point of pixel `(x, y)`.
    #[inline]
    pub(crate) fn undistort(&self, x: f64, y: f64) -> (f64, f64) {
        let s = 1.0 + self.k * (x * x + y * y) * self.inv_r2;
        (x * s, y * s)
    }

    /// `U⁻¹(p)`: the pixel of the ideal point `(x, y)`, `p = s·(x, y)` with `s + a·s³ = 1`,
    /// `a = k·|(x, y)|²/R²`, interpolated in [`ratio_table`] (beyond the table, its end
    /// value: such points lie outside the view).
    #[inline]
    pub(crate) fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let a = self.k * (x * x + y * y) * self.inv_r2;
        let t = ((a - RATIO_LO) * (RATIO_CELLS as f64 / (RATIO_HI - RATIO_LO)))
            .clamp(0.0, RATIO_CELLS as f64 - 1.0);
        let i = t as i32 as usize;
        let (s0, s1) = (self.table[i], self.table[i + 1]);
        let s = s0 + (t - i as f64) * (s1 - s0);
        (x * s, y * s)
    }
}

/// Range of `a` tabulated for [`Radial::distort`]: from the fold of `U` (`s + a·s³` stops
/// reaching 1 below a = −4/27) to beyond what a view's corners reach at |k| ≤ [`MAX_RADIAL_K`]
/// (|U(p)|² ≤ 3.1 R², a ≤ 0.37), in 4096 cells (32 KiB).
const RATIO_LO: f64 = -4.0 / 27.0;
const RATIO_HI: f64 = 0.6;
const RATIO_CELLS: usize = 4096;

type RatioTable = [f64; RATIO_CELLS + 1];

/// The root `s` near 1 of `s + a·s³ = 1` over [`RATIO_LO`, `RATIO_HI`], computed once.
/// Linear interpolation in it is within 3e-4 px of the root for every point that a 256²
/// view's corner reaches at |k| ≤ [`MAX_RADIAL_K`] (a ≥ −0.139; ~1e-6 px for |a| < 0.1), and
/// costs no division (Newton's method from 1 takes a chain of five).
fn ratio_table() -> &'static RatioTable {
    static TABLE: LazyLock<RatioTable> = LazyLock::new(|| {
        std::array::from_fn(|i| {
            // Just inside the fold at its end, where the root is double.
            let a = (RATIO_LO + (RATIO_HI - RATIO_LO) * i as f64 / RATIO_CELLS as f64)
                .max(RATIO_LO + 1e-9);
            let mut s = 1.0f64;
            for _ in 0..60 {
                s -= (s + a * s * s * s - 1.0) / (1.0 + 3.0 * a * s * s);
            }
            s
        })
    });
    &TABLE
}

/// The ratio `s` of [`Radial::distort`] (`s + a·s³ = 1`, `a = k·|p|²/R²`) in f32 and without
/// a table, for the fine level's positions loop to vectorise: three Newton steps from
/// `(1 + 2a)/(1 + 3a)` (which has the root's series to a², error 3a³). Within 1e-4 px of the
/// root at 225 px (a 256² view's corners) over `a` in `[−0.139, 0.6]`, f32's own rounding
/// there being ~3e-5 px (unit test); `a` is clamped to that range. Below it, nearer the fold
/// of `U` at −4/27 (the corners of a view wider than high), Newton's steps slow down:
/// [`sample_grid`] takes those points' ratio from [`Radial::distort`]'s table.
#[inline(always)]
fn distort_ratio(a: f32) -> f32 {
    let a = a.clamp(RATIO_FOLD_NEAR as f32, RATIO_HI as f32);
    let mut s = (1.0 + 2.0 * a) / (1.0 + 3.0 * a);
    for _ in 0..3 {
        s -= (s + a * s * s * s - 1.0) / (1.0 + 3.0 * a * s * s);
    }
    s
}

/// The lowest `a` of [`distort_ratio`]: just inside the fold of `U` at −4/27, where the root
/// is double and Newton's steps slow down; the farthest a 256² view's corner reaches at
/// |k| ≤ [`MAX_RADIAL_K`].
const RATIO_FOLD_NEAR: f64 = -0.139;

/// Result of [`refine_homography`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct RefinedH {
    pub(crate) h: Homography,
    /// The lens term it used, estimated or fixed (`None` without one).
    pub(crate) radial: Option<Radial>,
    pub(crate) gain: f64,
    pub(crate) offset: f64,
    pub(crate) iterations: usize,
}

/// As [`crate::refine::refine`], for a homography. `pairs` must hold the robust weighting's
/// state: the σ of the residuals carried over from the similarity levels.
///
/// With `lens` [`LensTerm::Estimate`] (from a start for [`Radial::k`]) the lens's radial
/// distortion is a ninth unknown, and with [`LensTerm::Fixed`] a known k: key pixel `q` is
/// compared with the current image at `U⁻¹(H·U(q))`. Its column of the normal
/// equations is the key gradient along the displacement a change of `k` makes, carried to the
/// key, `(q|q|² − A⁻¹·p|p|²)/R²` (`A` the affine part of H, `p = H·U(q)`; first order in `k`):
/// an approximate Jacobian, which changes the rate of convergence, not the solution the steps
/// converge to (the residual itself is always the exact model's).
#[allow(
    clippy::too_many_arguments,
    reason = "internal; all plain numbers of one call"
)]
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(crate) fn refine_homography(
    level: &KeyLevel,
    cur: &[f32],
    cur_usable: Option<&[bool]>,
    start: Homography,
    lens: LensTerm,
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
    let (mut radial, estimate_k) = match lens {
        LensTerm::None => (None, false),
        LensTerm::Estimate(k) => (Some(Radial::new(k, w, h)), true),
        LensTerm::Fixed(k) => (Some(Radial::new(k, w, h)), false),
    };
    let (mut gain, mut offset) = (gain0, offset0);
    let mut iterations = 0;
    scratch.occlusion.clear();
    let mut occlusion_looked = !p.occlusion;
    let (mut max_iter, mut it) = (p.max_iter, 0);
    let mut last_step = None;
    // The first step on every other grid pixel ([`THIN_FIRST_STEP_MIN_GRID`]).
    let thin_first = p.thin_first_step && level.grid.len() >= THIN_FIRST_STEP_MIN_GRID;
    while it < max_iter {
        let newton = last_step.is_some_and(|s| s < NEWTON_NEAR_PX);
        it += 1;
        let every = if it == 1 && thin_first { 2 } else { 1 };
        let total = sample_grid(
            level,
            cur,
            cur_usable,
            &hm,
            radial,
            p.margin.1,
            every,
            &mut scratch.grid,
            &mut scratch.samples,
        );
        scratch.occlusion.retain(&mut scratch.samples);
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
        let gm = &scratch.grid;
        let samples = &scratch.samples[..];
        let weighting = Weighting {
            robust: p.robust,
            sigma,
            newton,
            gain: gf,
            offset: of,
        };
        let (d, dk, moments) = match radial.filter(|_| estimate_k) {
            None => {
                let (d, m) = normal_step::<8>(level, samples, gm, weighting, inv_l);
                let Some(d) = d else {
                    break;
                };
                (d, 0.0, m)
            }
            Some(_) => {
                let (d9, m) = normal_step::<9>(level, samples, gm, weighting, inv_l);
                let Some(d9) = d9 else {
                    break;
                };
                let mut d = [0.0f64; 8];
                d.copy_from_slice(&d9[..8]);
                (d, d9[8], m)
            }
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
        // How far the step moves the view's corners, the farthest (the displacement of a
        // near-identity homography is largest there); a change dk of k moves a corner by
        // about dk·radius³/R².
        let step = [(-cx, -cy), (cx, -cy), (-cx, cy), (cx, cy)]
            .into_iter()
            .map(|(u, v)| apply(&dh, u, v).map_or(f64::INFINITY, |(x, y)| (x - u).hypot(y - v)))
            .fold(0.0, f64::max)
            + radial.map_or(0.0, |r| dk.abs() * radius.powi(3) * r.inv_r2);
        let done = converged(step, last_step, p.tol_px);
        last_step = Some(step);
        if let Some(rad) = &mut radial {
            *rad = Radial::new(rad.k + dk, w, h);
        }
        if done || it == max_iter {
            // Converged (or out of steps): once, the occluded blocks from this step's
            // residuals, and up to half the steps again without them.
            if !occlusion_looked {
                occlusion_looked = true;
                if scratch
                    .occlusion
                    .detect(level, &scratch.samples, gf, of, sigma)
                {
                    max_iter = max_iter.max(it + p.max_iter.div_ceil(2));
                    continue;
                }
            }
            break;
        }
    }
    RefinedH {
        h: hm,
        radial,
        gain,
        offset,
        iterations,
    }
}

/// Whether [`refine_homography`] has converged after a step that moved the view's corners by
/// `step` px (the step before it by `last`): below the tolerance `tol`, or near it (below
/// `2·tol`) and shrinking so fast that the next step, `step·(step/last)` at the last ratio, is
/// below it. Newton's steps shrink faster than linearly near the solution (the bench pair's:
/// 0.08, 0.012, 1e-4 px), and the ratio's prediction holds for any contraction at least as
/// fast as the last one; a step that settles at a ratio near 1 (a defocused pair's 0.8) still
/// stops below `tol`, or at most `tol/0.8` for that ratio. Measured (issue 16, with
/// [`THIN_FIRST_STEP_MIN_GRID`]): the bench pair's fourth step, 0.012 → 1e-4 px, is not taken.
fn converged(step: f64, last: Option<f64>, tol: f64) -> bool {
    step < tol || (step < 2.0 * tol && last.is_some_and(|l| step * step < tol * l))
}

/// From this many grid pixels on ([`KeyLevel::grid`]: 3200 at 256²), the fine level's first
/// step ([`Params::thin_first_step`]) samples every other one. That step starts where the
/// coarse level ended, 0.2-3 px from the fine level's solution (its images and model differ),
/// and only brings the later steps near it: their samples, all of the grid's, fix where the
/// refinement ends, and the half of at least 1024 is four times the level's floor of 256.
/// Measured (issue 16): the bench pair's first step 2895 → 1448 samples, its registration −4 %
/// (scratch loop, medians of 300 calls, eight alternated runs: 636-664 → 611-649 µs); the
/// realism bank 12.04 → 11.76 steps per pair with every condition's median within ±3 % (with
/// [`converged`]).
const THIN_FIRST_STEP_MIN_GRID: usize = 2048;

/// The largest corner displacement (px) of a step after which [`refine_homography`]'s steps
/// are Newton's for the robust loss: the Hessian weighs each sample by the loss's curvature
/// `ψ'(e)` ([`curvature`](crate::refine::curvature)) instead of the weight `ψ(e)/e` of
/// iteratively reweighted least squares. Both converge to the same solution (where
/// `Σ ψ(e)·J = 0`); IRLS's steps towards it shrink only linearly, by about `1 − E[ψ']/E[ψ/e]`
/// each (Tukey's: 0.35 per step on the bench pair, 4 steps to the tolerance; Newton's: 3). Not
/// from the start: far from the solution the curvature of Tukey's loss is negative over much of
/// the residuals, and a lens 0.06 off (`tests/calibration.rs`) ran to the coefficient's bound.
/// Measured (realism bank, issue 16): 13.61 → 13.16 steps per pair, every condition's success
/// and median as before.
const NEWTON_NEAR_PX: f64 = 0.5;

/// The radial lens term of [`refine_homography`]: none, one coefficient k estimated with the
/// homography from a start, or a known k applied to both views and not estimated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum LensTerm {
    None,
    Estimate(f64),
    Fixed(f64),
}

/// One weighted Gauss-Newton step's solution over `samples` (`gm` their grid geometry) and
/// the photometric moments; `None` for the step when the normal equations are singular. `N`
/// is 8 (the homography `ΔH = [[1+d0, d1, d2], [d3, 1+d4, d5], [d6/L, d7/L, 1]]`, its
/// Jacobian at identity at the ideal key point `(u, v)`, `∇f` the key's gradient) or 9 (and
/// the radial coefficient, whose key displacement is `gm.dqx, gm.dqy`); `inv_l` is `1/L`. With
/// Newton's steps ([`Weighting::newton`]) the Hessian weighs each sample by the robust loss's
/// curvature ([`crate::refine::curvature`]) instead of its weight ([`NEWTON_NEAR_PX`]); the
/// gradient `JᵀWe` is the same either way.
///
/// In blocks of [`BLOCK`] samples ([`block_weights`], [`add_block`]): first what each sample
/// needs gathered into columns (its values, key gradient and geometry), then, in loops over
/// whole columns, the weights and each sample's row `√h·J`, then the block's sums. Measured
/// (issue 16): a 9x9 outer product per sample held 90 partial sums, more than the registers,
/// and took 20 ns a sample; the weights and rows one sample at a time, ~6 ns of the ~7 left,
/// in column loops −28 µs a registration (min of 300 calls, 680 → 652 µs). Inlined always into
/// [`refine_homography`], so that it runs in that one's AVX2 build.
#[inline(always)]
fn normal_step<const N: usize>(
    level: &KeyLevel,
    samples: &[Sample],
    gm: &GridGeometry,
    weighting: Weighting,
    inv_l: f32,
) -> (Option<[f64; N]>, Moments) {
    let mut hess = [[0.0f64; N]; N];
    let mut rhs = [0.0f64; N];
    let mut cols = [[0.0f32; BLOCK]; N];
    let mut res = [0.0f32; BLOCK];
    let mut moments = Moments::default();
    let mut cur = [0.0f32; BLOCK];
    let mut key = [0.0f32; BLOCK];
    let mut gx = [0.0f32; BLOCK];
    let mut gy = [0.0f32; BLOCK];
    let mut u = [0.0f32; BLOCK];
    let mut v = [0.0f32; BLOCK];
    let mut dqx = [0.0f32; BLOCK];
    let mut dqy = [0.0f32; BLOCK];
    let mut sw = [0.0f32; BLOCK];
    for block in samples.chunks(BLOCK) {
        let m = block.len();
        for (j, s) in block.iter().enumerate() {
            let t = s.g as usize;
            cur[j] = s.v;
            (key[j], gx[j], gy[j]) = (level.grid_key[t], level.grid_gx[t], level.grid_gy[t]);
            u[j] = gm.uu[t];
            v[j] = gm.vu[t];
            if N == 9 {
                dqx[j] = gm.dqx[t];
                dqy[j] = gm.dqy[t];
            }
        }
        let (res, sw) = (&mut res[..m], &mut sw[..m]);
        block_weights(&weighting, &cur[..m], &key[..m], res, sw, &mut moments);
        let [c0, c1, c2, c3, c4, c5, c6, c7, rest @ ..] = &mut cols[..] else {
            unreachable!("N is 8 or 9");
        };
        for j in 0..m {
            let (sgx, sgy) = (sw[j] * gx[j], sw[j] * gy[j]);
            let (uj, vj) = (u[j], v[j]);
            let proj = -(sgx * uj + sgy * vj) * inv_l;
            (c0[j], c1[j], c2[j]) = (sgx * uj, sgx * vj, sgx);
            (c3[j], c4[j], c5[j]) = (sgy * uj, sgy * vj, sgy);
            (c6[j], c7[j]) = (proj * uj, proj * vj);
        }
        if let [c8, ..] = rest {
            for j in 0..m {
                c8[j] = -(sw[j] * gx[j] * dqx[j] + sw[j] * gy[j] * dqy[j]);
            }
        }
        add_block(&cols, &res[..m], &mut hess, &mut rhs);
    }
    (solve::<N, N>(&hess, &rhs), moments)
}

/// Samples the current image at `H·q` for the key pixels `q` of the level's grid
/// ([`KeyLevel::grid`]), every `every`-th of them (1: all), or at `U⁻¹(H·U(q))` with
/// `radial`; returns the number of grid pixels, sampled or not (outside the overlap).
///
/// In two passes: the positions (in f32, within 1e-4 px over a 256² view; branch-free, so the
/// loop vectorises), then the gather. One loop doing both, in f64 and with the ratio
/// table of [`Radial::distort`], took 55 ns a sample, these two 19 ns (issue 16).
#[allow(
    clippy::too_many_arguments,
    reason = "internal; all plain numbers of one call"
)]
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn sample_grid(
    level: &KeyLevel,
    cur: &[f32],
    cur_usable: Option<&[bool]>,
    hm: &Homography,
    radial: Option<Radial>,
    margin: usize,
    every: usize,
    geometry: &mut GridGeometry,
    out: &mut Vec<Sample>,
) -> usize {
    let n = level.grid.len();
    let gm = &mut *geometry;
    for col in [
        &mut gm.x,
        &mut gm.y,
        &mut gm.uu,
        &mut gm.vu,
        &mut gm.dqx,
        &mut gm.dqy,
        &mut gm.a,
    ] {
        col.resize(n, 0.0);
    }
    let hf = hm.map(|v| v as f32);
    // A⁻¹, the inverse of H's affine part (its projective row is ~1e-4/px), for the radial
    // column of the Jacobian.
    let det = hm[0] * hm[4] - hm[1] * hm[3];
    let ai = [hm[4] / det, -hm[1] / det, -hm[3] / det, hm[0] / det].map(|v| v as f32);
    // k = 0 is the plain homography (U and U⁻¹ the identity).
    let (k, ir2) = radial.map_or((0.0, 0.0), |r| (r.k as f32, r.inv_r2 as f32));
    let (gu, gv) = (&level.grid_u[..n], &level.grid_v[..n]);
    let (px, py) = (&mut gm.x[..n], &mut gm.y[..n]);
    let (ju, jv) = (&mut gm.uu[..n], &mut gm.vu[..n]);
    let (dx, dy) = (&mut gm.dqx[..n], &mut gm.dqy[..n]);
    let fold = &mut gm.a[..n];
    for t in 0..n {
        let (u, v) = (gu[t], gv[t]);
        let q2 = (u * u + v * v) * ir2;
        let (uu, vu) = (u * (1.0 + k * q2), v * (1.0 + k * q2));
        let z = hf[6] * uu + hf[7] * vu + hf[8];
        let rz = 1.0 / z;
        let x = (hf[0] * uu + hf[1] * vu + hf[2]) * rz;
        let y = (hf[3] * uu + hf[4] * vu + hf[5]) * rz;
        let p2 = (x * x + y * y) * ir2;
        fold[t] = k * p2;
        let r = distort_ratio(k * p2);
        px[t] = if z > 1e-6 { x * r } else { f32::NAN };
        py[t] = y * r;
        ju[t] = uu;
        jv[t] = vu;
        // ∂(key point)/∂k to first order: (q|q|² − A⁻¹·p|p|²)/R², p = H·U(q).
        let (ex, ey) = (x * p2, y * p2);
        dx[t] = u * q2 - (ai[0] * ex + ai[1] * ey);
        dy[t] = v * q2 - (ai[2] * ex + ai[3] * ey);
    }
    let (x_lo, y_lo, x_hi, y_hi) = cur_bounds(level, margin);
    let w = level.w;
    let (cx, cy) = ((w as f32 - 1.0) * 0.5, (level.h as f32 - 1.0) * 0.5);
    out.clear();
    // The ratio [`distort_ratio`] gave the points it clamped (below the fold's neighbourhood).
    let r_clamped = distort_ratio(RATIO_FOLD_NEAR as f32);
    let grid = level.grid.iter().zip(&gm.x).zip(&gm.y).enumerate();
    for (t, ((g, &px), &py)) in grid.step_by(every) {
        let (px, py) = match radial {
            Some(rad) if gm.a[t] < RATIO_FOLD_NEAR as f32 => {
                let (x, y) = (f64::from(px / r_clamped), f64::from(py / r_clamped));
                let (x, y) = rad.distort(x, y);
                (x as f32, y as f32)
            }
            _ => (px, py),
        };
        let inside = px >= x_lo && py >= y_lo && px <= x_hi && py <= y_hi;
        if !(inside && level.usable[g.i as usize]) {
            continue;
        }
        let (qx, qy) = (px + cx, py + cy);
        if let Some(m) = cur_usable
            && !m[(qy + 0.5) as i32 as usize * w + (qx + 0.5) as i32 as usize]
        {
            continue;
        }
        push_reserved(
            out,
            Sample {
                g: t as u32,
                i: g.i,
                x: g.x,
                y: g.y,
                v: bicubic_inside(cur, w, qx, qy),
            },
        );
    }
    n
}

/// The box of current-image positions (centred) a sample may take: `margin` px from the
/// border ([`grid_bounds`]), and within the bicubic support ([`bicubic_inside_max`]; at the
/// low end `lo − c` and its sum with `c` are exact, so a position at or above it is at or above
/// `lo ≥ 1`).
fn cur_bounds(level: &KeyLevel, margin: usize) -> (f32, f32, f32, f32) {
    let (w, h) = (level.w, level.h);
    let (_, (lo, hi_x, hi_y)) = grid_bounds(w, h, (1, margin));
    let (max_x, max_y) = bicubic_inside_max(w, h);
    let (hi_x, hi_y) = (hi_x.min(max_x), hi_y.min(max_y));
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    (
        (lo - cx) as f32,
        (lo - cy) as f32,
        (hi_x - cx) as f32,
        (hi_y - cy) as f32,
    )
}

/// The homography of a rigid camera mount tilted by `a` about the image's x axis and `b` about
/// its y axis, between two views related by the similarity `s = (b_re, b_im, c_re, c_im)`
/// of the untilted camera: `T·S·T⁻¹` with `T = K·Rx(a)·Ry(b)·K⁻¹`, K the pinhole of focal
/// length `f` px at the view's centre. The tilted camera's view is the untilted one's turned
/// about the camera centre (`T`), the same for both views of a rigid mount.
fn rigid_mount(p: &[f64; 6], f: f64) -> Option<Homography> {
    let (ca, sa) = (p[4].cos(), p[4].sin());
    let (cb, sb) = (p[5].cos(), p[5].sin());
    let r = mul(
        &[1.0, 0.0, 0.0, 0.0, ca, -sa, 0.0, sa, ca],
        &[cb, 0.0, sb, 0.0, 1.0, 0.0, -sb, 0.0, cb],
    );
    let t = mul(
        &mul(&[f, 0.0, 0.0, 0.0, f, 0.0, 0.0, 0.0, 1.0], &r),
        &[1.0 / f, 0.0, 0.0, 0.0, 1.0 / f, 0.0, 0.0, 0.0, 1.0],
    );
    let s = [p[0], -p[1], p[2], p[1], p[0], p[3], 0.0, 0.0, 1.0];
    normalise(&mul(&mul(&t, &s), &invert(&t)?))
}

/// The tilt (rad) of the rigid mount whose homography `T·S·T⁻¹` ([`rigid_mount`]) is nearest
/// to `hm` over a 9x9 grid of the `w x h` view (least squares in the current image, Gauss-
/// Newton from no tilt), and how many px the mapping moves per radian of tilt there (the
/// smaller of the two axes' RMS): the tilt is seen only through the motion between the views
/// (with none, `T·I·T⁻¹ = I` whatever the tilt). `None` when the fit fails.
pub(crate) fn rigid_tilt(hm: &Homography, w: usize, h: usize, f: f64) -> Option<(f64, f64)> {
    const SIDE: usize = 9;
    const POINTS: usize = SIDE * SIDE;
    let grid: [(f64, f64); POINTS] = std::array::from_fn(|k| {
        let (i, j) = ((k % SIDE) as f64, (k / SIDE) as f64);
        let last = (SIDE - 1) as f64;
        (
            (i / last - 0.5) * (w as f64 - 1.0),
            (j / last - 0.5) * (h as f64 - 1.0),
        )
    });
    let mut target = [(0.0, 0.0); POINTS];
    for (t, &(u, v)) in target.iter_mut().zip(&grid) {
        *t = apply(hm, u, v)?;
    }
    let residuals = |p: &[f64; 6], r: &mut [f64; 2 * POINTS]| -> Option<()> {
        let m = rigid_mount(p, f)?;
        for (k, (&(u, v), &(tu, tv))) in grid.iter().zip(&target).enumerate() {
            let (x, y) = apply(&m, u, v)?;
            r[2 * k] = x - tu;
            r[2 * k + 1] = y - tv;
        }
        Some(())
    };
    let jacobian = |p: &[f64; 6], j: &mut [[f64; 6]; 2 * POINTS]| -> Option<()> {
        let (mut rh, mut rl) = ([0.0; 2 * POINTS], [0.0; 2 * POINTS]);
        for k in 0..6 {
            let eps = match k {
                0 | 1 => 1e-7,
                2 | 3 => 1e-5,
                _ => 1e-6,
            };
            let (mut hi, mut lo) = (*p, *p);
            hi[k] += eps;
            lo[k] -= eps;
            residuals(&hi, &mut rh)?;
            residuals(&lo, &mut rl)?;
            for (row, (a, b)) in j.iter_mut().zip(rh.iter().zip(&rl)) {
                row[k] = (a - b) / (2.0 * eps);
            }
        }
        Some(())
    };
    let s = similarity_of(hm, None, w, h)?;
    let mut p = [s.b.re, s.b.im, s.c.re, s.c.im, 0.0, 0.0];
    let mut r = [0.0; 2 * POINTS];
    let mut j = [[0.0; 6]; 2 * POINTS];
    for _ in 0..10 {
        residuals(&p, &mut r)?;
        jacobian(&p, &mut j)?;
        let mut a = [[0.0f64; 6]; 6];
        let mut g = [0.0f64; 6];
        for (row, e) in j.iter().zip(&r) {
            for (rr, ar) in a.iter_mut().enumerate() {
                for (c, v) in ar.iter_mut().enumerate() {
                    *v += row[rr] * row[c];
                }
                g[rr] -= row[rr] * e;
            }
        }
        let d = solve::<6, 6>(&a, &g)?;
        for (pk, dk) in p.iter_mut().zip(d) {
            *pk += dk;
        }
        if d[4].hypot(d[5]) < 1e-7 {
            break;
        }
    }
    jacobian(&p, &mut j)?;
    let rms = |k: usize| (j.iter().map(|row| row[k] * row[k]).sum::<f64>() / POINTS as f64).sqrt();
    let tilt = (p[4].cos() * p[5].cos()).clamp(-1.0, 1.0).acos();
    tilt.is_finite().then_some((tilt, rms(4).min(rms(5))))
}

/// The least-squares similarity `q ≈ ξ + a·p` (`a = (1/κ)e^{−iθ}`) from current pixels `p` to
/// the key pixels `q = H⁻¹p`, over a grid of the current pixels whose key point lies in the
/// key's view; returned as the key → current [`Warp`]. `None` when H is singular or the
/// overlap holds fewer than 16 grid points.
///
/// The grid is [`SIMILARITY_GRID_STEP`] px apart (finer in a view under 256 px) and centred on
/// the view, so that its points stand evenly for the pixels around them. Against the fit over
/// every pixel, for a mount tilted by 5° under a lens of |k| ≤ 0.08, the view's corners are
/// within 0.013 px; a grid of 4 px from pixel 0 (1.5 px off the centre), as before, was
/// 0.026-0.071 px off in 4x the time (issue 16; unit test
/// `similarity_of_a_tilted_lens_view_matches_the_fit_over_every_pixel`).
///
/// With `radial`, the key pixels are `U⁻¹(H⁻¹·U(p))` ([`Radial`]): the similarity of the whole
/// estimated mapping, as the realism bank's truth is the similarity of the true one.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(crate) fn similarity_of(
    hm: &Homography,
    radial: Option<Radial>,
    w: usize,
    h: usize,
) -> Option<Warp> {
    let inv = invert(hm)?;
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (mut n, mut sp, mut sq) = (0.0f64, Complex64::new(0.0, 0.0), Complex64::new(0.0, 0.0));
    let (mut spp, mut sqp) = (0.0f64, Complex64::new(0.0, 0.0));
    // At least 32 points a side in a small view.
    let step = (w.min(h) / 32).clamp(1, SIMILARITY_GRID_STEP);
    let (nx, ny) = (w / step, h / step);
    // The centred grid's first point: (n − 1)/2 steps left of (above) the centre.
    let (ox, oy) = (
        (nx as f64 - 1.0) / 2.0 * step as f64,
        (ny as f64 - 1.0) / 2.0 * step as f64,
    );
    for y in 0..ny {
        for x in 0..nx {
            let p = Complex64::new((x * step) as f64 - ox, (y * step) as f64 - oy);
            let (pu, pv) = radial.map_or((p.re, p.im), |r| r.undistort(p.re, p.im));
            let Some((qu, qv)) = apply(&inv, pu, pv) else {
                continue;
            };
            let (qu, qv) = radial.map_or((qu, qv), |r| r.distort(qu, qv));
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

/// The spacing (px) of [`similarity_of`]'s grid in a view of 256 px and more.
const SIMILARITY_GRID_STEP: usize = 8;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::{curvature, weight};

    /// The least-squares similarity over every pixel of the view whose key point lies in the
    /// key's view (the realism bank's wording of its truth, in this fit's direction), summed
    /// plainly: the oracle of [`similarity_of`]'s grid.
    fn similarity_over_every_pixel(hm: &Homography, lens: Radial, w: usize, h: usize) -> Warp {
        let inv = invert(hm).unwrap_or([0.0; 9]);
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let (mut p, mut q) = (Vec::new(), Vec::new());
        for y in 0..h {
            for x in 0..w {
                let (u, v) = lens.undistort(x as f64 - cx, y as f64 - cy);
                let Some((ku, kv)) = apply(&inv, u, v) else {
                    continue;
                };
                let (ku, kv) = lens.distort(ku, kv);
                if ku.abs() <= cx && kv.abs() <= cy {
                    p.push(Complex64::new(x as f64 - cx, y as f64 - cy));
                    q.push(Complex64::new(ku, kv));
                }
            }
        }
        let n = p.len() as f64;
        let (mp, mq) = (
            p.iter().sum::<Complex64>() / n,
            q.iter().sum::<Complex64>() / n,
        );
        let var = p.iter().map(|p| (p - mp).norm_sqr()).sum::<f64>();
        let a = p
            .iter()
            .zip(&q)
            .map(|(p, q)| (q - mq) * (p - mp).conj())
            .sum::<Complex64>()
            / var;
        let b = 1.0 / a;
        Warp {
            b,
            c: -(mq - a * mp) * b,
        }
    }

    #[test]
    fn similarity_of_a_tilted_lens_view_matches_the_fit_over_every_pixel() {
        let (n, f) = (256usize, 300.0);
        let sim = Complex64::from_polar(1.1, 0.3);
        for (ta, tb) in [(5.0f64, 0.0f64), (3.0, -4.0)] {
            let hm = rigid_mount(
                &[sim.re, sim.im, 12.0, -7.0, ta.to_radians(), tb.to_radians()],
                f,
            )
            .unwrap_or([0.0; 9]);
            for k in [0.0, -0.08, 0.08] {
                let lens = Radial::new(k, n, n);
                let radial = (k != 0.0).then_some(lens);
                let got = similarity_of(&hm, radial, n, n).expect("fit");
                let want = similarity_over_every_pixel(&hm, lens, n, n);
                // How far the two similarities take a corner of the view apart.
                let corner = 0.5 * (n as f64 - 1.0) * std::f64::consts::SQRT_2;
                let d = (got.b - want.b).norm() * corner + (got.c - want.c).norm();
                assert!(d < 0.02, "tilt ({ta}, {tb})°, k {k}: {d:.4} px");
            }
        }
    }

    #[test]
    fn similarity_of_a_similarity_is_itself() {
        let w = Warp::from_feature(3.0, -5.0, 1.1, 0.4);
        let back = similarity_of(&from_warp(w), None, 64, 64).expect("fit");
        assert!((back.b - w.b).norm() < 1e-9 && (back.c - w.c).norm() < 1e-9);
    }

    #[test]
    fn radial_distort_inverts_undistort_over_the_view_and_similarity_of_follows_it() {
        for k in [-MAX_RADIAL_K, -0.07, 0.0, 0.05, MAX_RADIAL_K] {
            let r = Radial::new(k, 256, 256);
            for (x, y) in [(0.0, 0.0), (127.5, 127.5), (-127.5, 60.0), (30.0, -100.0)] {
                let (ux, uy) = r.undistort(x, y);
                let (bx, by) = r.distort(ux, uy);
                assert!(
                    (bx - x).hypot(by - y) < 3e-4,
                    "k {k}: ({x}, {y}) → ({bx}, {by})"
                );
            }
        }
        // Identity H under a lens: the mapping is the identity whatever k, and so is its
        // similarity; a similarity H under a lens is not a similarity, its fit differs.
        let id = similarity_of(
            &from_warp(Warp::from_feature(0.0, 0.0, 1.0, 0.0)),
            None,
            64,
            64,
        )
        .expect("fit");
        let lens = Some(Radial::new(0.1, 64, 64));
        let same = similarity_of(
            &from_warp(Warp::from_feature(0.0, 0.0, 1.0, 0.0)),
            lens,
            64,
            64,
        )
        .expect("fit");
        // (to the interpolation of the lens's inverse: 3e-4 px at a 256² view's corner).
        assert!((same.b - id.b).norm() < 1e-5 && (same.c - id.c).norm() < 1e-4);
        let w = Warp::from_feature(3.0, -5.0, 1.1, 0.4);
        let bent = similarity_of(&from_warp(w), lens, 64, 64).expect("fit");
        assert!((bent.b - w.b).norm() > 1e-3, "{bent:?} vs {w:?}");
    }

    #[test]
    fn rigid_tilt_recovers_a_mounts_tilt_and_sees_none_without_motion() {
        let f = 300.0;
        // Tilts of 3° and 1.5° in two directions, a similarity of 1/κ 1.1, 20° and 12 px.
        for (a, b) in [(3.0f64, 0.0f64), (1.2, -0.9)] {
            let (a, b) = (a.to_radians(), b.to_radians());
            let sim = Complex64::from_polar(1.1, 20f64.to_radians());
            let hm = rigid_mount(&[sim.re, sim.im, 12.0, -7.0, a, b], f).unwrap_or([0.0; 9]);
            let (tilt, px_per_rad) = rigid_tilt(&hm, 256, 256, f).unwrap_or((f64::NAN, 0.0));
            let truth = (a.cos() * b.cos()).acos();
            assert!((tilt - truth).abs() < 1e-4, "{tilt} vs {truth}");
            assert!(px_per_rad.to_radians() > 1.0, "{px_per_rad}");
        }
        // No motion: every tilt gives the identity; the fit has nothing to go on (singular)
        // or reports no sensitivity.
        let hm = rigid_mount(&[1.0, 0.0, 0.0, 0.0, 0.05, 0.0], f).unwrap_or([0.0; 9]);
        let fit = rigid_tilt(&hm, 256, 256, f);
        assert!(
            fit.is_none_or(|(_, px_per_rad)| px_per_rad < 1e-3),
            "{fit:?}"
        );
    }

    #[test]
    fn the_f32_distortion_ratio_is_the_root_within_a_ten_thousandth_of_a_pixel() {
        let root = |a: f64| {
            let mut s = 1.0f64;
            for _ in 0..100 {
                s -= (s + a * s * s * s - 1.0) / (1.0 + 3.0 * a * s * s);
            }
            s
        };
        let n = 20_000;
        let worst = (0..=n)
            .map(|j| {
                let a =
                    RATIO_FOLD_NEAR + (RATIO_HI - RATIO_FOLD_NEAR) * f64::from(j) / f64::from(n);
                (f64::from(distort_ratio(a as f32)) - root(a)).abs() * 225.0
            })
            .fold(0.0, f64::max);
        assert!(worst < 1e-4, "{worst} px");
        // Beyond the fold, the ratio is that of the range's end, as the table's.
        assert!((distort_ratio(-0.2) - distort_ratio(RATIO_FOLD_NEAR as f32)).abs() < 1e-7);
    }

    #[test]
    fn the_fine_level_samples_where_the_f64_model_says_up_to_a_wide_views_corners() {
        // A wide view (R half its height, the corners at |p|² = 3.8 R²) and lenses whose
        // corners come near the fold of U (a = k·|p|²/R² below −0.139 at k = −0.1 and −0.05,
        // where the f32 ratio hands over to the table), a slight homography; the current image
        // a ramp in x, which the bicubic reproduces exactly: each sample's value is its column.
        let (w, h) = (320usize, 192usize);
        let mut level = KeyLevel::new(w, h, crate::refine::grid_pixels(w, h, 3));
        for (i, v) in level.rkey.iter_mut().enumerate() {
            *v = ((i * 7919) % 251) as f32;
        }
        level.compute_gradients();
        level.keep_strongest(1.0, 3, 1);
        let cur: Vec<f32> = (0..w * h).map(|i| (i % w) as f32).collect();
        let hm: Homography = [1.01, 0.02, 1.5, -0.01, 0.99, -0.7, 2e-5, -1e-5, 1.0];
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let mut scratch = Scratch::new(w, h, level.grid.len());
        for k in [-0.1, -0.05, 0.0, 0.08] {
            let rad = Radial::new(k, w, h);
            sample_grid(
                &level,
                &cur,
                None,
                &hm,
                Some(rad),
                1,
                1,
                &mut scratch.grid,
                &mut scratch.samples,
            );
            assert!(scratch.samples.len() > level.grid.len() / 2, "k {k}");
            let worst = scratch
                .samples
                .iter()
                .map(|s| {
                    let (u, v) = rad.undistort(f64::from(s.x) - cx, f64::from(s.y) - cy);
                    let (pu, pv) = apply(&hm, u, v).unwrap_or((f64::NAN, f64::NAN));
                    let (px, _) = rad.distort(pu, pv);
                    (f64::from(s.v) - (px + cx)).abs()
                })
                .fold(0.0, f64::max);
            assert!(worst < 2e-3, "k {k}: {worst} px");
        }
    }

    /// [`converged`]: below the tolerance; near it, only when the last ratio predicts the
    /// next step below it; never from a prediction without a step before, or far from `tol`.
    #[test]
    fn convergence_is_the_tolerance_or_a_next_step_predicted_below_it() {
        let tol = 0.01;
        assert!(converged(0.009, None, tol));
        assert!(converged(0.009, Some(0.005), tol));
        // The bench pair's third step after its second: next ≈ 0.0019 px.
        assert!(converged(0.0124, Some(0.082), tol));
        // Settling slowly (ratio 0.95): the next step would be 0.0118 px.
        assert!(!converged(0.0124, Some(0.013), tol));
        assert!(!converged(0.015, None, tol));
        // Beyond twice the tolerance, however fast the steps shrink.
        assert!(!converged(0.021, Some(100.0), tol));
    }

    /// A textured 256² key level (grid as the registrar builds it: the strongest half, stride
    /// 3) and a current image of the same texture under `hm`, both rendered from the formula,
    /// the current one with a camera's noise.
    fn textured_pair(hm: &Homography) -> (KeyLevel, Vec<f32>) {
        let (w, h) = (256usize, 256usize);
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let tex = |u: f64, v: f64| {
            40.0 * (0.31 * u + 0.07 * v).sin()
                + 30.0 * (0.23 * v - 0.11 * u).cos()
                + 20.0 * (0.17 * u + 0.29 * v).sin()
        };
        let mut level = KeyLevel::new(w, h, crate::refine::grid_pixels(w, h, 3));
        for (i, v) in level.rkey.iter_mut().enumerate() {
            *v = tex((i % w) as f64 - cx, (i / w) as f64 - cy) as f32;
        }
        level.compute_gradients();
        level.keep_strongest(0.5, 3, 8);
        let inv = invert(hm).unwrap_or([0.0; 9]);
        let cur = (0..w * h)
            .map(|i| {
                let (u, v) =
                    apply(&inv, (i % w) as f64 - cx, (i / w) as f64 - cy).unwrap_or((0.0, 0.0));
                // A camera's noise, ±2 levels (Tukey's σ then has residuals to measure).
                let noise = ((i * 7919) % 401) as f64 / 100.0 - 2.0;
                (tex(u, v) + noise) as f32
            })
            .collect();
        (level, cur)
    }

    /// [`sample_grid`] with `every` = 2 samples the even grid pixels of `every` = 1, and to
    /// the same values.
    #[test]
    fn every_other_grid_pixel_is_the_even_half_of_the_grid() {
        let hm: Homography = [1.02, 0.03, 2.5, -0.03, 1.02, -1.5, 1e-5, -2e-5, 1.0];
        let (level, cur) = textured_pair(&hm);
        let mut scratch = Scratch::new(256, 256, level.grid.len());
        let mut run = |every| {
            sample_grid(
                &level,
                &cur,
                None,
                &hm,
                None,
                8,
                every,
                &mut scratch.grid,
                &mut scratch.samples,
            );
            scratch
                .samples
                .iter()
                .map(|s| (s.g, s.v))
                .collect::<Vec<_>>()
        };
        let (all, half) = (run(1), run(2));
        let even: Vec<_> = all.iter().copied().filter(|&(g, _)| g % 2 == 0).collect();
        assert!(half.len() > 1000, "{} samples", half.len());
        assert_eq!(half, even);
    }

    /// The fine level's first step on every other grid pixel ([`THIN_FIRST_STEP_MIN_GRID`])
    /// ends where the steps on all of them end: the later steps, on the whole grid, fix the
    /// end point.
    #[test]
    fn a_thinned_first_step_ends_where_the_whole_grid_does() {
        let truth: Homography = [1.02, 0.03, 2.5, -0.03, 1.02, -1.5, 1e-5, -2e-5, 1.0];
        let (level, cur) = textured_pair(&truth);
        assert!(
            level.grid.len() >= THIN_FIRST_STEP_MIN_GRID,
            "{}",
            level.grid.len()
        );
        let mut scratch = Scratch::new(256, 256, level.grid.len());
        // 1.5 px and 0.3 % of scale away, as the coarse level may leave it.
        let start: Homography = [1.023, 0.03, 4.0, -0.03, 1.023, -1.0, 0.0, 0.0, 1.0];
        let mut run = |thin_first_step| {
            let p = Params {
                max_iter: 8,
                tol_px: 0.01,
                stride: 3,
                robust: Robust::Tukey,
                photometric: true,
                margin: (8, 8),
                occlusion: false,
                thin_first_step,
            };
            refine_homography(
                &level,
                &cur,
                None,
                start,
                LensTerm::None,
                1.0,
                0.0,
                p,
                &mut scratch,
            )
        };
        let (thin, whole) = (run(true), run(false));
        let corners = |a: &Homography, b: &Homography| {
            [
                (-127.5, -127.5),
                (127.5, -127.5),
                (-127.5, 127.5),
                (127.5, 127.5),
            ]
            .into_iter()
            .map(|(u, v)| {
                let (p, q) = (
                    apply(a, u, v).unwrap_or((f64::NAN, 0.0)),
                    apply(b, u, v).unwrap_or((0.0, 0.0)),
                );
                (p.0 - q.0).hypot(p.1 - q.1)
            })
            .fold(0.0, f64::max)
        };
        assert!(
            corners(&whole.h, &truth) < 0.02,
            "whole grid: {:?}",
            whole.h
        );
        let apart = corners(&thin.h, &whole.h);
        // Bit for bit the same end point would mean the first step was not thinned.
        assert!(apart > 0.0, "the same path: the first step was not thinned");
        assert!(
            apart < 2e-3,
            "{apart} px apart: {:?} against {:?}",
            thin.h,
            whole.h
        );
    }

    /// [`normal_step`]'s blocks against the weighted normal equations summed plainly in f64,
    /// sample by sample: for both weightings of a step (Newton's too), on samples of which some
    /// lie beyond Tukey's rejection point, which must add nothing (Tukey's curvature formula is
    /// positive again there), over more than one block.
    #[test]
    fn normal_step_solves_the_weighted_equations_and_rejected_samples_add_nothing() {
        let (w, h) = (64usize, 64usize);
        let mut level = KeyLevel::new(w, h, 0);
        // A deterministic scatter of keys, gradients and geometry.
        let r = crate::refine::test_scatter;
        for i in 0..w * h {
            level.rkey[i] = 20.0 * r(i, 1.3);
            level.sd[i] = [0.0, 0.0, 10.0 * r(i, 2.1), 10.0 * r(i, 3.7)];
        }
        let n = 700;
        // Grid pixel t is key pixel (t·5) mod (w·h): its key and gradients are the grid's.
        for t in 0..n {
            let i = (t * 5) % (w * h);
            level.push_grid(i % w, i / w);
        }
        let col = |k: f32| (0..n).map(|t| 100.0 * r(t, k)).collect::<Vec<f32>>();
        let gm = GridGeometry {
            x: vec![0.0; n],
            y: vec![0.0; n],
            uu: col(4.3),
            vu: col(5.9),
            dqx: col(6.1),
            dqy: col(7.3),
            a: vec![0.0; n],
        };
        let (gf, of, sigma, inv_l) = (1.1f32, 0.5f32, 2.0f32, 1.0f32 / 90.0);
        // Every seventh residual 20σ: rejected by Tukey's weight.
        let samples: Vec<Sample> = (0..n)
            .map(|t| {
                let i = (t * 5) % (w * h);
                let e = if t % 7 == 0 { 40.0 } else { 3.0 * r(t, 8.9) };
                Sample {
                    i: i as u32,
                    x: 0,
                    y: 0,
                    g: t as u32,
                    v: (level.rkey[i] + e - of) / gf,
                }
            })
            .collect();
        for newton in [false, true] {
            let weighting = Weighting {
                robust: Robust::Tukey,
                sigma,
                newton,
                gain: gf,
                offset: of,
            };
            let (got, _) = normal_step::<9>(&level, &samples, &gm, weighting, inv_l);
            let got = got.expect("regular");
            let mut hess = [[0.0f64; 9]; 9];
            let mut rhs = [0.0f64; 9];
            let mut rejected = 0;
            for s in &samples {
                let (i, t) = (s.i as usize, s.g as usize);
                let e = gf * s.v + of - level.rkey[i];
                let wt = weight(Robust::Tukey, e, sigma);
                if wt == 0.0 {
                    rejected += 1;
                    continue;
                }
                let hw = if newton {
                    curvature(Robust::Tukey, e, sigma, wt)
                } else {
                    wt
                };
                let (gx, gy) = (f64::from(level.sd[i][2]), f64::from(level.sd[i][3]));
                let (u, v) = (f64::from(gm.uu[t]), f64::from(gm.vu[t]));
                let proj = -(gx * u + gy * v) * f64::from(inv_l);
                let dk = -(gx * f64::from(gm.dqx[t]) + gy * f64::from(gm.dqy[t]));
                let j = [
                    gx * u,
                    gx * v,
                    gx,
                    gy * u,
                    gy * v,
                    gy,
                    proj * u,
                    proj * v,
                    dk,
                ];
                for a in 0..9 {
                    rhs[a] += f64::from(wt) * j[a] * f64::from(e);
                    for b in a..9 {
                        hess[a][b] += f64::from(hw) * j[a] * j[b];
                    }
                }
            }
            assert_eq!(rejected, n.div_ceil(7));
            let want = solve::<9, 9>(&hess, &rhs).expect("regular");
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (g - w).abs() <= 1e-4 * w.abs().max(1e-3),
                    "newton {newton}: {got:?} against {want:?}"
                );
            }
        }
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

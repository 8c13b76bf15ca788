//! Gauss-Newton refinement of the four similarity parameters on the image intensities
//! (inverse-compositional Lucas-Kanade), started from the POC estimate of Algorithm 1.
//!
//! This goes beyond the paper: the POC estimate is limited by the log-polar resolution for θ and
//! κ (Eq. (5)), while the intensity residual is sensitive to all four parameters at once.
//!
//! What a real camera adds is handled here too: a gain and an offset between the two images are
//! estimated with the motion (as the enhanced correlation coefficient method does, so lighting
//! changes do not pull the geometry), residuals are weighted robustly (Huber then Tukey IRLS, so
//! an occluder or a fixed gripper stops pulling), and the refinement runs coarse to fine (a
//! half-resolution level first widens the basin for blurred or poorly started pairs).
//!
//! The warp maps key pixel `q` (centred coordinates, as a complex number `u + iv`) to current
//! pixel `p = b·q + c`. With DESIGN §1, `g(p) = f(ξ + (1/κ)R(−θ)p)`, so `b = κ·e^{iθ}` and
//! `c = −b·ξ`.

use rustfft::num_complex::Complex64;

use crate::occlusion::Occlusion;
use crate::warp::{bicubic_inside, bicubic_inside_max, bilinear_inside};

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

    /// The same warp on a level `factor` times smaller (centred coordinates scale with it).
    pub(crate) fn scaled(self, factor: f64) -> Self {
        Self {
            b: self.b,
            c: self.c / factor,
        }
    }
}

/// One image level of the refinement: the key, the representation of it that the refinement
/// compares, that one's steepest-descent images, and which key pixels may be used (`false`
/// under the caller's mask).
pub(crate) struct KeyLevel {
    pub(crate) w: usize,
    pub(crate) h: usize,
    /// The key's intensities (what [`quality`] correlates).
    pub(crate) key: Vec<f32>,
    /// What [`refine`] compares: the key high-passed (`crate::filter::high_pass`), or the key.
    pub(crate) rkey: Vec<f32>,
    /// Steepest-descent images `∇f·∂W/∂(α, β, cx, cy)` per key pixel (zero on the border).
    pub(crate) sd: Vec<[f32; 4]>,
    /// Pixels the caller did not mask.
    pub(crate) usable: Vec<bool>,
    /// Whether the refinement samples only the key pixels marked in `strong` (false: all; see
    /// [`KeyLevel::keep_strongest`]).
    pub(crate) selective: bool,
    /// The grid pixels kept by [`KeyLevel::keep_strongest`] (allocated once).
    strong: Vec<bool>,
    /// The same grid pixels in row order, for the projective fine level (`crate::homography`),
    /// which walks them without reading `strong`; their centred coordinates `x − cx` and
    /// `y − cy` in `grid_u` and `grid_v` (columns of their own: the positions' loop
    /// vectorises).
    pub(crate) grid: Vec<GridPixel>,
    pub(crate) grid_u: Vec<f32>,
    pub(crate) grid_v: Vec<f32>,
    /// The same pixels' `rkey` and gradients `gx`, `gy` (`sd`'s last two), in grid order: the
    /// fine level's normal equations read them in the order of its samples, where gathering
    /// them from the whole level's `rkey` and `sd` (1 MiB at 256²) missed the cache.
    pub(crate) grid_key: Vec<f32>,
    pub(crate) grid_gx: Vec<f32>,
    pub(crate) grid_gy: Vec<f32>,
}

/// The most pixels of a `w x h` level's refinement grid at `stride`: every `stride`-th column and
/// row, whatever the margin.
pub(crate) fn grid_pixels(w: usize, h: usize, stride: usize) -> usize {
    let s = stride.max(1);
    w.div_ceil(s) * h.div_ceil(s)
}

/// A key pixel of [`KeyLevel::grid`]: its index `y·w + x`, column and row.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GridPixel {
    pub(crate) i: u32,
    pub(crate) x: u16,
    pub(crate) y: u16,
}

impl KeyLevel {
    /// A `w x h` level whose [`KeyLevel::grid`] holds up to `grid_capacity` pixels
    /// ([`grid_pixels`]; 0 for a level that is not refined projectively).
    pub(crate) fn new(w: usize, h: usize, grid_capacity: usize) -> Self {
        Self {
            w,
            h,
            key: vec![0.0; w * h],
            rkey: vec![0.0; w * h],
            sd: vec![[0.0; 4]; w * h],
            usable: vec![true; w * h],
            selective: false,
            strong: vec![true; w * h],
            grid: Vec::with_capacity(grid_capacity),
            grid_u: Vec::with_capacity(grid_capacity),
            grid_v: Vec::with_capacity(grid_capacity),
            grid_key: Vec::with_capacity(grid_capacity),
            grid_gx: Vec::with_capacity(grid_capacity),
            grid_gy: Vec::with_capacity(grid_capacity),
        }
    }

    /// Gradients of the refinement's key `rkey` ([`derivative`]) times the Jacobian of the
    /// similarity warp at identity: `∂W/∂α = (u, v)`, `∂W/∂β = (−v, u)`, `∂W/∂c = I`.
    pub(crate) fn compute_gradients(&mut self) {
        let (w, h) = (self.w, self.h);
        let key = &self.rkey;
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        for v in &mut self.sd {
            *v = [0.0; 4];
        }
        for y in 1..h - 1 {
            let vv = (y as f64 - cy) as f32;
            for x in 1..w - 1 {
                let uu = (x as f64 - cx) as f32;
                let i = y * w + x;
                let gx = derivative(key, i, 1, x.min(w - 1 - x));
                let gy = derivative(key, i, w, y.min(h - 1 - y));
                self.sd[i] = [gx * uu + gy * vv, -gx * vv + gy * uu, gx, gy];
            }
        }
        self.selective = false;
    }

    /// Whether key pixel `i` is left out by a `selective` sampling ([`KeyLevel::keep_strongest`];
    /// never without: the default whole grid reads no flag for it).
    #[inline]
    pub(crate) fn weak(&self, i: usize, selective: bool) -> bool {
        selective && !self.strong[i]
    }

    /// Marks in `strong` the `fraction` of the refinement's grid (every `stride`-th pixel from
    /// `margin` in) with the strongest gradient `gx² + gy²` in each block of
    /// [`STRONG_BLOCK`]² grid pixels, so that the kept pixels stay spread over the view as the
    /// grid is (a threshold over the whole grid can leave them clustered where the texture is
    /// strongest, which conditions scale and rotation worse); never fewer than
    /// [`MIN_STRONG_SAMPLES`] in all. Sets [`KeyLevel::selective`] and lists the kept pixels
    /// in [`KeyLevel::grid`]. Call after [`KeyLevel::compute_gradients`]; allocates nothing.
    pub(crate) fn keep_strongest(&mut self, fraction: f64, stride: usize, margin: usize) {
        self.mark_strongest(fraction, stride, margin);
        let (w, h) = (self.w, self.h);
        let st = stride.max(1);
        let m = margin.clamp(1, w.min(h) / 4);
        self.clear_grid();
        for y in (m..h - m).step_by(st) {
            for x in (m..w - m).step_by(st) {
                if !self.weak(y * w + x, self.selective) {
                    self.push_grid(x, y);
                }
            }
        }
    }

    /// Empties [`KeyLevel::grid`] and its columns.
    fn clear_grid(&mut self) {
        self.grid.clear();
        self.grid_u.clear();
        self.grid_v.clear();
        self.grid_key.clear();
        self.grid_gx.clear();
        self.grid_gy.clear();
    }

    /// Appends key pixel `(x, y)` to [`KeyLevel::grid`] and its columns (from `rkey` and `sd`
    /// as they are now).
    pub(crate) fn push_grid(&mut self, x: usize, y: usize) {
        let (w, h) = (self.w, self.h);
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let i = y * w + x;
        self.grid.push(GridPixel {
            i: i as u32,
            x: x as u16,
            y: y as u16,
        });
        self.grid_u.push((x as f64 - cx) as f32);
        self.grid_v.push((y as f64 - cy) as f32);
        self.grid_key.push(self.rkey[i]);
        let [_, _, gx, gy] = self.sd[i];
        self.grid_gx.push(gx);
        self.grid_gy.push(gy);
    }

    /// [`KeyLevel::keep_strongest`]'s selection into `strong` and `selective`.
    fn mark_strongest(&mut self, fraction: f64, stride: usize, margin: usize) {
        self.selective = false;
        if fraction >= 1.0 {
            return;
        }
        let (w, h) = (self.w, self.h);
        let st = stride.max(1);
        let m = margin.clamp(1, w.min(h) / 4);
        let (xs, ys) = ((m..w - m).step_by(st), (m..h - m).step_by(st));
        let (nx, ny) = (xs.len(), ys.len());
        let n = nx * ny;
        let share = fraction.max(n.min(MIN_STRONG_SAMPLES) as f64 / n.max(1) as f64);
        if share >= 1.0 {
            return;
        }
        let mut energies = [(0.0f32, 0usize); STRONG_BLOCK * STRONG_BLOCK];
        for by in (0..ny).step_by(STRONG_BLOCK) {
            for bx in (0..nx).step_by(STRONG_BLOCK) {
                let mut count = 0;
                for gy in by..(by + STRONG_BLOCK).min(ny) {
                    for gx in bx..(bx + STRONG_BLOCK).min(nx) {
                        let i = (m + gy * st) * w + m + gx * st;
                        energies[count] = (energy(&self.sd[i]), i);
                        count += 1;
                    }
                }
                let block = &mut energies[..count];
                block.sort_unstable_by(|a, b| b.0.total_cmp(&a.0));
                let keep = (share * count as f64).ceil() as usize;
                for (k, &(_, i)) in block.iter().enumerate() {
                    self.strong[i] = k < keep;
                }
            }
        }
        self.selective = true;
    }
}

/// The derivative of `img` at pixel `i` along the axis whose neighbours are `step` apart, the
/// pixel `edge` ≥ 1 pixels from the nearer end of that axis: the fourth-order central
/// difference `(8·(f₊₁ − f₋₁) − (f₊₂ − f₋₂))/12`, and the second-order `(f₊₁ − f₋₁)/2` on the
/// pixels next to the border.
///
/// Why the fourth order: the second-order difference of a texture of ω rad/px is its
/// derivative times `sin ω / ω` (0.90 at 0.8 rad/px), the fourth-order one times
/// `(8·sin ω − sin 2ω)/(6ω)` (0.987). The key's gradient is the Jacobian of every Gauss-Newton
/// step, and the current image is sampled by a bicubic that follows such a texture: a Jacobian
/// 10 % short made each step overshoot by that much. Measured (issue 16, the bench pair,
/// least squares): the lens column's sensitivity by finite differences of the sampled image
/// was 1.105 times the analytic one (1.02 with this), the steps alternated in sign shrinking
/// by ~0.11 each, 4 steps to the tolerance (3 with this).
#[inline]
fn derivative(img: &[f32], i: usize, step: usize, edge: usize) -> f32 {
    let near = img[i + step] - img[i - step];
    if edge >= 2 {
        (8.0 * near - (img[i + 2 * step] - img[i - 2 * step])) * (1.0 / 12.0)
    } else {
        0.5 * near
    }
}

/// Side, in grid pixels, of the blocks within which [`KeyLevel::keep_strongest`] ranks the
/// gradients (4: 12 px at stride 3, 8 of 16 kept at one half).
pub(crate) const STRONG_BLOCK: usize = 4;

/// The squared key gradient `gx² + gy²` of a pixel's steepest-descent entry.
#[inline]
fn energy(sd: &[f32; 4]) -> f32 {
    sd[2] * sd[2] + sd[3] * sd[3]
}

/// The fewest grid pixels [`KeyLevel::keep_strongest`] keeps (all of a smaller grid): the
/// estimate's scatter goes as one over the square root of the samples, and with half of a
/// 128² view's grid (about 700) the scale and angle of clean rendered pairs missed the
/// registration tests' 2·10⁻⁴ and 0.02° (session 11); 256² keeps half of its ~6400.
pub(crate) const MIN_STRONG_SAMPLES: usize = 2048;

/// How residuals are weighted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Robust {
    /// Least squares.
    None,
    /// Huber, k = 1.345 robust σ.
    Huber,
    /// Tukey's biweight, c = 4.685 robust σ.
    Tukey,
}

/// Settings of one [`refine`] run.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Params {
    pub(crate) max_iter: usize,
    pub(crate) tol_px: f64,
    pub(crate) stride: usize,
    pub(crate) robust: Robust,
    pub(crate) photometric: bool,
    /// Key pixels closer than `margin.0` to the key's border and current positions closer than
    /// `margin.1` to the current image's are left out (px): where the high-pass filter's
    /// window was cut by the border (its width differs between the images with the scale).
    /// The projective level (`crate::homography`) walks the level's grid instead
    /// ([`KeyLevel::grid`], built by [`KeyLevel::keep_strongest`] with the same stride and
    /// `margin.0`) and reads only `margin.1`.
    pub(crate) margin: (usize, usize),
    /// Find the occluded blocks once converged and leave them out of further steps
    /// ([`crate::occlusion`]; the projective fine level only).
    pub(crate) occlusion: bool,
    /// The first step on every other pixel of a large grid (the projective fine level only:
    /// `crate::homography`'s `THIN_FIRST_STEP_MIN_GRID`).
    pub(crate) thin_first_step: bool,
}

/// One valid sample: a key pixel and the warped current image's value there.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sample {
    /// The key pixel's index, `y·w + x`.
    pub(crate) i: u32,
    /// Its column and row (an integer division per sample to recover them was ~15 % of the
    /// projective refinement; issue 16).
    pub(crate) x: u16,
    pub(crate) y: u16,
    /// Its index in [`KeyLevel::grid`] at the projective fine level (0 elsewhere).
    pub(crate) g: u32,
    /// The current image at the warped position.
    pub(crate) v: f32,
}

/// Per-call scratch of [`refine`], sized once for the largest level.
pub(crate) struct Scratch {
    /// The valid samples.
    pub(crate) samples: Vec<Sample>,
    /// Per grid pixel of the projective fine level ([`KeyLevel::grid`]), its step's geometry.
    pub(crate) grid: GridGeometry,
    /// The current image's positions of one grid row of the similarity levels ([`sample`]).
    row_x: Vec<f32>,
    row_y: Vec<f32>,
    pub(crate) abs: Vec<f32>,
    pub(crate) occlusion: Occlusion,
}

impl Scratch {
    /// For levels of at most `w x h` pixels and projective grids of `grid_capacity`.
    pub(crate) fn new(w: usize, h: usize, grid_capacity: usize) -> Self {
        Self {
            samples: Vec::with_capacity(w * h),
            grid: GridGeometry::new(grid_capacity),
            row_x: vec![0.0; w],
            row_y: vec![0.0; w],
            abs: Vec::with_capacity(w * h),
            occlusion: Occlusion::new(w, h),
        }
    }
}

/// One step's geometry of the projective fine level's grid pixels (columns of their own: the
/// loop that fills them vectorises), sized once.
pub(crate) struct GridGeometry {
    /// The current image's centred position of each pixel (x NaN where the homography sends
    /// it behind the camera).
    pub(crate) x: Vec<f32>,
    pub(crate) y: Vec<f32>,
    /// Its ideal key point `U(q)` (the point of the homography's Jacobian).
    pub(crate) uu: Vec<f32>,
    pub(crate) vu: Vec<f32>,
    /// The key displacement of a change of the radial coefficient (`crate::homography`).
    pub(crate) dqx: Vec<f32>,
    pub(crate) dqy: Vec<f32>,
    /// `k·|p|²/R²` of the position before `U⁻¹` (`crate::homography`'s distortion ratio).
    pub(crate) a: Vec<f32>,
}

impl GridGeometry {
    fn new(capacity: usize) -> Self {
        let col = || Vec::with_capacity(capacity);
        Self {
            x: col(),
            y: col(),
            uu: col(),
            vu: col(),
            dqx: col(),
            dqy: col(),
            a: col(),
        }
    }
}

/// Result of [`refine`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Refined {
    pub(crate) warp: Warp,
    /// Photometric model `f ≈ gain·g + offset`.
    pub(crate) gain: f64,
    pub(crate) offset: f64,
    pub(crate) iterations: usize,
}

/// How well a warp aligns the current image to the key.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Quality {
    /// Zero-mean normalised correlation over the whole overlap, in [−1, 1].
    pub(crate) zncc: f64,
    /// Median over the 4x4 blocks of the key view of each block's zero-mean normalised
    /// correlation (blocks with fewer than 32 overlapping samples count as 0), in [0, 1].
    pub(crate) block_zncc: f64,
    /// Valid samples over all sampled key pixels.
    pub(crate) overlap: f64,
}

/// [`Quality`] of `warp`, sampled every `stride` pixels, bilinearly: against the bicubic's
/// four times the taps, the banks' lowest success and highest mismatch confidences moved by
/// less than 0.01 (issue 16: 0.570 → 0.562 and 0.136 → 0.138), and the stage took ~20 % less
/// time (48 → 38 µs at the minimum of 300 calls). The samples are summed as they come
/// ([`visit`]), none stored: a registration −3 % (bench pair, medians of 600 calls, twelve
/// alternated runs: 548 → 530 µs).
///
/// Why blocks: a pattern fixed in the view (a gripper, vignetting) or one bright occluder can
/// dominate the variance of the whole overlap and correlate at a wrong warp; the median block
/// asks that most of the view agrees.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(crate) fn quality(
    level: &KeyLevel,
    cur: &[f32],
    cur_usable: Option<&[bool]>,
    warp: Warp,
    stride: usize,
    scratch: &mut Scratch,
) -> Quality {
    const B: usize = 4;
    let (w, h) = (level.w, level.h);
    let mut acc = [[0.0f64; 6]; B * B];
    // The samples come row by row, so runs of them fall in one block: each run is summed in
    // registers and added to its block's sums once (a sum through `acc[blk]` per sample made
    // every addition wait for the store of the one before).
    let (mut run, mut run_blk) = ([0.0f64; 6], usize::MAX);
    let args = (level, cur, cur_usable, warp, stride, (0, 0), false);
    let rows = (&mut scratch.row_x[..], &mut scratch.row_y[..]);
    let total = visit::<false, _>(args, rows, |i, x, y, v| {
        let blk = quality_block::<B>(x, y, w, h);
        if blk != run_blk {
            if let Some(a) = acc.get_mut(run_blk) {
                for (s, r) in a.iter_mut().zip(&run) {
                    *s += r;
                }
            }
            (run, run_blk) = ([0.0; 6], blk);
        }
        let f = f64::from(level.key[i]);
        let g = f64::from(v);
        run[0] += 1.0;
        run[1] += f;
        run[2] += g;
        run[3] += f * f;
        run[4] += g * g;
        run[5] += f * g;
    });
    if let Some(a) = acc.get_mut(run_blk) {
        for (s, r) in a.iter_mut().zip(&run) {
            *s += r;
        }
    }
    let corr = |a: &[f64; 6], min_n: f64| -> f64 {
        let n = a[0];
        if n < min_n {
            return 0.0;
        }
        let (mf, mg) = (a[1] / n, a[2] / n);
        let vf = a[3] / n - mf * mf;
        let vg = a[4] / n - mg * mg;
        let cov = a[5] / n - mf * mg;
        if vf > 1e-6 && vg > 1e-6 {
            (cov / (vf * vg).sqrt()).clamp(-1.0, 1.0)
        } else {
            0.0
        }
    };
    let mut all = [0.0f64; 6];
    let mut blocks = [0.0f64; B * B];
    for (b, a) in blocks.iter_mut().zip(&acc) {
        *b = corr(a, 32.0).max(0.0);
        for (s, x) in all.iter_mut().zip(a) {
            *s += x;
        }
    }
    blocks.sort_by(f64::total_cmp);
    Quality {
        zncc: corr(&all, 64.0),
        block_zncc: 0.5 * (blocks[B * B / 2 - 1] + blocks[B * B / 2]),
        overlap: all[0] / total.max(1) as f64,
    }
}

/// The block `⌊B·y/h⌋·B + ⌊B·x/w⌋` of [`quality`]'s `B x B` grid that pixel `(x, y)` of a
/// `w x h` view falls in, by comparisons (`⌊B·x/w⌋ ≥ k` ⇔ `B·x ≥ k·w`): a division per sample
/// was most of that loop.
#[inline(always)]
fn quality_block<const B: usize>(x: usize, y: usize, w: usize, h: usize) -> usize {
    let (bx, by) = (B * x, B * y);
    (1..B)
        .map(|k| usize::from(by >= k * h) * B + usize::from(bx >= k * w))
        .sum()
}

/// The refinement grid's first key row and column `m` (`margin.0`, at least 1 and at most a
/// quarter of the side) and the box `(lo, hi_x, hi_y)` of current-image positions kept
/// (`margin.1` from the border): where the high-pass's window was cut by either border.
pub(crate) fn grid_bounds(w: usize, h: usize, margin: (usize, usize)) -> (usize, (f64, f64, f64)) {
    let m = margin.0.clamp(1, w.min(h) / 4);
    let mc = margin.1.clamp(1, w.min(h) / 4);
    (m, (mc as f64, (w - 1 - mc) as f64, (h - 1 - mc) as f64))
}

/// Samples the current image at the warped key pixels of the grid (when `selective`, those
/// that [`KeyLevel::keep_strongest`] kept) with Keys' bicubic into `out`; returns the number
/// of such key pixels, sampled or not (outside the overlap).
#[allow(
    clippy::too_many_arguments,
    reason = "internal; all plain numbers of one call"
)]
fn sample(
    level: &KeyLevel,
    cur: &[f32],
    cur_usable: Option<&[bool]>,
    warp: Warp,
    stride: usize,
    margin: (usize, usize),
    selective: bool,
    rows: (&mut [f32], &mut [f32]),
    out: &mut Vec<Sample>,
) -> usize {
    out.clear();
    let args = (level, cur, cur_usable, warp, stride, margin, selective);
    visit::<true, _>(args, rows, |i, x, y, v| {
        push_reserved(
            out,
            Sample {
                g: 0,
                i: i as u32,
                x: x as u16,
                y: y as u16,
                v,
            },
        );
    })
}

/// The loop of [`sample`]: `emit(i, x, y, v)` for each key pixel `i = (x, y)` sampled, `v`
/// the current image's value at its warped position, Keys' bicubic when `CUBIC`, else
/// bilinear ([`quality`]'s, which sums the samples as they come instead of storing them).
/// The overlap is the bicubic support's either way.
#[allow(
    clippy::type_complexity,
    reason = "internal; the arguments of `sample`, passed through"
)]
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn visit<const CUBIC: bool, E: FnMut(usize, usize, usize, f32)>(
    (level, cur, cur_usable, warp, stride, margin, selective): (
        &KeyLevel,
        &[f32],
        Option<&[bool]>,
        Warp,
        usize,
        (usize, usize),
        bool,
    ),
    rows: (&mut [f32], &mut [f32]),
    mut emit: E,
) -> usize {
    let (w, h) = (level.w, level.h);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (sx, sy) = (
        (warp.b.re * stride as f64) as f32,
        (warp.b.im * stride as f64) as f32,
    );
    let mut total = 0;
    let (m, (lo, hi_x, hi_y)) = grid_bounds(w, h, margin);
    // Within the bicubic support too.
    let (max_x, max_y) = bicubic_inside_max(w, h);
    let (x_lo, y_lo) = (lo.max(1.0) as f32, lo.max(1.0) as f32);
    let (x_hi, y_hi) = (hi_x.min(max_x) as f32, hi_y.min(max_y) as f32);
    let xs = (m..w - m).step_by(stride);
    let nx = xs.len();
    let (row_x, row_y) = (&mut rows.0[..nx], &mut rows.1[..nx]);
    for y in (m..h - m).step_by(stride) {
        let q0 = Complex64::new(m as f64 - cx, y as f64 - cy);
        let p0 = warp.b * q0 + warp.c;
        let (px0, py0) = ((p0.re + cx) as f32, (p0.im + cy) as f32);
        // The row's positions first (in f32: within ~1e-7 of the side, 2e-5 px over 256 px; the
        // loop vectorises), then the gather.
        for (j, (rx, ry)) in row_x.iter_mut().zip(row_y.iter_mut()).enumerate() {
            let jf = j as f32;
            (*rx, *ry) = (px0 + jf * sx, py0 + jf * sy);
        }
        for ((x, &qx), &qy) in xs.clone().zip(row_x.iter()).zip(row_y.iter()) {
            let i = y * w + x;
            if level.weak(i, selective) {
                continue;
            }
            total += 1;
            let inside = qx >= x_lo && qy >= y_lo && qx <= x_hi && qy <= y_hi;
            if !(inside && level.usable[i]) {
                continue;
            }
            if let Some(m) = cur_usable {
                // Inside the bicubic support, so the rounded position is a pixel.
                let j = (qy + 0.5) as i32 as usize * w + (qx + 0.5) as i32 as usize;
                if !m[j] {
                    continue;
                }
            }
            let v = if CUBIC {
                bicubic_inside(cur, w, qx, qy)
            } else {
                bilinear_inside(cur, w, qx, qy)
            };
            emit(i, x, y, v);
        }
    }
    total
}

/// `out.push(s)` into samples reserved for every pixel up front ([`Scratch`]): the capacity
/// test leaves the loop no growth path, whose call made the compiler keep the bicubic's
/// partial sums on the stack for it (issue 16). A full vector is a bug, and panics.
#[inline(always)]
pub(crate) fn push_reserved(out: &mut Vec<Sample>, s: Sample) {
    assert!(
        out.len() < out.capacity(),
        "samples beyond their reserved bound"
    );
    out.push(s);
}

/// Robust σ of the residuals `gain·v + offset − f` (1.4826 × median |e|).
pub(crate) fn robust_sigma(
    level: &KeyLevel,
    samples: &[Sample],
    gain: f32,
    offset: f32,
    abs: &mut Vec<f32>,
) -> f32 {
    // Every 4th sample: the median of 4000 residuals is as good a scale and 4x cheaper.
    abs.clear();
    abs.extend(
        samples
            .iter()
            .step_by(4)
            .map(|s| (gain * s.v + offset - level.rkey[s.i as usize]).abs()),
    );
    if abs.is_empty() {
        return 0.0;
    }
    let mid = abs.len() / 2;
    let (_, m, _) = abs.select_nth_unstable_by(mid, f32::total_cmp);
    1.4826 * *m
}

/// The curvature `ψ'(e)` of the robust loss for the Hessian of a Newton step
/// (`crate::homography`'s `NEWTON_NEAR_PX`), given the sample's [`weight`] `wt`: Tukey's
/// `(1 − t²)(1 − 5t²)`, `t = e/(4.685σ)`, kept at least a hundredth of `wt` (it is negative for
/// `|t|` in `(1/√5, 1)`: those samples still pull the gradient, and add nearly nothing to the
/// Hessian); for the other weightings the weight itself.
#[inline]
pub(crate) fn curvature(robust: Robust, e: f32, sigma: f32, wt: f32) -> f32 {
    match robust {
        Robust::Tukey => {
            let t = e * (1.0 / (4.685 * sigma));
            let t2 = t * t;
            ((1.0 - t2) * (1.0 - 5.0 * t2)).max(1e-2 * wt)
        }
        Robust::None | Robust::Huber => wt,
    }
}

#[inline]
pub(crate) fn weight(robust: Robust, e: f32, sigma: f32) -> f32 {
    match robust {
        Robust::None => 1.0,
        Robust::Huber => {
            let k = 1.345 * sigma;
            let a = e.abs();
            if a <= k { 1.0 } else { k / a }
        }
        Robust::Tukey => {
            // A product with the (loop-invariant, hoisted) reciprocal: no division per sample.
            let t = e * (1.0 / (4.685 * sigma));
            if t.abs() >= 1.0 {
                0.0
            } else {
                let u = 1.0 - t * t;
                u * u
            }
        }
    }
}

/// Runs at most `p.max_iter` inverse-compositional Gauss-Newton steps over every `stride`-th
/// key pixel in each direction, with the gain and offset of `f ≈ gain·g + offset` as two more
/// unknowns when `p.photometric`; stops when the largest pixel displacement of a step falls
/// below `tol_px`. Keeps the last good warp when the normal equations are singular or too few
/// pixels overlap.
#[allow(
    clippy::too_many_arguments,
    reason = "internal; all plain numbers of one call"
)]
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(crate) fn refine(
    level: &KeyLevel,
    cur: &[f32],
    cur_usable: Option<&[bool]>,
    start: Warp,
    gain0: f64,
    offset0: f64,
    p: Params,
    scratch: &mut Scratch,
) -> Refined {
    let stride = p.stride.max(1);
    let (w, h) = (level.w, level.h);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let radius = (cx * cx + cy * cy).sqrt();
    let mut warp = start;
    let (mut gain, mut offset) = (gain0, offset0);
    let mut iterations = 0;
    let mut sigma = f32::INFINITY;
    for it in 0..p.max_iter {
        let total = sample(
            level,
            cur,
            cur_usable,
            warp,
            stride,
            p.margin,
            level.selective,
            (&mut scratch.row_x, &mut scratch.row_y),
            &mut scratch.samples,
        );
        let n = scratch.samples.len();
        if n < 64 || n < total / 10 {
            break;
        }
        let (gf, of) = (gain as f32, offset as f32);
        // Least squares first (the POC start may be a pixel off, where the robust σ would
        // reject good texture), then Huber, then the chosen weighting.
        let robust = match (p.robust, it) {
            (Robust::None, _) | (_, 0) => Robust::None,
            (Robust::Tukey, 1) => Robust::Huber,
            (r, _) => r,
        };
        if robust != Robust::None {
            sigma = robust_sigma(level, &scratch.samples, gf, of, &mut scratch.abs).max(1e-3);
        }
        let weighting = Weighting {
            robust,
            sigma,
            newton: false,
            gain: gf,
            offset: of,
        };
        let (hess, rhs, moments) = similarity_sums(level, &scratch.samples, weighting);
        let d = solve::<4, 4>(&hess, &rhs);
        let Some(d) = d else { break };
        iterations += 1;
        // Inverse composition: W ← W ∘ W(Δ)⁻¹ with W(Δ)(q) = (1 + α + iβ)·q + (cx + i·cy).
        let dm = Complex64::new(1.0 + d[0], d[1]);
        let dt = Complex64::new(d[2], d[3]);
        let b = warp.b / dm;
        let c = warp.c - b * dt;
        let (g2, o2) = if p.photometric {
            moments.photometric().unwrap_or((gain, offset))
        } else {
            (gain, offset)
        };
        if !(b.re.is_finite() && b.im.is_finite() && c.re.is_finite() && c.im.is_finite()) {
            break;
        }
        warp = Warp { b, c };
        (gain, offset) = (g2, o2);
        let step = Complex64::new(d[0], d[1]).norm() * radius + dt.norm();
        if step < p.tol_px {
            break;
        }
    }
    Refined {
        warp,
        gain,
        offset,
        iterations,
    }
}

/// Weighted moments of the (current, key) samples of one iteration, for the photometric model.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Moments {
    w: f64,
    c: f64,
    k: f64,
    cc: f64,
    kk: f64,
}

impl Moments {
    /// Adds the sums `Σ wt`, `Σ wt·cur`, `Σ wt·key`, `Σ wt·cur²` and `Σ wt·key²` of a block.
    #[inline]
    pub(crate) fn add_sums(&mut self, w: f32, c: f32, k: f32, cc: f32, kk: f32) {
        self.w += f64::from(w);
        self.c += f64::from(c);
        self.k += f64::from(k);
        self.cc += f64::from(cc);
        self.kk += f64::from(kk);
    }

    /// The gain and offset of `key ≈ gain·current + offset` that give the weighted current
    /// samples the key's mean and standard deviation; `None` without contrast.
    ///
    /// Why not the least-squares gain (estimated with the motion, or the regression of the key
    /// on the current): it shrinks with everything the two images do not share (noise, an
    /// occluder, a residual misalignment); on the realism bank it fell to 0.006 under an
    /// occluder, where a near-zero gain explains the key as a constant and leaves the motion
    /// unconstrained. The ratio of standard deviations is what the zero-mean normalised
    /// correlation (the enhanced correlation coefficient's criterion) implies.
    pub(crate) fn photometric(&self) -> Option<(f64, f64)> {
        if self.w <= 0.0 {
            return None;
        }
        let (mc, mk) = (self.c / self.w, self.k / self.w);
        let vc = self.cc / self.w - mc * mc;
        let vk = self.kk / self.w - mk * mk;
        if !(vc > 1e-6 && vk > 1e-6) {
            return None;
        }
        let gain = clamp_gain((vk / vc).sqrt());
        Some((gain, mk - gain * mc))
    }
}

/// The photometric gain a step may reach: `[1/MAX_GAIN, MAX_GAIN]`.
pub(crate) const MAX_GAIN: f64 = 2.0;

/// Keeps the gain of `key ≈ gain·current + offset` in `[1/MAX_GAIN, MAX_GAIN]` (NaN stays NaN).
///
/// Why: when an occluder or a fixed pattern covers part of the view, the first steps regress
/// the key on a partly wrong sample and the gain collapses toward 0 (measured down to 0.006 on
/// the realism bank); a near-zero gain explains the key as a constant and leaves the motion
/// unconstrained.
pub(crate) fn clamp_gain(g: f64) -> f64 {
    g.clamp(1.0 / MAX_GAIN, MAX_GAIN)
}

/// `JᵀWJ` (upper triangle) and `JᵀWe` of the similarity's steps over `samples`, `J` the
/// steepest-descent images `sd`, and the photometric moments, in blocks as the projective
/// level's (`crate::homography`; [`block_weights`], [`add_block`]). Measured (issue 16):
/// against a 4x4 outer product and f64 moments per sample, a registration −15 to −20 µs (min
/// of 300 calls, six runs each: 657-669 → 635-666 µs).
#[inline(always)]
fn similarity_sums(
    level: &KeyLevel,
    samples: &[Sample],
    weighting: Weighting,
) -> ([[f64; 4]; 4], [f64; 4], Moments) {
    let mut hess = [[0.0f64; 4]; 4];
    let mut rhs = [0.0f64; 4];
    let mut moments = Moments::default();
    let mut cols = [[0.0f32; BLOCK]; 4];
    let (mut cur, mut key) = ([0.0f32; BLOCK], [0.0f32; BLOCK]);
    let (mut res, mut sw) = ([0.0f32; BLOCK], [0.0f32; BLOCK]);
    for block in samples.chunks(BLOCK) {
        let m = block.len();
        for (j, s) in block.iter().enumerate() {
            let i = s.i as usize;
            cur[j] = s.v;
            key[j] = level.rkey[i];
            [cols[0][j], cols[1][j], cols[2][j], cols[3][j]] = level.sd[i];
        }
        let (res, sw) = (&mut res[..m], &mut sw[..m]);
        block_weights(&weighting, &cur[..m], &key[..m], res, sw, &mut moments);
        for c in &mut cols {
            for (v, &s) in c.iter_mut().zip(sw.iter()) {
                *v *= s;
            }
        }
        add_block(&cols, res, &mut hess, &mut rhs);
    }
    (hess, rhs, moments)
}

/// How one step weighs its samples: the robust loss and its σ, whether the step is Newton's
/// (the Hessian weighed by the loss's curvature, [`curvature`]), and the photometric model
/// `key ≈ gain·current + offset` of the residuals.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Weighting {
    pub(crate) robust: Robust,
    pub(crate) sigma: f32,
    pub(crate) newton: bool,
    pub(crate) gain: f32,
    pub(crate) offset: f32,
}

/// Samples per block of the normal equations' column loops ([`block_weights`], [`add_block`]):
/// their f32 dot products stay well within f32's precision, and the columns in the L1 cache.
pub(crate) const BLOCK: usize = 256;

/// One block of the normal equations' samples, given their `cur`rent and `key` values: the
/// residuals `e = gain·cur + offset − key`, the weights `wt` ([`weight`]), `sw = √h` of the
/// Hessian's weight `h` (`wt`, or with Newton's steps the curvature), and `res = wt·e/√h`, so
/// that columns `sw·J` give `Σ h·JJᵀ` and `Σ wt·J·e`; adds the block to the photometric
/// moments. In loops over whole columns (they vectorise). A rejected sample (`wt` = 0) gets
/// `sw = res = 0`: it adds nothing (Tukey's curvature formula is positive again beyond the
/// rejection point).
#[inline(always)]
pub(crate) fn block_weights(
    weighting: &Weighting,
    cur: &[f32],
    key: &[f32],
    res: &mut [f32],
    sw: &mut [f32],
    moments: &mut Moments,
) {
    let Weighting {
        robust,
        sigma,
        newton,
        gain,
        offset,
    } = *weighting;
    let mut wt = [0.0f32; BLOCK];
    let wt = &mut wt[..res.len()];
    for ((e, &c), &k) in res.iter_mut().zip(cur).zip(key) {
        *e = gain * c + offset - k;
    }
    match robust {
        Robust::Tukey => {
            for (w, &e) in wt.iter_mut().zip(res.iter()) {
                *w = weight(Robust::Tukey, e, sigma);
            }
        }
        Robust::Huber => {
            for (w, &e) in wt.iter_mut().zip(res.iter()) {
                *w = weight(Robust::Huber, e, sigma);
            }
        }
        Robust::None => wt.fill(1.0),
    }
    // A division only for Newton's steps, where `h` is not `wt`.
    if newton {
        for ((s, r), &w) in sw.iter_mut().zip(res.iter_mut()).zip(wt.iter()) {
            *s = if w > 0.0 {
                curvature(robust, *r, sigma, w).sqrt()
            } else {
                0.0
            };
            *r *= if *s > 0.0 { w / *s } else { 0.0 };
        }
    } else {
        for ((s, r), &w) in sw.iter_mut().zip(res.iter_mut()).zip(wt.iter()) {
            *s = w.sqrt();
            *r *= *s;
        }
    }
    let wt = &*wt;
    moments.add_sums(
        lane_sum(wt),
        dot(wt, cur),
        dot(wt, key),
        weighted_square(wt, cur),
        weighted_square(wt, key),
    );
}

/// Adds `JᵀHJ` (upper triangle) and `JᵀWe` of one block to the f64 sums `hess` and `rhs`:
/// dot products of the weighted columns `cols` (`sw·J`, their first `res.len()` entries) with
/// each other and with `res` ([`block_weights`]).
#[inline(always)]
pub(crate) fn add_block<const N: usize>(
    cols: &[[f32; BLOCK]; N],
    res: &[f32],
    hess: &mut [[f64; N]; N],
    rhs: &mut [f64; N],
) {
    let m = res.len();
    for r in 0..N {
        let cr = &cols[r][..m];
        rhs[r] += f64::from(dot(cr, res));
        for c in r..N {
            hess[r][c] += f64::from(dot(cr, &cols[c][..m]));
        }
    }
}

/// `Σ a` in eight lanes.
#[inline(always)]
fn lane_sum(a: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, ra) = a.as_chunks::<8>();
    for x in ca {
        for l in 0..8 {
            acc[l] += x[l];
        }
    }
    acc.iter().sum::<f32>() + ra.iter().sum::<f32>()
}

/// `Σ a·b` in eight lanes (the compiler vectorises the fixed-width chunks).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, ra) = a.as_chunks::<8>();
    let (cb, rb) = b.as_chunks::<8>();
    for (x, y) in ca.iter().zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

/// `Σ w·x²` in eight lanes.
#[inline(always)]
fn weighted_square(w: &[f32], x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (cw, rw) = w.as_chunks::<8>();
    let (cx, rx) = x.as_chunks::<8>();
    for (a, b) in cw.iter().zip(cx) {
        for l in 0..8 {
            acc[l] += a[l] * b[l] * b[l];
        }
    }
    let tail: f32 = rw.iter().zip(rx).map(|(a, b)| a * b * b).sum();
    acc.iter().sum::<f32>() + tail
}

/// Solves the symmetric `M x M` leading block (`M ≤ N`) of the system given by the upper
/// triangle of `hu` with Gaussian elimination and partial pivoting; `None` when (numerically)
/// singular.
pub(crate) fn solve<const N: usize, const M: usize>(
    hu: &[[f64; N]; N],
    b: &[f64; N],
) -> Option<[f64; M]> {
    let mut a = [[0.0f64; M]; M];
    let mut y = [0.0f64; M];
    for r in 0..M {
        for c in 0..M {
            a[r][c] = if c >= r { hu[r][c] } else { hu[c][r] };
        }
        y[r] = b[r];
    }
    let scale = (0..M).map(|i| a[i][i].abs()).fold(0.0, f64::max);
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    for col in 0..M {
        let piv = (col..M).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-12 * scale {
            return None;
        }
        a.swap(col, piv);
        y.swap(col, piv);
        let (pivot_row, pivot_y) = (a[col], y[col]);
        for (row, yr) in a.iter_mut().zip(y.iter_mut()).skip(col + 1) {
            let f = row[col] / pivot_row[col];
            for (x, &p) in row.iter_mut().zip(&pivot_row).skip(col) {
                *x -= f * p;
            }
            *yr -= f * pivot_y;
        }
    }
    let mut x = [0.0f64; M];
    for r in (0..M).rev() {
        let mut s = y[r];
        for c in r + 1..M {
            s -= a[r][c] * x[c];
        }
        x[r] = s / a[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// 2x2 box average of a `w x h` image into `(w/2) x (h/2)`.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(crate) fn half(src: &[f32], w: usize, h: usize, dst: &mut [f32]) {
    let (w2, h2) = (w / 2, h / 2);
    for (y, out) in dst.chunks_exact_mut(w2).take(h2).enumerate() {
        // Pixel pairs as two-element arrays: the compiler packs them without per-pixel index
        // arithmetic (a column-pair gather was ~4 % of a translation).
        let r0 = src[2 * y * w..2 * y * w + 2 * w2].as_chunks::<2>().0;
        let r1 = src[(2 * y + 1) * w..(2 * y + 1) * w + 2 * w2]
            .as_chunks::<2>()
            .0;
        for ((o, a), b) in out.iter_mut().zip(r0).zip(r1) {
            *o = 0.25 * (a[0] + a[1] + b[0] + b[1]);
        }
    }
}

/// Mask of a half level: a half pixel is usable when all four of its pixels are.
pub(crate) fn half_mask(src: &[bool], w: usize, h: usize, dst: &mut [bool]) {
    let (w2, h2) = (w / 2, h / 2);
    for y in 0..h2 {
        for x in 0..w2 {
            let i = 2 * y * w + 2 * x;
            dst[y * w2 + x] = src[i] && src[i + 1] && src[i + w] && src[i + w + 1];
        }
    }
}

/// A deterministic scatter in (−1, 1) of sample `i` for the tests' synthetic normal equations
/// (`k` picks the sequence).
#[cfg(test)]
pub(crate) fn test_scatter(i: usize, k: f32) -> f32 {
    ((i as f32 * k).sin() * 43758.547).fract()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_quality_block_is_the_divisions_block() {
        for (w, h) in [(256usize, 256usize), (97, 61), (4, 5), (640, 480)] {
            for y in 0..h {
                for x in 0..w {
                    assert_eq!(quality_block::<4>(x, y, w, h), (y * 4 / h) * 4 + x * 4 / w);
                }
            }
        }
    }

    /// [`similarity_sums`]'s blocks against the weighted normal equations and moments summed
    /// plainly in f64, sample by sample, over more than one block, with Huber's weights.
    #[test]
    fn similarity_sums_are_the_plain_weighted_sums() {
        let (w, h) = (64usize, 64usize);
        let mut level = KeyLevel::new(w, h, 0);
        let r = test_scatter;
        for i in 0..w * h {
            level.rkey[i] = 20.0 * r(i, 1.3);
            level.sd[i] = [30.0 * r(i, 2.1), 30.0 * r(i, 3.7), r(i, 4.1), r(i, 5.3)];
        }
        let weighting = Weighting {
            robust: Robust::Huber,
            sigma: 1.5,
            newton: false,
            gain: 0.9,
            offset: 2.0,
        };
        let samples: Vec<Sample> = (0..600)
            .map(|t| Sample {
                i: ((t * 7) % (w * h)) as u32,
                x: 0,
                y: 0,
                g: 0,
                v: 100.0 * r(t, 6.7),
            })
            .collect();
        let (hess, rhs, moments) = similarity_sums(&level, &samples, weighting);
        // Each sum and the sum of its terms' magnitudes (the scale of f32's rounding).
        let (mut want_h, mut want_b) = ([[(0.0f64, 0.0f64); 4]; 4], [(0.0f64, 0.0f64); 4]);
        let mut want_m = [(0.0f64, 0.0f64); 5];
        let add = |acc: &mut (f64, f64), x: f64| {
            acc.0 += x;
            acc.1 += x.abs();
        };
        for s in &samples {
            let i = s.i as usize;
            let e = 0.9 * s.v + 2.0 - level.rkey[i];
            let wt = f64::from(weight(Robust::Huber, e, 1.5));
            let (c, k) = (f64::from(s.v), f64::from(level.rkey[i]));
            for (m, x) in want_m.iter_mut().zip([1.0, c, k, c * c, k * k]) {
                add(m, wt * x);
            }
            let j = level.sd[i].map(f64::from);
            for a in 0..4 {
                add(&mut want_b[a], wt * j[a] * f64::from(e));
                for b in a..4 {
                    add(&mut want_h[a][b], wt * j[a] * j[b]);
                }
            }
        }
        let close = |g: f64, (w, scale): (f64, f64)| (g - w).abs() <= 1e-6 * scale;
        for a in 0..4 {
            assert!(close(rhs[a], want_b[a]), "rhs {rhs:?} against {want_b:?}");
            for b in a..4 {
                assert!(
                    close(hess[a][b], want_h[a][b]),
                    "{hess:?} against {want_h:?}"
                );
            }
        }
        let got_m = [moments.w, moments.c, moments.k, moments.cc, moments.kk];
        for (g, w) in got_m.iter().zip(&want_m) {
            assert!(close(*g, *w), "moments {got_m:?} against {want_m:?}");
        }
    }

    #[test]
    fn warp_round_trips_the_feature() {
        let w = Warp::from_feature(3.5, -7.25, 1.1, 2.0);
        let (x, y, s, t) = w.to_feature();
        assert!((x - 3.5).abs() < 1e-12 && (y + 7.25).abs() < 1e-12);
        assert!((s - 1.1).abs() < 1e-12 && (t - 2.0).abs() < 1e-12);
    }

    #[test]
    fn solve_solves_and_rejects_singular() {
        // H = diag(2, 3, 4, 5, 1, 1) plus a coupling, upper triangle.
        let mut hu = [[0.0f64; 6]; 6];
        for (i, d) in [2.0, 3.0, 4.0, 5.0, 1.0, 1.0].into_iter().enumerate() {
            hu[i][i] = d;
        }
        hu[0][1] = 0.5;
        hu[4][5] = 0.5;
        let x = solve::<6, 6>(&hu, &[2.5, 3.5, 8.0, 10.0, 1.5, 1.5]).unwrap_or([f64::NAN; 6]);
        for (a, b) in x.iter().zip([1.0, 1.0, 2.0, 2.0, 1.0, 1.0]) {
            assert!((a - b).abs() < 1e-12, "{x:?}");
        }
        let x4 = solve::<6, 4>(&hu, &[2.5, 3.5, 8.0, 10.0, 0.0, 0.0]).unwrap_or([f64::NAN; 4]);
        for (a, b) in x4.iter().zip([1.0, 1.0, 2.0, 2.0]) {
            assert!((a - b).abs() < 1e-12, "{x4:?}");
        }
        assert!(solve::<6, 6>(&[[0.0; 6]; 6], &[1.0; 6]).is_none());
    }

    #[test]
    fn key_gradients_follow_a_fine_texture_within_two_percent() {
        // A plane wave of 0.8 rad/px along x and 0.5 along y: the second-order difference
        // would read its derivative 10 % and 4 % short.
        let (n, (ax, ay)) = (32usize, (0.8f32, 0.5f32));
        let mut level = KeyLevel::new(n, n, 0);
        for (i, v) in level.rkey.iter_mut().enumerate() {
            let (x, y) = ((i % n) as f32, (i / n) as f32);
            *v = 100.0 * (ax * x + ay * y).sin();
        }
        level.compute_gradients();
        let mut worst = 0.0f32;
        for y in 2..n - 2 {
            for x in 2..n - 2 {
                let (xf, yf) = (x as f32, y as f32);
                let d = 100.0 * (ax * xf + ay * yf).cos();
                let sd = level.sd[y * n + x];
                // Against the wave's amplitude times the frequency, not the local value (which
                // passes through 0).
                worst = worst
                    .max((sd[2] - ax * d).abs() / (100.0 * ax))
                    .max((sd[3] - ay * d).abs() / (100.0 * ay));
            }
        }
        assert!(worst < 0.02, "worst relative gradient error {worst}");
        // Next to the border the second-order difference, and 0 on it.
        let (x, y) = (1usize, 10usize);
        let i = y * n + x;
        let second = 0.5 * (level.rkey[i + 1] - level.rkey[i - 1]);
        assert!(
            (level.sd[i][2] - second).abs() < 1e-6,
            "{} {second}",
            level.sd[i][2]
        );
        assert!(level.sd[y * n][2].abs() < 1e-9);
    }

    #[test]
    fn keep_strongest_keeps_the_asked_share_of_each_block_and_never_too_few() {
        // A texture whose gradient grows to the right: a threshold over the whole grid would
        // keep only the right half; the selection per block keeps the strongest half of every
        // block, all over the view.
        let kept = |n: usize, fraction: f64| {
            let mut level = KeyLevel::new(n, n, grid_pixels(n, n, 3));
            for (i, v) in level.rkey.iter_mut().enumerate() {
                *v = ((i * 7919) % 251) as f32 * ((i % n) as f32 / n as f32);
            }
            level.compute_gradients();
            level.keep_strongest(fraction, 3, 8);
            let grid: Vec<usize> = (8..n - 8)
                .step_by(3)
                .flat_map(|y| (8..n - 8).step_by(3).map(move |x| y * n + x))
                .collect();
            let strong: Vec<usize> = grid
                .iter()
                .copied()
                .filter(|&i| !level.weak(i, level.selective))
                .collect();
            (level, grid, strong)
        };
        let e = |l: &KeyLevel, i: usize| l.sd[i][2].powi(2) + l.sd[i][3].powi(2);
        // 256²: 80² grid pixels in 20² blocks of 16, 8 kept in each.
        let (level, grid, strong) = kept(256, 0.5);
        assert!(level.selective);
        assert_eq!(strong.len(), grid.len() / 2);
        let left = strong.iter().filter(|&&i| i % 256 < 128).count();
        assert!(
            left.abs_diff(strong.len() / 2) < strong.len() / 10,
            "{left} of {} kept in the left half",
            strong.len()
        );
        // Within a block, every kept pixel is at least as strong as every one left out.
        let block: Vec<usize> = (0..4)
            .flat_map(|gy| (0..4).map(move |gx| (8 + 3 * gy) * 256 + 8 + 3 * gx))
            .collect();
        let (ins, outs): (Vec<usize>, Vec<usize>) =
            block.iter().partition(|&&i| !level.weak(i, true));
        let weakest_in = ins
            .iter()
            .map(|&i| e(&level, i))
            .fold(f32::INFINITY, f32::min);
        let strongest_out = outs.iter().map(|&i| e(&level, i)).fold(0.0f32, f32::max);
        assert!(ins.len() == 8 && weakest_in >= strongest_out);
        // The whole grid, and a grid below the floor, are used whole.
        assert!(!kept(256, 1.0).0.selective);
        let (level, grid, strong) = kept(128, 0.5);
        assert!(grid.len() < MIN_STRONG_SAMPLES && !level.selective && strong.len() == grid.len());
        // Between: at least the floor.
        let (_, grid, strong) = kept(256, 0.2);
        assert!(
            grid.len() > MIN_STRONG_SAMPLES && strong.len() >= MIN_STRONG_SAMPLES,
            "{} of {}",
            strong.len(),
            grid.len()
        );
    }

    #[test]
    fn robust_weights_reject_outliers() {
        assert!((weight(Robust::None, 100.0, 1.0) - 1.0).abs() < 1e-9);
        assert!(weight(Robust::Huber, 100.0, 1.0) < 0.02);
        assert!(weight(Robust::Tukey, 100.0, 1.0).abs() < 1e-9);
        assert!((weight(Robust::Tukey, 0.0, 1.0) - 1.0).abs() < 1e-6);
    }
}

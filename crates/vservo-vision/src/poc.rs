//! Phase-only correlation building blocks (paper §3.1.1, Eq. (4)): spectral weighting, the
//! normalised cross-power spectrum, and the sub-pixel peak of the POC surface.

use rustfft::num_complex::Complex32;

/// Gaussian spectral weighting over the transposed half spectrum of a `w x h` image
/// (`weight[kx * h + ky]`), normalised so that the full-spectrum sum is 1.
///
/// A Gaussian weight `exp(-2π²σ²|f|²)` (f in cycles/px) turns the POC delta of Eq. (4) into a
/// spatial Gaussian of standard deviation `sigma_px`, whose sub-pixel centre a 3-point
/// log-parabola recovers exactly (see [`find_peak`]); it also damps the noisy high frequencies.
/// With the normalisation, identical images give a POC peak of exactly 1.
pub(crate) fn gaussian_weights(w: usize, h: usize, sigma_px: f64) -> Vec<f32> {
    let wc = w / 2 + 1;
    let mut out = vec![0.0f32; wc * h];
    let c = -2.0 * std::f64::consts::PI.powi(2) * sigma_px * sigma_px;
    let mut total = 0.0f64;
    for kx in 0..wc {
        let fx = kx as f64 / w as f64;
        let mult = if kx == 0 || (w.is_multiple_of(2) && kx == w / 2) {
            1.0
        } else {
            2.0
        };
        for ky in 0..h {
            let kys = if ky <= h / 2 {
                ky as f64
            } else {
                ky as f64 - h as f64
            };
            let fy = kys / h as f64;
            let v = (c * (fx * fx + fy * fy)).exp();
            total += mult * v;
            out[kx * h + ky] = v as f32;
        }
    }
    for v in &mut out {
        *v = (f64::from(*v) / total) as f32;
    }
    out
}

/// How the second spectrum enters the cross-power spectrum.
#[derive(Clone, Copy)]
pub(crate) enum Second<'a> {
    /// `A·conj(B)`: the ordinary Eq. (4).
    Conj,
    /// `A·B·phase`: Eq. (4) against B's image rotated by 180° about the image centre, whose
    /// spectrum is `conj(B)·conj(phase)` for a real image (`phase = e^{-i2π(kx/w + ky/h)}`).
    Rotated180(&'a [Complex32]),
}

/// Normalised, weighted cross-power spectrum (Eq. (4)): `out = weight · A·conj(B) / |A·conj(B)|`.
/// Bins where either spectrum vanishes contribute nothing (no division by zero, no NaN).
pub(crate) fn cross_power(
    a: &[Complex32],
    b: &[Complex32],
    second: Second<'_>,
    weight: &[f32],
    out: &mut [Complex32],
) {
    match second {
        Second::Conj => normalised_products::<false>(a, b, b, weight, out),
        Second::Rotated180(phase) => normalised_products::<true>(a, b, phase, weight, out),
    }
}

/// Bins per block of [`normalised_products`].
const LANES: usize = 8;

/// `out = weight·z/|z|` with `z = a·conj(b)` (`ROTATED` false; `phase` unused) or `z =
/// a·b·phase`, block by block: the products are split into real and imaginary arrays so that
/// the square roots and divisions run as vector instructions (issue 16: bin by bin they were
/// ~8 % of a registration, bound by the latency of one scalar square root and division each).
// AVX2 only: see the crate's notes on speed.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn normalised_products<const ROTATED: bool>(
    a: &[Complex32],
    b: &[Complex32],
    phase: &[Complex32],
    weight: &[f32],
    out: &mut [Complex32],
) {
    debug_assert!(a.len() == out.len() && b.len() == out.len() && weight.len() == out.len());
    debug_assert!(!ROTATED || phase.len() == out.len());
    let product = |x: Complex32, y: Complex32, ph: Complex32| {
        if ROTATED { x * y * ph } else { x * y.conj() }
    };
    let (mut re, mut im, mut s) = ([0.0f32; LANES], [0.0f32; LANES], [0.0f32; LANES]);
    let mut o = out.chunks_exact_mut(LANES);
    let mut a = a.chunks_exact(LANES);
    let mut b = b.chunks_exact(LANES);
    let mut ph = phase.chunks_exact(LANES);
    let mut wt = weight.chunks_exact(LANES);
    for ((((o, a), b), ph), wt) in (&mut o).zip(&mut a).zip(&mut b).zip(&mut ph).zip(&mut wt) {
        for l in 0..LANES {
            let z = product(a[l], b[l], if ROTATED { ph[l] } else { a[l] });
            (re[l], im[l]) = (z.re, z.im);
        }
        for l in 0..LANES {
            s[l] = scale(re[l] * re[l] + im[l] * im[l], wt[l]);
        }
        for l in 0..LANES {
            o[l] = scaled(re[l], im[l], s[l]);
        }
    }
    let tails = o
        .into_remainder()
        .iter_mut()
        .zip(a.remainder())
        .zip(b.remainder())
        .zip(ph.remainder())
        .zip(wt.remainder());
    for ((((o, &x), &y), &p), &w) in tails {
        let z = product(x, y, p);
        *o = scaled(z.re, z.im, scale(z.norm_sqr(), w));
    }
}

/// [`cross_power`] with [`Second::Conj`] into `out` and with [`Second::Rotated180`]`(phase)`
/// into `out_rotated`, in one pass: both products have the magnitude `|a|·|b|` (`|phase|` is
/// 1), so one square root and division per bin serve both, and `a` and `b` are read once
/// (Algorithm 1 Step 4's θ and θ + π; issue 16).
// AVX2 only: see the crate's notes on speed.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
pub(crate) fn cross_power_both(
    a: &[Complex32],
    b: &[Complex32],
    phase: &[Complex32],
    weight: &[f32],
    (out, out_rotated): (&mut [Complex32], &mut [Complex32]),
) {
    let n = out.len();
    debug_assert!(
        a.len() == n
            && b.len() == n
            && phase.len() == n
            && weight.len() == n
            && out_rotated.len() == n,
        "cross_power_both: spectra of different lengths"
    );
    let (mut re, mut im, mut s) = ([0.0f32; LANES], [0.0f32; LANES], [0.0f32; LANES]);
    let blocks = n / LANES * LANES;
    for k in (0..blocks).step_by(LANES) {
        let (a, b, ph, wt) = (
            &a[k..k + LANES],
            &b[k..k + LANES],
            &phase[k..k + LANES],
            &weight[k..k + LANES],
        );
        for l in 0..LANES {
            let z = a[l] * b[l].conj();
            (re[l], im[l]) = (z.re, z.im);
        }
        for l in 0..LANES {
            s[l] = scale(re[l] * re[l] + im[l] * im[l], wt[l]);
        }
        let o = &mut out[k..k + LANES];
        for l in 0..LANES {
            o[l] = scaled(re[l], im[l], s[l]);
        }
        let o = &mut out_rotated[k..k + LANES];
        for l in 0..LANES {
            let z = a[l] * b[l] * ph[l];
            o[l] = scaled(z.re, z.im, s[l]);
        }
    }
    for k in blocks..n {
        let z = a[k] * b[k].conj();
        let sk = scale(z.norm_sqr(), weight[k]);
        out[k] = scaled(z.re, z.im, sk);
        let zr = a[k] * b[k] * phase[k];
        out_rotated[k] = scaled(zr.re, zr.im, sk);
    }
}

/// `s·(re + i·im)`, exactly 0 where `s` is (so a non-finite product gives 0, not NaN).
#[inline]
fn scaled(re: f32, im: f32, s: f32) -> Complex32 {
    let zero = s == 0.0;
    Complex32::new(
        if zero { 0.0 } else { re * s },
        if zero { 0.0 } else { im * s },
    )
}

/// `weight/√m2`, or 0 where `m2` (a squared magnitude) vanishes or is not finite.
#[inline]
fn scale(m2: f32, weight: f32) -> f32 {
    // Computed unconditionally and selected (`&`, not `&&`): a branch keeps it scalar.
    let q = weight / m2.sqrt();
    if (m2 > 1e-30) & (m2 <= f32::MAX) {
        q
    } else {
        0.0
    }
}

/// The peak of a POC surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Peak {
    /// Sub-pixel position along x (columns), signed: in `(-w/2, w/2]`.
    pub(crate) dx: f64,
    /// Sub-pixel position along y (rows), signed.
    pub(crate) dy: f64,
    /// Height of the fitted peak, clamped to `0..=1`.
    pub(crate) height: f64,
}

/// Integer maximum of the periodic `w x h` surface `r`, refined per axis by a 3-point
/// log-parabola (exact for the Gaussian peak that [`gaussian_weights`] produces), with a plain
/// parabola as fallback where a neighbour is not positive.
pub(crate) fn find_peak(r: &[f32], w: usize, h: usize) -> Peak {
    peak_at(r, w, h, argmax(r))
}

/// Index of the first largest value of `r` (NaN never wins; 0 when nothing beats −∞). Eight
/// lanes of running maxima, then the first block of eight holding the maximum: both passes
/// are fixed-width lane loops, which vectorise where a scalar arg-max loop does not (issue 16:
/// ~10 % of a registration, and a variable-width second pass ~8 % of a translation).
#[allow(
    clippy::float_cmp,
    reason = "looks for the element that is exactly the maximum found"
)]
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn argmax(r: &[f32]) -> usize {
    const L: usize = 8;
    let mut lanes = [f32::NEG_INFINITY; L];
    let chunks = r.chunks_exact(L);
    let tail = chunks.remainder();
    for c in chunks {
        for (m, &v) in lanes.iter_mut().zip(c) {
            *m = if v > *m { v } else { *m };
        }
    }
    let mut best = f32::NEG_INFINITY;
    for &v in lanes.iter().chain(tail) {
        if v > best {
            best = v;
        }
    }
    if best == f32::NEG_INFINITY {
        return 0;
    }
    let base = r.len() - tail.len();
    let found = r.chunks_exact(L).position(|c| {
        let mut hit = 0u32;
        for &v in c {
            hit |= u32::from(v == best);
        }
        hit != 0
    });
    let (start, block) = match found {
        Some(b) => (b * L, &r[b * L..(b + 1) * L]),
        None => (base, tail),
    };
    start + block.iter().position(|&v| v == best).unwrap_or(0)
}

/// The `out.len()` highest local maxima (over the 8 periodic neighbours) of `r`, highest first,
/// each refined as in [`find_peak`]; unused slots get height 0. Second and third peaks of the
/// log-polar surface are the candidates when an occluder or a blur outweighs the true one.
pub(crate) fn find_peaks(r: &[f32], w: usize, h: usize, out: &mut [Peak]) {
    let mut top = [(f32::NEG_INFINITY, usize::MAX); 8];
    let k = out.len().min(top.len());
    for y in 0..h {
        let (ym, yp) = ((y + h - 1) % h, (y + 1) % h);
        for x in 0..w {
            let v = r[y * w + x];
            if v <= top[k - 1].0 {
                continue;
            }
            let (xm, xp) = ((x + w - 1) % w, (x + 1) % w);
            let local = [
                (xm, ym),
                (x, ym),
                (xp, ym),
                (xm, y),
                (xp, y),
                (xm, yp),
                (x, yp),
                (xp, yp),
            ]
            .iter()
            .all(|&(a, b)| r[b * w + a] <= v);
            if !local {
                continue;
            }
            let mut j = k - 1;
            top[j] = (v, y * w + x);
            while j > 0 && top[j].0 > top[j - 1].0 {
                top.swap(j, j - 1);
                j -= 1;
            }
        }
    }
    for (o, &(_, i)) in out.iter_mut().zip(&top[..k]) {
        *o = if i == usize::MAX {
            Peak {
                dx: 0.0,
                dy: 0.0,
                height: 0.0,
            }
        } else {
            peak_at(r, w, h, i)
        };
    }
}

/// [`find_peak`]'s sub-pixel fit around the sample `best`.
fn peak_at(r: &[f32], w: usize, h: usize, best: usize) -> Peak {
    let (x0, y0) = (best % w, best / w);
    let at = |x: usize, y: usize| f64::from(r[y * w + x]);
    let row = [at((x0 + w - 1) % w, y0), at(x0, y0), at((x0 + 1) % w, y0)];
    let col = [at(x0, (y0 + h - 1) % h), at(x0, (y0 + 1) % h)];
    fitted(row, col, (x0, y0), (w, h))
}

/// The peak of a periodic `w x h` POC surface of which only the rows `y0, y0 + 1, …` (modulo
/// `h`) are given in `band` (`rows x w`, `rows ≥ 3`, from [`crate::fft2::RealFft2::inverse_rows`]):
/// the integer maximum over the band's inner rows (each has both neighbours), refined as in
/// [`find_peak`]. Where the maximum lies in the band, the same peak as [`find_peak`] of the
/// whole surface.
pub(crate) fn find_peak_in_band(band: &[f32], w: usize, h: usize, y0: usize) -> Peak {
    let rows = band.len() / w;
    debug_assert!(rows >= 3 && rows <= h && band.len() == rows * w);
    let k = w + argmax(&band[w..(rows - 1) * w]);
    let (x0, r0) = (k % w, k / w);
    let at = |x: usize, r: usize| f64::from(band[r * w + x]);
    let row = [at((x0 + w - 1) % w, r0), at(x0, r0), at((x0 + 1) % w, r0)];
    let col = [at(x0, r0 - 1), at(x0, r0 + 1)];
    fitted(row, col, (x0, (y0 + r0) % h), (w, h))
}

/// The sub-pixel peak at integer maximum `(x0, y0)` of a periodic `w x h` surface from its
/// row `[left, centre, right]` and column neighbours `[above, below]`.
fn fitted(row: [f64; 3], col: [f64; 2], (x0, y0): (usize, usize), (w, h): (usize, usize)) -> Peak {
    let c = row[1];
    let (fx, ax) = fit3(row[0], c, row[2]);
    let (fy, ay) = fit3(col[0], c, col[1]);
    let signed = |i: usize, n: usize, f: f64| {
        let i = i as f64 + f;
        if i > n as f64 / 2.0 { i - n as f64 } else { i }
    };
    let height = if c > 0.0 { c * ax * ay } else { 0.0 };
    let height = if height.is_finite() {
        height.clamp(0.0, 1.0)
    } else {
        0.0
    };
    Peak {
        dx: signed(x0, w, fx),
        dy: signed(y0, h, fy),
        height,
    }
}

/// Sub-sample offset in `[-1, 1]` and amplitude gain (vertex / centre, ≥ 1) of three samples.
fn fit3(m: f64, c: f64, p: f64) -> (f64, f64) {
    if m > 0.0 && c > 0.0 && p > 0.0 {
        let (lm, lc, lp) = (m.ln(), c.ln(), p.ln());
        let curv = lm - 2.0 * lc + lp;
        if curv < 0.0 {
            let off = (0.5 * (lm - lp) / curv).clamp(-1.0, 1.0);
            let gain = (-(lp - lm).powi(2) / (8.0 * curv)).exp();
            return (off, gain.max(1.0));
        }
    }
    let curv = m - 2.0 * c + p;
    if curv < 0.0 && c > 0.0 {
        let off = (0.5 * (m - p) / curv).clamp(-1.0, 1.0);
        let vertex = c - (p - m).powi(2) / (8.0 * curv);
        return (off, (vertex / c).max(1.0));
    }
    (0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_is_the_first_largest_value() {
        // Against a plain scalar scan: ties (the first wins), NaN (never wins), a tail shorter
        // than a block, and nothing above −∞.
        let naive = |r: &[f32]| {
            let mut at = 0;
            for (i, &v) in r.iter().enumerate() {
                if v > r[at] || r[at].is_nan() && !v.is_nan() {
                    at = i;
                }
            }
            at
        };
        for n in [1usize, 7, 8, 9, 64, 100, 1003] {
            for seed in 0..20u64 {
                let r: Vec<f32> = (0..n as u64)
                    .map(|i| match (i * 2654435761 + seed * 40503) % 97 {
                        0 => f32::NAN,
                        v => (v % 13) as f32,
                    })
                    .collect();
                assert_eq!(argmax(&r), naive(&r), "n {n} seed {seed}");
            }
        }
        assert_eq!(argmax(&[f32::NEG_INFINITY; 20]), 0);
        assert_eq!(argmax(&[f32::NAN; 11]), 0);
    }

    #[test]
    fn find_peaks_lists_local_maxima_highest_first() {
        let (w, h) = (16usize, 8usize);
        let mut r = vec![0.01f32; w * h];
        r[2 * w + 3] = 0.5;
        r[2 * w + 4] = 0.4;
        r[6 * w + 12] = 0.3;
        r[5 * w + 15] = 0.2;
        let mut out = [find_peak(&r, w, h); 3];
        find_peaks(&r, w, h, &mut out);
        let at = |p: &Peak| (p.dx.round() as i64, p.dy.round() as i64);
        assert_eq!(at(&out[0]), (3, 2));
        assert_eq!(at(&out[1]), (-4, -2));
        assert_eq!(at(&out[2]), (-1, -3));
    }

    #[test]
    fn a_band_of_rows_gives_the_peak_of_the_whole_surface() {
        let (w, h) = (16usize, 12usize);
        // A Gaussian peak near the wrap of the rows (y ≈ 11.3 ≡ −0.7) over a lower bump.
        let r: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let dy = (y - 11.3 + 6.0).rem_euclid(12.0) - 6.0;
                let g = (-((x - 4.4).powi(2) + dy * dy) / 2.0).exp();
                let bump = 0.3 * (-((x - 12.0).powi(2) + (y - 5.0).powi(2)) / 2.0).exp();
                (g + bump) as f32
            })
            .collect();
        let whole = find_peak(&r, w, h);
        // Five rows from y = 9 on, wrapping: 9, 10, 11, 0, 1.
        let band: Vec<f32> = (0..5)
            .flat_map(|k| r[((9 + k) % h) * w..((9 + k) % h + 1) * w].to_vec())
            .collect();
        assert_eq!(find_peak_in_band(&band, w, h, 9), whole);
        assert!(
            (whole.dx - 4.4).abs() < 1e-3 && (whole.dy + 0.7).abs() < 1e-3,
            "{whole:?}"
        );
        // A band away from the peak gives the best of its own rows, the bump (x = 12 ≡ −4).
        let band: Vec<f32> = (0..3)
            .flat_map(|k| r[(4 + k) * w..(5 + k) * w].to_vec())
            .collect();
        let p = find_peak_in_band(&band, w, h, 4);
        assert!(
            (p.dx + 4.0).abs() < 0.5 && (p.dy - 5.0).abs() < 0.5,
            "{p:?}"
        );
    }

    #[test]
    fn log_parabola_recovers_a_sampled_gaussian_exactly() {
        let (w, h) = (16usize, 12usize);
        for &(cx, cy) in &[(3.3f64, 4.8f64), (15.6, 0.2), (7.5, 6.0)] {
            let mut r = vec![0.0f32; w * h];
            for y in 0..h {
                for x in 0..w {
                    let mut ddx = x as f64 - cx;
                    let mut ddy = y as f64 - cy;
                    ddx -= (ddx / w as f64).round() * w as f64;
                    ddy -= (ddy / h as f64).round() * h as f64;
                    r[y * w + x] = (0.8 * (-(ddx * ddx + ddy * ddy) / 2.0).exp()) as f32;
                }
            }
            let p = find_peak(&r, w, h);
            let ex = if cx > w as f64 / 2.0 {
                cx - w as f64
            } else {
                cx
            };
            assert!((p.dx - ex).abs() < 1e-4, "{} vs {ex}", p.dx);
            assert!((p.dy - cy).abs() < 1e-4, "{} vs {cy}", p.dy);
            assert!((p.height - 0.8).abs() < 1e-4, "{}", p.height);
        }
    }

    #[test]
    fn weights_sum_to_one_over_the_full_spectrum() {
        for &(w, h) in &[(32usize, 32usize), (33, 40)] {
            let wt = gaussian_weights(w, h, 1.0);
            let wc = w / 2 + 1;
            let mut s = 0.0f64;
            for kx in 0..wc {
                let m = if kx == 0 || (w.is_multiple_of(2) && kx == w / 2) {
                    1.0
                } else {
                    2.0
                };
                for ky in 0..h {
                    s += m * f64::from(wt[kx * h + ky]);
                }
            }
            assert!((s - 1.0).abs() < 1e-5, "{s}");
        }
    }

    /// Against the two passes of [`cross_power`], up to f32's rounding (the rotated product's
    /// magnitude is the plain one's there), on a length with a tail shorter than a block, with
    /// vanishing and non-finite bins.
    #[test]
    fn both_cross_powers_in_one_pass_are_the_two_passes() {
        let n = 8 * 5 + 3;
        let c = |i: usize, k: f32| {
            let t = i as f32 * k;
            Complex32::new(t.sin() * 3.0, (1.3 * t).cos() * 2.0)
        };
        let mut a: Vec<Complex32> = (0..n).map(|i| c(i, 0.7)).collect();
        let mut b: Vec<Complex32> = (0..n).map(|i| c(i, 1.9)).collect();
        let phase: Vec<Complex32> = (0..n)
            .map(|i| Complex32::from_polar(1.0, -0.37 * i as f32))
            .collect();
        let weight: Vec<f32> = (0..n).map(|i| 1.0 / (1.0 + i as f32)).collect();
        a[3] = Complex32::new(0.0, 0.0);
        b[11] = Complex32::new(f32::NAN, 1.0);
        a[n - 1] = Complex32::new(f32::INFINITY, 0.0);
        let zero = Complex32::new(0.0, 0.0);
        let (mut plain, mut rotated) = (vec![zero; n], vec![zero; n]);
        cross_power(&a, &b, Second::Conj, &weight, &mut plain);
        cross_power(&a, &b, Second::Rotated180(&phase), &weight, &mut rotated);
        let (mut both, mut both_rotated) = (vec![zero; n], vec![zero; n]);
        cross_power_both(&a, &b, &phase, &weight, (&mut both, &mut both_rotated));
        for k in 0..n {
            for (x, y) in [(both[k], plain[k]), (both_rotated[k], rotated[k])] {
                assert!(x.re.is_finite() && x.im.is_finite(), "bin {k}: {x}");
                let tol = 1e-6 * weight[k];
                assert!((x - y).norm() <= tol, "bin {k}: {x} against {y}");
            }
        }
        assert_eq!(both[3], zero);
        assert_eq!(both_rotated[11], zero);
        assert_eq!(both[n - 1], zero);
    }

    #[test]
    fn zero_spectra_give_zero_cross_power() {
        let a = vec![Complex32::new(0.0, 0.0); 8];
        let b = vec![Complex32::new(1.0, 2.0); 8];
        let wt = vec![1.0f32; 8];
        let mut out = vec![Complex32::new(9.0, 9.0); 8];
        cross_power(&a, &b, Second::Conj, &wt, &mut out);
        assert!(out.iter().all(|z| z.re == 0.0 && z.im == 0.0));
    }
}

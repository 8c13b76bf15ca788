//! Separable box filters in O(1) per pixel (running sums), and the high-pass representation of
//! the refinement built on them (extended boxes, Gwosdek et al. 2011: a box with fractional end
//! weights, so three passes give any variance).

/// Box average of radius `r` (a `(2r+1)²` square, edges clamped) of the `w x h` image `img`, in
/// place; `tmp` is scratch of the same size.
pub(crate) fn box_blur(img: &mut [f32], tmp: &mut [f32], w: usize, h: usize, r: usize) {
    let norm = 1.0 / (2 * r + 1) as f32;
    let ri = r as isize;
    let at = |line: &[f32], k: isize, step: usize, n: usize| {
        line[k.clamp(0, n as isize - 1) as usize * step]
    };
    let line = |src: &[f32], dst: &mut [f32], step: usize, n: usize| {
        let mut s: f32 = (-ri..=ri).map(|k| at(src, k, step, n)).sum();
        for i in 0..n {
            dst[i * step] = s * norm;
            let x = i as isize;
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

/// The high-pass representation of the refinement, with its scratch (sized once): `dst = src −
/// G(src)`, `G` three extended-box passes approximating a Gaussian of standard deviation `sigma`
/// px, any real value. The local mean is that of the pixels inside the image and, under a
/// `usable` mask (`false` = ignored), of the usable ones only (normalised convolution): a
/// masked gripper does not leak into its neighbourhood, and near the border the mean is not
/// made of repeated border pixels, which the other image sees elsewhere. Masked pixels get 0.
///
/// Why: the refinement compares intensities, and what a real camera adds over the view at low
/// spatial frequency (vignetting, a light's shading ramp, a dimming that is not uniform) is not
/// the single gain and offset of its photometric model; in the residual it correlates with the
/// low-frequency gradients of the scene and pulls the geometry. POC whitens the spectrum and does
/// not see it; the refinement on the high-passed images does not either.
pub(crate) struct HighPass {
    w: usize,
    h: usize,
    tmp: Vec<f32>,
    den: Vec<f32>,
    acc: Vec<f32>,
    /// The reciprocals of a blur's weight profiles ([`HighPass::profiles`]).
    inv_prof_x: Vec<f32>,
    inv_prof_y: Vec<f32>,
    /// The half-resolution filter of a wide high-pass ([`HALF_RES_MIN_SIGMA`]), and the image
    /// averaged over 2x2 pixels for it; `None` for a view too small to halve or with an odd
    /// side.
    coarse: Option<Box<HighPass>>,
    half_img: Vec<f32>,
}

/// From this σ (px) on, the high-pass's local mean is blurred at half resolution and
/// interpolated back: a Gaussian this wide has little left at the quarter cycle per pixel that
/// halving folds over (e^−11 at 6 px, e^−79 at 8), and its running sums cost a quarter.
/// Measured (`the_half_resolution_local_mean_is_the_full_resolution_one`, worst pixel against
/// the band-passed texture's RMS): 2.2 % at σ = 8, 4.3 % at 6, 15 % at 4, 67 % at 2; at 256²
/// the band-pass of σ = 8 and 1 px 400 → 300 µs (issue 16). The key (σ = 8 at 256²) and a
/// current image zoomed out by more than 4/3 (its σ is the key's times the scale) then take
/// different paths, which differ by that measured error of the key's.
const HALF_RES_MIN_SIGMA: f64 = 6.0;

/// Variance (px²) that the 2x2 average and the bilinear interpolation back add to the
/// half-resolution blur: a box of two pixels (1/4) and a tent of half-width two (2/3).
const HALF_RES_VARIANCE: f64 = 0.25 + 2.0 / 3.0;

impl HighPass {
    pub(crate) fn new(w: usize, h: usize) -> Self {
        // Even sides only: each pixel then has its 2x2 average (an odd side's last pixels
        // would be extrapolated).
        let (w2, h2) = (w / 2, h / 2);
        let halves = w2 >= 16 && h2 >= 16 && w.is_multiple_of(2) && h.is_multiple_of(2);
        Self {
            coarse: halves.then(|| Box::new(HighPass::new_single(w2, h2))),
            half_img: vec![0.0; if halves { w2 * h2 } else { 0 }],
            ..Self::new_single(w, h)
        }
    }

    /// A filter without a half-resolution level of its own.
    fn new_single(w: usize, h: usize) -> Self {
        Self {
            w,
            h,
            tmp: vec![0.0; w * h],
            den: vec![0.0; w * h],
            acc: vec![0.0; w.max(h)],
            inv_prof_x: vec![0.0; w],
            inv_prof_y: vec![0.0; h],
            coarse: None,
            half_img: Vec::new(),
        }
    }

    /// `dst = G_lowpass(src − G_sigma(src))` (see [`HighPass`]): a band-pass, both blurs
    /// normalised by the weight of the image inside their window (and under `usable`); a
    /// width ≤ 0 leaves its blur out (`sigma` ≤ 0 and `lowpass` ≤ 0 copy). Allocates nothing.
    ///
    /// Why the low-pass: what is left at the highest frequencies differs most between the two
    /// images of a real camera (noise, a defocus or motion blur in one of them, JPEG's blocks,
    /// the interpolation of a rendered or warped view), and it carries little of the texture's
    /// gradient energy; see [`crate::Config::refine_lowpass_sigma_px`] for what it bought.
    pub(crate) fn apply(
        &mut self,
        src: &[f32],
        usable: Option<&[bool]>,
        dst: &mut [f32],
        sigma: f64,
        lowpass: f64,
    ) {
        self.high_pass(src, usable, dst, sigma);
        if lowpass > 0.0 {
            self.blur_normalised(usable, dst, lowpass);
        }
    }

    /// `dst = G(dst)` normalised as [`HighPass::apply`] says, masked pixels 0.
    fn blur_normalised(&mut self, usable: Option<&[bool]>, dst: &mut [f32], sigma: f64) {
        let (r, alpha) = extended_box_for(sigma);
        match usable {
            None => self.normalised_blur(dst, false, r, alpha),
            Some(m) => {
                // Masked pixels of `dst` are 0 already (`high_pass`).
                for (c, &u) in self.den.iter_mut().zip(m) {
                    *c = if u { 1.0 } else { 0.0 };
                }
                self.normalised_blur(dst, true, r, alpha);
                for (d, &u) in dst.iter_mut().zip(m) {
                    if !u {
                        *d = 0.0;
                    }
                }
            }
        }
    }

    /// `img = G(img) / G(weight)`, the blur of [`extended_box_for`]'s `(r, alpha)`: with
    /// `weighted`, the weight in `den` (blurred in place; 0 where that is below 1e-3),
    /// without, 1 over the view (the blur's `profiles`). `img` holds the weighted values.
    fn normalised_blur(&mut self, img: &mut [f32], weighted: bool, r: usize, alpha: f32) {
        let (w, h) = (self.w, self.h);
        if weighted {
            blur3(img, &mut self.tmp, &mut self.acc, w, h, r, alpha);
            blur3(&mut self.den, &mut self.tmp, &mut self.acc, w, h, r, alpha);
            divide_by_weight(img, &self.den);
        } else if r == 0 {
            // The division in the blur's own pass.
            self.profiles(r, alpha);
            let profiles = Some((&self.inv_prof_x[..], &self.inv_prof_y[..]));
            let scratch = (&mut self.tmp[..], &mut self.acc[..]);
            seven_tap_passes(img, scratch, (w, h), seven_taps(alpha), profiles);
        } else {
            blur3(img, &mut self.tmp, &mut self.acc, w, h, r, alpha);
            self.profiles(r, alpha);
            divide_by_profiles(img, &self.inv_prof_x, &self.inv_prof_y);
        }
    }

    /// The weight of the image inside a blur's window, one profile per axis (the blur is
    /// separable and the image a rectangle): [`blur3`]'s passes along a line of ones, stored
    /// as reciprocals (`inv_prof_x`, `inv_prof_y`) so that the division by them is a product.
    fn profiles(&mut self, r: usize, alpha: f32) {
        let (w, h) = (self.w, self.h);
        let (px, py) = (&mut self.inv_prof_x, &mut self.inv_prof_y);
        px.fill(1.0);
        py.fill(1.0);
        if r == 0 {
            let k = seven_taps(alpha);
            self.acc[..w].copy_from_slice(px);
            seven_tap_line(&self.acc[..w], px, k);
            self.acc[..h].copy_from_slice(py);
            seven_tap_line(&self.acc[..h], py, k);
        } else {
            for _ in 0..3 {
                self.acc[..w].copy_from_slice(px);
                line_zero(&self.acc[..w], px, r, alpha);
                self.acc[..h].copy_from_slice(py);
                line_zero(&self.acc[..h], py, r, alpha);
            }
        }
        for p in px.iter_mut().chain(py.iter_mut()) {
            *p = 1.0 / *p;
        }
    }

    /// `dst = src − G(src)`; `sigma` ≤ 0 copies.
    fn high_pass(&mut self, src: &[f32], usable: Option<&[bool]>, dst: &mut [f32], sigma: f64) {
        if sigma <= 0.0 {
            dst.copy_from_slice(src);
            if let Some(m) = usable {
                for (d, &u) in dst.iter_mut().zip(m) {
                    if !u {
                        *d = 0.0;
                    }
                }
            }
            return;
        }
        // `dst` = the local mean (and under a mask `den` the blurred usable weight).
        if sigma >= HALF_RES_MIN_SIGMA
            && let Some(coarse) = self.coarse.as_deref_mut()
        {
            let sigma_half = ((sigma * sigma - HALF_RES_VARIANCE) / 4.0).sqrt();
            let planes = (&mut self.half_img[..], &mut self.acc[..]);
            let weight = usable.is_some().then_some(&mut self.den[..]);
            let size = (self.w, self.h);
            local_mean_at_half(coarse, planes, src, usable, (dst, weight, size), sigma_half);
            if usable.is_none() {
                // `dst = src − mean` already, in the interpolation's pass.
                return;
            }
        } else {
            let (r, alpha) = extended_box_for(sigma);
            match usable {
                None => dst.copy_from_slice(src),
                Some(m) => {
                    for (((d, c), &s), &u) in
                        dst.iter_mut().zip(self.den.iter_mut()).zip(src).zip(m)
                    {
                        (*d, *c) = if u { (s, 1.0) } else { (0.0, 0.0) };
                    }
                }
            }
            self.normalised_blur(dst, usable.is_some(), r, alpha);
        }
        match usable {
            None => {
                for (d, &s) in dst.iter_mut().zip(src) {
                    *d = s - *d;
                }
            }
            Some(m) => {
                // 0 where no usable pixel is near.
                for (((d, &c), &s), &u) in dst.iter_mut().zip(&self.den).zip(src).zip(m) {
                    *d = if u && c > 1e-3 { s - *d } else { 0.0 };
                }
            }
        }
    }
}

/// `mean` (full resolution) = the local mean of `src` under `usable`, computed on the 2x2
/// averages of `src` (and of the usable weight) with the half-resolution filter `coarse` at
/// `sigma_half` (half-resolution px), normalised as [`HighPass::apply`] says, and interpolated
/// back bilinearly (0 where no usable pixel is near), and under a mask the blurred usable
/// weight likewise into `weight`. Without a mask `mean` is `src` minus the local mean, the
/// high-pass itself ([`upsample_bilinear`]'s `minus`). `half` holds `coarse`'s image, `row` is scratch of a row of
/// `mean`; `src`, `mean` and `weight` are `w x h` with `w/2 x h/2` the size of `coarse`.
fn local_mean_at_half(
    coarse: &mut HighPass,
    (half, row): (&mut [f32], &mut [f32]),
    src: &[f32],
    usable: Option<&[bool]>,
    (mean, weight, (w, h)): (&mut [f32], Option<&mut [f32]>, (usize, usize)),
    sigma_half: f64,
) {
    let (w2, h2) = (coarse.w, coarse.h);
    let (r, alpha) = extended_box_for(sigma_half);
    match usable {
        None => crate::refine::half(src, w, h, half),
        Some(m) => {
            for y in 0..h2 {
                for x in 0..w2 {
                    let i = 2 * y * w + 2 * x;
                    let (mut s, mut n) = (0.0f32, 0.0f32);
                    for j in [i, i + 1, i + w, i + w + 1] {
                        if m[j] {
                            s += src[j];
                            n += 1.0;
                        }
                    }
                    half[y * w2 + x] = 0.25 * s;
                    coarse.den[y * w2 + x] = 0.25 * n;
                }
            }
        }
    }
    coarse.normalised_blur(half, usable.is_some(), r, alpha);
    debug_assert!(w == 2 * w2 && h == 2 * h2);
    let minus = usable.is_none().then_some(src);
    upsample_bilinear(half, (w2, h2), mean, &mut row[..w2], minus);
    if let Some(weight) = weight {
        upsample_bilinear(&coarse.den, (w2, h2), weight, &mut row[..w2], None);
    }
}

/// Bilinear interpolation of the `w2 x h2` image `half` of 2x2 averages onto the `2·w2 x
/// 2·h2` pixels it averaged (`out`): pixel `2i` sits a quarter of a half pixel before half
/// pixel `i`, `2i + 1` a quarter after (weights 1/4 and 3/4), the border clamped; with
/// `minus`, `out = minus − that interpolation` (the high-pass's subtraction, in the same
/// pass). `row` is scratch of `w2`. Per output row, the two half rows blended first, then
/// the pairs of outputs of each half pixel, the two ends apart, so that the inner loop reads
/// its neighbours without a clamp (it vectorises). Measured (issue 16, `perf` of the bench
/// pair): 3.0 % of a registration for the interpolation alone, 1.5 % now with the subtraction.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn upsample_bilinear(
    half: &[f32],
    (w2, h2): (usize, usize),
    out: &mut [f32],
    row: &mut [f32],
    minus: Option<&[f32]>,
) {
    let w = 2 * w2;
    for y in 0..2 * h2 {
        let j = y / 2;
        let k = if y % 2 == 0 {
            j.saturating_sub(1)
        } else {
            (j + 1).min(h2 - 1)
        };
        let (near, far) = (&half[j * w2..(j + 1) * w2], &half[k * w2..(k + 1) * w2]);
        for (o, (&a, &b)) in row.iter_mut().zip(near.iter().zip(far)) {
            *o = 0.75 * a + 0.25 * b;
        }
        let orow = &mut out[y * w..(y + 1) * w];
        let pairs = orow.as_chunks_mut::<2>().0;
        let pair = |i: usize| {
            let (l, c, r) = (row[i.saturating_sub(1)], row[i], row[(i + 1).min(w2 - 1)]);
            [0.25 * l + 0.75 * c, 0.75 * c + 0.25 * r]
        };
        let ends = [0, w2 - 1];
        for i in ends {
            pairs[i] = pair(i);
        }
        if w2 > 2 {
            let (l, c, r) = (&row[..w2 - 2], &row[1..w2 - 1], &row[2..]);
            let inner = pairs[1..w2 - 1].iter_mut().zip(l.iter().zip(c).zip(r));
            for (p, ((&l, &c), &r)) in inner {
                *p = [0.25 * l + 0.75 * c, 0.75 * c + 0.25 * r];
            }
        }
        if let Some(m) = minus {
            for (o, &s) in orow.iter_mut().zip(&m[y * w..(y + 1) * w]) {
                *o = s - *o;
            }
        }
    }
}

/// `img /= den` where `den` is above 1e-3, 0 elsewhere ([`HighPass::normalised_blur`]).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn divide_by_weight(img: &mut [f32], den: &[f32]) {
    for (d, &c) in img.iter_mut().zip(den) {
        *d = if c > 1e-3 { *d / c } else { 0.0 };
    }
}

/// `img(x, y) /= prof_x(x)·prof_y(y)` ([`HighPass::normalised_blur`]), given the profiles'
/// reciprocals `inv_x`, `inv_y`.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn divide_by_profiles(img: &mut [f32], inv_x: &[f32], inv_y: &[f32]) {
    for (row, &iy) in img.chunks_exact_mut(inv_x.len()).zip(inv_y) {
        for (d, &ix) in row.iter_mut().zip(inv_x) {
            *d *= ix * iy;
        }
    }
}

/// One extended-box pass (zeros beyond the border) of a line `src` into `dst`.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn line_zero(src: &[f32], dst: &mut [f32], r: usize, alpha: f32) {
    let n = src.len();
    let norm = 1.0 / ((2 * r + 1) as f32 + 2.0 * alpha);
    let get = |k: isize| -> f32 {
        if k >= 0 && (k as usize) < n {
            src[k as usize]
        } else {
            0.0
        }
    };
    let ri = r as isize;
    let mut s: f32 = src[..(r + 1).min(n)].iter().sum();
    let edge = |i: usize, s: &mut f32, dst: &mut [f32]| {
        let x = i as isize;
        dst[i] = (*s + alpha * (get(x - ri - 1) + get(x + ri + 1))) * norm;
        *s += get(x + ri + 1) - get(x - ri);
    };
    // Inside [r + 1, n − r − 1) every index is in the line: no edge tests there.
    let (lo, hi) = ((r + 1).min(n), n.saturating_sub(r + 1).max((r + 1).min(n)));
    for i in 0..lo {
        edge(i, &mut s, dst);
    }
    for i in lo..hi {
        let (a, b) = (src[i + r + 1], src[i - r - 1]);
        dst[i] = (s + alpha * (a + b)) * norm;
        s += a - src[i - r];
    }
    for i in hi..n {
        edge(i, &mut s, dst);
    }
}

/// Three extended-box passes (zeros beyond the border) along both axes of the `w x h` image
/// `img`, in place; `tmp` (`w·h`) and `acc` (`max(w, h)`) are scratch. Boxes of radius 1 and
/// more run as running sums ([`box3`]). A box of radius 0 (three taps: the refinement's
/// low-pass up to σ = √2 px) runs as its three passes' one kernel of seven taps
/// ([`seven_tap_passes`]), with zeros beyond the border for that kernel: it differs from three
/// passes that each drop what falls beyond the border on the two pixels next to it, and the
/// weight the blur is normalised by ([`HighPass::apply`]) goes through the same kernel.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn blur3(
    img: &mut [f32],
    tmp: &mut [f32],
    acc: &mut [f32],
    w: usize,
    h: usize,
    r: usize,
    alpha: f32,
) {
    if r == 0 {
        seven_tap_passes(img, (tmp, acc), (w, h), seven_taps(alpha), None);
    } else {
        box3(img, tmp, acc, w, h, r, alpha);
    }
}

/// The kernel of three passes of the box `[α, 1, α] / (1 + 2α)`, from its centre out: taps
/// 0, ±1, ±2, ±3 (they sum to 1).
fn seven_taps(alpha: f32) -> [f32; 4] {
    let norm = 1.0 / (1.0 + 2.0 * alpha);
    let (a, c) = (alpha * norm, norm);
    // The impulse through three passes (the per-frame path: no allocation).
    let mut k = [0.0f32; 7];
    k[3] = 1.0;
    for _ in 0..3 {
        let prev = k;
        for (i, o) in k.iter_mut().enumerate() {
            let at = |j: usize| prev.get(j).copied().unwrap_or(0.0);
            *o = c * prev[i] + a * (at(i.wrapping_sub(1)) + at(i + 1));
        }
    }
    [k[3], k[4], k[5], k[6]]
}

/// [`blur3`] for radius 0: the seven taps `k` ([`seven_taps`]) down the columns, then along
/// the rows, zeros beyond the border, and with `profiles` ([`HighPass::profiles`]'
/// reciprocals) each output divided by `prof_x(x)·prof_y(y)` ([`divide_by_profiles`]) as a
/// product (issue 16: ~3 % off the current frame's band-pass), in one pass over the image: each
/// row is filtered down its column into `col` (`acc`) and then along itself back into `img`;
/// the three original rows above it that the next rows still read are kept in `tmp` (a ring of
/// three rows). Measured at 256² (issue 16, the band-pass of σ = 8 and 1 px): one pass per
/// axis where the three passes of three taps took six, a registration −15 µs (min of 300
/// calls, 641 → 625 µs); in one pass with the division, 5.3 → 4.5 % of a registration (`perf`
/// of the bench pair).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn seven_tap_passes(
    img: &mut [f32],
    (tmp, col): (&mut [f32], &mut [f32]),
    (w, h): (usize, usize),
    k: [f32; 4],
    profiles: Option<(&[f32], &[f32])>,
) {
    let col = &mut col[..w];
    for y in 0..h {
        {
            // The original row `yy`: below `y` from the ring, from `y` on still in `img`.
            let row = |yy: usize| -> &[f32] {
                if yy < y {
                    &tmp[(yy % 3) * w..][..w]
                } else {
                    &img[yy * w..][..w]
                }
            };
            if y >= 3 && y + 3 < h {
                let (u3, u2, u1, m) = (row(y - 3), row(y - 2), row(y - 1), row(y));
                let (d1, d2, d3) = (row(y + 1), row(y + 2), row(y + 3));
                for x in 0..w {
                    col[x] = k[0] * m[x]
                        + k[1] * (u1[x] + d1[x])
                        + k[2] * (u2[x] + d2[x])
                        + k[3] * (u3[x] + d3[x]);
                }
            } else {
                for (o, &v) in col.iter_mut().zip(row(y)) {
                    *o = k[0] * v;
                }
                for (d, &kd) in k.iter().enumerate().skip(1) {
                    for yy in [y.wrapping_sub(d), y + d] {
                        if yy < h {
                            for (o, &v) in col.iter_mut().zip(row(yy)) {
                                *o += kd * v;
                            }
                        }
                    }
                }
            }
        }
        // Row `y − 3`'s slot takes row `y`: the rows after it read `y − 2` on.
        let out = &mut img[y * w..(y + 1) * w];
        tmp[(y % 3) * w..][..w].copy_from_slice(out);
        seven_tap_line(col, out, k);
        if let Some((inv_x, inv_y)) = profiles {
            let iy = inv_y[y];
            for (d, &ix) in out.iter_mut().zip(inv_x) {
                *d *= ix * iy;
            }
        }
    }
}

/// `out[x] = Σ k[|d|]·row[x + d]` over `|d| ≤ 3`, zeros beyond the ends. Inlined always into
/// [`seven_tap_passes`], so that it runs in that one's AVX2 build.
#[inline(always)]
fn seven_tap_line(row: &[f32], out: &mut [f32], k: [f32; 4]) {
    let n = row.len();
    let at = |x: usize| -> f32 {
        let mut v = k[0] * row[x];
        for (d, &kd) in k.iter().enumerate().skip(1) {
            if x >= d {
                v += kd * row[x - d];
            }
            if x + d < n {
                v += kd * row[x + d];
            }
        }
        v
    };
    if n < 7 {
        for (x, o) in out.iter_mut().enumerate() {
            *o = at(x);
        }
        return;
    }
    for x in (0..3).chain(n - 3..n) {
        out[x] = at(x);
    }
    let m = n - 6;
    let (u3, u2, u1, c) = (&row[..m], &row[1..m + 1], &row[2..m + 2], &row[3..m + 3]);
    let (d1, d2, d3) = (&row[4..m + 4], &row[5..m + 5], &row[6..m + 6]);
    for (i, o) in out[3..n - 3].iter_mut().enumerate() {
        *o = k[0] * c[i] + k[1] * (u1[i] + d1[i]) + k[2] * (u2[i] + d2[i]) + k[3] * (u3[i] + d3[i]);
    }
}

/// [`blur3`] as running sums.
///
/// Every pass runs down the columns as running sums of whole rows (contiguous, so the compiler
/// vectorises them): three down the columns, a transpose, three down the former rows, a
/// transpose back. The passes are linear with zero edges, so their order does not matter; a
/// running sum along a row is one serial chain of additions (issue 16: the row passes were
/// ~7 % of a registration).
fn box3(
    img: &mut [f32],
    tmp: &mut [f32],
    acc: &mut [f32],
    w: usize,
    h: usize,
    r: usize,
    alpha: f32,
) {
    column_pass(img, tmp, acc, w, h, r, alpha);
    column_pass(tmp, img, acc, w, h, r, alpha);
    column_pass(img, tmp, acc, w, h, r, alpha);
    transpose::transpose(tmp, img, w, h);
    column_pass(img, tmp, acc, h, w, r, alpha);
    column_pass(tmp, img, acc, h, w, r, alpha);
    column_pass(img, tmp, acc, h, w, r, alpha);
    transpose::transpose(tmp, img, h, w);
}

/// One extended-box pass (zeros beyond the border) down the columns of the `w x h` image
/// `src` into `dst`, as running sums of whole rows in `acc`.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512cd+avx512dq+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn column_pass(
    src: &[f32],
    dst: &mut [f32],
    acc: &mut [f32],
    w: usize,
    h: usize,
    r: usize,
    alpha: f32,
) {
    let norm = 1.0 / ((2 * r + 1) as f32 + 2.0 * alpha);
    let acc = &mut acc[..w];
    acc.fill(0.0);
    for row in src.chunks_exact(w).take(r + 1) {
        for (a, &v) in acc.iter_mut().zip(row) {
            *a += v;
        }
    }
    let row = |k: isize| -> Option<&[f32]> {
        (k >= 0 && (k as usize) < h).then(|| &src[k as usize * w..(k as usize + 1) * w])
    };
    let ri = r as isize;
    for y in 0..h {
        let yi = y as isize;
        let out = &mut dst[y * w..(y + 1) * w];
        let (before, after) = (row(yi - ri - 1), row(yi + ri + 1));
        match (before, after) {
            (Some(b), Some(a)) => {
                for (((o, &s), &b), &a) in out.iter_mut().zip(acc.iter()).zip(b).zip(a) {
                    *o = (s + alpha * (b + a)) * norm;
                }
            }
            (Some(e), None) | (None, Some(e)) => {
                for ((o, &s), &e) in out.iter_mut().zip(acc.iter()).zip(e) {
                    *o = (s + alpha * e) * norm;
                }
            }
            (None, None) => {
                for (o, &s) in out.iter_mut().zip(acc.iter()) {
                    *o = s * norm;
                }
            }
        }
        if let Some(a) = after {
            for (s, &v) in acc.iter_mut().zip(a) {
                *s += v;
            }
        }
        if let Some(b) = row(yi - ri) {
            for (s, &v) in acc.iter_mut().zip(b) {
                *s -= v;
            }
        }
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
        box_blur(&mut fast, &mut tmp, w, h, r);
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
            let n = 129;
            let mut a = vec![0.0f32; n];
            a[64] = 1.0;
            let mut b = vec![0.0f32; n];
            let (r, alpha) = extended_box_for(sigma);
            for _ in 0..3 {
                line_zero(&a, &mut b, r, alpha);
                std::mem::swap(&mut a, &mut b);
            }
            let mass: f64 = a.iter().map(|&v| f64::from(v)).sum();
            let var: f64 = a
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
            assert!((mass - 1.0).abs() < 1e-5, "σ {sigma}: mass {mass}");
        }
    }

    #[test]
    fn the_seven_taps_are_three_three_tap_passes() {
        for alpha in [0.0f32, 0.1, 0.25, 0.5, 1.0] {
            let mut a = vec![0.0f32; 15];
            a[7] = 1.0;
            let mut b = vec![0.0f32; 15];
            for _ in 0..3 {
                line_zero(&a, &mut b, 0, alpha);
                std::mem::swap(&mut a, &mut b);
            }
            let k = seven_taps(alpha);
            for d in 0..8 {
                let want = k.get(d).copied().unwrap_or(0.0);
                assert!((a[7 + d] - want).abs() < 1e-7 && (a[7 - d] - want).abs() < 1e-7);
            }
        }
    }

    #[test]
    fn three_zero_edge_passes_match_the_direct_sums() {
        // The running sums (r ≥ 1) and the seven-tap kernel (r = 0), on views of a few sizes,
        // the smallest narrower than the kernel.
        for (w, h, r, alpha) in [
            (11, 7, 2, 0.3f32),
            (11, 7, 0, 0.25),
            (40, 9, 1, 0.1),
            (40, 23, 0, 0.4),
            (2, 3, 0, 0.5),
            (9, 8, 0, 0.35),
        ] {
            three_zero_edge_passes_match_the_direct_sums_for(w, h, r, alpha);
        }
    }

    fn three_zero_edge_passes_match_the_direct_sums_for(w: usize, h: usize, r: usize, alpha: f32) {
        let img: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 11) as f32).collect();
        let mut fast = img.clone();
        let (mut tmp, mut acc) = (vec![0.0; w * h], vec![0.0; w.max(h)]);
        blur3(&mut fast, &mut tmp, &mut acc, w, h, r, alpha);
        // r = 0: one pass of the three passes' kernel, zeros beyond the border for it.
        let seven = seven_taps(alpha);
        let weight = |d: isize| match d.unsigned_abs() {
            k if r == 0 => seven.get(k).copied().unwrap_or(0.0),
            k if k <= r => 1.0,
            k if k == r + 1 => alpha,
            _ => 0.0,
        };
        let norm = if r == 0 {
            1.0
        } else {
            (2 * r + 1) as f32 + 2.0 * alpha
        };
        let mut want = img.clone();
        for _ in 0..if r == 0 { 1 } else { 3 } {
            let prev = want.clone();
            for y in 0..h as isize {
                for x in 0..w as isize {
                    let mut s = 0.0;
                    for yy in 0..h as isize {
                        for xx in 0..w as isize {
                            s += weight(xx - x)
                                * weight(yy - y)
                                * prev[yy as usize * w + xx as usize];
                        }
                    }
                    want[y as usize * w + x as usize] = s / (norm * norm);
                }
            }
        }
        for (i, (got, want)) in fast.iter().zip(&want).enumerate() {
            assert!(
                (got - want).abs() < 1e-4,
                "{w}x{h}, r {r}: ({}, {}): {got} vs {want}",
                i % w,
                i / w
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
        let mut hp = HighPass::new(w, h);
        hp.apply(&src, None, &mut dst, 4.0, 0.0);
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
        hp.apply(&blocked, Some(&usable), &mut masked, 4.0, 0.0);
        for y in 8..24 {
            for x in 8..24 {
                let d = masked[y * w + x] - texture(x, y);
                assert!(d.abs() < 2.0, "({x}, {y}): {d}");
            }
        }
    }

    #[test]
    fn the_half_resolution_local_mean_is_the_full_resolution_one() {
        // A rough texture on a ramp, 96 x 80, with and without a mask: the band-pass through
        // the half-resolution mean against the one of the same width at full resolution, at
        // the key's σ and at the narrowest that takes the half-resolution path (narrower ones
        // are the full-resolution path itself).
        let (w, h) = (96usize, 80usize);
        for sigma in [8.0, HALF_RES_MIN_SIGMA, 5.9] {
            let src: Vec<f32> = (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as f32, (i / w) as f32);
                    100.0 + 0.8 * x - 0.5 * y
                        + ((i * 7919) % 61) as f32
                        + 30.0 * (x / 7.0).sin() * (y / 5.0).cos()
                })
                .collect();
            let usable: Vec<bool> = (0..w * h).map(|i| !(i % w > 60 && i / w < 20)).collect();
            for mask in [None, Some(&usable[..])] {
                let (mut fast, mut slow) = (vec![0.0; w * h], vec![0.0; w * h]);
                let mut half = HighPass::new(w, h);
                assert!(half.coarse.is_some());
                half.apply(&src, mask, &mut fast, sigma, 1.0);
                HighPass::new_single(w, h).apply(&src, mask, &mut slow, sigma, 1.0);
                let worst = fast
                    .iter()
                    .zip(&slow)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max);
                let texture = slow.iter().map(|v| v * v).sum::<f32>() / (w * h) as f32;
                assert!(
                    if sigma < HALF_RES_MIN_SIGMA {
                        worst <= 0.0
                    } else {
                        worst < 0.05 * texture.sqrt()
                    },
                    "σ {sigma}, mask {}: {worst} against an RMS of {}",
                    mask.is_some(),
                    texture.sqrt()
                );
            }
        }
        // An odd side keeps the full-resolution blur.
        assert!(HighPass::new(97, 80).coarse.is_none());
    }

    /// [`upsample_bilinear`] against the bilinear interpolation of the half pixels written out
    /// per pixel (pixel `2i` a quarter of a half pixel before half pixel `i`, `2i + 1` a
    /// quarter after, the border clamped), for views down to one or two half pixels a side;
    /// with `minus`, exactly `minus` minus that.
    #[test]
    fn the_upsampling_is_the_bilinear_interpolation_of_the_half_pixels() {
        for (w2, h2) in [(7usize, 5usize), (2, 3), (1, 2), (16, 16)] {
            let half: Vec<f32> = (0..w2 * h2).map(|i| ((i * 37) % 11) as f32 - 3.0).collect();
            let (w, h) = (2 * w2, 2 * h2);
            let (mut out, mut row) = (vec![0.0; w * h], vec![0.0; w2]);
            upsample_bilinear(&half, (w2, h2), &mut out, &mut row, None);
            // The half pixel of output pixel `p` and its neighbour on the side of `p`.
            let taps = |p: usize, n: usize| {
                let i = p / 2;
                let j = if p.is_multiple_of(2) {
                    i.saturating_sub(1)
                } else {
                    (i + 1).min(n - 1)
                };
                (i, j)
            };
            for y in 0..h {
                let (iy, jy) = taps(y, h2);
                for x in 0..w {
                    let (ix, jx) = taps(x, w2);
                    let at = |xx: usize, yy: usize| half[yy * w2 + xx];
                    let near = 0.75 * at(ix, iy) + 0.25 * at(ix, jy);
                    let far = 0.75 * at(jx, iy) + 0.25 * at(jx, jy);
                    let want = 0.75 * near + 0.25 * far;
                    let got = out[y * w + x];
                    assert!(
                        (got - want).abs() <= 1e-5,
                        "{w2}x{h2} at ({x}, {y}): {got} vs {want}"
                    );
                }
            }
            let src: Vec<f32> = (0..w * h).map(|i| (i % 13) as f32).collect();
            let mut minus = vec![0.0; w * h];
            upsample_bilinear(&half, (w2, h2), &mut minus, &mut row, Some(&src));
            for ((m, s), o) in minus.iter().zip(&src).zip(&out) {
                assert_eq!(m.to_bits(), (s - o).to_bits());
            }
        }
    }

    /// The unmasked low-pass of radius 0, whose division by the blur's profiles runs in the
    /// blur's own pass, is exactly [`blur3`] followed by [`divide_by_profiles`].
    #[test]
    fn the_fused_division_is_the_blur_divided_by_its_profiles() {
        for (w, h) in [(40usize, 23usize), (9, 2), (5, 7)] {
            let img: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 61) as f32).collect();
            let alpha = 0.3;
            let mut filter = HighPass::new_single(w, h);
            let mut fused = img.clone();
            filter.normalised_blur(&mut fused, false, 0, alpha);
            let mut plain = img.clone();
            let (mut tmp, mut acc) = (vec![0.0; w * h], vec![0.0; w.max(h)]);
            blur3(&mut plain, &mut tmp, &mut acc, w, h, 0, alpha);
            divide_by_profiles(&mut plain, &filter.inv_prof_x, &filter.inv_prof_y);
            assert_eq!(fused, plain, "{w}x{h}");
        }
    }

    #[test]
    fn the_low_pass_removes_the_finest_texture_and_keeps_a_long_wave_up_to_the_border() {
        let (w, h) = (64, 48);
        let wave = |x: usize, y: usize| {
            20.0 * (std::f32::consts::TAU * (x as f32 / 32.0 + y as f32 / 48.0)).sin()
        };
        let checker = |x: usize, y: usize| {
            if (x + y).is_multiple_of(2) {
                10.0
            } else {
                -10.0
            }
        };
        let src: Vec<f32> = (0..w * h)
            .map(|i| wave(i % w, i / w) + checker(i % w, i / w))
            .collect();
        let mut hp = HighPass::new(w, h);
        let mut dst = vec![0.0; w * h];
        // The low-pass alone (no high-pass): the checkerboard at the Nyquist frequency is
        // attenuated to a fraction of its amplitude, the long wave kept, the border too (the
        // window's weight is normalised there, not filled with zeros).
        hp.apply(&src, None, &mut dst, 0.0, 1.0);
        let (mut inner, mut edge) = (0.0f32, 0.0f32);
        for y in 0..h {
            for x in 0..w {
                let d = (dst[y * w + x] - wave(x, y)).abs();
                if (2..w - 2).contains(&x) && (2..h - 2).contains(&y) {
                    inner = inner.max(d);
                } else {
                    edge = edge.max(d);
                }
            }
        }
        // Inside: the wave loses 3 % (0.6 of 20), the checkerboard (10) nearly all. At the
        // border the one-sided window shifts the wave's phase a little, but zeros beyond the
        // border would halve it (an error of 10 and more).
        assert!(
            inner < 1.0,
            "low-passed minus the wave inside: up to {inner}"
        );
        assert!(
            edge < 5.0,
            "low-passed minus the wave at the border: up to {edge}"
        );
        // Under a mask, masked pixels are 0 and do not leak: a bright block changes nothing
        // beyond the filter's reach.
        let usable: Vec<bool> = (0..w * h).map(|i| !(i % w < 8 && i / w < 8)).collect();
        let blocked: Vec<f32> = src
            .iter()
            .zip(&usable)
            .map(|(&v, &u)| if u { v } else { 1000.0 })
            .collect();
        let mut masked = vec![0.0; w * h];
        hp.apply(&blocked, Some(&usable), &mut masked, 0.0, 1.0);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if !usable[i] {
                    assert!(
                        masked[i].abs() < f32::MIN_POSITIVE,
                        "masked pixel {i}: {}",
                        masked[i]
                    );
                } else {
                    let d = masked[i] - dst[i];
                    assert!(d.abs() < 3.0, "({x}, {y}): {d} from the unmasked low-pass");
                }
            }
        }
    }
}

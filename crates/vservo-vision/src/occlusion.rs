//! Occluded regions of the fine refinement: blocks of the key where the current image does not
//! show the key's texture (a hand, a cable, an occluder's soft edge), found from the
//! residuals of a converged refinement and left out of the steps after it.
//!
//! Why: Tukey's weights reject a pixel whose residual is large, but an occluder's soft edge and
//! the texture just around it leave residuals of a few σ that keep a weight and pull the
//! estimate the same way all along the edge. Outliers of an occluder are coherent in space;
//! inliers' residuals are not. A block is occluded when it carries signal (in the key or the
//! current image) and the two do not correlate there; its neighbours go with it (the edge).
//! A blurred current image lowers the amplitude, not the correlation, so blur is not taken
//! for an occluder. Measured (session 13, realism bank): `mixed`'s r121 (tilt, defocus, an
//! occluder over the strongest texture) 1.88 px and −1.9 % in scale → 0.78 px and −0.69 %;
//! see [`crate::Config::occlusion_blocks`].

use crate::refine::{KeyLevel, Sample};

/// Side of a block in key pixels: the width of an occluder's soft edge and of the texture it
/// disturbs; at the fine level's stride 3 a block holds about 28 grid pixels, half of them
/// kept. Measured on r121: 12 px blocks leave it at −1.8 % (a block's statistics too noisy
/// to flag the edge), 16 and 24 px reach −0.7 %.
const BLOCK_PX: usize = 16;

/// A block's samples must have an RMS above this many robust σ in the key or in the current
/// image to be judged (a flat block of noise does not correlate either, and does not pull).
const SIGNAL_SIGMAS: f32 = 2.5;

/// A block is occluded below this correlation of key and current (uncentred: the band-passed
/// images have no local mean). Aligned blocks of the clean bank score above 0.9, blurred ones
/// above 0.6.
const MAX_CORRELATION: f32 = 0.3;

/// Fewest samples of a block for its correlation to mean something.
const MIN_SAMPLES: f32 = 6.0;

/// The occluded blocks of one refinement, sized once for the view.
pub(crate) struct Occlusion {
    bw: usize,
    bh: usize,
    /// Per block: samples, Σk², Σv², Σk·v.
    stats: Vec<[f32; 4]>,
    flagged: Vec<bool>,
    excluded: Vec<bool>,
    any: bool,
}

impl Occlusion {
    pub(crate) fn new(w: usize, h: usize) -> Self {
        let (bw, bh) = (w.div_ceil(BLOCK_PX), h.div_ceil(BLOCK_PX));
        Self {
            bw,
            bh,
            stats: vec![[0.0; 4]; bw * bh],
            flagged: vec![false; bw * bh],
            excluded: vec![false; bw * bh],
            any: false,
        }
    }

    /// Forgets the blocks found (a new refinement).
    pub(crate) fn clear(&mut self) {
        self.any = false;
    }

    #[inline]
    fn block(&self, s: &Sample) -> usize {
        (usize::from(s.y) / BLOCK_PX) * self.bw + usize::from(s.x) / BLOCK_PX
    }

    /// Finds the occluded blocks from the samples of a converged step (`gain·v + offset`
    /// against the key's `rkey`, residual scale `sigma`) and excludes them and their eight
    /// neighbours; returns whether any block is excluded. Allocates nothing.
    pub(crate) fn detect(
        &mut self,
        level: &KeyLevel,
        samples: &[Sample],
        gain: f32,
        offset: f32,
        sigma: f32,
    ) -> bool {
        self.stats.fill([0.0; 4]);
        for s in samples {
            let b = self.block(s);
            let k = level.rkey[s.i as usize];
            let v = gain * s.v + offset;
            let st = &mut self.stats[b];
            st[0] += 1.0;
            st[1] += k * k;
            st[2] += v * v;
            st[3] += k * v;
        }
        let floor = SIGNAL_SIGMAS * SIGNAL_SIGMAS * sigma * sigma;
        for (f, &[n, kk, vv, kv]) in self.flagged.iter_mut().zip(&self.stats) {
            *f = n >= MIN_SAMPLES
                && kk.max(vv) > floor * n
                && kv < MAX_CORRELATION * (kk * vv).sqrt();
        }
        let (bw, bh) = (self.bw, self.bh);
        self.any = false;
        for by in 0..bh {
            for bx in 0..bw {
                let near = (by.saturating_sub(1)..(by + 2).min(bh)).any(|y| {
                    self.flagged[y * bw + bx.saturating_sub(1)..y * bw + (bx + 2).min(bw)]
                        .iter()
                        .any(|&f| f)
                });
                self.excluded[by * bw + bx] = near;
                self.any |= near;
            }
        }
        self.any
    }

    /// Drops the samples of excluded blocks.
    pub(crate) fn retain(&self, samples: &mut Vec<Sample>) {
        if self.any {
            samples.retain(|s| !self.excluded[self.block(s)]);
        }
    }

    /// Whether the block holding key pixel `(x, y)` is excluded.
    #[cfg(test)]
    fn excludes(&self, x: usize, y: usize) -> bool {
        self.excluded[(y / BLOCK_PX) * self.bw + x / BLOCK_PX]
    }

    /// The share of the view's blocks excluded.
    #[cfg(test)]
    fn excluded_share(&self) -> f64 {
        self.excluded.iter().filter(|&&e| e).count() as f64 / self.excluded.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: usize = 256;

    /// A key level of a rough texture (σ ≈ 70 grey levels) and its stride-3 grid samples with
    /// the current image's value `cur(x, y, key value)`.
    fn samples(cur: impl Fn(usize, usize, f32) -> f32) -> (KeyLevel, Vec<Sample>) {
        let mut level = KeyLevel::new(N, N, 0);
        for (i, v) in level.rkey.iter_mut().enumerate() {
            *v = ((i * 7919 + i / N * 104_729) % 251) as f32 - 125.0;
        }
        let mut out = Vec::new();
        for y in (0..N).step_by(3) {
            for x in (0..N).step_by(3) {
                let i = y * N + x;
                out.push(Sample {
                    g: 0,
                    i: i as u32,
                    x: x as u16,
                    y: y as u16,
                    v: cur(x, y, level.rkey[i]),
                });
            }
        }
        (level, out)
    }

    /// A deterministic noise in [−1, 1).
    fn noise(x: usize, y: usize) -> f32 {
        (((x * 31 + y * 17) * 2_654_435_761usize) % 1000) as f32 / 500.0 - 1.0
    }

    #[test]
    fn an_occluder_and_its_edge_are_excluded_and_blur_or_flat_regions_are_not() {
        let mut occ = Occlusion::new(N, N);
        // A dark disc of radius 40 px around (170, 180) whose edge fades over 10 px, the key's
        // texture elsewhere with a little noise.
        let (level, mut s) = samples(|x, y, k| {
            let r = ((x as f32 - 170.0).powi(2) + (y as f32 - 180.0).powi(2)).sqrt();
            let a = ((r - 40.0) / 10.0).clamp(0.0, 1.0);
            a * k + (1.0 - a) * -60.0 + 3.0 * noise(x, y)
        });
        assert!(occ.detect(&level, &s, 1.0, 0.0, 3.0));
        assert!(occ.excludes(170, 180) && occ.excludes(170, 130) && occ.excludes(220, 180));
        // The flagged blocks' neighbours go with them; the far side of the view stays.
        assert!(
            occ.excluded
                .iter()
                .zip(&occ.flagged)
                .any(|(&e, &f)| e && !f)
        );
        for (x, y) in [(20, 20), (60, 200), (200, 40), (100, 100)] {
            assert!(!occ.excludes(x, y), "({x}, {y}) excluded");
        }
        let share = occ.excluded_share();
        assert!((0.1..0.35).contains(&share), "{share}");
        let before = s.len();
        occ.retain(&mut s);
        assert!(s.len() < before && s.iter().all(|p| !occ.excludes(p.x.into(), p.y.into())));

        // A blurred current image (a lower amplitude and noise) correlates: nothing is excluded.
        let (level, s) = samples(|x, y, k| 0.5 * k + 20.0 * noise(x, y));
        assert!(!occ.detect(&level, &s, 1.0, 0.0, 10.0));
        // Neither do flat blocks of noise alone, nor a gain the photometric model carries.
        let (mut level, s) = samples(|x, y, _| 3.0 * noise(x, y));
        level
            .rkey
            .iter_mut()
            .for_each(|v| *v = noise(*v as usize, 7));
        assert!(!occ.detect(&level, &s, 1.0, 0.0, 3.0));
        let (level, s) = samples(|_, _, k| 2.0 * k);
        assert!(!occ.detect(&level, &s, 0.5, 0.0, 1.0));
        // Cleared, nothing is dropped.
        occ.clear();
        let mut kept = s.clone();
        occ.retain(&mut kept);
        assert_eq!(kept.len(), s.len());
    }
}

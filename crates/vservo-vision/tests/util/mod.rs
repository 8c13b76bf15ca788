//! Shared test helpers: a procedural texture rendered with the exact DESIGN §1 formula.

#![allow(dead_code, reason = "each test binary uses a different subset")]

use rand::{Rng, SeedableRng, rngs::StdRng};

/// A smooth random texture: a sum of sinusoids with 1/f amplitudes up to 0.3 cycles/px.
pub struct Texture {
    waves: Vec<(f64, f64, f64, f64)>,
}

impl Texture {
    pub fn new(seed: u64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let waves = (0..120)
            .map(|_| {
                let f: f64 = rng.gen_range(0.01..0.3);
                let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
                let ph: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
                (f * a.cos(), f * a.sin(), ph, 6.0 * (0.01 / f).sqrt())
            })
            .collect();
        Self { waves }
    }

    pub fn at(&self, x: f64, y: f64) -> f64 {
        let tau = std::f64::consts::TAU;
        128.0
            + self
                .waves
                .iter()
                .map(|&(fx, fy, ph, a)| a * (tau * (fx * x + fy * y) + ph).sin())
                .sum::<f64>()
    }
}

/// Renders `w x h` with `img(p) = tex(ξ + inv_kappa·R(−θ)·p)` for centred `p` (DESIGN §1),
/// plus Gaussian noise of `sigma` gray levels.
#[allow(
    clippy::too_many_arguments,
    reason = "the four feature components plus size"
)]
pub fn render(
    tex: &Texture,
    w: usize,
    h: usize,
    xi: (f64, f64),
    inv_kappa: f64,
    theta: f64,
    sigma: f64,
    seed: u64,
) -> Vec<u8> {
    let mut rng = StdRng::seed_from_u64(seed);
    let (c, s) = (theta.cos(), theta.sin());
    let mut out = vec![0u8; w * h];
    for r in 0..h {
        for col in 0..w {
            let u = col as f64 - (w as f64 - 1.0) / 2.0;
            let v = r as f64 - (h as f64 - 1.0) / 2.0;
            // R(−θ)·p = (c·u + s·v, −s·u + c·v).
            let x = xi.0 + inv_kappa * (c * u + s * v);
            let y = xi.1 + inv_kappa * (-s * u + c * v);
            // Box–Muller noise.
            let n = if sigma > 0.0 {
                let (a, b): (f64, f64) = (rng.gen_range(1e-12..1.0), rng.gen_range(0.0..1.0));
                sigma * (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
            } else {
                0.0
            };
            out[r * w + col] = (tex.at(x, y) + n).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// Angle difference wrapped to (−π, π].
pub fn angle_diff(a: f64, b: f64) -> f64 {
    let mut d = (a - b).rem_euclid(std::f64::consts::TAU);
    if d > std::f64::consts::PI {
        d -= std::f64::consts::TAU;
    }
    d
}

//! The virtual camera: what a downward-looking pinhole camera at a 4-DOF pose sees of a textured
//! plane (DESIGN.md §1).
//!
//! Pixel `p = (c - (W-1)/2, r - (H-1)/2)` of a camera at pose `(X, Y, Z, Θ)` sees the world point
//! `P = (X, Y) + (Z/f)·R(Θ)·p`. Each pixel integrates the texture over its area with `s×s`
//! sub-samples, then Gaussian sensor noise is added and the value quantised to 8 bits.
//!
//! ```
//! use sim_robot::render::{Camera, Renderer, Texture};
//! use vservo_proto::Pose;
//!
//! let camera = Camera { width: 64, height: 64, ..Camera::default() };
//! let mut renderer = Renderer::new(camera, Texture::procedural(7), 1);
//! let mut frame = vec![0u8; 64 * 64];
//! renderer.render(&Pose { x: 0.0, y: 0.0, z: 0.25, theta: 0.0 }, &mut frame);
//! assert!(frame.iter().any(|&v| v != frame[0]));
//! ```

use std::path::Path;
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vservo_proto::{Pose, Twist};

use crate::realism::Nuisances;

/// Pinhole camera model and sensor of the virtual camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Image width in pixels. Default 256.
    pub width: usize,
    /// Image height in pixels. Default 256.
    pub height: usize,
    /// Focal length in pixels. Default 300 (as the test bank).
    pub focal_px: f64,
    /// Sub-samples per pixel along each axis (area sampling). Default 4.
    pub supersample: usize,
    /// Standard deviation of the additive Gaussian sensor noise, gray levels. Default 1.5.
    pub noise_sigma: f64,
}

impl Default for Camera {
    fn default() -> Self {
        Self {
            width: 256,
            height: 256,
            focal_px: 300.0,
            supersample: 4,
            noise_sigma: 1.5,
        }
    }
}

/// Errors of the renderer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RenderError {
    /// The JPEG nuisance's round trip failed.
    #[error("JPEG: {0}")]
    Jpeg(String),
    /// The texture file could not be read or decoded.
    #[error("texture {path}: {source}")]
    Texture {
        /// The file.
        path: String,
        /// What went wrong.
        source: image::ImageError,
    },
    /// The texture is too small to be useful.
    #[error("texture {path} is {width}x{height}; at least 16x16 is needed")]
    TextureTooSmall {
        /// The file.
        path: String,
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
    },
    /// A scale parameter was not positive and finite.
    #[error("metres per texel must be positive and finite, got {0}")]
    BadScale(f64),
}

/// A gray texture lying on the plane Z = 0, centred on the world origin, repeated by mirroring
/// beyond its edges (so it is continuous everywhere).
#[derive(Debug, Clone)]
pub struct Texture {
    width: usize,
    height: usize,
    texels: Arc<[f32]>,
    metres_per_texel: f64,
}

/// Texels per side of the built-in procedural texture.
const PROCEDURAL_SIDE: usize = 2048;
/// Texel pitch of the built-in procedural texture: 0.5 mm, so 2048 texels span 1.024 m.
const PROCEDURAL_PITCH_M: f64 = 0.0005;

impl Texture {
    /// The built-in procedural texture: a sum of value-noise octaves from 1 mm to 64 mm lattice
    /// pitch, with amplitude falling slower than natural images (detail at every scale), 1.024 m
    /// square with 0.5 mm texels. The same seed gives the same texture.
    pub fn procedural(seed: u64) -> Self {
        let n = PROCEDURAL_SIDE;
        let mut texels = vec![0f32; n * n];
        // Lattice pitches in texels: 2, 4, ..., 128; amplitude ∝ pitch^0.6.
        let octaves: Vec<(usize, f32, u64)> = (1..=7)
            .map(|k| {
                let pitch = 1usize << k;
                (
                    pitch,
                    (pitch as f32).powf(0.6),
                    seed.wrapping_mul(0x9E37_79B9).wrapping_add(k),
                )
            })
            .collect();
        for (row, line) in texels.chunks_exact_mut(n).enumerate() {
            for (col, t) in line.iter_mut().enumerate() {
                *t = octaves
                    .iter()
                    .map(|&(pitch, amp, s)| amp * value_noise(col, row, pitch, s))
                    .sum();
            }
        }
        normalise(&mut texels);
        Self {
            width: n,
            height: n,
            texels: texels.into(),
            metres_per_texel: PROCEDURAL_PITCH_M,
        }
    }

    /// A texture from an image file (any format the `image` crate reads; colour becomes luma),
    /// with the given texel pitch in metres.
    pub fn from_file(path: &Path, metres_per_texel: f64) -> Result<Self, RenderError> {
        if !(metres_per_texel.is_finite() && metres_per_texel > 0.0) {
            return Err(RenderError::BadScale(metres_per_texel));
        }
        let name = path.display().to_string();
        let img = image::open(path)
            .map_err(|source| RenderError::Texture {
                path: name.clone(),
                source,
            })?
            .into_luma8();
        let (width, height) = img.dimensions();
        if width < 16 || height < 16 {
            return Err(RenderError::TextureTooSmall {
                path: name,
                width,
                height,
            });
        }
        let texels: Vec<f32> = img.into_raw().into_iter().map(f32::from).collect();
        Ok(Self {
            width: width as usize,
            height: height as usize,
            texels: texels.into(),
            metres_per_texel,
        })
    }

    /// Texture value (0..255) at world point `(x, y)` in metres, bilinearly interpolated.
    pub fn sample(&self, x: f64, y: f64) -> f32 {
        let u = x / self.metres_per_texel + (self.width as f64 - 1.0) / 2.0;
        let v = y / self.metres_per_texel + (self.height as f64 - 1.0) / 2.0;
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = ((u - u0) as f32, (v - v0) as f32);
        let (i0, j0) = (u0 as i64, v0 as i64);
        let t = |i: i64, j: i64| {
            let c = mirror(i, self.width);
            let r = mirror(j, self.height);
            self.texels[r * self.width + c]
        };
        let top = t(i0, j0) * (1.0 - fu) + t(i0 + 1, j0) * fu;
        let bottom = t(i0, j0 + 1) * (1.0 - fu) + t(i0 + 1, j0 + 1) * fu;
        top * (1.0 - fv) + bottom * fv
    }
}

/// Index into `0..n` of `i` on a texture repeated by mirroring.
fn mirror(i: i64, n: usize) -> usize {
    let n = n as i64;
    let m = i.rem_euclid(2 * n);
    (if m < n { m } else { 2 * n - 1 - m }) as usize
}

/// Smoothly interpolated random lattice values in [-1, 1] with the given pitch.
fn value_noise(col: usize, row: usize, pitch: usize, seed: u64) -> f32 {
    let (gx, fx) = (col / pitch, (col % pitch) as f32 / pitch as f32);
    let (gy, fy) = (row / pitch, (row % pitch) as f32 / pitch as f32);
    let smooth = |t: f32| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (smooth(fx), smooth(fy));
    let h = |x: usize, y: usize| lattice(x as u64, y as u64, seed);
    let top = h(gx, gy) * (1.0 - sx) + h(gx + 1, gy) * sx;
    let bottom = h(gx, gy + 1) * (1.0 - sx) + h(gx + 1, gy + 1) * sx;
    top * (1.0 - sy) + bottom * sy
}

/// A hash of a lattice point to [-1, 1] (SplitMix64 finaliser).
fn lattice(x: u64, y: u64, seed: u64) -> f32 {
    let mut z =
        seed ^ x.wrapping_mul(0xD6E8_FEB8_6659_FD93) ^ y.wrapping_mul(0xA076_1D64_78BD_642F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 40) as f32 / (1u64 << 23) as f32 - 1.0
}

/// Stretches values to mean 128 with a standard deviation of 45 gray levels, clamped to 0..255.
fn normalise(texels: &mut [f32]) {
    let n = texels.len() as f64;
    let mean = texels.iter().map(|&t| f64::from(t)).sum::<f64>() / n;
    let var = texels
        .iter()
        .map(|&t| (f64::from(t) - mean).powi(2))
        .sum::<f64>()
        / n;
    let gain = 45.0 / var.sqrt().max(1e-9);
    for t in texels {
        *t = ((f64::from(*t) - mean) * gain + 128.0).clamp(0.0, 255.0) as f32;
    }
}

/// Renders views of a texture through a camera. Holds the noise generator, so the same seed
/// gives the same sequence of frames.
#[derive(Debug, Clone)]
pub struct Renderer {
    camera: Camera,
    texture: Texture,
    rng: ChaCha8Rng,
}

impl Renderer {
    /// A renderer for `camera` over `texture`, with sensor noise seeded by `seed`.
    pub fn new(camera: Camera, texture: Texture, seed: u64) -> Self {
        Self {
            camera,
            texture,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The camera model.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Renders the noise-free view at `pose` into `out` (row-major, width×height, gray levels
    /// 0..255 as f32).
    ///
    /// # Panics
    /// If `out.len()` is not width×height.
    pub fn render_exact(&self, pose: &Pose, out: &mut [f32]) {
        self.render_exact_sampled(pose, self.camera.supersample, out);
    }

    /// As [`Renderer::render_exact`] with `supersample` sub-samples per pixel and axis.
    fn render_exact_sampled(&self, pose: &Pose, supersample: usize, out: &mut [f32]) {
        let Camera {
            width,
            height,
            focal_px,
            ..
        } = self.camera;
        assert_eq!(
            out.len(),
            width * height,
            "output buffer must hold width*height pixels"
        );
        let s = supersample.max(1);
        let scale = pose.z / focal_px;
        let (sin, cos) = pose.theta.sin_cos();
        let (cu, cv) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
        let weight = 1.0 / (s * s) as f32;
        for (r, line) in out.chunks_exact_mut(width).enumerate() {
            for (c, px) in line.iter_mut().enumerate() {
                let mut acc = 0.0f32;
                for j in 0..s {
                    let v = r as f64 - cv + (j as f64 + 0.5) / s as f64 - 0.5;
                    for i in 0..s {
                        let u = c as f64 - cu + (i as f64 + 0.5) / s as f64 - 0.5;
                        // P = (X, Y) + (Z/f)·R(Θ)·p  (DESIGN.md §1)
                        let wx = pose.x + scale * (cos * u - sin * v);
                        let wy = pose.y + scale * (sin * u + cos * v);
                        acc += self.texture.sample(wx, wy);
                    }
                }
                *px = acc * weight;
            }
        }
    }

    /// Renders the view at `pose` with sensor noise into `out` (row-major 8-bit gray).
    ///
    /// # Panics
    /// If `out.len()` is not width×height.
    pub fn render(&mut self, pose: &Pose, out: &mut [u8]) {
        let mut exact = vec![0f32; out.len()];
        self.render_exact(pose, &mut exact);
        self.sense(&exact, out);
    }

    /// The sensor: `exact` plus Gaussian noise, quantised to 8 bits into `out`.
    fn sense(&mut self, exact: &[f32], out: &mut [u8]) {
        let sigma = self.camera.noise_sigma;
        for (o, &e) in out.iter_mut().zip(exact) {
            let noise = if sigma > 0.0 {
                sigma * gaussian(&mut self.rng)
            } else {
                0.0
            };
            *o = (f64::from(e) + noise).round().clamp(0.0, 255.0) as u8;
        }
    }

    /// Renders the view at `pose` as a real camera would at time `t_s` (s since the session
    /// began) moving at `velocity`: the exposure's motion blur, the light, the shading and
    /// the occluder of `nuisances`, sensor noise, then JPEG. With [`Nuisances::default`] it is
    /// [`Renderer::render`].
    ///
    /// # Errors
    /// [`RenderError::Jpeg`] if the JPEG round trip fails (never for a valid frame).
    ///
    /// # Panics
    /// If `out.len()` is not width×height.
    pub fn render_real(
        &mut self,
        pose: &Pose,
        velocity: &Twist,
        t_s: f64,
        nuisances: &Nuisances,
        out: &mut [u8],
    ) -> Result<(), RenderError> {
        let (w, h) = (self.camera.width, self.camera.height);
        let half = (w.min(h) as f64) / 2.0;
        let poses = nuisances.exposure_poses(pose, velocity, self.camera.focal_px, half);
        // The exposure's poses share the pixel's sub-samples (the blur averages them anyway):
        // a blurred frame costs no more than a sharp one, so the camera keeps its rate.
        let s = self.camera.supersample.max(1);
        let per_pose = ((s * s) as f64 / poses.len() as f64)
            .sqrt()
            .round()
            .max(1.0) as usize;
        let mut acc = vec![0f32; out.len()];
        let mut one = vec![0f32; out.len()];
        for p in &poses {
            self.render_exact_sampled(p, per_pose, &mut one);
            for (a, &v) in acc.iter_mut().zip(&one) {
                *a += v;
            }
        }
        let k = 1.0 / poses.len() as f32;
        acc.iter_mut().for_each(|a| *a *= k);
        nuisances.apply_light_and_occluder(&mut acc, w, h, t_s);
        self.sense(&acc, out);
        nuisances.apply_jpeg(out, w, h).map_err(RenderError::Jpeg)
    }

    /// Renders an occluded view: a uniform dark frame with sensor noise only (a covered lens).
    pub fn render_occluded(&mut self, out: &mut [u8]) {
        let sigma = self.camera.noise_sigma;
        for o in out.iter_mut() {
            let noise = if sigma > 0.0 {
                sigma * gaussian(&mut self.rng)
            } else {
                0.0
            };
            *o = (8.0 + noise).round().clamp(0.0, 255.0) as u8;
        }
    }
}

/// A standard normal sample (Box-Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.r#gen::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.r#gen();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_repeats_continuously() {
        assert_eq!(mirror(0, 4), 0);
        assert_eq!(mirror(3, 4), 3);
        assert_eq!(mirror(4, 4), 3);
        assert_eq!(mirror(7, 4), 0);
        assert_eq!(mirror(-1, 4), 0);
        assert_eq!(mirror(-2, 4), 1);
    }

    #[test]
    fn same_seed_same_frames() {
        let camera = Camera {
            width: 48,
            height: 40,
            ..Camera::default()
        };
        let texture = Texture::procedural(3);
        let pose = Pose {
            x: 0.01,
            y: -0.02,
            z: 0.3,
            theta: 0.4,
        };
        let (mut a, mut b) = (vec![0u8; 48 * 40], vec![0u8; 48 * 40]);
        Renderer::new(camera.clone(), texture.clone(), 9).render(&pose, &mut a);
        Renderer::new(camera, texture, 9).render(&pose, &mut b);
        assert_eq!(a, b);
    }

    #[test]
    fn procedural_texture_has_contrast_at_fine_and_coarse_scales() {
        let t = Texture::procedural(1);
        // Fine scale: neighbouring samples 1 mm apart differ; coarse: 10 cm apart differ more.
        let fine: f32 = (0..200)
            .map(|i| {
                (t.sample(i as f64 * 0.003, 0.0) - t.sample(i as f64 * 0.003 + 0.001, 0.0)).abs()
            })
            .sum::<f32>()
            / 200.0;
        let coarse: f32 = (0..200)
            .map(|i| {
                (t.sample(i as f64 * 0.003, 0.0) - t.sample(i as f64 * 0.003 + 0.1, 0.0)).abs()
            })
            .sum::<f32>()
            / 200.0;
        assert!(fine > 2.0, "fine-scale contrast {fine}");
        assert!(coarse > fine, "coarse {coarse} vs fine {fine}");
    }
}

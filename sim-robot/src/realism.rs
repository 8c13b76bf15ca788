//! The nuisances of a real camera that the virtual one can add (issue 14), all off by default:
//! a light that dims and brightens with a shading ramp turning over the view, motion blur
//! from the camera's own velocity during the exposure, a dark occluder (a hand) crossing the
//! view now and then, and JPEG compression. The realism bank's conditions, in closed loop.

use vservo_proto::{Pose, Twist};

/// What the virtual camera adds to each frame. [`Nuisances::default`] adds nothing;
/// [`Nuisances::realism`] is `vservo demo --realism` and `sim-robot --realism`.
#[derive(Debug, Clone, PartialEq)]
pub struct Nuisances {
    /// How far the light dims at its lowest, 0..1 (0 = a steady light): the gain is
    /// `1 − swing·(1 − cos(2π t/period))/2`.
    pub light_swing: f64,
    /// Period of the light's swing and of the shading ramp's turn, s.
    pub light_period_s: f64,
    /// A linear shading ramp across the view, ± this fraction at the view's edge (0 = none),
    /// its direction turning once per `light_period_s`.
    pub shading: f64,
    /// Exposure, s (0 = instantaneous): the frame averages the views along the camera's
    /// velocity over the exposure, centred on the capture time.
    pub exposure_s: f64,
    /// Radius of a dark occluder as a fraction of the view's shorter side (0 = none); it
    /// crosses the view from left to right in `occluder_cross_s`, once per
    /// `occluder_period_s`.
    pub occluder_radius: f64,
    /// Time for the occluder to cross the view, s.
    pub occluder_cross_s: f64,
    /// Period of the occluder's crossings, s (the first starts at `occluder_period_s / 2`).
    pub occluder_period_s: f64,
    /// JPEG quality 1..=100 of every frame (0 = none).
    pub jpeg_quality: u8,
}

impl Default for Nuisances {
    fn default() -> Self {
        Self {
            light_swing: 0.0,
            light_period_s: 8.0,
            shading: 0.0,
            exposure_s: 0.0,
            occluder_radius: 0.0,
            occluder_cross_s: 2.0,
            occluder_period_s: 10.0,
            jpeg_quality: 0,
        }
    }
}

/// Sub-frames averaged over the longest exposure smear.
const MAX_BLUR_SAMPLES: usize = 9;

/// Gray level of the occluder's interior, and the width of its soft edge, px.
const OCCLUDER_LEVEL: f32 = 25.0;
const OCCLUDER_EDGE_PX: f32 = 4.0;

impl Nuisances {
    /// The workshop video's conditions (`../shared/bank-realism/videos/workshop`): the light
    /// dims to 65 % and back over 8 s while a ±20 % shading ramp turns, 20 ms exposure, a hand
    /// (a disc a sixth of the view across) crossing in 2 s every 10 s, JPEG quality 60.
    #[must_use]
    pub fn realism() -> Self {
        Self {
            light_swing: 0.35,
            light_period_s: 8.0,
            shading: 0.2,
            exposure_s: 0.020,
            occluder_radius: 0.085,
            occluder_cross_s: 2.0,
            occluder_period_s: 10.0,
            jpeg_quality: 60,
        }
    }

    /// Whether any nuisance is on.
    #[must_use]
    pub fn any(&self) -> bool {
        *self
            != Self {
                light_period_s: self.light_period_s,
                occluder_cross_s: self.occluder_cross_s,
                occluder_period_s: self.occluder_period_s,
                ..Self::default()
            }
    }

    /// The poses the exposure averages: `pose` moved by `velocity` over `[−e/2, e/2]`, as
    /// many as the smear needs (one per half pixel at `focal_px`, at most
    /// `MAX_BLUR_SAMPLES`, 9); just `pose` without an exposure or a motion.
    pub fn exposure_poses(
        &self,
        pose: &Pose,
        velocity: &Twist,
        focal_px: f64,
        half_side_px: f64,
    ) -> Vec<Pose> {
        let e = self.exposure_s;
        // Image motion over the exposure, px: translation at the plane's depth, rotation and
        // zoom at the view's edge.
        let smear = e
            * (velocity.vx.hypot(velocity.vy) * focal_px / pose.z.max(1e-3)
                + velocity.wz.abs() * half_side_px
                + velocity.vz.abs() / pose.z.max(1e-3) * half_side_px);
        let n = ((2.0 * smear).ceil() as usize).clamp(1, MAX_BLUR_SAMPLES);
        if e <= 0.0 || n == 1 {
            return vec![*pose];
        }
        (0..n)
            .map(|k| {
                let tau = e * ((k as f64 + 0.5) / n as f64 - 0.5);
                Pose {
                    x: pose.x + velocity.vx * tau,
                    y: pose.y + velocity.vy * tau,
                    z: pose.z + velocity.vz * tau,
                    theta: pose.theta + velocity.wz * tau,
                }
            })
            .collect()
    }

    /// Applies the light, the shading and the occluder at time `t_s` to the exact
    /// (noise-free) `width x height` frame `img`, in place.
    pub fn apply_light_and_occluder(&self, img: &mut [f32], width: usize, height: usize, t_s: f64) {
        let tau = std::f64::consts::TAU;
        let gain = 1.0 - self.light_swing * (1.0 - (tau * t_s / self.light_period_s).cos()) / 2.0;
        let phi = tau * t_s / self.light_period_s;
        let (dx, dy) = (phi.cos(), phi.sin());
        let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
        let half = cx.min(cy).max(1.0);
        let side = width.min(height) as f64;
        let occluder = self.occluder_centre(t_s, width, height);
        let r = (self.occluder_radius * side) as f32;
        for (k, v) in img.iter_mut().enumerate() {
            let (x, y) = ((k % width) as f64, (k / width) as f64);
            let ramp = 1.0 + self.shading * ((x - cx) * dx + (y - cy) * dy) / half;
            let mut out = *v * (gain * ramp) as f32;
            if let Some((ox, oy)) = occluder {
                let d = ((x - ox).hypot(y - oy)) as f32;
                // 1 inside, 0 outside, a linear soft edge between.
                let cover = ((r + OCCLUDER_EDGE_PX / 2.0 - d) / OCCLUDER_EDGE_PX).clamp(0.0, 1.0);
                out += cover * (OCCLUDER_LEVEL - out);
            }
            *v = out;
        }
    }

    /// The occluder's centre at `t_s` (px), while it crosses the view.
    fn occluder_centre(&self, t_s: f64, width: usize, height: usize) -> Option<(f64, f64)> {
        if self.occluder_radius <= 0.0 {
            return None;
        }
        let since = (t_s - self.occluder_period_s / 2.0).rem_euclid(self.occluder_period_s);
        (t_s >= self.occluder_period_s / 2.0 && since < self.occluder_cross_s).then(|| {
            let r = self.occluder_radius * width.min(height) as f64;
            let f = since / self.occluder_cross_s;
            (-r + f * (width as f64 + 2.0 * r), 0.55 * height as f64)
        })
    }

    /// Compresses `img` (8-bit gray, `width x height`) with JPEG at [`Nuisances::jpeg_quality`]
    /// and decodes it back, in place; nothing without a quality.
    ///
    /// # Errors
    /// The encoder's or decoder's message (never for a buffer of the stated size).
    pub fn apply_jpeg(&self, img: &mut [u8], width: usize, height: usize) -> Result<(), String> {
        if self.jpeg_quality == 0 {
            return Ok(());
        }
        let mut bytes = Vec::new();
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(
            &mut bytes,
            self.jpeg_quality.min(100),
        );
        image::ImageEncoder::write_image(
            enc,
            img,
            width as u32,
            height as u32,
            image::ExtendedColorType::L8,
        )
        .map_err(|e| e.to_string())?;
        let back = image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
            .map_err(|e| e.to_string())?
            .into_luma8();
        if back.as_raw().len() != img.len() {
            return Err(format!(
                "JPEG decoded {} bytes of {}",
                back.as_raw().len(),
                img.len()
            ));
        }
        img.copy_from_slice(back.as_raw());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{Camera, Renderer, Texture};

    const N: usize = 64;

    fn renderer() -> Renderer {
        let camera = Camera {
            width: N,
            height: N,
            focal_px: 300.0 * N as f64 / 256.0,
            supersample: 1,
            noise_sigma: 0.0,
        };
        Renderer::new(camera, Texture::procedural(7), 1)
    }

    const POSE: Pose = Pose {
        x: 0.0,
        y: 0.0,
        z: 0.25,
        theta: 0.0,
    };

    fn mean(v: &[u8]) -> f64 {
        v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len() as f64
    }

    #[test]
    fn no_nuisance_is_the_plain_render_and_each_one_changes_the_frame_as_it_says() {
        let still = Twist::default();
        let mut plain = vec![0u8; N * N];
        renderer().render(&POSE, &mut plain);
        let frame = |n: &Nuisances, v: &Twist, t: f64| {
            let mut out = vec![0u8; N * N];
            renderer().render_real(&POSE, v, t, n, &mut out).unwrap();
            out
        };
        assert!(!Nuisances::default().any() && Nuisances::realism().any());
        assert_eq!(frame(&Nuisances::default(), &still, 3.0), plain);

        // The light at its lowest (half a period) dims the frame by the swing.
        let light = Nuisances {
            light_swing: 0.4,
            ..Nuisances::default()
        };
        let dim = frame(&light, &still, light.light_period_s / 2.0);
        let ratio = mean(&dim) / mean(&plain);
        assert!((ratio - 0.6).abs() < 0.01, "{ratio}");
        assert_eq!(frame(&light, &still, 0.0), plain, "full light at t = 0");

        // Motion blur: a moving camera's frame is smoother than the still one's, a still
        // camera's is not blurred at all.
        let blur = Nuisances {
            exposure_s: 0.05,
            ..Nuisances::default()
        };
        // 0.3 m/s over 50 ms at 0.25 m and f = 75 px: a 4.5 px smear along x.
        let moving = Twist {
            vx: 0.3,
            ..Twist::default()
        };
        let grad = |v: &[u8]| {
            (1..N * N)
                .map(|k| (f64::from(v[k]) - f64::from(v[k - 1])).abs())
                .sum::<f64>()
        };
        assert_eq!(frame(&blur, &still, 1.0), plain);
        assert!(grad(&frame(&blur, &moving, 1.0)) < 0.8 * grad(&plain));
        assert!(blur.exposure_poses(&POSE, &moving, 75.0, 32.0).len() > 1);

        // The occluder: absent before its first crossing, dark over its disc mid-crossing.
        let hand = Nuisances {
            occluder_radius: 0.2,
            ..Nuisances::default()
        };
        assert_eq!(frame(&hand, &still, 1.0), plain);
        let mid = hand.occluder_period_s / 2.0 + hand.occluder_cross_s / 2.0;
        let covered = frame(&hand, &still, mid);
        let (cx, cy) = (N / 2, (0.55 * N as f64) as usize);
        assert!(covered[cy * N + cx] <= 30, "{}", covered[cy * N + cx]);
        assert_eq!(
            covered[2 * N + 2],
            plain[2 * N + 2],
            "the corner is not covered"
        );

        // JPEG changes the pixels a little, not the picture.
        let jpeg = Nuisances {
            jpeg_quality: 30,
            ..Nuisances::default()
        };
        let j = frame(&jpeg, &still, 0.0);
        assert_ne!(j, plain);
        assert!((mean(&j) - mean(&plain)).abs() < 2.0);
    }
}

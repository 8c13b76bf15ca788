//! Shared by the daemon's tests and benchmarks: a key pose, a slow motion away from it, and the
//! reference trajectory of that motion from the exact geometry (DESIGN.md §1).

#![allow(dead_code, reason = "each test or bench binary uses a part")]

use sim_robot::render::{Camera, Renderer, Texture};
use vservo_control::{Feature, Pose, geometry};
use vservo_reference::{Metadata, Reference, Sample};
/// The camera's focal length (px), the key-frame pose, and a pose on the wire.
pub use vservo_testkit::{F_PX, KEY, wire_pose as wire};

/// sim-robot's camera model for a `size`×`size` camera at [`F_PX`] with sensor noise
/// `noise_sigma` gray levels, over the default procedural texture.
pub fn renderer(size: usize, noise_sigma: f64) -> Renderer {
    let camera = Camera {
        width: size,
        height: size,
        focal_px: F_PX,
        supersample: 1,
        noise_sigma,
    };
    Renderer::new(camera, Texture::procedural(7), 1)
}

/// The view from `p`.
pub fn view(renderer: &mut Renderer, p: &Pose, size: usize) -> Vec<u8> {
    let mut px = vec![0u8; size * size];
    renderer.render(&wire(p), &mut px);
    px
}

/// The pose `t` seconds into the motion.
pub fn pose(t: f64) -> Pose {
    Pose::new(0.004 * t, -0.002 * t, 0.25 + 0.001 * t, 0.01 * t)
}

/// The reference of the motion: `n` frames at 125 ms for a `size x size` camera.
pub fn reference(n: usize, size: usize) -> Reference {
    let samples = (0..n)
        .map(|i| {
            let t = i as f64 * 0.125;
            Sample {
                t,
                xi: geometry::feature(&KEY, &pose(t), F_PX),
                dxi: Feature::new(4.8, -2.4, 0.004, -0.01),
                peak: 1.0,
                relay: 0,
                confidence: Some(1.0),
                interpolated: false,
            }
        })
        .collect();
    Reference::new(Metadata::new(size, size, 0.125), samples).unwrap()
}

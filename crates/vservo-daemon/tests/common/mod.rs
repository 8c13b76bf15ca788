//! Shared by the daemon's tests and benchmarks: a key pose, a slow motion away from it, and the
//! reference trajectory of that motion from the exact geometry (DESIGN.md §1).

#![allow(dead_code, reason = "each test or bench binary uses a part")]

use vservo_control::{Feature, Pose, geometry};
use vservo_proto::Pose as WirePose;
use vservo_reference::{Metadata, Reference, Sample};

/// Focal length of the camera, px.
pub const F_PX: f64 = 300.0;
/// The key-frame pose.
pub const KEY: Pose = Pose::new(0.0, 0.0, 0.25, 0.0);

/// The pose `t` seconds into the motion.
pub fn pose(t: f64) -> Pose {
    Pose::new(0.004 * t, -0.002 * t, 0.25 + 0.001 * t, 0.01 * t)
}

/// The same pose on the wire.
pub fn wire(p: &Pose) -> WirePose {
    WirePose {
        x: p.x(),
        y: p.y(),
        z: p.z(),
        theta: p.theta(),
    }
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
                interpolated: false,
            }
        })
        .collect();
    Reference::new(Metadata::new(size, size, 0.125), samples).unwrap()
}

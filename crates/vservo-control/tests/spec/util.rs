//! Shared proptest generators and helpers.

use proptest::prelude::*;
use vservo_control::Pose;

/// Focal lengths a real camera might have, in pixels.
pub fn focal() -> impl Strategy<Value = f64> {
    50.0..5000.0_f64
}

/// A key-frame pose: anywhere over the plane, 0.1-3 m above it, any yaw.
pub fn key_pose() -> impl Strategy<Value = Pose> {
    (
        -2.0..2.0_f64,
        -2.0..2.0_f64,
        0.1..3.0_f64,
        -std::f64::consts::PI..std::f64::consts::PI,
    )
        .prop_map(|(x, y, z, t)| Pose::new(x, y, z, t))
}

/// A pose near `key`: up to ±0.5·Z0 sideways, depth 0.3-3 × Z0, yaw within ±2 rad.
pub fn pose_near(key: Pose) -> impl Strategy<Value = Pose> {
    (-0.5..0.5_f64, -0.5..0.5_f64, 0.3..3.0_f64, -2.0..2.0_f64).prop_map(move |(dx, dy, zr, dt)| {
        Pose::new(
            key.x() + dx * key.z(),
            key.y() + dy * key.z(),
            key.z() * zr,
            key.theta() + dt,
        )
    })
}

/// Any finite f64, including huge, tiny, subnormal and zero values.
pub fn any_finite() -> impl Strategy<Value = f64> {
    use proptest::num::f64 as f;
    f::POSITIVE | f::NEGATIVE | f::NORMAL | f::SUBNORMAL | f::ZERO
}

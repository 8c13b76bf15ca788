//! `vservo-geometry`: the feature vector ξ ([`Feature`]), the 4-DOF pose X ([`Pose`]) and the
//! exact pinhole geometry that links them (DESIGN.md §1, paper Eqs. (8)-(10)).
//!
//! One type for ξ everywhere: the registration (`vservo-vision`) returns it, the reference
//! (`vservo-reference`) stores it, the control law (`vservo-control`) consumes it. It does no I/O
//! and holds no state.
//!
//! ```
//! use vservo_geometry::{Feature, Pose, geometry};
//!
//! // A view 1 cm to the right of the key view, same depth and yaw, f = 300 px, Z0 = 0.25 m:
//! // the key image sees it shifted by (f/Z0)·ΔX = 12 px along ξx.
//! let key = Pose::new(0.0, 0.0, 0.25, 0.0);
//! let xi = geometry::feature(&key, &Pose::new(0.01, 0.0, 0.25, 0.0), 300.0);
//! assert!((xi.xi_x() - 12.0).abs() < 1e-9 && xi.xi_y().abs() < 1e-9);
//! // Composition through a relay (DESIGN.md §1) of the key itself is the identity.
//! assert_eq!(Feature::KEY.compose(&xi), xi);
//! ```

use nalgebra::{Matrix2, Vector2, Vector4};

/// 2-D rotation `R(a) = [[cos a, -sin a], [sin a, cos a]]` (DESIGN.md §1).
#[must_use]
pub fn rot2(a: f64) -> Matrix2<f64> {
    let (s, c) = a.sin_cos();
    Matrix2::new(c, -s, s, c)
}

/// The image feature `ξ = (ξx, ξy, 1/κ, θ)` of a view relative to the key frame
/// (paper Eq. (11)): translation in pixels in the key image's axes, inverse scale
/// (dimensionless, `1/κ = Z/Z0`), rotation in radians (`θ = Θ0 - Θ`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature(pub Vector4<f64>);

impl Feature {
    /// ξ0 = (0, 0, 1, 0): the feature of the key frame itself.
    pub const KEY: Self = Self(Vector4::new(0.0, 0.0, 1.0, 0.0));

    /// Builds a feature from its four components (px, px, 1, rad).
    #[must_use]
    pub const fn new(xi_x: f64, xi_y: f64, inv_kappa: f64, theta: f64) -> Self {
        Self(Vector4::new(xi_x, xi_y, inv_kappa, theta))
    }
    /// ξx in pixels.
    #[must_use]
    pub fn xi_x(&self) -> f64 {
        self.0[0]
    }
    /// ξy in pixels.
    #[must_use]
    pub fn xi_y(&self) -> f64 {
        self.0[1]
    }
    /// (ξx, ξy) in pixels.
    #[must_use]
    pub fn xi_xy(&self) -> Vector2<f64> {
        Vector2::new(self.0[0], self.0[1])
    }
    /// 1/κ (dimensionless).
    #[must_use]
    pub fn inv_kappa(&self) -> f64 {
        self.0[2]
    }
    /// θ in radians.
    #[must_use]
    pub fn theta(&self) -> f64 {
        self.0[3]
    }
    /// Composition through a relay image (DESIGN.md §1): `self` is key←relay, `rel` is
    /// relay←current; the result is key←current.
    #[must_use]
    pub fn compose(&self, rel: &Self) -> Self {
        let xy = self.xi_xy() + self.inv_kappa() * rot2(-self.theta()) * rel.xi_xy();
        Self::new(
            xy.x,
            xy.y,
            self.inv_kappa() * rel.inv_kappa(),
            self.theta() + rel.theta(),
        )
    }
    /// The inverse of [`Feature::compose`]: `self` is key←current and `relay` key←relay; the
    /// result is relay←current, so `relay.compose(&self.relative_to(relay))` is `self`.
    #[must_use]
    pub fn relative_to(&self, relay: &Self) -> Self {
        let xy = rot2(relay.theta()) * (self.xi_xy() - relay.xi_xy()) / relay.inv_kappa();
        Self::new(
            xy.x,
            xy.y,
            self.inv_kappa() / relay.inv_kappa(),
            self.theta() - relay.theta(),
        )
    }
}

/// The camera pose relative to the object plane, `X = (X, Y, Z, Θ)`: metres in the plane's
/// axes, depth along the optical axis in metres, yaw about the optical axis in radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose(pub Vector4<f64>);

impl Pose {
    /// Builds a pose from (m, m, m, rad).
    #[must_use]
    pub const fn new(x: f64, y: f64, z: f64, theta: f64) -> Self {
        Self(Vector4::new(x, y, z, theta))
    }
    /// X in metres.
    #[must_use]
    pub fn x(&self) -> f64 {
        self.0[0]
    }
    /// Y in metres.
    #[must_use]
    pub fn y(&self) -> f64 {
        self.0[1]
    }
    /// (X, Y) in metres.
    #[must_use]
    pub fn xy(&self) -> Vector2<f64> {
        Vector2::new(self.0[0], self.0[1])
    }
    /// Depth Z in metres.
    #[must_use]
    pub fn z(&self) -> f64 {
        self.0[2]
    }
    /// Yaw Θ in radians.
    #[must_use]
    pub fn theta(&self) -> f64 {
        self.0[3]
    }
}

/// Wraps an angle to `(-π, π]`.
#[must_use]
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

/// Returns the angle equal to `a` modulo 2π that is nearest to `near` (unwrapping a θ
/// trajectory so it stays continuous past ±π, DESIGN.md §1).
#[must_use]
pub fn unwrap_near(a: f64, near: f64) -> f64 {
    near + wrap_angle(a - near)
}

/// The exact pinhole geometry of DESIGN.md §1, written pixel by pixel so it can serve as the
/// test oracle for the linear feature model of `vservo_control::Jacobian`: nothing here uses
/// `J_const`.
pub mod geometry {
    use super::{Feature, Pose, rot2};
    use nalgebra::{Vector2, Vector4};

    /// The point of the object plane seen by the centred pixel `p` of a camera at `pose`:
    /// `P = (X, Y) + (Z/f)·R(Θ)·p` (metres).
    #[must_use]
    pub fn pixel_to_plane(pose: &Pose, f_px: f64, p: &Vector2<f64>) -> Vector2<f64> {
        pose.xy() + (pose.z() / f_px) * (rot2(pose.theta()) * p)
    }

    /// The centred pixel at which a camera at `pose` sees the plane point `point` (the inverse
    /// of [`pixel_to_plane`]).
    #[must_use]
    pub fn plane_to_pixel(pose: &Pose, f_px: f64, point: &Vector2<f64>) -> Vector2<f64> {
        (f_px / pose.z()) * (rot2(-pose.theta()) * (point - pose.xy()))
    }

    /// Normalised image coordinates `m = p/f` of the plane point `point` in a camera at `pose`
    /// (the point features of Eq. (3); every point of the plane is at depth `Z`).
    #[must_use]
    pub fn normalised_point(pose: &Pose, point: &Vector2<f64>) -> Vector2<f64> {
        (rot2(-pose.theta()) * (point - pose.xy())) / pose.z()
    }

    /// The feature ξ of a view at `pose` relative to the key view at `key`, obtained the way a
    /// registration would see it: map current pixels to the plane and back into the key image,
    /// `q(p) = ξxy + (1/κ)·R(-θ)·p`, and read ξxy, 1/κ and θ off that map. θ is wrapped to
    /// `(-π, π]`; use [`super::unwrap_near`] to follow a trajectory.
    #[must_use]
    pub fn feature(key: &Pose, pose: &Pose, f_px: f64) -> Feature {
        let q = |p: Vector2<f64>| plane_to_pixel(key, f_px, &pixel_to_plane(pose, f_px, &p));
        let q0 = q(Vector2::zeros());
        // The first column of the linear part A = (1/κ)·R(-θ) = (1/κ)·(cos θ, -sin θ), from a
        // central difference over ±f px (the map is affine, so any baseline is exact up to
        // rounding; a long one keeps the rounding small next to a large ξxy).
        let a0 = (q(Vector2::new(f_px, 0.0)) - q(Vector2::new(-f_px, 0.0))) / (2.0 * f_px);
        let inv_kappa = a0.norm();
        let theta = (-a0.y).atan2(a0.x);
        Feature(Vector4::new(q0.x, q0.y, inv_kappa, theta))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_to_undoes_compose() {
        let relay = Feature::new(12.5, -7.25, 1.3, 0.4);
        let current = Feature::new(-3.0, 20.0, 0.8, -0.9);
        let rel = current.relative_to(&relay);
        let back = relay.compose(&rel);
        assert!(
            (back.0 - current.0).norm() < 1e-12,
            "{back:?} vs {current:?}"
        );
        let again = relay.compose(&current).relative_to(&relay);
        assert!((again.0 - current.0).norm() < 1e-12, "{again:?}");
        assert!((current.relative_to(&Feature::KEY).0 - current.0).norm() < 1e-12);
        assert!((current.relative_to(&current).0 - Feature::KEY.0).norm() < 1e-12);
    }
}

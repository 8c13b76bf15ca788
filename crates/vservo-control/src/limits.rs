//! Velocity saturation and acceleration limiting of the commanded velocity.
//!
//! Both scale a whole vector rather than clipping components one by one, so the commanded
//! motion keeps its direction in (X, Y, Z, Θ) and the robot stays on the line the law asked
//! for, only slower.

use nalgebra::Vector4;

use crate::error::ControlError;

fn check_limits(name: &'static str, v: &Vector4<f64>) -> Result<(), ControlError> {
    match v.iter().find(|x| !(x.is_finite() && **x > 0.0)) {
        Some(&value) => Err(ControlError::InvalidParameter {
            name,
            value,
            range: "(0, ∞) per axis",
        }),
        None => Ok(()),
    }
}

/// The largest factor `s <= 1` such that every `|s·v_i| <= bound_i`; `None` if `v` is not
/// finite.
fn fit_factor(v: &Vector4<f64>, bound: &Vector4<f64>) -> Option<f64> {
    let mut s: f64 = 1.0;
    for (vi, bi) in v.iter().zip(bound.iter()) {
        if !vi.is_finite() {
            return None;
        }
        let a = vi.abs();
        if a > *bi {
            s = s.min(bi / a);
        }
    }
    Some(s)
}

/// Per-axis velocity limits `(m/s, m/s, m/s, rad/s)` applied by scaling the whole vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocitySaturation {
    max: Vector4<f64>,
}

impl VelocitySaturation {
    /// Limits `max` per axis, each finite and > 0.
    ///
    /// # Errors
    /// [`ControlError::InvalidParameter`] if a limit is not finite and > 0.
    pub fn new(max: Vector4<f64>) -> Result<Self, ControlError> {
        check_limits("max velocity", &max)?;
        Ok(Self { max })
    }
    /// The per-axis limits.
    #[must_use]
    pub fn max(&self) -> &Vector4<f64> {
        &self.max
    }
    /// Scales `v` by the largest factor in `[0, 1]` that brings every axis within its limit.
    /// The direction is kept; a non-finite `v` yields zero (stop rather than move wildly).
    #[must_use]
    pub fn apply(&self, v: &Vector4<f64>) -> Vector4<f64> {
        fit_factor(v, &self.max).map_or_else(Vector4::zeros, |s| v * s)
    }
}

/// Limits the change of the commanded velocity per tick to `max_accel·dt` per axis, scaling the
/// whole change vector (so the velocity moves straight towards the request).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AccelerationLimiter {
    max_accel: Vector4<f64>,
    last: Vector4<f64>,
}

impl AccelerationLimiter {
    /// Limits `max_accel` per axis (m/s², rad/s²), starting from rest.
    ///
    /// # Errors
    /// [`ControlError::InvalidParameter`] if a limit is not finite and > 0.
    pub fn new(max_accel: Vector4<f64>) -> Result<Self, ControlError> {
        check_limits("max acceleration", &max_accel)?;
        Ok(Self {
            max_accel,
            last: Vector4::zeros(),
        })
    }
    /// The velocity last returned by [`Self::apply`] (zero at start).
    #[must_use]
    pub fn last(&self) -> &Vector4<f64> {
        &self.last
    }
    /// Sets the current velocity, e.g. from the robot's state after a stop.
    pub fn reset(&mut self, v: Vector4<f64>) {
        self.last = v;
    }
    /// Moves from the last output towards `v` by at most `max_accel·dt_s` per axis and returns
    /// the new command. A non-finite `v` or `dt_s <= 0` keeps the last output.
    pub fn apply(&mut self, v: &Vector4<f64>, dt_s: f64) -> Vector4<f64> {
        if dt_s.is_finite() && dt_s > 0.0 {
            let dv = v - self.last;
            if let Some(s) = fit_factor(&dv, &(self.max_accel * dt_s)) {
                self.last += dv * s;
            }
        }
        self.last
    }
}

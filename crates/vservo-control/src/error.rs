//! The error type of `vservo-control`.

/// Everything that can go wrong in `vservo-control`.
///
/// Variants carry the offending numbers so a log line says what was wrong, not only that
/// something was.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ControlError {
    /// The focal length must be finite and strictly positive (pixels).
    #[error("focal length must be finite and > 0 px, got {f_px}")]
    InvalidFocalLength {
        /// The focal length that was given, in pixels.
        f_px: f64,
    },
    /// The key-frame depth `Z0` must be finite and strictly positive (metres).
    #[error("key-frame depth Z0 must be finite and > 0 m, got {z0_m}")]
    InvalidDepth {
        /// The depth that was given, in metres.
        z0_m: f64,
    },
    /// An input or a result that must be finite was not (NaN or ±∞).
    #[error("{what} must be finite, got {value}")]
    NonFinite {
        /// Which quantity was not finite.
        what: &'static str,
        /// The first non-finite component found.
        value: f64,
    },
    /// A tuning parameter is outside its valid range.
    #[error("parameter `{name}` = {value} is outside its valid range {range}")]
    InvalidParameter {
        /// The parameter's name, as in the docs.
        name: &'static str,
        /// The value that was given.
        value: f64,
        /// The valid range, human readable.
        range: &'static str,
    },
    /// The point-feature interaction matrix of Eq. (13) has no usable pseudo-inverse
    /// (`Jᵀ·J` is singular), e.g. because the points coincide.
    #[error("point-feature interaction matrix is singular (det(JᵀJ) = {det})")]
    SingularInteraction {
        /// The determinant of `Jᵀ·J` that was found.
        det: f64,
    },
}

/// Returns `Err(NonFinite)` naming the first non-finite component of `values`.
pub(crate) fn check_finite<'a>(
    what: &'static str,
    values: impl IntoIterator<Item = &'a f64>,
) -> Result<(), ControlError> {
    match values.into_iter().find(|v| !v.is_finite()) {
        Some(&value) => Err(ControlError::NonFinite { what, value }),
        None => Ok(()),
    }
}

//! dξ_ref/dt: finite differences and the smoothing filters of paper §6.1 (DESIGN.md §3).
//!
//! The raw derivative of a registered trajectory is noisy (the paper's Fig. 11), so it is
//! smoothed before it is used as the feedforward term of Eq. (7) (Fig. 12). Three filters:
//!
//! - [`Filter::MovingAverage`]: the paper's causal N-point moving average (N = 10), applied to
//!   backward differences `(ξ[n] − ξ[n−1])/T`, exactly what an online system could compute.
//!   It lags: the backward difference by T/2 and the average by (N−1)·T/2, together N·T/2
//!   (0.625 s at N = 10, T = 0.125 s; measured by the test `filter_lags_on_a_known_trajectory`).
//! - [`Filter::Centred`]: the same average centred on the sample, on central differences
//!   `(ξ[n+1] − ξ[n−1])/2T`: zero phase, possible because the whole video is known in advance.
//! - [`Filter::SavitzkyGolay`]: a local least-squares polynomial fit of the central
//!   differences (zero phase; keeps peaks and curvature better than a box at equal noise).
//!
//! At the ends the windows shrink symmetrically (centred) or are fitted off-centre
//! (Savitzky-Golay), so the output has the input's length and no zero-padding transients.

use std::fmt;
use std::str::FromStr;

use vservo_control::nalgebra::DMatrix;

/// Which smoothing is applied to the finite-difference derivative (paper §6.1).
///
/// Text form (config files, `--filter`, the reference file's `# filter:` line):
/// `none`, `moving-average:N`, `centred:N`, `savitzky-golay:N:ORDER`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Filter {
    /// Raw central differences.
    None,
    /// Causal N-point moving average of backward differences (the paper's, N = 10). Lag N·T/2.
    MovingAverage {
        /// Window length in samples (≥ 1).
        points: usize,
    },
    /// Centred N-point moving average of central differences (N odd, ≥ 1). Zero phase.
    Centred {
        /// Window length in samples, odd.
        points: usize,
    },
    /// Savitzky-Golay smoothing of central differences (N odd, order < N). Zero phase.
    SavitzkyGolay {
        /// Window length in samples, odd.
        points: usize,
        /// Polynomial order.
        order: usize,
    },
}

impl Filter {
    /// The paper's 10-point moving average (§6.1).
    #[must_use]
    pub const fn paper() -> Self {
        Self::MovingAverage { points: 10 }
    }

    /// Checks the parameters.
    ///
    /// # Errors
    /// A message saying which parameter is out of range.
    pub fn validate(&self) -> Result<(), String> {
        match *self {
            Self::None => Ok(()),
            Self::MovingAverage { points } if points >= 1 => Ok(()),
            Self::Centred { points } if points % 2 == 1 => Ok(()),
            Self::SavitzkyGolay { points, order } if points % 2 == 1 && order < points => Ok(()),
            Self::MovingAverage { .. } => Err("moving-average needs at least 1 point".into()),
            Self::Centred { points } => Err(format!("centred needs an odd window, not {points}")),
            Self::SavitzkyGolay { points, order } => Err(format!(
                "savitzky-golay needs an odd window and order < window, not {points}:{order}"
            )),
        }
    }

    /// Whether the filter is causal (output at n depends on samples ≤ n only).
    #[must_use]
    pub fn is_causal(&self) -> bool {
        matches!(self, Self::MovingAverage { .. })
    }

    /// The group delay in samples the filter introduces on a smooth signal (the backward
    /// difference's ½ included): N/2 for the causal moving average, 0 for the others.
    #[must_use]
    pub fn nominal_lag_samples(&self) -> f64 {
        match *self {
            Self::MovingAverage { points } => points as f64 / 2.0,
            _ => 0.0,
        }
    }
}

impl Default for Filter {
    /// The paper's 10-point moving average.
    fn default() -> Self {
        Self::paper()
    }
}

impl fmt::Display for Filter {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::None => write!(f, "none"),
            Self::MovingAverage { points } => write!(f, "moving-average:{points}"),
            Self::Centred { points } => write!(f, "centred:{points}"),
            Self::SavitzkyGolay { points, order } => write!(f, "savitzky-golay:{points}:{order}"),
        }
    }
}

impl FromStr for Filter {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let mut it = s.trim().split(':');
        let kind = it.next().unwrap_or("");
        let mut num = |what: &str, default: usize| -> Result<usize, String> {
            match it.next() {
                None => Ok(default),
                Some(v) => v
                    .parse()
                    .map_err(|_| format!("`{v}` is not a whole number ({what})")),
            }
        };
        let f = match kind {
            "none" => Self::None,
            "moving-average" => Self::MovingAverage {
                points: num("points", 10)?,
            },
            "centred" | "centered" => Self::Centred {
                points: num("points", 9)?,
            },
            "savitzky-golay" => Self::SavitzkyGolay {
                points: num("points", 11)?,
                order: num("order", 2)?,
            },
            _ => {
                return Err(format!(
                    "unknown filter `{s}` (expected none, moving-average:N, centred:N or savitzky-golay:N:ORDER)"
                ));
            }
        };
        if it.next().is_some() {
            return Err(format!("too many parameters in filter `{s}`"));
        }
        f.validate()?;
        Ok(f)
    }
}

/// Raw derivative of `x` sampled at times `t`: central differences inside, one-sided at the
/// ends (zero phase). `t` and `x` have equal length; fewer than 2 samples give zeros.
#[must_use]
pub fn central_difference(t: &[f64], x: &[f64]) -> Vec<f64> {
    let n = x.len();
    if n < 2 {
        return vec![0.0; n];
    }
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            (x[b] - x[a]) / (t[b] - t[a])
        })
        .collect()
}

/// Raw causal derivative: backward differences `(x[n] − x[n−1])/(t[n] − t[n−1])`, the first
/// sample repeating the second's.
#[must_use]
pub fn backward_difference(t: &[f64], x: &[f64]) -> Vec<f64> {
    let n = x.len();
    if n < 2 {
        return vec![0.0; n];
    }
    (0..n)
        .map(|i| {
            let i = i.max(1);
            (x[i] - x[i - 1]) / (t[i] - t[i - 1])
        })
        .collect()
}

/// The raw derivative the filter is applied to: backward differences for the causal filter,
/// central differences otherwise.
#[must_use]
pub fn raw_derivative(filter: Filter, t: &[f64], x: &[f64]) -> Vec<f64> {
    if filter.is_causal() {
        backward_difference(t, x)
    } else {
        central_difference(t, x)
    }
}

/// Smooths a raw derivative `d` (from [`raw_derivative`]) with `filter`.
///
/// # Panics
/// If the filter is invalid ([`Filter::validate`]); parsed filters always are valid.
#[must_use]
pub fn smooth(filter: Filter, d: &[f64]) -> Vec<f64> {
    if let Err(e) = filter.validate() {
        invalid_filter(&e);
    }
    let n = d.len();
    match filter {
        Filter::None => d.to_vec(),
        Filter::MovingAverage { points } => (0..n)
            .map(|i| {
                let a = (i + 1).saturating_sub(points);
                d[a..=i].iter().sum::<f64>() / (i + 1 - a) as f64
            })
            .collect(),
        Filter::Centred { points } => {
            let h = points / 2;
            (0..n)
                .map(|i| {
                    let r = h.min(i).min(n - 1 - i);
                    d[i - r..=i + r].iter().sum::<f64>() / (2 * r + 1) as f64
                })
                .collect()
        }
        Filter::SavitzkyGolay { points, order } => savitzky_golay(d, points, order),
    }
}

/// [`raw_derivative`] then [`smooth`]: dξ/dt of one component.
#[must_use]
pub fn derivative(filter: Filter, t: &[f64], x: &[f64]) -> Vec<f64> {
    smooth(filter, &raw_derivative(filter, t, x))
}

#[cold]
#[inline(never)]
fn invalid_filter(e: &str) -> ! {
    panic!("invalid filter: {e}")
}

/// Least-squares weights that evaluate, at offset `at` (samples from the window's first
/// sample), the degree-`order` polynomial fitted to a window of `points` samples.
fn sg_weights(points: usize, order: usize, at: f64) -> Vec<f64> {
    let a = DMatrix::from_fn(points, order + 1, |i, j| (i as f64 - at).powi(j as i32));
    // Weights = e0ᵀ (AᵀA)⁻¹ Aᵀ: the constant term of the fit centred at `at`.
    let ata = a.transpose() * &a;
    let inv = ata
        .try_inverse()
        .unwrap_or_else(|| DMatrix::identity(order + 1, order + 1));
    let row = inv.row(0) * a.transpose();
    row.iter().copied().collect()
}

fn savitzky_golay(d: &[f64], points: usize, order: usize) -> Vec<f64> {
    let n = d.len();
    if n == 0 {
        return Vec::new();
    }
    // A window longer than the data, or too short for the order, falls back to a fit of all.
    let points = points.min(if n % 2 == 1 { n } else { n - 1 }).max(1);
    let order = order.min(points - 1);
    let h = points / 2;
    let centre = sg_weights(points, order, h as f64);
    let dot = |w: &[f64], start: usize| -> f64 {
        w.iter()
            .zip(&d[start..start + w.len()])
            .map(|(a, b)| a * b)
            .sum()
    };
    (0..n)
        .map(|i| {
            if i >= h && i + h < n {
                dot(&centre, i - h)
            } else if i < h {
                dot(&sg_weights(points, order, i as f64), 0)
            } else {
                let start = n - points;
                dot(&sg_weights(points, order, (i - start) as f64), start)
            }
        })
        .collect()
}

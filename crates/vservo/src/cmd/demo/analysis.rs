//! Tracking error against the simulator's true pose: the pose log converted to features with
//! DESIGN.md §1 relative to the key pose, against ξ_ref at the same reference time.

use std::path::Path;

use anyhow::{Context as _, bail};
use vservo_control::{Feature, Pose, geometry, unwrap_near};
use vservo_reference::Reference;

/// sim-robot's pose log (`--pose-log` / `SimConfig::pose_log`): the true pose at the state rate.
#[derive(Debug, Clone, Default)]
pub struct PoseLog {
    t_us: Vec<u64>,
    pose: Vec<[f64; 4]>,
}

impl PoseLog {
    /// Reads the CSV (`t_us,x,y,z,theta,...`).
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read the pose log", path.display()))?;
        let mut log = Self::default();
        for (i, line) in text.lines().enumerate().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            let parse = || -> Option<(u64, [f64; 4])> {
                let v = |k: usize| f.get(k)?.parse::<f64>().ok();
                Some((f.first()?.parse().ok()?, [v(1)?, v(2)?, v(3)?, v(4)?]))
            };
            let Some((t, p)) = parse() else {
                bail!("{}:{}: bad pose log row {line:?}", path.display(), i + 1);
            };
            if log.t_us.last().is_some_and(|&last| t <= last) {
                continue;
            }
            log.t_us.push(t);
            log.pose.push(p);
        }
        if log.t_us.len() < 2 {
            bail!("{}: the pose log has fewer than two rows", path.display());
        }
        Ok(log)
    }

    /// The pose at `t_us`, linearly interpolated; `None` outside the log.
    #[must_use]
    pub fn at(&self, t_us: f64) -> Option<Pose> {
        let i = self.t_us.partition_point(|&t| (t as f64) < t_us);
        if i == 0 || i >= self.t_us.len() {
            return None;
        }
        let (ta, tb) = (self.t_us[i - 1] as f64, self.t_us[i] as f64);
        let w = (t_us - ta) / (tb - ta);
        let (a, b) = (self.pose[i - 1], self.pose[i]);
        let p = |k: usize| a[k] + (b[k] - a[k]) * w;
        Some(Pose::new(p(0), p(1), p(2), p(3)))
    }
}

/// The start of motion (t_ref = 0) of a run, µs on the daemon's clock, from its telemetry:
/// the first `Running` row's `t_us − t_ref_s`.
pub fn motion_start_us(telemetry: &Path) -> anyhow::Result<f64> {
    let text = std::fs::read_to_string(telemetry)
        .with_context(|| format!("{}: cannot read the telemetry", telemetry.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{}: no column {name}", telemetry.display()))
    };
    let (t_us, t_ref, state) = (col("t_us")?, col("t_ref_s")?, col("state")?);
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        if f.get(state) == Some(&"Running") {
            let t: f64 = f[t_us].parse()?;
            let r: f64 = f[t_ref].parse()?;
            return Ok(t - r * 1e6);
        }
    }
    bail!("{}: the daemon never reached Running", telemetry.display())
}

/// RMS and largest absolute error per component (ξx, ξy [px], 1/κ [1], θ [rad]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stats {
    /// Root mean square per component.
    pub rms: [f64; 4],
    /// Largest absolute value per component.
    pub max: [f64; 4],
    /// Samples used.
    pub samples: usize,
}

/// One run's true feature trajectory on the common time grid.
#[derive(Debug, Clone)]
pub struct Tracking {
    /// The true feature per grid time (NaN where the pose log does not reach).
    pub truth: Vec<[f64; 4]>,
    /// `truth − ξ_ref` per grid time (θ unwrapped next to ξ_ref's θ).
    pub error: Vec<[f64; 4]>,
    /// Statistics over the grid times in the evaluation window.
    pub stats: Stats,
}

/// The true feature of every grid time `t` (reference time, s) of a run that started moving at
/// `start_us`, its error against `reference`, and the statistics over `window`.
#[must_use]
pub fn tracking(
    grid: &[f64],
    reference: &Reference,
    log: &PoseLog,
    start_us: f64,
    key: &Pose,
    f_px: f64,
    window: (f64, f64),
) -> Tracking {
    let mut truth = Vec::with_capacity(grid.len());
    let mut error = Vec::with_capacity(grid.len());
    let (mut sq, mut max, mut n) = ([0.0f64; 4], [0.0f64; 4], 0usize);
    for &t in grid {
        let Some(pose) = log.at(start_us + t * 1e6) else {
            truth.push([f64::NAN; 4]);
            error.push([f64::NAN; 4]);
            continue;
        };
        let xi_ref = reference.evaluate(t).xi;
        let mut xi = geometry::feature(key, &pose, f_px);
        xi = Feature::new(
            xi.xi_x(),
            xi.xi_y(),
            xi.inv_kappa(),
            unwrap_near(xi.theta(), xi_ref.theta()),
        );
        let e: [f64; 4] = (xi.0 - xi_ref.0).into();
        if (window.0..=window.1).contains(&t) {
            for k in 0..4 {
                sq[k] += e[k] * e[k];
                max[k] = max[k].max(e[k].abs());
            }
            n += 1;
        }
        truth.push(xi.0.into());
        error.push(e);
    }
    let rms = sq.map(|s| (s / n.max(1) as f64).sqrt());
    Tracking {
        truth,
        error,
        stats: Stats {
            rms,
            max,
            samples: n,
        },
    }
}

#[cfg(test)]
mod tests {
    use vservo_reference::{Metadata, Sample};

    use super::*;

    #[test]
    fn a_robot_exactly_on_the_reference_has_zero_error_and_an_offset_is_measured() {
        let key = Pose::new(0.0, 0.0, 0.25, 0.0);
        let f = 300.0;
        // Reference: ξx = 12 px/s (X moves 10 mm/s at f/Z = 1200 px/m).
        let samples = (0..=8)
            .map(|i| {
                let t = f64::from(i) * 0.125;
                Sample {
                    t,
                    xi: Feature::new(12.0 * t, 0.0, 1.0, 0.0),
                    dxi: Feature::new(12.0, 0.0, 0.0, 0.0),
                    peak: 1.0,
                    relay: 0,
                    interpolated: false,
                }
            })
            .collect();
        let reference = Reference::new(Metadata::new(256, 256, 0.125), samples).unwrap();
        let start = 5e6;
        let log_with = |offset_m: f64| {
            let mut log = PoseLog::default();
            for k in 0..=200 {
                let t = f64::from(k) * 0.01;
                log.t_us.push((start + t * 1e6) as u64);
                log.pose.push([0.01 * t + offset_m, 0.0, 0.25, 0.0]);
            }
            log
        };
        let grid: Vec<f64> = (0..=100).map(|k| f64::from(k) * 0.01).collect();
        let on = tracking(
            &grid,
            &reference,
            &log_with(0.0),
            start,
            &key,
            f,
            (0.2, 1.0),
        );
        assert!(on.stats.rms.iter().all(|&r| r < 1e-9), "{:?}", on.stats);
        assert_eq!(on.stats.samples, 81);
        let off = tracking(
            &grid,
            &reference,
            &log_with(-0.001),
            start,
            &key,
            f,
            (0.2, 1.0),
        );
        // 1 mm behind = 1.2 px.
        assert!((off.stats.rms[0] - 1.2).abs() < 1e-6, "{:?}", off.stats);
        assert!((off.stats.max[0] - 1.2).abs() < 1e-6);
        assert!(off.stats.rms[1].abs() < 1e-9);
    }
}

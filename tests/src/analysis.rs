//! A run's tracking error against the simulator's true pose: sim-robot's pose log converted to
//! features with DESIGN.md §1 relative to the key pose, against ξ_ref at the same reference
//! time. `vservo demo` reports with [`tracking`]; the end-to-end tests check the same code
//! through [`analyse`]. The files are read by their owners: the telemetry by
//! [`vservo_daemon::telemetry::read`], the pose log by [`PoseLog::load`].

use std::path::Path;

use sim_robot::pose_log::PoseLog;
use vservo_control::{Feature, Pose, geometry, unwrap_near};
use vservo_daemon::control::Row;
use vservo_daemon::telemetry;
use vservo_reference::Reference;

/// The true pose at `t_us` on the simulator's clock; `None` outside the log.
fn pose_at(log: &PoseLog, t_us: f64) -> Option<Pose> {
    log.at(t_us).map(|p| Pose::new(p[0], p[1], p[2], p[3]))
}

/// The true feature of `pose` relative to `key` (DESIGN.md §1), θ unwrapped next to
/// `near_theta`.
fn true_feature(key: &Pose, pose: &Pose, f_px: f64, near_theta: f64) -> Feature {
    let xi = geometry::feature(key, pose, f_px);
    Feature::new(
        xi.xi_x(),
        xi.xi_y(),
        xi.inv_kappa(),
        unwrap_near(xi.theta(), near_theta),
    )
}

/// `pose − goal` per component (m, m, m, rad): how far a run ended from the taught end pose.
#[must_use]
pub fn pose_miss(pose: [f64; 4], goal: &Pose) -> [f64; 4] {
    [
        pose[0] - goal.x(),
        pose[1] - goal.y(),
        pose[2] - goal.z(),
        pose[3] - goal.theta(),
    ]
}

/// RMS and largest absolute error per component (ξx, ξy \[px\], 1/κ \[1\], θ \[rad\]).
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
        let Some(pose) = pose_at(log, start_us + t * 1e6) else {
            truth.push([f64::NAN; 4]);
            error.push([f64::NAN; 4]);
            continue;
        };
        let xi_ref = reference.evaluate(t).xi;
        let xi = true_feature(key, &pose, f_px, xi_ref.theta());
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

/// The daemon's measurements against the truth: `ξ_c − ξ_true` at the capture time of every
/// distinct measurement in the telemetry `rows` (θ of the truth unwrapped next to ξ_c's),
/// where the pose log reaches.
#[must_use]
pub fn measurement_errors(rows: &[Row], log: &PoseLog, key: &Pose, f_px: f64) -> Vec<[f64; 4]> {
    let mut seen = std::collections::BTreeSet::new();
    rows.iter()
        .filter(|r| r.capture_us != 0 && seen.insert(r.capture_us))
        .filter_map(|r| {
            let pose = pose_at(log, r.capture_us as f64)?;
            let truth = true_feature(key, &pose, f_px, r.xi_c[3]);
            Some(std::array::from_fn(|k| r.xi_c[k] - truth.0[k]))
        })
        .collect()
}

/// RMS per component (ξx, ξy px; 1/κ; θ rad).
pub type Rms = [f64; 4];

/// One daemon run analysed against the truth (see [`analyse`]).
#[derive(Debug, Clone, Copy)]
pub struct RunAnalysis {
    /// RMS tracking error `ξ_true(t) − ξ_ref(t)` after the start-up transient.
    pub tracking_rms: Rms,
    /// Samples of the tracking error.
    pub tracking_samples: usize,
    /// RMS of the daemon's measured ξ_c minus the truth at its capture time.
    pub measurement_rms: Rms,
    /// Measurements compared.
    pub measurements: usize,
    /// The final Z0 in the telemetry, m.
    pub z0_m: f64,
}

/// Analyses a run of the tests' camera ([`crate::F_PX`]) from its telemetry and sim-robot's
/// pose log: the [`tracking`] error every 10 ms of reference time in
/// `[transient_s, reference end]`, and the [`measurement_errors`]. Panics (a test helper) when
/// a file does not read or the run never reached `Running`.
pub fn analyse(
    telemetry_file: &Path,
    pose_log: &Path,
    reference: &Reference,
    key: &Pose,
    transient_s: f64,
) -> RunAnalysis {
    let rows = telemetry::read(telemetry_file).unwrap_or_else(|e| panic!("{e}"));
    let log = PoseLog::load(pose_log).unwrap_or_else(|e| panic!("{e}"));
    let start_us = telemetry::motion_start_us(&rows).expect("the daemon never reached Running");
    let steps = ((reference.end() - transient_s) * 100.0).floor() as usize;
    let grid: Vec<f64> = (0..=steps).map(|k| transient_s + k as f64 * 0.01).collect();
    let window = (grid[0], grid[grid.len() - 1]);
    let stats = tracking(&grid, reference, &log, start_us, key, crate::F_PX, window).stats;
    let errors = measurement_errors(&rows, &log, key, crate::F_PX);
    let mut sq = [0.0f64; 4];
    for e in &errors {
        for (s, v) in sq.iter_mut().zip(e) {
            *s += v * v;
        }
    }
    RunAnalysis {
        tracking_rms: stats.rms,
        tracking_samples: stats.samples,
        measurement_rms: sq.map(|s| (s / errors.len().max(1) as f64).sqrt()),
        measurements: errors.len(),
        z0_m: rows.last().expect("telemetry rows").z0_m,
    }
}

#[cfg(test)]
mod tests {
    use sim_robot::pose_log::Writer;
    use vservo_proto::{Mode, Twist};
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
                    confidence: Some(1.0),
                    interpolated: false,
                }
            })
            .collect();
        let reference = Reference::new(Metadata::new(256, 256, 0.125), samples).unwrap();
        let start = 5e6;
        let dir = crate::temp_dir("analysis");
        // Written and read by sim-robot's own pose-log code, as in a run.
        let log_with = |offset_m: f64| {
            let path = dir.join(format!("pose-{offset_m}.csv"));
            let mut w = Writer::create(&path).unwrap();
            for k in 0..=200 {
                let t = f64::from(k) * 0.01;
                let p = Pose::new(0.01 * t + offset_m, 0.0, 0.25, 0.0);
                let v = Twist {
                    vx: 0.01,
                    ..Twist::default()
                };
                w.row(
                    (start + t * 1e6) as u64,
                    &crate::wire_pose(&p),
                    &v,
                    Mode::Moving,
                )
                .unwrap();
            }
            w.flush().unwrap();
            PoseLog::load(&path).unwrap()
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

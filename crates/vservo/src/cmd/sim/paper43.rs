//! `vservo sim paper-4.3`: Table 1, Figs. 7 and 8 of the paper (§4.3).
//!
//! Both laws see only image features of the current view and of the reference views, computed
//! from the exact pinhole geometry (DESIGN.md §1). The robot integrates the commanded velocity,
//! `X(t+dt) = X(t) + V·dt` (zero-order hold). With λ = 0 the initial offset between robot and
//! reference stays, so the score is the error of the *tracked motion*,
//! `(X(t) - X(0)) - (X_ref(t) - X_ref(0))` per axis.

use std::f64::consts::TAU;
use std::path::Path;

use anyhow::{Context as _, ensure};
use serde::{Deserialize, Serialize};
use vservo_control::nalgebra::{SVector, Vector2, Vector4};
use vservo_control::{
    ControlLaw, ConventionalLaw, Feature, FeedforwardLaw, Jacobian, LawInput, PointFeatures, Pose,
    geometry, unwrap_near,
};

use super::output;
use crate::plot;

/// The shipped parameters, `config/paper-4.3.toml`.
pub const DEFAULT_CONFIG: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../config/paper-4.3.toml"
));

/// Number of point features of the conventional method (Eq. (13) has 2 rows per point).
const POINTS: usize = 4;

/// How `dξ_ref/dt` is obtained from the sampled reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum ReferenceRate {
    /// `(ξ_ref(t+dt) - ξ_ref(t))/dt`.
    #[serde(rename = "forward-difference")]
    Forward,
    /// `(ξ_ref(t+dt) - ξ_ref(t-dt))/(2dt)`.
    #[serde(rename = "central-difference")]
    Central,
    /// `(ξ_ref(t) - ξ_ref(t-dt))/dt`.
    #[serde(rename = "backward-difference")]
    Backward,
}

/// Parameters of the scenario; see `config/paper-4.3.toml` for each key's meaning and unit.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Config {
    /// Initial robot pose [m, m, m, rad].
    pub initial_pose: [f64; 4],
    /// Key-frame pose X0 = reference pose at t = 0 [m, m, m, rad].
    pub key_pose: [f64; 4],
    /// Spiral radius R \[m\].
    pub spiral_radius_m: f64,
    /// Spiral period 2π/ω \[s\].
    pub spiral_period_s: f64,
    /// dZ_ref/dt \[m/s\].
    pub spiral_z_rate_m_per_s: f64,
    /// Feedback gain λ \[1/s\].
    pub gain_lambda: f64,
    /// Sampling time \[s\].
    pub step_s: f64,
    /// Simulated time \[s\].
    pub duration_s: f64,
    /// Focal length f \[px\].
    pub focal_length_px: f64,
    /// Point features of the conventional method, normalised coordinates at the key pose.
    pub conventional_points: [[f64; 2]; POINTS],
    /// How dξ_ref/dt is computed.
    pub reference_rate: ReferenceRate,
}

impl Config {
    /// Parses and validates a TOML config.
    pub fn parse(text: &str) -> anyhow::Result<Self> {
        let cfg: Self = toml::from_str(text).context("parsing paper-4.3 config")?;
        ensure!(
            cfg.step_s > 0.0 && cfg.step_s.is_finite(),
            "step-s must be > 0"
        );
        ensure!(cfg.duration_s >= cfg.step_s, "duration-s must be >= step-s");
        ensure!(
            cfg.duration_s / cfg.step_s <= 1e8,
            "duration-s / step-s is too many steps"
        );
        ensure!(cfg.spiral_period_s > 0.0, "spiral-period-s must be > 0");
        ensure!(
            cfg.key_pose[2] > 0.0 && cfg.initial_pose[2] > 0.0,
            "depths must be > 0"
        );
        Ok(cfg)
    }

    fn key(&self) -> Pose {
        Pose(Vector4::from(self.key_pose))
    }

    /// X_ref(t): the key pose plus Table 1's spiral displacement.
    fn reference(&self, t: f64) -> Pose {
        let r = self.spiral_radius_m;
        let w = TAU / self.spiral_period_s;
        let d = Vector4::new(
            r * (w * t).cos() - r,
            r * (w * t).sin(),
            self.spiral_z_rate_m_per_s * t,
            0.0,
        );
        Pose(self.key().0 + d)
    }
}

/// Per-axis error statistics of one method, in m and rad.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct AxisStats {
    #[serde(rename = "X")]
    x: f64,
    #[serde(rename = "Y")]
    y: f64,
    #[serde(rename = "Z")]
    z: f64,
    #[serde(rename = "Theta")]
    theta: f64,
}

impl AxisStats {
    fn from(v: [f64; 4]) -> Self {
        Self {
            x: v[0],
            y: v[1],
            z: v[2],
            theta: v[3],
        }
    }
    fn as_array(&self) -> [f64; 4] {
        [self.x, self.y, self.z, self.theta]
    }
}

/// RMS and maximum error of the tracked motion of one method.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MethodStats {
    rms: AxisStats,
    max: AxisStats,
}

#[derive(Debug, Serialize)]
struct Methods {
    proposed: MethodStats,
    conventional: MethodStats,
}

#[derive(Debug, Serialize)]
struct Summary {
    scenario: &'static str,
    methods: Methods,
}

/// Time series of one run: tracked motion per axis.
struct Trace {
    t: Vec<f64>,
    reference: [Vec<f64>; 4],
    proposed: [Vec<f64>; 4],
    conventional: [Vec<f64>; 4],
}

fn stats(actual: &[Vec<f64>; 4], reference: &[Vec<f64>; 4]) -> MethodStats {
    let mut rms = [0.0; 4];
    let mut max = [0.0_f64; 4];
    for i in 0..4 {
        let n = actual[i].len().max(1) as f64;
        let mut sq = 0.0;
        for (a, r) in actual[i].iter().zip(&reference[i]) {
            let e = a - r;
            sq += e * e;
            max[i] = max[i].max(e.abs());
        }
        rms[i] = (sq / n).sqrt();
    }
    MethodStats {
        rms: AxisStats::from(rms),
        max: AxisStats::from(max),
    }
}

fn point_features(pose: &Pose, world: &[Vector2<f64>; POINTS]) -> PointFeatures<{ 2 * POINTS }> {
    let mut s = SVector::<f64, { 2 * POINTS }>::zeros();
    for (i, p) in world.iter().enumerate() {
        let m = geometry::normalised_point(pose, p);
        s[2 * i] = m.x;
        s[2 * i + 1] = m.y;
    }
    PointFeatures(s)
}

/// `dξ_ref/dt` at sample `k` from the reference sampled every `dt`, by the configured scheme
/// (one-sided where a neighbour is missing, zero if neither is there).
fn rate<const N: usize>(
    values: &[SVector<f64, N>],
    k: usize,
    dt: f64,
    scheme: ReferenceRate,
) -> SVector<f64, N> {
    let last = values.len() - 1;
    let (a, b) = match scheme {
        ReferenceRate::Forward => (k, (k + 1).min(last)),
        ReferenceRate::Backward => (k.saturating_sub(1), k),
        ReferenceRate::Central => (k.saturating_sub(1), (k + 1).min(last)),
    };
    if a == b {
        return SVector::zeros();
    }
    (values[b] - values[a]) / ((b - a) as f64 * dt)
}

/// Runs the simulation; returns the per-method statistics and the time series.
fn simulate(cfg: &Config) -> anyhow::Result<(MethodStats, MethodStats, Trace)> {
    let dt = cfg.step_s;
    let steps = (cfg.duration_s / dt).round() as usize;
    let f = cfg.focal_length_px;
    let key = cfg.key();
    let jacobian = Jacobian::new(f, key.z(), key.theta())?;
    let proposed = FeedforwardLaw::new(jacobian, cfg.gain_lambda)?;
    let conventional = ConventionalLaw::<{ 2 * POINTS }>::new(key.z(), cfg.gain_lambda)?;
    let world: [Vector2<f64>; POINTS] = cfg
        .conventional_points
        .map(|[x, y]| geometry::pixel_to_plane(&key, 1.0, &Vector2::new(x, y)));

    // The reference "video", extracted offline: features of X_ref(t) at every step (one more
    // sample than steps so a forward difference exists at the last step).
    let mut theta_ref = 0.0;
    let ref_xi: Vec<Vector4<f64>> = (0..=steps + 1)
        .map(|k| {
            let mut xi = geometry::feature(&key, &cfg.reference(k as f64 * dt), f);
            theta_ref = unwrap_near(xi.theta(), theta_ref);
            xi.0[3] = theta_ref;
            xi.0
        })
        .collect();
    let ref_pts: Vec<SVector<f64, { 2 * POINTS }>> = (0..=steps + 1)
        .map(|k| point_features(&cfg.reference(k as f64 * dt), &world).0)
        .collect();

    let start = Pose(Vector4::from(cfg.initial_pose));
    let ref0 = cfg.reference(0.0);
    let mut x_p = start;
    let mut x_c = start;
    let mut theta_c = jacobian.feature(&key, &start).theta();
    let mut trace = Trace {
        t: Vec::with_capacity(steps + 1),
        reference: Default::default(),
        proposed: Default::default(),
        conventional: Default::default(),
    };
    for k in 0..=steps {
        let t = k as f64 * dt;
        trace.t.push(t);
        let r = cfg.reference(t);
        for i in 0..4 {
            trace.reference[i].push(r.0[i] - ref0.0[i]);
            trace.proposed[i].push(x_p.0[i] - start.0[i]);
            trace.conventional[i].push(x_c.0[i] - start.0[i]);
        }
        if k == steps {
            break;
        }
        // Proposed: ξ_c measured in the current view, Eq. (7).
        let mut xi_c = geometry::feature(&key, &x_p, f);
        theta_c = unwrap_near(xi_c.theta(), theta_c);
        xi_c.0[3] = theta_c;
        let v = proposed
            .velocity(&LawInput {
                current: xi_c,
                reference: Feature(ref_xi[k]),
                reference_rate: Feature(rate(&ref_xi, k, dt, cfg.reference_rate)),
                robot_yaw_rad: x_p.theta(),
            })
            .context("proposed law")?;
        x_p = Pose(x_p.0 + v * dt);

        // Conventional: point features, Eqs. (6)/(13).
        let s_c = point_features(&x_c, &world);
        let v = conventional
            .velocity(&LawInput {
                current: s_c,
                reference: PointFeatures(ref_pts[k]),
                reference_rate: PointFeatures(rate(&ref_pts, k, dt, cfg.reference_rate)),
                robot_yaw_rad: x_c.theta(),
            })
            .context("conventional law")?;
        x_c = Pose(x_c.0 + v * dt);
    }
    let p = stats(&trace.proposed, &trace.reference);
    let c = stats(&trace.conventional, &trace.reference);
    Ok((p, c, trace))
}

/// Runs the scenario and writes its outputs into `out`.
pub fn run(cfg: &Config, out: &Path) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let (p, c, trace) = simulate(cfg)?;

    println!(
        "vservo sim paper-4.3 — Table 1, Figs. 7/8 (λ = {}, dt = {} s, {} s)",
        cfg.gain_lambda, cfg.step_s, cfg.duration_s
    );
    println!(
        "key pose X0 = {:?}, initial pose = {:?}, f = {} px, Z0 = {} m (known)",
        cfg.key_pose, cfg.initial_pose, cfg.focal_length_px, cfg.key_pose[2]
    );
    println!(
        "conventional method (Eqs. (6) and (13)): {POINTS} point features at normalised key-image coordinates {:?}, depth approximated by Z0, J+ = (JᵀJ)⁻¹Jᵀ",
        cfg.conventional_points
    );
    println!("error of the tracked motion (X(t)-X(0)) - (X_ref(t)-X_ref(0)):");
    println!(
        "{:<13} {:>5} {:>12} {:>12} {:>12} {:>12}",
        "method", "stat", "X [m]", "Y [m]", "Z [m]", "Θ [rad]"
    );
    for (name, m) in [("proposed", &p), ("conventional", &c)] {
        for (stat, v) in [("rms", m.rms.as_array()), ("max", m.max.as_array())] {
            println!(
                "{:<13} {:>5} {:>12.3e} {:>12.3e} {:>12.3e} {:>12.3e}",
                name, stat, v[0], v[1], v[2], v[3]
            );
        }
    }

    let axes = ["X", "Y", "Z", "Theta"];
    let mut header = vec!["t_s".to_owned()];
    for group in ["ref", "proposed", "conventional"] {
        header.extend(axes.iter().map(|a| format!("{group}_{a}")));
    }
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    let mut columns: Vec<&[f64]> = vec![&trace.t];
    for group in [&trace.reference, &trace.proposed, &trace.conventional] {
        columns.extend(group.iter().map(Vec::as_slice));
    }
    output::write_csv(&out.join("paper-4.3.csv"), &header, &columns)?;

    // Plot every 10th sample: 1 ms steps are far finer than a figure needs.
    let every = 10;
    let thin = |v: &[f64]| v.iter().step_by(every).copied().collect::<Vec<f64>>();
    let t = thin(&trace.t);
    let units = ["X [m]", "Y [m]", "Z [m]", "Θ [rad]"];
    for (file, title, actual, stats) in [
        (
            "fig7_conventional",
            format!(
                "Fig. 7: conventional, Eqs. (6) and (13) with {POINTS} points (tracked motion)"
            ),
            &trace.conventional,
            &c,
        ),
        (
            "fig8_proposed",
            "Fig. 8: proposed, Eq. (7) with J_const (tracked motion)".to_owned(),
            &trace.proposed,
            &p,
        ),
    ] {
        let refs: Vec<Vec<f64>> = trace.reference.iter().map(|v| thin(v)).collect();
        let acts: Vec<Vec<f64>> = actual.iter().map(|v| thin(v)).collect();
        let panels: Vec<plot::Panel<'_>> = (0..4)
            .map(|i| plot::Panel {
                title: format!("{} (max error {:.2e})", axes[i], stats.max.as_array()[i]),
                y_label: units[i],
                series: vec![
                    plot::Series {
                        label: "reference",
                        values: &refs[i],
                        color: plot::REFERENCE,
                        dashed: true,
                    },
                    plot::Series {
                        label: "actual",
                        values: &acts[i],
                        color: plot::FIRST,
                        dashed: false,
                    },
                ],
            })
            .collect();
        plot::write(&out.join(file), &title, &t, &panels)?;
    }

    output::write_json(
        &out.join("summary.json"),
        &Summary {
            scenario: "paper-4.3",
            methods: Methods {
                proposed: p,
                conventional: c,
            },
        },
    )?;
    println!(
        "wrote {}/{{summary.json, paper-4.3.csv, fig7_conventional.{{svg,png}}, fig8_proposed.{{svg,png}}}} in {:.1} s",
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_config_parses_and_unknown_keys_fail() {
        let cfg = Config::parse(DEFAULT_CONFIG).unwrap();
        let table1 = [0.2, -0.2, 0.5, 1.0];
        assert!(
            cfg.initial_pose
                .iter()
                .zip(table1)
                .all(|(a, b)| (a - b).abs() < 1e-15)
        );
        assert_eq!(cfg.reference_rate, ReferenceRate::Forward);
        let bad = format!("{DEFAULT_CONFIG}\nno-such-key = 1\n");
        let err = format!("{:#}", Config::parse(&bad).unwrap_err());
        assert!(err.contains("no-such-key"), "{err}");
    }
}

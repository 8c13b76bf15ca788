//! `vservo sim paper-5.3`: depth estimation from measured features (paper §5.3, Fig. 9).
//!
//! Views along a robot motion are rendered by `sim-robot` (textured plane, pinhole camera,
//! sensor noise) and registered against the key frame by `vservo-vision`; the estimators of
//! `vservo-control` see the robot's displacement from the key pose (from its own state, exact)
//! against the measured feature displacement `ξ - ξ0`.

use std::f64::consts::TAU;
use std::path::Path;

use anyhow::{Context as _, ensure};
use serde::{Deserialize, Serialize};
use sim_robot::render::{Camera, Renderer, Texture};
use vservo_control::nalgebra::{Vector2, Vector4};
use vservo_control::{
    DepthKalman, ForgettingSchedule, KalmanParams, Pose, ScaleDepthRls, TranslationDepthRls,
    geometry, unwrap_near, wrap_angle,
};
use vservo_vision::{ImageView, Registrar};

use super::output;
use crate::plot;

/// The shipped parameters, `config/paper-5.3.toml`.
pub const DEFAULT_CONFIG: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../config/paper-5.3.toml"
));

/// Parameters of the scenario; see `config/paper-5.3.toml` for each key's meaning and unit.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Config {
    /// Key-frame pose [m, m, m, rad]; its Z is the true Z0.
    pub key_pose: [f64; 4],
    /// Circle radius \[m\].
    pub circle_radius_m: f64,
    /// Circle period \[s\].
    pub circle_period_s: f64,
    /// Climb rate \[m/s\].
    pub z_rate_m_per_s: f64,
    /// Yaw swing amplitude \[rad\].
    pub yaw_amplitude_rad: f64,
    /// Camera sampling period \[s\].
    pub frame_period_s: f64,
    /// Simulated time \[s\].
    pub duration_s: f64,
    /// Square image side \[px\].
    pub image_size_px: usize,
    /// Focal length \[px\].
    pub focal_length_px: f64,
    /// Supersampling per axis.
    pub supersample: usize,
    /// Sensor noise std [gray levels].
    pub noise_sigma: f64,
    /// Texture seed.
    pub texture_seed: u64,
    /// Sensor noise seed.
    pub noise_seed: u64,
    /// Minimum POC peak for a registration to be used.
    pub min_peak: f64,
    /// Initial Z0 guess \[m\].
    pub z0_guess_m: f64,
    /// Initial Z0 std \[m\].
    pub z0_guess_std_m: f64,
    /// Whether the Kalman filter is given the true Θ0.
    pub theta0_known: bool,
    /// Forgetting factor start.
    pub forgetting_lambda0: f64,
    /// Forgetting factor rate.
    pub forgetting_rho: f64,
    /// Kalman process noise [1/m per frame].
    pub kalman_process_std_inv_m: f64,
    /// Kalman scale-channel noise \[1\].
    pub kalman_scale_std: f64,
    /// Kalman translation-channel noise \[px\].
    pub kalman_translation_std_px: f64,
    /// Relative settle band \[1\].
    pub settle_band: f64,
}

impl Config {
    /// Parses and validates a TOML config.
    pub fn parse(text: &str) -> anyhow::Result<Self> {
        let cfg: Self = toml::from_str(text).context("parsing paper-5.3 config")?;
        ensure!(cfg.frame_period_s > 0.0, "frame-period-s must be > 0");
        ensure!(
            cfg.duration_s >= cfg.frame_period_s,
            "duration-s must be >= frame-period-s"
        );
        ensure!(
            cfg.duration_s / cfg.frame_period_s <= 1e5,
            "too many frames"
        );
        ensure!(cfg.circle_period_s > 0.0, "circle-period-s must be > 0");
        ensure!(cfg.key_pose[2] > 0.0, "key-pose depth must be > 0");
        ensure!(cfg.settle_band > 0.0, "settle-band must be > 0");
        Ok(cfg)
    }

    fn key(&self) -> Pose {
        Pose(Vector4::from(self.key_pose))
    }

    /// The robot pose at time t.
    fn pose(&self, t: f64) -> Pose {
        let w = TAU / self.circle_period_s;
        let r = self.circle_radius_m;
        let d = Vector4::new(
            r * (w * t).sin(),
            r * (1.0 - (w * t).cos()),
            self.z_rate_m_per_s * t,
            self.yaw_amplitude_rad * (w * t).sin(),
        );
        Pose(self.key().0 + d)
    }
}

/// Result of one estimator, as in `summary.json`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct EstimatorStats {
    /// Final estimate of Z0 \[m\].
    #[serde(rename = "final")]
    final_m: f64,
    /// Final relative error \[1\].
    final_rel_err: f64,
    /// Settle time \[s\], `null` if it never settles within the band.
    settle_s: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Estimators {
    rls_scale: EstimatorStats,
    rls_translation: EstimatorStats,
    kalman: EstimatorStats,
}

#[derive(Debug, Serialize)]
struct Summary {
    scenario: &'static str,
    z0_true: f64,
    estimators: Estimators,
}

/// First time after which `|est/true - 1| <= band` holds for good.
fn settle_time(t: &[f64], est: &[f64], truth: f64, band: f64) -> Option<f64> {
    let mut settled = None;
    for (ti, e) in t.iter().zip(est) {
        let ok = e.is_finite() && (e / truth - 1.0).abs() <= band;
        match (ok, settled) {
            (true, None) => settled = Some(*ti),
            (false, _) => settled = None,
            _ => {}
        }
    }
    settled
}

/// Standard deviation of the estimate about the truth over the second half of the run, relative:
/// how much an estimator keeps moving once it had time to converge.
fn late_spread(est: &[f64], truth: f64) -> f64 {
    let late = &est[est.len() / 2..];
    let n = late.len().max(1) as f64;
    (late.iter().map(|e| (e / truth - 1.0).powi(2)).sum::<f64>() / n).sqrt()
}

/// Runs the scenario and writes its outputs into `out`.
pub fn run(cfg: &Config, out: &Path) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let n = cfg.image_size_px;
    let f = cfg.focal_length_px;
    let key = cfg.key();
    let z0_true = key.z();
    let camera = Camera {
        width: n,
        height: n,
        focal_px: f,
        supersample: cfg.supersample,
        noise_sigma: cfg.noise_sigma,
    };
    let mut renderer = Renderer::new(
        camera,
        Texture::procedural(cfg.texture_seed),
        cfg.noise_seed,
    );
    let mut registrar = Registrar::new(vservo_vision::Config::new(n, n))?;
    let mut frame = vec![0u8; n * n];
    let to_proto = |p: &Pose| vservo_proto::Pose {
        x: p.x(),
        y: p.y(),
        z: p.z(),
        theta: p.theta(),
    };
    renderer.render(&to_proto(&key), &mut frame);
    registrar.set_key(&ImageView::new(n, n, &frame)?)?;

    let schedule = ForgettingSchedule::new(cfg.forgetting_lambda0, cfg.forgetting_rho)?;
    let mut scale = ScaleDepthRls::new(cfg.z0_guess_m, cfg.z0_guess_std_m, schedule)?;
    let mut trans = TranslationDepthRls::new(f, cfg.z0_guess_m, cfg.z0_guess_std_m, 0.0, schedule)?;
    let mut kalman = DepthKalman::new(KalmanParams {
        f_px: f,
        z0_init_m: cfg.z0_guess_m,
        z0_init_std_m: cfg.z0_guess_std_m,
        process_std_inv_m: cfg.kalman_process_std_inv_m,
        scale_std: cfg.kalman_scale_std,
        translation_std_px: cfg.kalman_translation_std_px,
    })?;

    let frames = (cfg.duration_s / cfg.frame_period_s).round() as usize;
    let mut t_s = Vec::with_capacity(frames);
    let mut z_scale = Vec::with_capacity(frames);
    let mut z_trans = Vec::with_capacity(frames);
    let mut z_kalman = Vec::with_capacity(frames);
    let mut kalman_std = Vec::with_capacity(frames);
    let mut theta0_est = Vec::with_capacity(frames);
    let mut peaks = Vec::with_capacity(frames);
    // Registration error against the geometric truth, to report the real measurement noise.
    let mut err_xy = Vec::with_capacity(2 * frames);
    let mut err_scale = Vec::with_capacity(frames);
    let mut err_theta = Vec::with_capacity(frames);
    let mut skipped = 0usize;
    let mut theta_meas = 0.0;
    for k in 1..=frames {
        let t = k as f64 * cfg.frame_period_s;
        let pose = cfg.pose(t);
        renderer.render(&to_proto(&pose), &mut frame);
        let reg = registrar
            .register(&ImageView::new(n, n, &frame)?)
            .with_context(|| format!("registering frame {k}"))?;
        let m = reg.feature;
        theta_meas = unwrap_near(m.theta(), theta_meas);
        let truth = geometry::feature(&key, &pose, f);
        peaks.push(reg.peak);
        if reg.peak >= cfg.min_peak {
            err_xy.extend([m.xi_x() - truth.xi_x(), m.xi_y() - truth.xi_y()]);
            err_scale.push(m.inv_kappa() - truth.inv_kappa());
            err_theta.push(wrap_angle(theta_meas - truth.theta()));

            let d = pose.0 - key.0;
            let d_xy = Vector2::new(d[0], d[1]);
            let d_xi = Vector2::new(m.xi_x(), m.xi_y());
            let d_inv_kappa = m.inv_kappa() - 1.0;
            // Eq. (14) and Eq. (15): regressions on the displacement from the key frame.
            scale.update(d[2], d_inv_kappa)?;
            trans.update(&d_xy, &d_xi)?;
            let theta0 = if cfg.theta0_known {
                key.theta()
            } else {
                trans.theta0_rad()
            };
            kalman.predict();
            kalman.update_scale(d[2], d_inv_kappa)?;
            kalman.update_translation(&d_xy, &d_xi, theta0)?;
        } else {
            skipped += 1;
            kalman.predict();
        }
        t_s.push(t);
        z_scale.push(scale.z0_m());
        z_trans.push(trans.z0_m());
        z_kalman.push(kalman.z0_m().unwrap_or(f64::NAN));
        kalman_std.push(kalman.z0_std_m().unwrap_or(f64::NAN));
        theta0_est.push(trans.theta0_rad());
    }

    let stats = |est: &[f64]| {
        let last = est.last().copied().unwrap_or(f64::NAN);
        EstimatorStats {
            final_m: last,
            final_rel_err: (last / z0_true - 1.0).abs(),
            settle_s: settle_time(&t_s, est, z0_true, cfg.settle_band),
        }
    };
    let summary = Summary {
        scenario: "paper-5.3",
        z0_true,
        estimators: Estimators {
            rls_scale: stats(&z_scale),
            rls_translation: stats(&z_trans),
            kalman: stats(&z_kalman),
        },
    };

    let rms = |v: &[f64]| (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt();
    println!(
        "vservo sim paper-5.3 — Fig. 9: {frames} frames every {} s, {n}x{n} px, f = {f} px, Z0 = {z0_true} m, Θ0 = {} rad",
        cfg.frame_period_s,
        key.theta()
    );
    println!(
        "registration error vs geometry: ξxy rms {:.3} px, 1/κ rms {:.2e}, θ rms {:.2e} rad; min peak {:.3}; {skipped} frames skipped (peak < {})",
        rms(&err_xy),
        rms(&err_scale),
        rms(&err_theta),
        peaks.iter().copied().fold(f64::INFINITY, f64::min),
        cfg.min_peak
    );
    println!(
        "{:<16} {:>10} {:>13} {:>10} {:>18}",
        "estimator", "final [m]", "final rel err", "settle [s]", "late spread [rel]"
    );
    let e = &summary.estimators;
    for (name, s, est) in [
        ("rls_scale", &e.rls_scale, &z_scale),
        ("rls_translation", &e.rls_translation, &z_trans),
        ("kalman", &e.kalman, &z_kalman),
    ] {
        let settle = s
            .settle_s
            .map_or_else(|| "never".to_owned(), |v| format!("{v:.3}"));
        println!(
            "{:<16} {:>10.4} {:>13.2e} {:>10} {:>18.2e}",
            name,
            s.final_m,
            s.final_rel_err,
            settle,
            late_spread(est, z0_true)
        );
    }
    println!(
        "Θ0 from image vs robot motion (translation RLS): {:.4} rad (true {:.4}); Kalman σ(Z0) at end: {:.2e} m",
        theta0_est.last().copied().unwrap_or(f64::NAN),
        key.theta(),
        kalman_std.last().copied().unwrap_or(f64::NAN)
    );
    println!(
        "settle: first time after which the estimate stays within ±{} of Z0",
        cfg.settle_band
    );

    output::write_csv(
        &out.join("paper-5.3.csv"),
        &[
            "t_s",
            "z0_true",
            "rls_scale",
            "rls_translation",
            "kalman",
            "kalman_std",
            "theta0_est",
            "peak",
        ],
        &[
            &t_s,
            &vec![z0_true; t_s.len()],
            &z_scale,
            &z_trans,
            &z_kalman,
            &kalman_std,
            &theta0_est,
            &peaks,
        ],
    )?;
    // Early estimates from almost no excitation can be wild; the figure clips them to 0..3·Z0
    // (the CSV has the raw values).
    let clip = |v: &[f64]| {
        v.iter()
            .map(|z| z.clamp(0.0, 3.0 * z0_true))
            .collect::<Vec<f64>>()
    };
    let (cs, ct, ck) = (clip(&z_scale), clip(&z_trans), clip(&z_kalman));
    let truth = vec![z0_true; t_s.len()];
    let theta_true = vec![key.theta(); t_s.len()];
    plot::write(
        &out.join("fig9_depth"),
        "Fig. 9: distance estimation (scale RLS blue, translation RLS red, Kalman green)",
        &t_s,
        &[
            plot::Panel {
                title: "Z0 estimate".to_owned(),
                y_label: "Z0 [m]",
                series: vec![
                    plot::Series {
                        label: "true Z0",
                        values: &truth,
                        color: plot::REFERENCE,
                        dashed: true,
                    },
                    plot::Series {
                        label: "RLS scale (Eq. (14))",
                        values: &cs,
                        color: plot::SECOND,
                        dashed: false,
                    },
                    plot::Series {
                        label: "RLS translation (Eq. (15))",
                        values: &ct,
                        color: plot::FIRST,
                        dashed: false,
                    },
                    plot::Series {
                        label: "Kalman (both)",
                        values: &ck,
                        color: plot::THIRD,
                        dashed: false,
                    },
                ],
            },
            plot::Panel {
                title: "Θ0 estimate (translation RLS)".to_owned(),
                y_label: "Θ0 [rad]",
                series: vec![
                    plot::Series {
                        label: "true Θ0",
                        values: &theta_true,
                        color: plot::REFERENCE,
                        dashed: true,
                    },
                    plot::Series {
                        label: "estimate",
                        values: &theta0_est,
                        color: plot::FIRST,
                        dashed: false,
                    },
                ],
            },
        ],
    )?;
    output::write_json(&out.join("summary.json"), &summary)?;
    println!(
        "wrote {}/{{summary.json, paper-5.3.csv, fig9_depth.{{svg,png}}}} in {:.1} s",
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
        assert!((cfg.forgetting_lambda0 - 0.95).abs() < 1e-15);
        let bad = format!("{DEFAULT_CONFIG}\nkalman-gain = 1\n");
        let err = format!("{:#}", Config::parse(&bad).unwrap_err());
        assert!(err.contains("kalman-gain"), "{err}");
    }

    #[test]
    fn settle_time_is_the_last_entry_into_the_band() {
        let t = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(
            settle_time(&t, &[2.0, 1.0, 1.5, 1.01, 0.99], 1.0, 0.02),
            Some(4.0)
        );
        assert_eq!(settle_time(&t, &[2.0, 1.0, 1.0, 1.0, 1.5], 1.0, 0.02), None);
    }
}

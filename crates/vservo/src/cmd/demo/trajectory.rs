//! The built-in taught motions: smooth 4-DOF paths from the key pose.

use std::f64::consts::TAU;

use vservo_control::Pose;

/// A taught motion, a pose as a function of time that starts at the key pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Trajectory {
    /// A circle of radius 25 mm through the key pose, period 5 s, rising 5 mm/s in Z and
    /// turning 0.1 rad/s (the bank's spiral, after the paper's Table 1).
    Spiral,
    /// A lemniscate 40 mm wide, period 6 s, with Z rising and falling by 20 mm and Θ swinging
    /// ±0.3 rad.
    FigureEight,
    /// A constant-velocity move (the paper's §6 experiment): 15 mm/s in X, 8 mm/s in Y,
    /// 3 mm/s in Z, 0.05 rad/s in Θ.
    Line,
}

impl Trajectory {
    /// The name, as on the command line and in demo.toml.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Spiral => "spiral",
            Self::FigureEight => "figure-eight",
            Self::Line => "line",
        }
    }

    /// The pose at time `t` \[s\] of a motion that starts at `key`.
    #[must_use]
    pub fn pose(self, key: &Pose, t: f64) -> Pose {
        let (dx, dy, dz, dth) = match self {
            Self::Spiral => {
                let (r, w) = (0.025, TAU / 5.0);
                let a = w * t;
                (r * (a.cos() - 1.0), r * a.sin(), 0.005 * t, 0.1 * t)
            }
            Self::FigureEight => {
                let (amp, w) = (0.02, TAU / 6.0);
                let a = w * t;
                (
                    amp * a.sin(),
                    0.5 * amp * (2.0 * a).sin(),
                    0.01 * (1.0 - a.cos()),
                    0.3 * a.sin(),
                )
            }
            Self::Line => (0.015 * t, 0.008 * t, 0.003 * t, 0.05 * t),
        };
        Pose::new(key.x() + dx, key.y() + dy, key.z() + dz, key.theta() + dth)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_motion_starts_at_the_key_pose_and_moves_smoothly() {
        let key = Pose::new(0.01, -0.02, 0.3, 0.2);
        for traj in [
            Trajectory::Spiral,
            Trajectory::FigureEight,
            Trajectory::Line,
        ] {
            let p0 = traj.pose(&key, 0.0);
            assert!((p0.0 - key.0).norm() < 1e-12, "{}", traj.name());
            // Steps of 10 ms move less than 1 mm and 0.01 rad (no jumps), and the motion
            // goes somewhere.
            let mut far = 0.0f64;
            for k in 1..=1000 {
                let (a, b) = (
                    traj.pose(&key, (k - 1) as f64 * 0.01),
                    traj.pose(&key, k as f64 * 0.01),
                );
                let d = b.0 - a.0;
                assert!(
                    d.xyz().norm() < 1e-3 && d[3].abs() < 0.01,
                    "{}",
                    traj.name()
                );
                far = far.max((b.xy() - key.xy()).norm());
            }
            assert!(far > 0.015, "{} moves only {far} m", traj.name());
        }
    }
}

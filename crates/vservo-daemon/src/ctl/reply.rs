//! The control socket's answers as types: one [`Reply`] struct, written by the daemon
//! ([`super::respond`]) and read by `vservo ctl` and the web view, so both ends agree by
//! construction. Every reply carries [`CTL_VERSION`].
//!
//! Numbers that are not finite (the peak of a frame that could not be registered) are `null`
//! in the JSON and NaN in the types.

use serde::{Deserialize, Serialize};

use crate::control::LostReason;
use crate::stats::Percentiles;
use crate::status::Snapshot;

/// The version of the replies' JSON (their `version` field). 1 was the untyped replies
/// before it had a version field (a refusal's text was then `error`, now `refusal`).
pub const CTL_VERSION: u32 = 2;

/// One answer of the control socket.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reply {
    /// [`CTL_VERSION`].
    pub version: u32,
    /// Whether the request was done (`status`: always; `start`: the state is `Running`;
    /// `stop`: the state is `Stopped`).
    pub ok: bool,
    /// The state after the request (`Idle`, `Running`, `Lost`, `LinkDown`, `Stopped`).
    pub state: String,
    /// Why a request was refused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refusal: Option<String>,
    /// The status (a `status` request only), its fields beside the others.
    #[serde(flatten, default, skip_serializing_if = "Option::is_none")]
    pub status: Option<Status>,
}

/// A `status` reply's fields: everything from one control tick ([`Snapshot`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// The control tick the status is of.
    pub tick: u64,
    /// The robot link.
    pub link: Link,
    /// Whether a measurement has been used yet (the fields of one are zeros before).
    pub measured: bool,
    /// The tracking error e = ξ_c − ξ_ref of the newest measurement (θ wrapped).
    pub error: Xi,
    /// The newest measured ξ_c.
    pub xi_c: Xi,
    /// Its POC peak (0..1).
    #[serde(with = "nan_as_null")]
    pub peak: f64,
    /// Its registration confidence (0..1).
    #[serde(with = "nan_as_null")]
    pub confidence: f64,
    /// The reference frame it was registered against (0 = the key frame).
    pub relay: usize,
    /// `Z0` in use, m.
    #[serde(with = "nan_as_null")]
    pub z0_m: f64,
    /// `Θ0` in use, rad.
    #[serde(with = "nan_as_null")]
    pub theta0_rad: f64,
    /// Reference time, s.
    #[serde(with = "nan_as_null")]
    pub t_ref_s: f64,
    /// The camera's estimated tilt off the plane normal, degrees (null before an estimate).
    #[serde(with = "nan_as_null")]
    pub tilt_deg: f64,
    /// `vision.max-tilt-deg`.
    pub max_tilt_deg: f64,
    /// Whether the tilt is above `vision.max-tilt-deg` (the 4-DOF model assumes none).
    pub tilt_warning: bool,
    /// Camera frames handed to the vision thread.
    pub frames_received: u64,
    /// Frames registered.
    pub frames_processed: u64,
    /// Frames replaced before the vision thread got to them (vision slower than the camera).
    pub frames_skipped: u64,
    /// Frames that could not be registered.
    pub vision_errors: u64,
    /// Frames whose reference frame was not prepared in advance.
    pub late_key_sets: u64,
    /// Frames measured from a warm start (`vision.warm-start`).
    pub warm_starts: u64,
    /// The run's latency figures so far (as the exit summary reports them at the end).
    pub latency: Latency,
    /// Whether a start would be accepted now.
    pub can_start: bool,
    /// Why tracking was last lost (until the next start).
    pub lost: Option<Lost>,
}

/// The robot link in a [`Status`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Link {
    /// Whether it is up.
    pub up: bool,
    /// Handshakes so far.
    pub connects: u64,
    /// Last heartbeat round trip, µs.
    pub rtt_us: u64,
}

/// The four features ξ (or their errors).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Xi {
    /// ξx, px.
    #[serde(with = "nan_as_null")]
    pub xi_x: f64,
    /// ξy, px.
    #[serde(with = "nan_as_null")]
    pub xi_y: f64,
    /// 1/κ.
    #[serde(with = "nan_as_null")]
    pub inv_kappa: f64,
    /// θ, rad.
    #[serde(with = "nan_as_null")]
    pub theta: f64,
}

impl From<[f64; 4]> for Xi {
    fn from(v: [f64; 4]) -> Self {
        Self {
            xi_x: v[0],
            xi_y: v[1],
            inv_kappa: v[2],
            theta: v[3],
        }
    }
}

/// Latency percentiles in a [`Status`], µs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LatencyPercentiles {
    /// Samples.
    pub count: u64,
    /// Median.
    pub p50_us: u64,
    /// 99th percentile.
    pub p99_us: u64,
    /// Largest.
    pub max_us: u64,
}

impl From<&Percentiles> for LatencyPercentiles {
    fn from(p: &Percentiles) -> Self {
        Self {
            count: p.count,
            p50_us: p.p50_us,
            p99_us: p.p99_us,
            max_us: p.max_us,
        }
    }
}

/// Frame to first command, in a [`Status`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Latency {
    /// From the frame's capture.
    pub capture_to_command: LatencyPercentiles,
    /// From its arrival at the daemon.
    pub arrival_to_command: LatencyPercentiles,
}

/// Why tracking was lost, in a [`Status`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Lost {
    /// The reason's code name (`low-peak`, `stale`, ...; [`LostReason::code_name`]).
    pub reason: String,
    /// The reason in words.
    pub text: String,
}

impl Reply {
    /// A refusal in state `state`.
    #[must_use]
    pub fn refused(s: &Snapshot, why: String) -> Self {
        Self::done(s, false).with_refusal(why)
    }

    /// The answer to a `start` or `stop`: `ok` and the state of `s`.
    #[must_use]
    pub fn done(s: &Snapshot, ok: bool) -> Self {
        Self {
            version: CTL_VERSION,
            ok,
            state: s.state.as_str().into(),
            refusal: None,
            status: None,
        }
    }

    /// The answer to a `status`.
    #[must_use]
    pub fn status(s: &Snapshot) -> Self {
        let lost = s.lost.map(|r: LostReason| Lost {
            reason: LostReason::code_name(r.code()).into(),
            text: r.to_string(),
        });
        Self {
            status: Some(Status {
                tick: s.tick,
                link: Link {
                    up: s.link.up,
                    connects: s.link.connects,
                    rtt_us: s.link.rtt_us,
                },
                measured: s.measured,
                error: s.error.into(),
                xi_c: s.xi_c.into(),
                peak: s.peak,
                confidence: s.confidence,
                relay: s.relay,
                z0_m: s.z0_m,
                theta0_rad: s.theta0_rad,
                t_ref_s: s.t_ref_s,
                tilt_deg: s.tilt_deg,
                max_tilt_deg: s.max_tilt_deg,
                tilt_warning: s.tilt_deg > s.max_tilt_deg,
                frames_received: s.frames.received,
                frames_processed: s.frames.processed,
                frames_skipped: s.frames.skipped,
                vision_errors: s.frames.vision_errors,
                late_key_sets: s.frames.late_key_sets,
                warm_starts: s.frames.warm_starts,
                latency: Latency {
                    capture_to_command: (&s.latency.capture_to_command).into(),
                    arrival_to_command: (&s.latency.arrival_to_command).into(),
                },
                can_start: s.can_start,
                lost,
            }),
            ..Self::done(s, true)
        }
    }

    fn with_refusal(mut self, why: String) -> Self {
        self.refusal = Some(why);
        self
    }

    /// The reply as one line of JSON (no newline).
    #[must_use]
    pub fn to_line(&self) -> String {
        // A struct of plain fields always serialises.
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// `f64` as a JSON number, or `null` when not finite (JSON has no NaN).
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub(super) fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::State;

    #[test]
    fn a_status_reply_round_trips_with_nan_as_null_and_its_version() {
        let s = Snapshot {
            tick: 7,
            state: State::Lost,
            measured: true,
            error: [1.0, f64::NAN, 0.5, -0.25],
            peak: f64::NAN,
            lost: Some(LostReason::RobotFault),
            ..Snapshot::default()
        };
        let line = Reply::status(&s).to_line();
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["version"], CTL_VERSION);
        assert_eq!(
            (v["state"].as_str(), v["tick"].as_u64()),
            (Some("Lost"), Some(7))
        );
        assert!(v["peak"].is_null() && v["error"]["xi_y"].is_null());
        assert_eq!(v["lost"]["reason"], "robot-fault");
        assert!(v.get("refusal").is_none());
        let back: Reply = serde_json::from_str(&line).unwrap();
        let st = back.status.unwrap();
        assert!(st.peak.is_nan() && st.error.xi_y.is_nan());
        assert_eq!(st.error.theta.to_bits(), (-0.25f64).to_bits());
    }

    #[test]
    fn a_refusal_has_its_text_and_no_status() {
        let r = Reply::refused(
            &Snapshot::default(),
            "not started: the robot link is down".into(),
        );
        let back: Reply = serde_json::from_str(&r.to_line()).unwrap();
        assert_eq!(
            back.refusal.as_deref(),
            Some("not started: the robot link is down")
        );
        assert!(!back.ok && back.status.is_none());
    }
}

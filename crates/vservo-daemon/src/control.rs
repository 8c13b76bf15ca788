//! The control core: one [`ControlCore::tick`] per control period, pure computation.
//!
//! It owns the state machine ([`State`]), the law (Eq. 7 via `vservo-control`, Eq. 1 when the
//! feedforward term is off), the velocity and acceleration limits, and the online depth
//! estimation (§5). It has no clock and no threads: every input, including the time, is passed
//! in ([`TickInput`]), so the same code runs in the daemon's control thread, in the benchmarks
//! and in the simulated-time tests (see `tests/kinematic_model.rs`).
//!
//! # Modes (config `control.mode`)
//! - [`Mode::Paper`]: one command per new camera measurement, computed with ξ_ref and
//!   dξ_ref/dt at the measurement's capture time and held by the robot until the next one
//!   (the paper's §6 set-up).
//! - [`Mode::Preview`]: a command every tick; the feedback term uses the newest measurement
//!   against ξ_ref at *its* capture time, the feedforward term dξ_ref/dt is evaluated at
//!   `now + lead`, `lead = response lag + link latency`: the reference is known in advance, so
//!   the command can be issued as early as the robot needs it.
//!
//! # States
//! `Idle` → `Running` once the link is up, a usable measurement has arrived and the start gate
//! opened (`control.start`); the reference clock starts then (t_ref = 0). `Running` → `Lost`
//! when the newest usable measurement is older than `control.max-measurement-age-s` (zero
//! velocity; only a new start resumes). Any state → `LinkDown` while the link is down, then
//! `Idle`. `Stopped` (after a stop request or `at-end = "stop"`) is final: one Stop is sent.

use std::sync::Arc;

use vservo_control::nalgebra::{Vector2, Vector4};
use vservo_control::{
    AccelerationLimiter, ControlLaw, DepthKalman, Feature, FeedforwardLaw, ForgettingSchedule,
    Jacobian, KalmanParams, LawInput, ScaleDepthRls, TranslationDepthRls, VelocitySaturation,
    feature_error,
};
use vservo_proto::RobotState;
use vservo_reference::{Coverage, Reference};

use crate::config::{AtEnd, Config, DepthMethod, Mode, Start};
use crate::error::DaemonError;
use crate::telemetry::Row;

/// The daemon's state (the state machine of the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum State {
    /// Not moving: waiting for the link, a first measurement or the start gate.
    #[default]
    Idle = 0,
    /// Following the reference.
    Running = 1,
    /// Tracking lost (stale measurement): zero velocity until a new start.
    Lost = 2,
    /// The robot link is down: nothing can be commanded.
    LinkDown = 3,
    /// Stopped for good (stop request or end of the reference).
    Stopped = 4,
}

impl State {
    /// The state's name, as in the telemetry.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Idle => "Idle",
            Self::Running => "Running",
            Self::Lost => "Lost",
            Self::LinkDown => "LinkDown",
            Self::Stopped => "Stopped",
        }
    }

    /// The state with this `repr(u8)` code (for atomics); unknown codes give `Idle`.
    #[must_use]
    pub fn from_code(code: u8) -> Self {
        match code {
            1 => Self::Running,
            2 => Self::Lost,
            3 => Self::LinkDown,
            4 => Self::Stopped,
            _ => Self::Idle,
        }
    }
}

/// A measured feature from the vision thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// ξ_c in the key frame's axes (composed through the reference frame it was registered
    /// against).
    pub feature: Feature,
    /// When the frame was exposed, µs (the camera's clock, the link's time base).
    pub capture_us: u64,
    /// When the frame reached the daemon, µs.
    pub arrival_us: u64,
    /// When the vision step published the measurement, µs.
    pub published_us: u64,
    /// POC peak of the registration used (0..1).
    pub peak: f64,
    /// Reference frame the camera frame was registered against (0 = the key frame).
    pub relay: usize,
    /// The camera frame's sequence number.
    pub frame_seq: u64,
}

/// Everything one tick looks at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickInput {
    /// Now, µs on the daemon's clock.
    pub now_us: u64,
    /// Whether the robot link is connected (handshake done).
    pub link_up: bool,
    /// A start was requested since the last tick (the start gate; `control.start = "command"`).
    pub start: bool,
    /// A stop was requested since the last tick.
    pub stop: bool,
    /// A new measurement, if the vision thread published one since the last tick.
    pub measurement: Option<Measurement>,
    /// A new robot state, if the link received one since the last tick.
    pub robot_state: Option<RobotState>,
}

/// What the tick asks the link to send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Nothing this tick.
    None,
    /// A velocity command (m/s, m/s, m/s, rad/s), in the robot's axes.
    Velocity(Vector4<f64>),
    /// Stop the robot.
    Stop,
}

/// The result of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// The state after the tick.
    pub state: State,
    /// What to send.
    pub command: Command,
    /// The telemetry row of the tick.
    pub row: Row,
}

/// The depth (and key-yaw) estimator chosen by `depth.method`.
#[derive(Debug, Clone)]
enum Depth {
    Given,
    Scale(ScaleDepthRls),
    Translation(TranslationDepthRls),
    Kalman(DepthKalman, TranslationDepthRls),
}

/// Recent robot poses, to look up the pose at a measurement's capture time. Fixed size.
#[derive(Debug, Clone)]
struct PoseHistory {
    t_us: [u64; Self::N],
    pose: [Vector4<f64>; Self::N],
    len: usize,
    head: usize,
}

impl PoseHistory {
    const N: usize = 256;

    fn new() -> Self {
        Self {
            t_us: [0; Self::N],
            pose: [Vector4::zeros(); Self::N],
            len: 0,
            head: 0,
        }
    }

    fn push(&mut self, t_us: u64, pose: Vector4<f64>) {
        if self.len > 0 && t_us <= self.t_us[(self.head + Self::N - 1) % Self::N] {
            return;
        }
        self.t_us[self.head] = t_us;
        self.pose[self.head] = pose;
        self.head = (self.head + 1) % Self::N;
        self.len = (self.len + 1).min(Self::N);
    }

    /// The pose at `t_us`, linearly interpolated; `None` outside the stored span (beyond 20 ms).
    fn at(&self, t_us: u64) -> Option<Vector4<f64>> {
        let idx = |k: usize| (self.head + Self::N - self.len + k) % Self::N;
        let (first, last) = (idx(0), idx(self.len.checked_sub(1)?));
        if t_us + 20_000 < self.t_us[first] || t_us > self.t_us[last] + 20_000 {
            return None;
        }
        let mut prev = first;
        for k in 1..self.len {
            let i = idx(k);
            if self.t_us[i] >= t_us {
                let (ta, tb) = (self.t_us[prev] as f64, self.t_us[i] as f64);
                let w = ((t_us as f64 - ta) / (tb - ta)).clamp(0.0, 1.0);
                return Some(self.pose[prev] + (self.pose[i] - self.pose[prev]) * w);
            }
            prev = i;
        }
        Some(self.pose[last])
    }
}

/// The control core.
#[derive(Debug, Clone)]
pub struct ControlCore {
    reference: Arc<Reference>,
    mode: Mode,
    feedforward: bool,
    f_px: f64,
    lead_s: f64,
    min_peak: f64,
    max_age_us: u64,
    start_gate: Start,
    at_end: AtEnd,
    end_hold_s: f64,
    min_displacement_px: f64,
    estimate_theta0: bool,
    law: FeedforwardLaw,
    saturation: VelocitySaturation,
    limiter: AccelerationLimiter,
    depth: Depth,
    z0_m: f64,
    theta0_rad: f64,
    state: State,
    t0_us: u64,
    latest: Option<Measurement>,
    /// Reference at the latest measurement's capture time.
    latest_ref: Feature,
    held: Vector4<f64>,
    last_command_us: u64,
    poses: PoseHistory,
    anchor: Option<(Vector4<f64>, Feature)>,
    stop_sent: bool,
    ticks: u64,
}

impl ControlCore {
    /// A core for `cfg` following `reference`. Allocates here, never in [`Self::tick`].
    ///
    /// # Errors
    /// [`DaemonError::Control`] for a parameter the control crate refuses.
    pub fn new(cfg: &Config, reference: Arc<Reference>) -> Result<Self, DaemonError> {
        let k = &cfg.control;
        let d = &cfg.depth;
        let f_px = cfg.camera.focal_length_px;
        let jacobian = Jacobian::new(f_px, d.z0_m, d.theta0_rad)?;
        let schedule = ForgettingSchedule::new(d.forgetting_lambda0, d.forgetting_rho)?;
        let translation =
            || TranslationDepthRls::new(f_px, d.z0_m, d.z0_std_m, d.theta0_rad, schedule);
        let depth = match d.method {
            DepthMethod::Given => Depth::Given,
            DepthMethod::ScaleRls => {
                Depth::Scale(ScaleDepthRls::new(d.z0_m, d.z0_std_m, schedule)?)
            }
            DepthMethod::TranslationRls => Depth::Translation(translation()?),
            DepthMethod::Kalman => Depth::Kalman(
                DepthKalman::new(KalmanParams {
                    f_px,
                    z0_init_m: d.z0_m,
                    z0_init_std_m: d.z0_std_m,
                    process_std_inv_m: d.kalman_process_std_inv_m,
                    scale_std: d.kalman_scale_std,
                    translation_std_px: d.kalman_translation_std_px,
                })?,
                translation()?,
            ),
        };
        Ok(Self {
            reference,
            mode: k.mode,
            feedforward: k.feedforward,
            f_px,
            lead_s: cfg.preview_lead_s(),
            min_peak: cfg.vision.min_peak,
            max_age_us: (k.max_measurement_age_s * 1e6) as u64,
            start_gate: k.start,
            at_end: k.at_end,
            end_hold_s: k.end_hold_s,
            min_displacement_px: d.min_displacement_px,
            estimate_theta0: d.estimate_theta0,
            law: FeedforwardLaw::new(jacobian, k.lambda)?,
            saturation: VelocitySaturation::new(Vector4::from(k.max_velocity))?,
            limiter: AccelerationLimiter::new(Vector4::from(k.max_acceleration))?,
            depth,
            z0_m: d.z0_m,
            theta0_rad: d.theta0_rad,
            state: State::Idle,
            t0_us: 0,
            latest: None,
            latest_ref: Feature::KEY,
            held: Vector4::zeros(),
            last_command_us: 0,
            poses: PoseHistory::new(),
            anchor: None,
            stop_sent: false,
            ticks: 0,
        })
    }

    /// The current state.
    #[must_use]
    pub fn state(&self) -> State {
        self.state
    }

    /// The `Z0` in use, m.
    #[must_use]
    pub fn z0_m(&self) -> f64 {
        self.z0_m
    }

    /// The `Θ0` in use, rad.
    #[must_use]
    pub fn theta0_rad(&self) -> f64 {
        self.theta0_rad
    }

    /// Ticks run so far.
    #[must_use]
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Whether the run is over (`Stopped` and the stop was handed out).
    #[must_use]
    pub fn finished(&self) -> bool {
        self.state == State::Stopped && self.stop_sent
    }

    /// The reference time (s since the start of motion) at `t_us`.
    fn t_ref(&self, t_us: u64) -> f64 {
        (t_us as f64 - self.t0_us as f64) * 1e-6
    }

    /// ξ_ref and dξ_ref/dt at reference time `t`; the rate is zero outside the reference.
    fn reference_at(&self, t: f64) -> (Feature, Feature) {
        let e = self.reference.evaluate(t);
        let rate = match e.coverage {
            Coverage::Inside if self.feedforward => e.dxi,
            _ => Feature::new(0.0, 0.0, 0.0, 0.0),
        };
        (e.xi, rate)
    }

    /// One control tick. Allocates nothing.
    pub fn tick(&mut self, input: &TickInput) -> TickOutput {
        self.ticks += 1;
        let now = input.now_us;
        if let Some(s) = input.robot_state {
            let p = s.pose;
            self.poses
                .push(s.time_us, Vector4::new(p.x, p.y, p.z, p.theta));
        }
        let mut fresh = false;
        if let Some(m) = input.measurement
            && m.peak >= self.min_peak
            && m.feature.0.iter().all(|x| x.is_finite())
        {
            self.latest = Some(m);
            fresh = true;
            self.update_depth(&m);
        }
        self.step_state(input);
        if let Some(m) = self.latest {
            self.latest_ref = self.reference_at(self.t_ref(m.capture_us)).0;
        }

        let mut command = Command::None;
        match self.state {
            State::Running => {
                let v = self.running_velocity(now, fresh);
                if let Some(v) = v {
                    command = Command::Velocity(v);
                    self.last_command_us = now;
                }
            }
            State::Stopped => {
                self.limiter.reset(Vector4::zeros());
                self.held = Vector4::zeros();
                if !self.stop_sent && input.link_up {
                    command = Command::Stop;
                    self.stop_sent = true;
                }
            }
            State::Lost | State::Idle | State::LinkDown => {
                // Zero velocity; Lost and Idle say so explicitly while the link is up.
                self.limiter.reset(Vector4::zeros());
                self.held = Vector4::zeros();
                if input.link_up && self.state == State::Lost {
                    command = Command::Velocity(Vector4::zeros());
                }
            }
        }
        let row = self.row(now, command);
        TickOutput {
            state: self.state,
            command,
            row,
        }
    }

    fn step_state(&mut self, input: &TickInput) {
        let now = input.now_us;
        if input.stop && self.state != State::Stopped {
            self.state = State::Stopped;
            return;
        }
        match self.state {
            State::Stopped => {}
            _ if !input.link_up => self.state = State::LinkDown,
            State::LinkDown => self.state = State::Idle,
            State::Idle | State::Lost => {
                let gate = match self.start_gate {
                    // Leaving Lost always takes an explicit start.
                    Start::Immediate => self.state == State::Idle || input.start,
                    Start::Command => input.start,
                };
                let usable = self
                    .latest
                    .is_some_and(|m| now.saturating_sub(m.capture_us) <= self.max_age_us);
                if gate && usable {
                    self.state = State::Running;
                    self.t0_us = now;
                    self.limiter.reset(Vector4::zeros());
                    self.last_command_us = 0;
                }
            }
            State::Running => {
                let stale = self
                    .latest
                    .is_none_or(|m| now.saturating_sub(m.capture_us) > self.max_age_us);
                if stale {
                    self.state = State::Lost;
                } else if self.at_end == AtEnd::Stop
                    && self.t_ref(now) > self.reference.end() + self.end_hold_s
                {
                    self.state = State::Stopped;
                }
            }
        }
    }

    /// The command of a `Running` tick, or `None` when this tick sends nothing (`paper` mode
    /// between measurements).
    fn running_velocity(&mut self, now: u64, fresh: bool) -> Option<Vector4<f64>> {
        let m = self.latest?;
        let t_capture = self.t_ref(m.capture_us);
        let (xi_ref, rate_at_capture) = self.reference_at(t_capture);
        let rate = match self.mode {
            Mode::Paper => {
                if !fresh && self.last_command_us != 0 {
                    return None;
                }
                rate_at_capture
            }
            Mode::Preview => self.reference_at(self.t_ref(now) + self.lead_s).1,
        };
        // Eq. (7) (Eq. 1 when the rate is zero), DESIGN.md §4 sign.
        let raw = self
            .law
            .velocity(&LawInput {
                current: m.feature,
                reference: xi_ref,
                reference_rate: rate,
                robot_yaw_rad: 0.0,
            })
            .unwrap_or_else(|_| Vector4::zeros());
        let dt = if self.last_command_us == 0 {
            // First command: allow one nominal step of acceleration.
            1e-3
        } else {
            (now.saturating_sub(self.last_command_us)) as f64 * 1e-6
        };
        let v = self.limiter.apply(&self.saturation.apply(&raw), dt);
        self.held = v;
        Some(v)
    }

    /// Online `Z0` (and `Θ0`) from the robot's displacement against the measured feature
    /// displacement since the first measurement (§5, Eqs. 14 and 15; Kalman fusion).
    fn update_depth(&mut self, m: &Measurement) {
        if matches!(self.depth, Depth::Given) {
            return;
        }
        let Some(pose) = self.poses.at(m.capture_us) else {
            return;
        };
        let Some((p0, xi0)) = self.anchor else {
            self.anchor = Some((pose, m.feature));
            return;
        };
        let dxy = Vector2::new(pose[0] - p0[0], pose[1] - p0[1]);
        let dz = pose[2] - p0[2];
        let dxi = m.feature.xi_xy() - xi0.xi_xy();
        let dik = m.feature.inv_kappa() - xi0.inv_kappa();
        let moved = dxi.norm() >= self.min_displacement_px;
        let (mut z0, mut th0) = (self.z0_m, self.theta0_rad);
        match &mut self.depth {
            Depth::Given => {}
            Depth::Scale(rls) => {
                // Eq. (14) needs a depth change; 1/κ is read with about 1e-4 noise.
                if dik.abs() > 1e-3 && rls.update(dz, dik).is_ok() {
                    z0 = rls.z0_m();
                }
            }
            Depth::Translation(rls) => {
                if moved && rls.update(&dxy, &dxi).is_ok() {
                    z0 = rls.z0_m();
                    if self.estimate_theta0 {
                        th0 = rls.theta0_rad();
                    }
                }
            }
            Depth::Kalman(kf, rls) => {
                kf.predict();
                if moved && rls.update(&dxy, &dxi).is_ok() && self.estimate_theta0 {
                    th0 = rls.theta0_rad();
                }
                if moved {
                    kf.update_translation(&dxy, &dxi, th0).ok();
                }
                if dik.abs() > 1e-3 {
                    kf.update_scale(dz, dik).ok();
                }
                if let Some(z) = kf.z0_m() {
                    z0 = z;
                }
            }
        }
        // Keep the estimate physical; a wild early estimate must not flip the law's sign.
        if z0.is_finite()
            && z0 > 0.01
            && z0 < 100.0
            && th0.is_finite()
            && let Ok(j) = Jacobian::new(self.f_px, z0, th0)
        {
            self.z0_m = z0;
            self.theta0_rad = th0;
            self.law.set_jacobian(j);
        }
    }

    fn row(&self, now: u64, command: Command) -> Row {
        let (sent, v) = match command {
            Command::Velocity(v) => (true, v),
            Command::Stop => (true, Vector4::zeros()),
            Command::None => (false, self.held),
        };
        let running =
            matches!(self.state, State::Running | State::Lost | State::Stopped) && self.t0_us != 0;
        let mut row = Row {
            t_us: now,
            t_ref_s: if running { self.t_ref(now) } else { 0.0 },
            state: self.state,
            v: v.into(),
            z0_m: self.z0_m,
            theta0_rad: self.theta0_rad,
            sent,
            ..Row::default()
        };
        if let Some(m) = self.latest {
            let xi_ref = self.latest_ref;
            row.xi_ref = xi_ref.0.into();
            row.xi_c = m.feature.0.into();
            row.capture_us = m.capture_us;
            row.error = feature_error(&m.feature, &xi_ref).into();
            row.peak = m.peak;
            row.relay = m.relay;
            row.latency_us = now.saturating_sub(m.capture_us);
            row.processing_us = now.saturating_sub(m.arrival_us);
        }
        row
    }
}

#[cfg(test)]
mod tests {
    use vservo_reference::{Metadata, Sample};

    use super::*;

    const T0: u64 = 1_000_000_000;

    fn core(extra: &str) -> ControlCore {
        let samples = (0..=8)
            .map(|i| {
                let t = f64::from(i) * 0.125;
                Sample {
                    t,
                    xi: Feature::new(10.0 * t, 0.0, 1.0, 0.0),
                    dxi: Feature::new(10.0, 0.0, 0.0, 0.0),
                    peak: 1.0,
                    relay: 0,
                    interpolated: false,
                }
            })
            .collect();
        let reference = Reference::new(Metadata::new(256, 256, 0.125), samples).unwrap();
        let cfg = Config::parse(&format!("[reference]\nfile = \"r.csv\"\n{extra}"), "t").unwrap();
        ControlCore::new(&cfg, Arc::new(reference)).unwrap()
    }

    fn measurement(capture_us: u64, xi_x: f64) -> Measurement {
        Measurement {
            feature: Feature::new(xi_x, 0.0, 1.0, 0.0),
            capture_us,
            arrival_us: capture_us,
            published_us: capture_us,
            peak: 0.9,
            relay: 0,
            frame_seq: 0,
        }
    }

    fn input(now_us: u64, m: Option<Measurement>) -> TickInput {
        TickInput {
            now_us,
            link_up: true,
            start: false,
            stop: false,
            measurement: m,
            robot_state: None,
        }
    }

    #[test]
    fn idle_until_link_and_measurement_then_running() {
        let mut c = core("");
        assert_eq!(c.tick(&input(T0, None)).state, State::Idle);
        let mut down = input(T0 + 1000, Some(measurement(T0, 0.0)));
        down.link_up = false;
        assert_eq!(c.tick(&down).state, State::LinkDown);
        assert_eq!(c.tick(&input(T0 + 2000, None)).state, State::Idle);
        assert_eq!(c.tick(&input(T0 + 3000, None)).state, State::Running);
    }

    #[test]
    fn command_start_gate_waits_for_a_start() {
        let mut c = core("[control]\nstart = \"command\"\n");
        let out = c.tick(&input(T0, Some(measurement(T0, 0.0))));
        assert_eq!((out.state, out.command), (State::Idle, Command::None));
        let mut go = input(T0 + 1000, None);
        go.start = true;
        assert_eq!(c.tick(&go).state, State::Running);
    }

    #[test]
    fn a_stale_measurement_means_lost_and_zero_velocity_until_a_new_start() {
        let mut c = core("[control]\nmax-measurement-age-s = 0.2\n");
        c.tick(&input(T0, Some(measurement(T0, 0.0))));
        let out = c.tick(&input(T0 + 100_000, None));
        assert_eq!(out.state, State::Running);
        let out = c.tick(&input(T0 + 250_000, None));
        assert_eq!(out.state, State::Lost);
        assert_eq!(out.command, Command::Velocity(Vector4::zeros()));
        // A fresh measurement alone does not resume (immediate start only applies from Idle).
        let out = c.tick(&input(T0 + 260_000, Some(measurement(T0 + 255_000, 0.0))));
        assert_eq!(out.state, State::Lost);
        let mut go = input(T0 + 270_000, None);
        go.start = true;
        assert_eq!(c.tick(&go).state, State::Running);
    }

    #[test]
    fn paper_mode_sends_one_command_per_measurement() {
        let mut c = core("[control]\nmode = \"paper\"\n");
        let sent = |o: &TickOutput| matches!(o.command, Command::Velocity(_));
        assert!(sent(&c.tick(&input(T0, Some(measurement(T0, 0.0))))));
        for k in 1..125 {
            assert!(!sent(&c.tick(&input(T0 + k * 1000, None))));
        }
        assert!(sent(&c.tick(&input(
            T0 + 125_000,
            Some(measurement(T0 + 125_000, 1.0))
        ))));
    }

    #[test]
    fn feedback_pulls_back_towards_the_reference() {
        // Reference at rest (feedforward off): ξ_c 3 px ahead in x → V_x < 0 (Eq. 1 sign).
        let mut c = core("[control]\nfeedforward = false\n");
        c.tick(&input(T0, Some(measurement(T0, 3.0))));
        let Command::Velocity(v) = c.tick(&input(T0 + 1000, None)).command else {
            panic!("no command");
        };
        assert!(v[0] < 0.0, "{v:?}");
    }

    #[test]
    fn stop_sends_one_stop_and_finishes() {
        let mut c = core("");
        c.tick(&input(T0, Some(measurement(T0, 0.0))));
        let mut stop = input(T0 + 1000, None);
        stop.stop = true;
        let out = c.tick(&stop);
        assert_eq!((out.state, out.command), (State::Stopped, Command::Stop));
        assert!(c.finished());
        assert_eq!(c.tick(&input(T0 + 2000, None)).command, Command::None);
    }

    #[test]
    fn at_end_stop_stops_after_the_hold() {
        let mut c = core("[control]\nat-end = \"stop\"\nend-hold-s = 0.1\n");
        let mut now = T0;
        let mut stopped_at = None;
        while now < T0 + 2_000_000 {
            let m = (now - T0)
                .is_multiple_of(100_000)
                .then(|| measurement(now, 0.0));
            if c.tick(&input(now, m)).command == Command::Stop {
                stopped_at = Some(now);
                break;
            }
            now += 1000;
        }
        // The reference lasts 1 s; plus the 0.1 s hold.
        let t = (stopped_at.expect("never stopped") - T0) as f64 * 1e-6;
        assert!((t - 1.1).abs() < 0.01, "stopped at {t} s");
    }
}

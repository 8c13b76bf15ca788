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
//! # States (the safety rules)
//! - `Idle` → `Running` once the link is up, a fresh measurement with a good peak has arrived
//!   and the start gate opened: an explicit start ([`TickInput::start`]), or, with
//!   `control.start = "immediate"`, the first time only. The reference clock starts then
//!   (t_ref = 0).
//! - `Running` → `Lost` when the newest usable measurement is older than
//!   `control.max-measurement-age-s` ([`LostReason::Stale`]) or `control.lost-frames`
//!   consecutive measurements had a POC peak below `control.lost-peak`
//!   ([`LostReason::LowPeak`]): a zero velocity is sent on that very tick and on every tick
//!   after, until a new explicit start.
//! - Any state but `Stopped` → `LinkDown` while the link is down (nothing can be sent; the
//!   robot's command watchdog stops it), then `Idle`; motion resumes only on a new explicit
//!   start, also with `start = "immediate"`.
//! - A halt ([`ControlCore::halt`], `vservo ctl stop`) → `Stopped` with one Stop sent; a new
//!   start resumes. A stop request ([`TickInput::stop`]) or `at-end = "stop"` → `Stopped` for
//!   good ([`ControlCore::finished`]): one Stop is sent.
//!
//! The reference clock pauses whenever motion stops after the first start and a new start
//! resumes it where it paused, so the robot continues the taught motion from where it is
//! instead of being pulled back to the start.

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
    /// Tracking lost (stale measurement or low peak, [`LostReason`]): zero velocity until a
    /// new start.
    Lost = 2,
    /// The robot link is down: nothing can be commanded.
    LinkDown = 3,
    /// Stopped: for good after a stop request or the end of the reference, or halted until a
    /// new start ([`ControlCore::halt`]).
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

/// Why tracking was declared lost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LostReason {
    /// `frames` consecutive measurements had a POC peak below `threshold`; `peak` is the last.
    LowPeak {
        /// The last measurement's peak.
        peak: f64,
        /// `control.lost-peak`.
        threshold: f64,
        /// Consecutive low-peak measurements (`control.lost-frames`).
        frames: u32,
    },
    /// The newest usable measurement was `age_s` old, more than `max_age_s`.
    Stale {
        /// Its age, s.
        age_s: f64,
        /// `control.max-measurement-age-s`.
        max_age_s: f64,
    },
}

impl LostReason {
    /// A stable code for atomics and status displays: 1 low peak, 2 stale.
    #[must_use]
    pub fn code(&self) -> u8 {
        match self {
            Self::LowPeak { .. } => 1,
            Self::Stale { .. } => 2,
        }
    }

    /// The name of the code ([`LostReason::code`]): `low-peak`, `stale`, or `none`.
    #[must_use]
    pub fn code_name(code: u8) -> &'static str {
        match code {
            1 => "low-peak",
            2 => "stale",
            _ => "none",
        }
    }
}

impl std::fmt::Display for LostReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::LowPeak {
                peak,
                threshold,
                frames,
            } if peak.is_nan() => write!(
                f,
                "POC peak below {threshold:.3} for {frames} consecutive frames (the last one \
                 could not be registered)"
            ),
            Self::LowPeak {
                peak,
                threshold,
                frames,
            } => write!(
                f,
                "POC peak below {threshold:.3} for {frames} consecutive frames (last {peak:.3})"
            ),
            Self::Stale { age_s, max_age_s } => write!(
                f,
                "newest usable measurement is {age_s:.3} s old (max {max_age_s:.3} s)"
            ),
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

impl Measurement {
    /// How old the measurement is at `now_us`: the larger of its age by the capture time (the
    /// sender's clock) and by its arrival (the daemon's clock), so a camera clock running ahead
    /// cannot make a stalled stream look fresh.
    #[must_use]
    pub fn age_us(&self, now_us: u64) -> u64 {
        now_us
            .saturating_sub(self.capture_us)
            .max(now_us.saturating_sub(self.arrival_us))
    }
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
        if t_us.saturating_add(20_000) < self.t_us[first]
            || t_us > self.t_us[last].saturating_add(20_000)
        {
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
    lost_peak: f64,
    lost_frames: u32,
    /// Consecutive measurements with a peak below `lost_peak`.
    low_run: u32,
    last_peak: f64,
    lost_reason: Option<LostReason>,
    start_gate: Start,
    /// Whether motion was ever started (`immediate` only opens the first start).
    started: bool,
    /// A halt was requested ([`ControlCore::halt`]), to be applied at the next tick.
    halt_requested: bool,
    /// The current `Stopped` is a halt (a start resumes), not the final stop.
    halted: bool,
    /// Reference time, µs, at which the clock paused (motion stopped).
    hold_us: u64,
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
            lost_peak: k.lost_peak,
            lost_frames: k.lost_frames,
            low_run: 0,
            last_peak: 0.0,
            lost_reason: None,
            start_gate: k.start,
            started: false,
            halt_requested: false,
            halted: false,
            hold_us: 0,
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

    /// Whether the run is over (`Stopped` for good, not halted, and the stop was handed out).
    #[must_use]
    pub fn finished(&self) -> bool {
        self.is_final() && self.stop_sent
    }

    /// Whether the state is the final `Stopped` (a stop request or the end of the reference;
    /// not a halt).
    #[must_use]
    pub fn is_final(&self) -> bool {
        self.state == State::Stopped && !self.halted
    }

    /// Asks for a halt at the next tick: from any state but the final `Stopped`, state
    /// `Stopped` and one Stop to the robot; a new start resumes (the reference clock paused).
    pub fn halt(&mut self) {
        self.halt_requested = true;
    }

    /// Why tracking was last declared lost (kept until the next start).
    #[must_use]
    pub fn lost_reason(&self) -> Option<LostReason> {
        self.lost_reason
    }

    /// The reference clock's origin, µs on the daemon's clock (t_ref = (t − t0)·1e-6); 0 before
    /// the first start. While motion is stopped the origin moves with time so t_ref stays
    /// paused.
    #[must_use]
    pub fn t0_us(&self) -> u64 {
        self.t0_us
    }

    /// Whether a start now would be accepted (link up, a fresh measurement with a good peak,
    /// not stopped for good), as of the last tick.
    #[must_use]
    pub fn can_start(&self, now_us: u64, link_up: bool) -> bool {
        link_up && !self.is_final() && self.tracking_ok(now_us)
    }

    /// A fresh usable measurement and the newest measurement's peak not low.
    fn tracking_ok(&self, now: u64) -> bool {
        self.low_run == 0
            && self
                .latest
                .is_some_and(|m| m.age_us(now) <= self.max_age_us)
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
        if let Some(m) = input.measurement {
            let finite = m.feature.0.iter().all(|x| x.is_finite());
            // A NaN peak counts as low.
            if finite && m.peak >= self.lost_peak {
                self.low_run = 0;
            } else {
                self.low_run = self.low_run.saturating_add(1);
                self.last_peak = m.peak;
            }
            if finite && m.peak >= self.min_peak {
                self.latest = Some(m);
                fresh = true;
                self.update_depth(&m);
            }
        }
        self.step_state(input);
        if self.state != State::Running && self.started {
            // The reference clock is paused while not moving.
            self.t0_us = now.saturating_sub(self.hold_us);
        }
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

    /// Leaves `Running` (or another state) for `to`, pausing the reference clock.
    fn leave(&mut self, to: State, now: u64) {
        if self.state == State::Running {
            self.hold_us = now.saturating_sub(self.t0_us);
        }
        self.state = to;
    }

    fn step_state(&mut self, input: &TickInput) {
        let now = input.now_us;
        if input.stop && !self.is_final() {
            self.leave(State::Stopped, now);
            if self.halted {
                // The halt's Stop may already have gone out; the final stop sends its own.
                self.stop_sent = false;
            }
            self.halted = false;
            self.halt_requested = false;
            return;
        }
        if std::mem::take(&mut self.halt_requested) && self.state != State::Stopped {
            self.leave(State::Stopped, now);
            self.halted = true;
            self.stop_sent = false;
            return;
        }
        match self.state {
            State::Stopped if !self.halted => {}
            State::Stopped | State::Idle | State::Lost if input.link_up => {
                let gate = match self.start_gate {
                    // `immediate` opens the first start only; every later one is explicit.
                    Start::Immediate => input.start || (!self.started && self.state == State::Idle),
                    Start::Command => input.start,
                };
                if gate && self.tracking_ok(now) {
                    if self.started {
                        // Resume the reference where it paused.
                        self.t0_us = now.saturating_sub(self.hold_us);
                    } else {
                        self.t0_us = now;
                        self.started = true;
                    }
                    self.state = State::Running;
                    self.halted = false;
                    self.stop_sent = false;
                    self.lost_reason = None;
                    self.limiter.reset(Vector4::zeros());
                    self.last_command_us = 0;
                }
            }
            State::Stopped => {}
            _ if !input.link_up => self.leave(State::LinkDown, now),
            State::LinkDown => self.state = State::Idle,
            State::Idle | State::Lost => {}
            State::Running => {
                let age_us = self.latest.map_or(u64::MAX, |m| m.age_us(now));
                if age_us > self.max_age_us {
                    self.lost_reason = Some(LostReason::Stale {
                        age_s: age_us as f64 * 1e-6,
                        max_age_s: self.max_age_us as f64 * 1e-6,
                    });
                    self.leave(State::Lost, now);
                } else if self.low_run >= self.lost_frames {
                    self.lost_reason = Some(LostReason::LowPeak {
                        peak: self.last_peak,
                        threshold: self.lost_peak,
                        frames: self.low_run,
                    });
                    self.leave(State::Lost, now);
                } else if self.at_end == AtEnd::Stop
                    && self.t_ref(now) > self.reference.end() + self.end_hold_s
                {
                    self.leave(State::Stopped, now);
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
        let running = self.started;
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

    #[test]
    fn a_camera_clock_running_ahead_cannot_make_a_stalled_stream_look_fresh() {
        let m = Measurement {
            feature: Feature::KEY,
            // Stamped by a camera clock 10 s ahead, arrived 0.6 s ago by the daemon's clock.
            capture_us: T0 + 10_000_000,
            arrival_us: T0 - 600_000,
            published_us: T0 - 598_000,
            peak: 0.9,
            relay: 0,
            frame_seq: 1,
        };
        assert_eq!(m.age_us(T0), 600_000);
        // A camera clock behind: the capture time gives the (larger) age.
        let behind = Measurement {
            capture_us: T0 - 2_000_000,
            arrival_us: T0 - 1_000,
            ..m
        };
        assert_eq!(behind.age_us(T0), 2_000_000);
    }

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

    fn with_peak(mut m: Measurement, peak: f64) -> Measurement {
        m.peak = peak;
        m
    }

    fn is_zero(c: Command) -> bool {
        c == Command::Velocity(Vector4::zeros())
    }

    #[test]
    fn a_stale_measurement_zeroes_the_velocity_on_the_first_tick_past_the_age() {
        // 1 kHz in simulated time, measurements every 125 ms until they stop at 0.5 s.
        let mut c = core("[control]\nmax-measurement-age-s = 0.2\n");
        let mut lost_at = None;
        for k in 0..2000u64 {
            let now = T0 + k * 1000;
            let m = (k <= 500 && k.is_multiple_of(125)).then(|| measurement(now, 0.0));
            let out = c.tick(&input(now, m));
            if out.state == State::Lost {
                assert!(is_zero(out.command), "{:?}", out.command);
                lost_at = Some(k);
                break;
            }
            assert_eq!(out.state, State::Running, "tick {k}");
            assert!(matches!(out.command, Command::Velocity(v) if v != Vector4::zeros()));
        }
        // The last measurement was captured at tick 500; 200 ms later it is stale.
        assert_eq!(lost_at, Some(701), "first tick with age > 0.2 s");
        assert!(matches!(
            c.lost_reason(),
            Some(LostReason::Stale { age_s, .. }) if (age_s - 0.201).abs() < 1e-9
        ));
    }

    #[test]
    fn unregistrable_frames_count_towards_lost_and_never_steer() {
        let mut c = core("[control]\nlost-frames = 3\nlost-peak = 0.2\n");
        c.tick(&input(T0, Some(measurement(T0, 0.0))));
        assert_eq!(c.state(), State::Running);
        // What the vision thread publishes for a frame it could not register.
        let failed = |t: u64| Measurement {
            feature: Feature::new(f64::NAN, f64::NAN, f64::NAN, f64::NAN),
            peak: f64::NAN,
            ..measurement(t, 0.0)
        };
        for k in 1..3 {
            let out = c.tick(&input(T0 + k * 1000, Some(failed(T0 + k * 1000))));
            assert_eq!(out.state, State::Running);
            if let Command::Velocity(v) = out.command {
                assert!(v.iter().all(|x| x.is_finite()), "{v:?}");
            }
        }
        let out = c.tick(&input(T0 + 3000, Some(failed(T0 + 3000))));
        assert_eq!(out.state, State::Lost);
        assert!(is_zero(out.command), "{:?}", out.command);
        let reason = c.lost_reason().expect("a reason").to_string();
        assert!(reason.contains("could not be registered"), "{reason}");
    }

    #[test]
    fn low_peak_for_n_frames_is_lost_within_the_tick_and_needs_a_new_start() {
        let mut c = core("[control]\nlost-frames = 3\nlost-peak = 0.2\n");
        c.tick(&input(T0, Some(measurement(T0, 0.0))));
        assert_eq!(c.state(), State::Running);
        // Two low frames (one even below vision.min-peak): still running.
        let out = c.tick(&input(
            T0 + 1000,
            Some(with_peak(measurement(T0 + 1000, 0.0), 0.1)),
        ));
        assert_eq!(out.state, State::Running);
        let out = c.tick(&input(
            T0 + 2000,
            Some(with_peak(measurement(T0 + 2000, 0.0), 0.01)),
        ));
        assert_eq!(out.state, State::Running);
        // The third: Lost, and the same tick's command is a zero velocity.
        let out = c.tick(&input(
            T0 + 3000,
            Some(with_peak(measurement(T0 + 3000, 0.0), 0.15)),
        ));
        assert_eq!(out.state, State::Lost);
        assert!(is_zero(out.command), "{:?}", out.command);
        assert_eq!(
            c.lost_reason(),
            Some(LostReason::LowPeak {
                peak: 0.15,
                threshold: 0.2,
                frames: 3
            })
        );
        // A start while the peak is still low is refused.
        let mut go = input(T0 + 4000, Some(with_peak(measurement(T0 + 4000, 0.0), 0.1)));
        go.start = true;
        assert_eq!(c.tick(&go).state, State::Lost);
        // Good frames alone do not resume (immediate applies to the first start only) ...
        let out = c.tick(&input(T0 + 5000, Some(measurement(T0 + 5000, 0.0))));
        assert_eq!(out.state, State::Lost);
        assert!(is_zero(out.command));
        // ... a new start does.
        let mut go = input(T0 + 6000, None);
        go.start = true;
        assert_eq!(c.tick(&go).state, State::Running);
        assert_eq!(c.lost_reason(), None);
    }

    #[test]
    fn a_good_frame_resets_the_low_peak_count() {
        let mut c = core("[control]\nlost-frames = 2\nlost-peak = 0.2\n");
        c.tick(&input(T0, Some(measurement(T0, 0.0))));
        for k in 1..20u64 {
            let peak = if k % 2 == 0 { 0.9 } else { 0.1 };
            let now = T0 + k * 1000;
            let out = c.tick(&input(now, Some(with_peak(measurement(now, 0.0), peak))));
            assert_eq!(out.state, State::Running, "tick {k}");
        }
    }

    #[test]
    fn after_a_link_loss_immediate_does_not_restart_until_a_new_start() {
        let mut c = core("");
        c.tick(&input(T0, Some(measurement(T0, 0.0))));
        assert_eq!(c.state(), State::Running);
        let mut down = input(T0 + 100_000, Some(measurement(T0 + 100_000, 0.0)));
        down.link_up = false;
        let out = c.tick(&down);
        assert_eq!((out.state, out.command), (State::LinkDown, Command::None));
        // The link is back, measurements are fresh: Idle, nothing sent, for as long as it takes.
        for k in 1..=500u64 {
            let now = T0 + 100_000 + k * 1000;
            let m = k.is_multiple_of(100).then(|| measurement(now, 0.0));
            let out = c.tick(&input(now, m));
            assert_eq!(
                (out.state, out.command),
                (State::Idle, Command::None),
                "tick {k}"
            );
        }
        let mut go = input(T0 + 700_000, None);
        go.start = true;
        let out = c.tick(&go);
        assert_eq!(out.state, State::Running);
        // The reference resumes where it paused (0.1 s), not at 0 and not at 0.7 s.
        assert!(
            (out.row.t_ref_s - 0.1).abs() < 1e-9,
            "t_ref {}",
            out.row.t_ref_s
        );
    }

    #[test]
    fn a_halt_sends_one_stop_and_a_start_resumes_but_a_stop_is_final() {
        let mut c = core("");
        c.tick(&input(T0, Some(measurement(T0, 0.0))));
        c.halt();
        let out = c.tick(&input(T0 + 1000, None));
        assert_eq!((out.state, out.command), (State::Stopped, Command::Stop));
        assert!(!c.finished() && !c.is_final());
        let out = c.tick(&input(T0 + 2000, Some(measurement(T0 + 2000, 0.0))));
        assert_eq!((out.state, out.command), (State::Stopped, Command::None));
        let mut go = input(T0 + 3000, None);
        go.start = true;
        assert_eq!(c.tick(&go).state, State::Running);
        let mut stop = input(T0 + 4000, None);
        stop.stop = true;
        assert_eq!(c.tick(&stop).command, Command::Stop);
        assert!(c.finished());
        let mut go = input(T0 + 5000, Some(measurement(T0 + 5000, 0.0)));
        go.start = true;
        assert_eq!(c.tick(&go).state, State::Stopped);
    }

    #[test]
    fn command_gate_never_moves_without_a_start() {
        let mut c = core("[control]\nstart = \"command\"\n");
        for k in 0..1000u64 {
            let now = T0 + k * 1000;
            let m = k.is_multiple_of(125).then(|| measurement(now, 5.0));
            let out = c.tick(&input(now, m));
            assert_eq!((out.state, out.command), (State::Idle, Command::None));
        }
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

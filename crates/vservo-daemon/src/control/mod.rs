//! The control core: one [`ControlCore::tick`] per control period (and one per measurement
//! between two periods' slots, [`TickInput::extra`]), pure computation.
//!
//! It owns the state machine ([`State`]), the law (Eq. (7) via `vservo-control`, Eq. (1) when the
//! feedforward term is off), the velocity and acceleration limits, and the online depth
//! estimation (§5). It has no clock and no threads: every input, including the time, is passed
//! in ([`TickInput`]), so the same code runs in the daemon's control thread, in the benchmarks
//! and in the simulated-time tests (see `tests/kinematic_model.rs`). The `[safety]` checks and
//! the workspace cut live in `guard`, the depth estimation in `depth`, the types a tick takes
//! and gives in `state`, the thread that runs it in `thread`.
//!
//! # Modes (config `control.mode`)
//! - [`Mode::Paper`]: one command computed per new camera measurement, with ξ_ref and
//!   dξ_ref/dt at the measurement's capture time, and held until the next one (the paper's §6
//!   set-up). The held command is re-sent every tick, so the robot's command watchdog guards
//!   the link only: a late frame is the staleness rule's (`control.max-measurement-age-s`,
//!   then `Lost` and zero velocity), not a robot stop the daemon would see as a robot fault.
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
//! - `Running` → `Lost` too on any of the robot-state and limit checks of `[safety]`
//!   (deploy/SAFETY.md): no robot state within `max-robot-state-age-s`
//!   ([`LostReason::RobotStateStale`]), a robot mode that does not accept motion or a Fault
//!   message ([`LostReason::RobotMode`], [`LostReason::RobotFault`]), the robot's applied
//!   command more than `max-unapplied-commands` behind ([`LostReason::CommandsNotApplied`]),
//!   the robot outside the workspace box or beyond the excursion from its pose at the first
//!   start ([`LostReason::Workspace`], [`LostReason::Excursion`]), a following error
//!   ([`LostReason::FollowingError`]), depth estimates out of their bands
//!   ([`LostReason::EstimateOutOfBand`]), an overrunning loop ([`LostReason::LoopOverrun`]).
//! - Any state but `Stopped` → `LinkDown` while the link is down (nothing can be sent; the
//!   robot's command watchdog stops it), then `Idle`; motion resumes only on a new explicit
//!   start, also with `start = "immediate"`.
//! - A halt ([`ControlCore::halt`], `vservo ctl stop`) → `Stopped` with one Stop sent; a new
//!   start resumes. A stop request ([`TickInput::stop`]) or `at-end = "stop"` → `Stopped` for
//!   good ([`ControlCore::finished`]): one Stop is sent.
//!
//! The reference clock pauses whenever motion stops after the first start and a new start
//! resumes it where it paused, so the robot continues the taught motion from where it is
//! instead of being pulled back to the start. A measurement captured before the resume is
//! compared with the reference at the resume's reference time (not one off by the pause).
//!
//! # Limits
//! Per-axis (`control.max-velocity`) and norm (`safety.max-linear-speed-mps`) speed limits,
//! the acceleration limit with dt clamped to the nominal command interval (the control period,
//! or the camera period in paper mode: each held command changes by at most a·T), a start
//! ramping from the robot's measured velocity, and the workspace and excursion cuts: the
//! component of a command that would take the robot out of the box or beyond the excursion
//! within one command TTL is cut to zero. On every link loss the pose history, the depth
//! anchor and the estimators go back to the configured prior.

use std::sync::Arc;

use tracing::warn;
use vservo_control::nalgebra::Vector4;
use vservo_control::{
    AccelerationLimiter, ControlLaw, Feature, FeedforwardLaw, LawInput, VelocitySaturation,
    feature_error,
};
use vservo_proto::RobotState;
use vservo_reference::{Coverage, Reference};

use crate::config::{AtEnd, Config, Mode, Start};
use crate::error::DaemonError;
use guard::{Safety, SentLog, pose_of};

mod depth;
mod guard;
mod state;
pub(crate) mod thread;

pub use depth::{DepthTracker, DepthUpdate};
pub use state::{Command, LostReason, Measurement, Row, State, TickInput, TickOutput};
pub use thread::TickHook;

/// The control core.
#[derive(Debug, Clone)]
pub struct ControlCore {
    reference: Arc<Reference>,
    mode: Mode,
    feedforward: bool,
    lead_s: f64,
    /// What a controller that reads commands once a cycle adds to the lead
    /// ([`ControlCore::set_controller_cycle_us`]), s.
    cycle_lead_s: f64,
    /// The cycle that was computed from, µs (0: commands act on arrival).
    controller_cycle_us: u64,
    /// `ur.speedl-time-s`: how long a UR controller holds a command read from the registers.
    speedl_time_s: f64,
    /// This tick's command is the held one sent again ([`TickOutput::held`]).
    resent: bool,
    min_peak: f64,
    max_age_us: u64,
    lost_peak: f64,
    lost_confidence: f64,
    lost_frames: u32,
    /// Consecutive measurements with a peak below `lost_peak` or a confidence below
    /// `lost_confidence`.
    low_run: u32,
    /// Peak and confidence of the last such measurement.
    last_peak: f64,
    last_confidence: f64,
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
    law: FeedforwardLaw,
    saturation: VelocitySaturation,
    limiter: AccelerationLimiter,
    depth: DepthTracker,
    state: State,
    t0_us: u64,
    latest: Option<Measurement>,
    /// Reference at the latest measurement's capture time.
    latest_ref: Feature,
    held: Vector4<f64>,
    last_command_us: u64,
    stop_sent: bool,
    ticks: u64,
    safety: Safety,
    /// The newest robot state and when it arrived (daemon clock, µs; 0: none yet).
    robot: Option<RobotState>,
    robot_at_us: u64,
    /// The last command sequence number handed out, and the first of the current run.
    seq: u64,
    run_first_seq: u64,
    /// A Fault message was seen since the last start.
    fault_seen: bool,
    late_run: u32,
    follow_run: u32,
    reject_run: u32,
    last_reject: (f64, f64),
    /// The robot's pose at the first start (excursion origin).
    origin: Option<Vector4<f64>>,
    /// When motion last (re)started, µs.
    resume_us: u64,
    /// The nominal command interval, s (dt clamp).
    nominal_dt_s: f64,
    /// A command's TTL, s (the workspace look-ahead).
    ttl_s: f64,
    /// When recent commands were sent.
    sent_log: SentLog,
}

fn twist_of(s: &RobotState) -> Vector4<f64> {
    let v = s.velocity;
    Vector4::new(v.vx, v.vy, v.vz, v.wz)
}

impl ControlCore {
    /// A core for `cfg` following `reference`. Allocates here, never in [`Self::tick`].
    ///
    /// # Errors
    /// [`DaemonError::Control`] for a parameter the control crate refuses.
    pub fn new(cfg: &Config, reference: Arc<Reference>) -> Result<Self, DaemonError> {
        let k = &cfg.control;
        let (depth, jacobian) = DepthTracker::new(cfg)?;
        Ok(Self {
            reference,
            mode: k.mode,
            feedforward: k.feedforward,
            lead_s: cfg.preview_lead_s(),
            cycle_lead_s: 0.0,
            controller_cycle_us: 0,
            speedl_time_s: cfg.ur.speedl_time_s,
            resent: false,
            min_peak: cfg.vision.min_peak,
            max_age_us: (k.max_measurement_age_s * 1e6) as u64,
            lost_peak: k.lost_peak,
            lost_confidence: k.lost_confidence,
            lost_frames: k.lost_frames,
            low_run: 0,
            last_peak: 0.0,
            last_confidence: 0.0,
            lost_reason: None,
            start_gate: k.start,
            started: false,
            halt_requested: false,
            halted: false,
            hold_us: 0,
            at_end: k.at_end,
            end_hold_s: k.end_hold_s,
            law: FeedforwardLaw::new(jacobian, k.lambda)?,
            saturation: VelocitySaturation::new(Vector4::from(k.max_velocity))?,
            limiter: AccelerationLimiter::new(Vector4::from(k.max_acceleration))?,
            depth,
            state: State::Idle,
            t0_us: 0,
            latest: None,
            latest_ref: Feature::KEY,
            held: Vector4::zeros(),
            last_command_us: 0,
            stop_sent: false,
            ticks: 0,
            safety: Safety::new(&cfg.safety),
            robot: None,
            robot_at_us: 0,
            seq: 0,
            run_first_seq: 1,
            fault_seen: false,
            late_run: 0,
            follow_run: 0,
            reject_run: 0,
            last_reject: (0.0, 0.0),
            origin: None,
            resume_us: 0,
            nominal_dt_s: match k.mode {
                Mode::Paper => cfg.camera.period_s,
                Mode::Preview => k.period_s,
            },
            ttl_s: f64::from(k.command_ttl_ms) * 1e-3,
            sent_log: SentLog::new(),
        })
    }

    /// Consecutive depth estimates rejected (outside the bands of `[safety]`) so far.
    #[must_use]
    pub fn rejected_estimates(&self) -> u32 {
        self.reject_run
    }

    /// The sequence number of the last command handed out (Velocity or Stop).
    #[must_use]
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// The current state.
    #[must_use]
    pub fn state(&self) -> State {
        self.state
    }

    /// The `Z0` in use, m.
    #[must_use]
    pub fn z0_m(&self) -> f64 {
        self.law.jacobian().z0_m()
    }

    /// The `Θ0` in use, rad.
    #[must_use]
    pub fn theta0_rad(&self) -> f64 {
        self.law.jacobian().theta0_rad()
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
        link_up && !self.is_final() && self.tracking_ok(now_us) && self.robot_ok(now_us).is_ok()
    }

    /// The reference time of a measurement's capture: a capture before the last (re)start
    /// maps to the start's reference time, never to one off by the pause.
    fn capture_t_ref(&self, m: &Measurement) -> f64 {
        self.t_ref(m.capture_us.max(self.resume_us))
    }

    /// A fresh usable measurement and the newest measurement's peak not low.
    fn tracking_ok(&self, now: u64) -> bool {
        self.low_run == 0
            && self
                .latest
                .is_some_and(|m| m.age_us(now) <= self.max_age_us)
    }

    /// The registration confidence of the measurement in use (0 before the first).
    #[must_use]
    pub fn confidence(&self) -> f64 {
        self.latest.map_or(0.0, |m| m.confidence)
    }

    /// Tells the core the robot controller's command cycle (µs; 0: commands act on arrival),
    /// as the link reports it ([`crate::link::LinkShared::controller_cycle_us`]). A controller
    /// that reads its command registers once a cycle (a UR arm over RTDE) acts on a command up
    /// to a cycle after it was sent, less the control tick that computed it after the cycle's
    /// state, and then holds it for `max(ur.speedl-time-s, cycle)`, on average half of that:
    /// the preview lead grows by `(cycle − control.period-s)⁺ + max(speedl, cycle)/2` (11 ms on
    /// a CB3 at 125 Hz; on an e-Series at 500 Hz 2 ms with speedl held one cycle, 5 ms with
    /// the default 8 ms). Allocation-free; cheap when unchanged.
    pub fn set_controller_cycle_us(&mut self, cycle_us: u64) {
        if cycle_us == self.controller_cycle_us {
            return;
        }
        self.controller_cycle_us = cycle_us;
        self.cycle_lead_s = if cycle_us == 0 {
            0.0
        } else {
            let cycle = cycle_us as f64 * 1e-6;
            (cycle - self.nominal_dt_s).max(0.0) + cycle.max(self.speedl_time_s) / 2.0
        };
    }

    /// The reference time (s since the start of motion) at `t_us`; 0 before the first start
    /// (the reference's first sample is what a start will follow, and what the error shows).
    fn t_ref(&self, t_us: u64) -> f64 {
        if self.t0_us == 0 {
            return 0.0;
        }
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
            self.depth.push_pose(s.time_us, pose_of(&s));
            self.robot = Some(s);
            self.robot_at_us = now;
        }
        if input.robot_fault {
            self.fault_seen = true;
        }
        if !input.extra {
            self.late_run = if input.late {
                self.late_run.saturating_add(1)
            } else {
                0
            };
        }
        let mut fresh = false;
        if let Some(m) = input.measurement {
            let finite = m.feature.0.iter().all(|x| x.is_finite());
            // A NaN peak or confidence counts as low.
            if finite && m.peak >= self.lost_peak && m.confidence >= self.lost_confidence {
                self.low_run = 0;
            } else {
                self.low_run = self.low_run.saturating_add(1);
                self.last_peak = m.peak;
                self.last_confidence = m.confidence;
            }
            if finite && m.peak >= self.min_peak {
                self.latest = Some(m);
                fresh = true;
                match self.depth.update(&m, self.law.jacobian()) {
                    DepthUpdate::New(j) => {
                        self.law.set_jacobian(j);
                        self.reject_run = 0;
                    }
                    DepthUpdate::Rejected { z0_m, theta0_rad } => {
                        if self.reject_run == 0 {
                            reject_warning(z0_m, theta0_rad, self.z0_m(), self.theta0_rad());
                        }
                        self.reject_run = self.reject_run.saturating_add(1);
                        self.last_reject = (z0_m, theta0_rad);
                    }
                    DepthUpdate::None => {}
                }
            }
        }
        if fresh && let Some(m) = self.latest {
            let xi_ref = self.reference_at(self.capture_t_ref(&m)).0;
            let e = (m.feature.xi_xy() - xi_ref.xi_xy()).norm();
            self.follow_run = if self.state == State::Running && e > self.safety.max_follow_px {
                self.follow_run.saturating_add(1)
            } else {
                0
            };
        }
        self.step_state(input);
        if self.state != State::Running && self.started {
            // The reference clock is paused while not moving.
            self.t0_us = now.saturating_sub(self.hold_us);
        }
        if let Some(m) = self.latest {
            self.latest_ref = self.reference_at(self.capture_t_ref(&m)).0;
        }

        let mut command = Command::None;
        self.resent = false;
        match self.state {
            State::Running => {
                if let Some(v) = self.running_velocity(now, fresh) {
                    command = Command::Velocity(v);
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
        if matches!(command, Command::Velocity(_) | Command::Stop) {
            self.seq += 1;
            self.sent_log.push(now, self.seq);
        }
        let row = self.row(now, command);
        TickOutput {
            state: self.state,
            command,
            seq: self.seq,
            late_ticks: self.late_run,
            held: self.resent,
            row,
        }
    }

    /// Back to the configured prior on a link loss (logged by the control thread).
    fn reset_on_link_loss(&mut self) {
        let j = self.depth.reset();
        self.law.set_jacobian(j);
        self.robot = None;
        self.robot_at_us = 0;
        self.reject_run = 0;
        self.follow_run = 0;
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
                if input.start {
                    // A new start is the operator's acknowledgement of a Fault message; the
                    // robot's mode still has to accept motion.
                    self.fault_seen = false;
                }
                if gate && self.tracking_ok(now) && self.robot_ok(now).is_ok() {
                    if self.started {
                        // Resume the reference where it paused.
                        self.t0_us = now.saturating_sub(self.hold_us);
                    } else {
                        self.t0_us = now;
                        self.started = true;
                        self.origin = self.robot.as_ref().map(pose_of);
                    }
                    self.resume_us = now;
                    self.state = State::Running;
                    self.halted = false;
                    self.stop_sent = false;
                    self.lost_reason = None;
                    self.follow_run = 0;
                    self.reject_run = 0;
                    self.run_first_seq = self.seq + 1;
                    // Ramp from what the robot does now, not from zero.
                    let measured = self.robot.as_ref().map_or(Vector4::zeros(), twist_of);
                    self.limiter.reset(measured);
                    self.held = measured;
                    self.last_command_us = 0;
                }
            }
            State::Stopped => {}
            _ if !input.link_up => {
                self.leave(State::LinkDown, now);
                self.reset_on_link_loss();
            }
            State::LinkDown => self.state = State::Idle,
            State::Idle | State::Lost => {}
            State::Running => {
                let age_us = self.latest.map_or(u64::MAX, |m| m.age_us(now));
                if let Err(reason) = self.running_ok(now) {
                    self.lost_reason = Some(reason);
                    self.leave(State::Lost, now);
                } else if age_us > self.max_age_us {
                    self.lost_reason = Some(LostReason::Stale {
                        age_s: age_us as f64 * 1e-6,
                        max_age_s: self.max_age_us as f64 * 1e-6,
                    });
                    self.leave(State::Lost, now);
                } else if self.low_run >= self.lost_frames {
                    // The last low frame names the reason: a failed registration (NaN) or a low
                    // peak first, the confidence when only it was low.
                    self.lost_reason = Some(if self.last_peak >= self.lost_peak {
                        LostReason::LowConfidence {
                            confidence: self.last_confidence,
                            threshold: self.lost_confidence,
                            frames: self.low_run,
                        }
                    } else {
                        LostReason::LowPeak {
                            peak: self.last_peak,
                            threshold: self.lost_peak,
                            frames: self.low_run,
                        }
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

    /// The command of a `Running` tick (`None` before any measurement): computed, or in
    /// `paper` mode between measurements the held one again.
    fn running_velocity(&mut self, now: u64, fresh: bool) -> Option<Vector4<f64>> {
        let m = self.latest?;
        let t_capture = self.capture_t_ref(&m);
        let (xi_ref, rate_at_capture) = self.reference_at(t_capture);
        let rate = match self.mode {
            Mode::Paper => {
                if !fresh && self.last_command_us != 0 {
                    // The held command again, cut anew against the newest pose: it now acts
                    // for as long as the measurement stays fresh, longer than the cut's
                    // look-ahead of one TTL.
                    let mut v = self.held;
                    if self.cut(&mut v) {
                        self.limiter.reset(v);
                        self.held = v;
                    }
                    self.resent = true;
                    return Some(v);
                }
                rate_at_capture
            }
            Mode::Preview => {
                self.reference_at(self.t_ref(now) + self.lead_s + self.cycle_lead_s)
                    .1
            }
        };
        // Eq. (7) (Eq. (1) when the rate is zero), DESIGN.md §4 sign.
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
            // First command: a gentle 1 ms step of acceleration from the measured velocity.
            1e-3_f64.min(self.nominal_dt_s)
        } else {
            // Clamped to the nominal interval: a late tick or a frame gap must not allow a
            // velocity jump of the gap's size.
            ((now.saturating_sub(self.last_command_us)) as f64 * 1e-6).min(self.nominal_dt_s)
        };
        let mut v = self.saturation.apply(&raw);
        let speed = v.xyz().norm();
        if speed > self.safety.max_speed {
            // Scale the whole command, keeping its direction.
            v *= self.safety.max_speed / speed;
        }
        let mut v = self.limiter.apply(&v, dt);
        if self.cut(&mut v) {
            self.limiter.reset(v);
        }
        self.held = v;
        self.last_command_us = now;
        Some(v)
    }

    fn row(&self, now: u64, command: Command) -> Row {
        let (sent, v) = match command {
            Command::Velocity(v) => (true, v),
            Command::Stop => (true, Vector4::zeros()),
            Command::None => (false, self.held),
        };
        let running = self.started;
        let mut row = Row {
            tick: self.ticks,
            t_us: now,
            t_ref_s: if running { self.t_ref(now) } else { 0.0 },
            state: self.state,
            v: v.into(),
            z0_m: self.z0_m(),
            theta0_rad: self.theta0_rad(),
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

/// The warning of a rejected depth estimate (the first of a run of rejections).
#[cold]
fn reject_warning(z0: f64, th0: f64, z0_use: f64, th0_use: f64) {
    warn!(
        "depth estimate rejected: Z0 {z0:.4} m, Θ0 {th0:.4} rad outside the bands around the \
         prior (safety.z0-band, safety.theta0-band-rad); keeping Z0 {z0_use:.4} m, Θ0 \
         {th0_use:.4} rad"
    );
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
            confidence: 0.95,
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
                    confidence: Some(1.0),
                    interpolated: false,
                }
            })
            .collect();
        let reference = Reference::new(Metadata::new(256, 256, 0.125), samples).unwrap();
        let mut cfg =
            Config::parse(&format!("[reference]\nfile = \"r.csv\"\n{extra}"), "t").unwrap();
        // These tests were written for the simulation gate; `start = "..."` in `extra` wins.
        if !extra.contains("start =") {
            cfg.control.start = Start::Immediate;
        }
        ControlCore::new(&cfg, Arc::new(reference)).unwrap()
    }

    /// A robot at rest at a pose inside the workspace, up to date with every command.
    fn robot_state(now_us: u64) -> RobotState {
        RobotState {
            seq: now_us,
            time_us: now_us,
            pose: vservo_proto::Pose {
                x: 0.0,
                y: 0.0,
                z: 0.25,
                theta: 0.0,
            },
            last_command_seq: 1 << 40,
            ..RobotState::default()
        }
    }

    fn measurement(capture_us: u64, xi_x: f64) -> Measurement {
        Measurement {
            feature: Feature::new(xi_x, 0.0, 1.0, 0.0),
            capture_us,
            arrival_us: capture_us,
            published_us: capture_us,
            peak: 0.9,
            confidence: 0.95,
            relay: 0,
            frame_seq: 0,
        }
    }

    fn input(now_us: u64, m: Option<Measurement>) -> TickInput {
        TickInput {
            measurement: m,
            robot_state: Some(robot_state(now_us)),
            ..TickInput::at(now_us)
        }
    }

    #[test]
    fn an_extra_tick_between_slots_neither_counts_nor_clears_late_ticks() {
        let mut c = core("[safety]\nmax-late-ticks = 3\n");
        let mut now = T0;
        let mut tick = |c: &mut ControlCore, late: bool, extra: bool| {
            now += 1000;
            let m = Some(measurement(now - 500, 0.0));
            c.tick(&TickInput {
                late,
                extra,
                ..input(now, m)
            })
        };
        assert_eq!(tick(&mut c, false, false).state, State::Running);
        assert_eq!(tick(&mut c, true, false).late_ticks, 1);
        // On time as far as its own flag says, but between slots: the count stays.
        assert_eq!(tick(&mut c, false, true).late_ticks, 1);
        assert_eq!(tick(&mut c, true, false).late_ticks, 2);
        // Late by its flag, but between slots: not one more late slot.
        let out = tick(&mut c, true, true);
        assert_eq!((out.late_ticks, out.state), (2, State::Running));
        let out = tick(&mut c, true, false);
        assert_eq!((out.late_ticks, out.state), (3, State::Lost));
        assert!(matches!(
            c.lost_reason(),
            Some(LostReason::LoopOverrun { ticks: 3 })
        ));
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
            confidence: f64::NAN,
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
    fn low_confidence_with_a_good_peak_for_n_frames_is_lost_and_blocks_a_start() {
        // What a gripper in view or a large occluder does: a wrong match with a high peak.
        let mut c = core("[control]\nlost-frames = 3\nlost-confidence = 0.5\n");
        let fooled = |t: u64| Measurement {
            confidence: 0.3,
            ..measurement(t, 0.0)
        };
        c.tick(&input(T0, Some(measurement(T0, 0.0))));
        assert_eq!(c.state(), State::Running);
        for k in 1..3 {
            let out = c.tick(&input(T0 + k * 1000, Some(fooled(T0 + k * 1000))));
            assert_eq!(out.state, State::Running, "frame {k}");
        }
        let out = c.tick(&input(T0 + 3000, Some(fooled(T0 + 3000))));
        assert_eq!(out.state, State::Lost);
        assert!(is_zero(out.command), "{:?}", out.command);
        assert_eq!(
            c.lost_reason(),
            Some(LostReason::LowConfidence {
                confidence: 0.3,
                threshold: 0.5,
                frames: 3
            })
        );
        let text = c.lost_reason().expect("a reason").to_string();
        assert!(text.contains("confidence below 0.500"), "{text}");
        assert_eq!(
            LostReason::code_name(c.lost_reason().expect("a reason").code()),
            "low-confidence"
        );
        // A start while the confidence is still low is refused; a confident frame allows it.
        let mut go = input(T0 + 4000, Some(fooled(T0 + 4000)));
        go.start = true;
        assert_eq!(c.tick(&go).state, State::Lost);
        c.tick(&input(T0 + 5000, Some(measurement(T0 + 5000, 0.0))));
        let mut go = input(T0 + 6000, None);
        go.start = true;
        assert_eq!(c.tick(&go).state, State::Running);
    }

    #[test]
    fn lost_confidence_outside_0_1_is_rejected_naming_the_key() {
        for bad in ["-0.1", "1.5"] {
            let text =
                format!("[reference]\nfile = \"r.csv\"\n[control]\nlost-confidence = {bad}\n");
            let e = Config::parse(&text, "t").expect_err(bad).to_string();
            assert!(e.contains("control.lost-confidence"), "{e}");
        }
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
    fn paper_mode_computes_one_command_per_measurement_and_holds_it_every_tick() {
        let mut c = core("[control]\nmode = \"paper\"\nfeedforward = false\n");
        let v = |o: &TickOutput| match o.command {
            Command::Velocity(v) => v,
            other => panic!("{other:?}"),
        };
        let first = v(&c.tick(&input(T0, Some(measurement(T0, 3.0)))));
        assert!(first[0] != 0.0, "{first:?}");
        // Between frames: the same command, re-sent (a fresh TTL for the robot), through a
        // frame gap of twice the robot's watchdog (0.5 s, within the 0.5 s age limit).
        for k in 1..500 {
            let out = c.tick(&input(T0 + k * 1000, None));
            assert_eq!(out.state, State::Running);
            assert_eq!(v(&out), first, "tick {k}");
        }
        // The next frame: a new command.
        let next = v(&c.tick(&input(T0 + 500_000, Some(measurement(T0 + 500_000, 1.0)))));
        assert!(next != first, "{next:?}");
        // No frame after it: held until the measurement is older than the age limit (0.5 s),
        // then Lost and zero velocity, not the held command.
        let mut k = 1;
        let lost = loop {
            let out = c.tick(&input(T0 + 500_000 + k * 1000, None));
            if out.state != State::Running {
                break out;
            }
            assert!(out.held && v(&out) == next, "tick {k}: {out:?}");
            k += 1;
        };
        assert!((500..=502).contains(&k), "held for {k} ticks");
        assert_eq!(lost.state, State::Lost);
        assert_eq!(v(&lost), Vector4::zeros());
    }

    #[test]
    fn feedback_pulls_back_towards_the_reference() {
        // Reference at rest (feedforward off): ξ_c 3 px ahead in x → V_x < 0 (Eq. (1) sign).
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

    #[test]
    fn linear_speed_is_limited_by_the_norm_as_well_as_per_axis() {
        let mut c = core("[control]\nfeedforward = false\n");
        let far = Measurement {
            feature: Feature::new(300.0, 300.0, 1.5, 0.0),
            ..measurement(T0, 0.0)
        };
        let mut top: f64 = 0.0;
        for k in 0..500u64 {
            let now = T0 + k * 1000;
            let m = k.is_multiple_of(100).then_some(Measurement {
                capture_us: now,
                arrival_us: now,
                ..far
            });
            let out = c.tick(&input(now, m));
            assert_eq!(out.state, State::Running, "{:?}", c.lost_reason());
            if let Command::Velocity(v) = out.command {
                // Per axis 0.2 m/s would allow |v| = 0.2·√3 = 0.35 m/s.
                assert!(v.xyz().norm() <= 0.2 + 1e-9, "{v:?}");
                top = top.max(v.xyz().norm());
            }
        }
        assert!(top > 0.199, "never reached the limit: {top}");
    }

    #[test]
    fn paper_mode_caps_each_held_commands_change_after_a_frame_gap() {
        let mut c = core(
            "[control]\nmode = \"paper\"\nfeedforward = false\nmax-measurement-age-s = 1.0\n\
             max-velocity = [1.0, 1.0, 1.0, 1.0]\n[safety]\nmax-linear-speed-mps = 1.0\n",
        );
        let far = |t: u64| Measurement {
            feature: Feature::new(-300.0, 0.0, 1.0, 0.0),
            ..measurement(t, 0.0)
        };
        let first = c.tick(&input(T0, Some(far(T0))));
        let Command::Velocity(v1) = first.command else {
            panic!("{:?}", first.command)
        };
        // The next frame comes 0.9 s later (a gap): the change is still at most
        // a·T_camera = 2 m/s² × 0.125 s, not a × 0.9 s.
        let mut last = first;
        for k in 1..=900u64 {
            let now = T0 + k * 1000;
            let m = (k == 900).then(|| far(now));
            last = c.tick(&input(now, m));
        }
        let Command::Velocity(v2) = last.command else {
            panic!("{:?}", last.command)
        };
        assert!(
            (v2[0] - v1[0]).abs() <= 2.0 * 0.125 + 1e-9,
            "{v1:?} -> {v2:?}"
        );
        assert!(
            (v2[0] - v1[0]).abs() > 0.2,
            "the cap should bind here: {v1:?} -> {v2:?}"
        );
    }

    #[test]
    fn a_controller_reading_commands_once_a_cycle_adds_to_the_preview_lead() {
        let mut c = core("[ur]\nspeedl-time-s = 0.008\n");
        assert!(c.cycle_lead_s.abs() < 1e-15);
        // CB3, 125 Hz: a command waits up to 8 ms less the 1 ms tick, then is held 8 ms.
        c.set_controller_cycle_us(8000);
        assert!((c.cycle_lead_s - 0.011).abs() < 1e-12, "{}", c.cycle_lead_s);
        // e-Series, 500 Hz, speedl held 8 ms still.
        c.set_controller_cycle_us(2000);
        assert!((c.cycle_lead_s - 0.005).abs() < 1e-12, "{}", c.cycle_lead_s);
        c.set_controller_cycle_us(0);
        assert!(c.cycle_lead_s.abs() < 1e-15);
    }

    #[test]
    fn before_the_first_start_the_error_is_against_the_start_of_the_reference() {
        let mut c = core("[control]\nstart = \"command\"\n");
        // Idle for a while, the robot at the key (ξx = 0): the reference's first sample (0 px),
        // not its end (10 px at 1 s) that a clock origin of 0 once gave.
        let mut out = c.tick(&input(T0, Some(measurement(T0, 0.0))));
        for k in 1..300u64 {
            let now = T0 + k * 1000;
            out = c.tick(&input(now, (k % 100 == 0).then(|| measurement(now, 0.0))));
        }
        assert_eq!(out.state, State::Idle);
        assert!(out.row.xi_ref[0].abs() < 1e-12, "{:?}", out.row.xi_ref);
        assert!(out.row.error[0].abs() < 1e-12, "{:?}", out.row.error);
    }

    #[test]
    fn a_measurement_captured_before_a_resume_maps_to_the_resume_reference_time() {
        let mut c = core("[control]\nmax-measurement-age-s = 0.5\n");
        c.tick(&input(T0, Some(measurement(T0, 0.0))));
        // Run 0.4 s, halt, pause 0.3 s, resume.
        for k in 1..400u64 {
            let now = T0 + k * 1000;
            c.tick(&input(now, (k % 100 == 0).then(|| measurement(now, 4.0))));
        }
        c.halt();
        c.tick(&input(T0 + 400_000, None));
        let mut go = input(T0 + 700_000, Some(measurement(T0 + 690_000, 4.0)));
        go.start = true;
        let out = c.tick(&go);
        assert_eq!(out.state, State::Running);
        // The frame was exposed 10 ms before the resume: its reference is the one at the
        // resume (t_ref = 0.4 s, ξx = 4 px), not at 0.39 s.
        assert!(
            (out.row.xi_ref[0] - 4.0).abs() < 1e-9,
            "{:?}",
            out.row.xi_ref
        );
    }

    #[test]
    fn a_reconnect_resets_the_depth_estimate_to_the_prior() {
        let mut c = core("[depth]\nmethod = \"translation-rls\"\nz0-m = 0.25\n");
        // Pretend an estimate moved Z0 (inside the band).
        let j = vservo_control::Jacobian::new(300.0, 0.3, 0.0).unwrap();
        c.law.set_jacobian(j);
        c.tick(&input(T0, Some(measurement(T0, 0.0))));
        let mut down = input(T0 + 1000, None);
        down.link_up = false;
        assert_eq!(c.tick(&down).state, State::LinkDown);
        assert!((c.z0_m() - 0.25).abs() < 1e-12, "{}", c.z0_m());
    }
}

//! The control core's inputs, outputs and states: what a tick sees ([`TickInput`],
//! [`Measurement`]), what it decides ([`Command`], [`TickOutput`], [`Row`]) and the state
//! machine's states ([`State`], [`LostReason`]).

use vservo_control::Feature;
use vservo_control::nalgebra::Vector4;
use vservo_proto::{Mode as RobotMode, RobotState};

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
    /// new start ([`ControlCore::halt`](super::ControlCore::halt)).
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

    /// The state named `name` ([`State::as_str`]).
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        [
            Self::Idle,
            Self::Running,
            Self::Lost,
            Self::LinkDown,
            Self::Stopped,
        ]
        .into_iter()
        .find(|s| s.as_str() == name)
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

/// Why tracking was declared lost (motion stopped: zero velocity until a new start).
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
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
    /// `frames` consecutive measurements had a POC peak below `control.lost-peak` or a
    /// registration confidence below `threshold`; the last one's peak was fine and its
    /// confidence is `confidence`.
    LowConfidence {
        /// The last measurement's confidence.
        confidence: f64,
        /// `control.lost-confidence`.
        threshold: f64,
        /// Consecutive low measurements (`control.lost-frames`).
        frames: u32,
    },
    /// The newest usable measurement was `age_s` old, more than `max_age_s`.
    Stale {
        /// Its age, s.
        age_s: f64,
        /// `control.max-measurement-age-s`.
        max_age_s: f64,
    },
    /// The newest robot state arrived `age_s` ago (or none ever did: infinite).
    RobotStateStale {
        /// Its age, s.
        age_s: f64,
        /// `safety.max-robot-state-age-s`.
        max_age_s: f64,
    },
    /// The robot reports a mode that does not accept motion (a fault, or stopped on its own
    /// after applying one of this run's commands).
    RobotMode {
        /// The mode reported.
        mode: RobotMode,
    },
    /// The robot sent a Fault message.
    RobotFault,
    /// The robot's last applied command is more than `max` commands behind the last sent.
    CommandsNotApplied {
        /// The last command sent.
        sent: u64,
        /// The robot's last applied command.
        applied: u64,
        /// `safety.max-unapplied-commands`.
        max: u32,
    },
    /// The robot is outside the workspace box along `axis` (0 x, 1 y, 2 z).
    Workspace {
        /// The axis.
        axis: usize,
        /// The robot's coordinate, m.
        value_m: f64,
    },
    /// The robot is farther from its pose at the first start than allowed.
    Excursion {
        /// Distance, m (linear) or rad (yaw).
        value: f64,
        /// The bound (`safety.max-excursion-m` or `-rad`).
        max: f64,
    },
    /// |ξxy_c − ξxy_ref| above `max_px` for `frames` consecutive measurements.
    FollowingError {
        /// The last error, px.
        error_px: f64,
        /// `safety.max-following-error-px`.
        max_px: f64,
        /// `safety.following-error-frames`.
        frames: u32,
    },
    /// `frames` consecutive `Z0`/`Θ0` estimates outside their bands (the last one given).
    EstimateOutOfBand {
        /// The rejected `Z0`, m.
        z0_m: f64,
        /// The rejected `Θ0`, rad.
        theta0_rad: f64,
        /// `safety.estimate-reject-frames`.
        frames: u32,
    },
    /// `ticks` consecutive control ticks each later than one period.
    LoopOverrun {
        /// `safety.max-late-ticks`.
        ticks: u32,
    },
}

impl LostReason {
    /// The largest [`LostReason::code`].
    pub const CODES: u8 = 12;

    /// A stable code for atomics and status displays: 1 low peak, 2 stale, 3 robot state
    /// stale, 4 robot mode, 5 robot fault, 6 commands not applied, 7 workspace, 8 excursion,
    /// 9 following error, 10 estimate out of band, 11 loop overrun, 12 low confidence.
    #[must_use]
    pub fn code(&self) -> u8 {
        match self {
            Self::LowPeak { .. } => 1,
            Self::Stale { .. } => 2,
            Self::RobotStateStale { .. } => 3,
            Self::RobotMode { .. } => 4,
            Self::RobotFault => 5,
            Self::CommandsNotApplied { .. } => 6,
            Self::Workspace { .. } => 7,
            Self::Excursion { .. } => 8,
            Self::FollowingError { .. } => 9,
            Self::EstimateOutOfBand { .. } => 10,
            Self::LoopOverrun { .. } => 11,
            Self::LowConfidence { .. } => 12,
        }
    }

    /// The name of the code ([`LostReason::code`]), e.g. `low-peak`, `stale`, or `none`.
    #[must_use]
    pub fn code_name(code: u8) -> &'static str {
        match code {
            1 => "low-peak",
            2 => "stale",
            3 => "robot-state-stale",
            4 => "robot-mode",
            5 => "robot-fault",
            6 => "commands-not-applied",
            7 => "workspace",
            8 => "excursion",
            9 => "following-error",
            10 => "estimate-out-of-band",
            11 => "loop-overrun",
            12 => "low-confidence",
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
            Self::LowConfidence {
                confidence,
                threshold,
                frames,
            } => write!(
                f,
                "registration confidence below {threshold:.3} for {frames} consecutive frames \
                 (last {confidence:.3})"
            ),
            Self::Stale { age_s, max_age_s } => write!(
                f,
                "newest usable measurement is {age_s:.3} s old (max {max_age_s:.3} s)"
            ),
            Self::RobotStateStale { age_s, max_age_s } => write!(
                f,
                "newest robot state is {age_s:.3} s old (max {max_age_s:.3} s)"
            ),
            Self::RobotMode { mode } => {
                write!(
                    f,
                    "the robot reports mode {mode:?}, which does not accept motion"
                )
            }
            Self::RobotFault => write!(f, "the robot sent a fault"),
            Self::CommandsNotApplied { sent, applied, max } => write!(
                f,
                "the robot applied command {applied}, {} behind the last sent ({sent}; max {max})",
                sent.saturating_sub(*applied)
            ),
            Self::Workspace { axis, value_m } => write!(
                f,
                "the robot is outside the workspace box ({} = {value_m:.4} m)",
                ["x", "y", "z"].get(*axis).copied().unwrap_or("?")
            ),
            Self::Excursion { value, max } => write!(
                f,
                "the robot is {value:.4} from its pose at the first start (max {max:.4})"
            ),
            Self::FollowingError {
                error_px,
                max_px,
                frames,
            } => write!(
                f,
                "following error above {max_px:.1} px for {frames} consecutive measurements \
                 (last {error_px:.1} px)"
            ),
            Self::EstimateOutOfBand {
                z0_m,
                theta0_rad,
                frames,
            } => write!(
                f,
                "{frames} consecutive depth estimates outside their bands (last Z0 {z0_m:.4} m, \
                 Θ0 {theta0_rad:.4} rad)"
            ),
            Self::LoopOverrun { ticks } => {
                write!(f, "{ticks} consecutive control ticks later than one period")
            }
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
    /// Confidence of the registration used (`vservo_vision::Registration::confidence`, 0..1:
    /// the block-wise correlation of the aligned images); NaN for a frame that could not be
    /// registered.
    pub confidence: f64,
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
    /// A new robot state, if the link received one since the last tick (its `time_us` on
    /// the daemon's clock, mapped on arrival).
    pub robot_state: Option<RobotState>,
    /// The robot sent a Fault message since the last tick.
    pub robot_fault: bool,
    /// This tick started more than one period late (the loop overran).
    pub late: bool,
    /// A measurement's tick between two slots of the schedule (the control thread runs one as
    /// soon as a measurement is published): `late` is not read, and the count of consecutive
    /// late ticks (`safety.max-late-ticks`) stays as the last slot left it.
    pub extra: bool,
}

impl TickInput {
    /// A tick at `now_us` with the link up and nothing new.
    #[must_use]
    pub fn at(now_us: u64) -> Self {
        Self {
            now_us,
            link_up: true,
            start: false,
            stop: false,
            measurement: None,
            robot_state: None,
            robot_fault: false,
            late: false,
            extra: false,
        }
    }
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
    /// The sequence number of `command` (the link's command sequence; unchanged when
    /// nothing is sent).
    pub seq: u64,
    /// Consecutive late ticks up to this one (0: on time).
    pub late_ticks: u32,
    /// `command` is the held one sent again (`paper` mode between frames), not one computed
    /// this tick.
    pub held: bool,
    /// The telemetry row of the tick.
    pub row: Row,
}

/// One control tick, as the telemetry records it (`crate::telemetry` writes and reads it).
///
/// `xi_ref` is the reference at the measurement's capture time (what the error is taken
/// against); `e = ξ_c − ξ_ref` (DESIGN.md §4). Times are µs on the daemon's clock
/// ([`vservo_proto::now_us`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Row {
    /// The tick's number (1 for the first), as in [`crate::Snapshot::tick`].
    pub tick: u64,
    /// When the tick ran, µs.
    pub t_us: u64,
    /// Reference time of the tick, s since the start of motion (0 before it).
    pub t_ref_s: f64,
    /// The daemon's state.
    pub state: State,
    /// ξ_ref at the measurement's capture time.
    pub xi_ref: [f64; 4],
    /// The newest measured ξ_c (zeros before the first).
    pub xi_c: [f64; 4],
    /// Capture time of `xi_c`, µs (0 before the first).
    pub capture_us: u64,
    /// e = ξ_c − ξ_ref (θ wrapped).
    pub error: [f64; 4],
    /// The commanded velocity V (m/s, m/s, m/s, rad/s) after limits.
    pub v: [f64; 4],
    /// POC peak of `xi_c`.
    pub peak: f64,
    /// Reference frame `xi_c` was registered against (0 = the key frame).
    pub relay: usize,
    /// Capture-to-command latency of the measurement in use, µs (0 before the first).
    pub latency_us: u64,
    /// Frame arrival to command, µs: the daemon's own share of `latency_us`.
    pub processing_us: u64,
    /// `Z0` in use, m.
    pub z0_m: f64,
    /// `Θ0` in use, rad.
    pub theta0_rad: f64,
    /// Whether a command was sent on this tick.
    pub sent: bool,
}

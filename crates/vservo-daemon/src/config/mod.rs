//! The daemon's configuration: strict TOML (unknown keys are errors), validated at start.
//!
//! `config/vservo.toml` in the repository documents every key with its unit and default; the
//! field docs here say the same. Relative paths are resolved against the config file's folder
//! ([`Config::resolve_paths`]).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::ConfigError;

mod rules;

pub use rules::MIN_TOKEN_LEN;

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Config {
    /// The reference trajectory to follow.
    pub reference: ReferenceConfig,
    /// Where the frames come from and the camera model.
    #[serde(default)]
    pub camera: CameraConfig,
    /// Registration settings.
    #[serde(default)]
    pub vision: VisionConfig,
    /// Control law, rates and limits.
    #[serde(default)]
    pub control: ControlConfig,
    /// Depth `Z0` and key yaw `Θ0` of the Jacobian (Eq. (12)), given or estimated (§5).
    #[serde(default)]
    pub depth: DepthConfig,
    /// The robot link.
    #[serde(default)]
    pub link: LinkConfig,
    /// The Universal Robots controller, for `link.kind = "ur-rtde"`.
    #[serde(default)]
    pub ur: vservo_rtde::UrConfig,
    /// Real-time priorities.
    #[serde(default)]
    pub realtime: RealtimeConfig,
    /// Telemetry CSV.
    #[serde(default)]
    pub telemetry: TelemetryConfig,
    /// The service layer: the `vservo ctl` socket.
    #[serde(default)]
    pub service: ServiceConfig,
    /// Safety limits: robot-state acceptance, speed, workspace, following error, estimate
    /// bands, control-loop health.
    #[serde(default)]
    pub safety: SafetyConfig,
}

/// `[reference]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ReferenceConfig {
    /// The reference trajectory file (`vservo extract` output). Required.
    pub file: PathBuf,
    /// The teaching video's frames: a folder of images, one per reference row, in name order
    /// (frame 0 = the key frame). Optional; without it the key image is the first frame the
    /// camera delivers and every frame is registered against that key only.
    #[serde(default)]
    pub frames: Option<PathBuf>,
}

/// Where camera frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum CameraSource {
    /// Frames streamed by the robot link (sim-robot's virtual camera).
    #[default]
    Sim,
    /// A folder of images played at the camera period.
    Replay,
    /// A Video4Linux2 device.
    V4l2,
}

/// Pixel format asked of a V4L2 device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum PixelFormat {
    /// 8-bit gray (`GREY`).
    Grey,
    /// Packed YUV 4:2:2 (`YUYV`); the luma is used.
    #[default]
    Yuyv,
}

/// `[camera]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct CameraConfig {
    /// `sim`, `replay` or `v4l2`. Default `sim`.
    pub source: CameraSource,
    /// Vision period, s: one frame registered per period (§6.2: 125 ms). Default 0.125.
    pub period_s: f64,
    /// Focal length f, px (Eq. (12)). Default 300.
    pub focal_length_px: f64,
    /// Registration size N: frames are centre-cropped to N×N px (§6: 256). Default 256.
    pub size_px: usize,
    /// `replay`: the folder of images to play. Required for `replay`.
    pub replay: Option<PathBuf>,
    /// `replay`: start again at the first frame after the last. Default false.
    pub replay_loop: bool,
    /// `v4l2`: the device. Default `/dev/video0`.
    pub device: PathBuf,
    /// `v4l2`: `grey` or `yuyv`. Default `yuyv`.
    pub pixel_format: PixelFormat,
    /// `v4l2`: capture width, px. Default 640.
    pub capture_width_px: u32,
    /// `v4l2`: capture height, px. Default 480.
    pub capture_height_px: u32,
    /// `v4l2`: the camera's own frame rate, Hz, (0, 1000] (`VIDIOC_S_PARM`; the daemon
    /// registers the newest frame once per `period-s`). At start-up the camera's automatic
    /// exposure, gain, white balance and focus are also switched to manual at their current
    /// values, each reported in the log. Default 30.
    pub frame_rate_hz: f64,
    /// Camera calibration: an OpenCV or ROS `camera_info` YAML (fx, fy, cx, cy, plumb-bob
    /// k1, k2, p1, p2, k3, and the image size it was made at). When set, every frame's
    /// registration window is undistorted through a remap table built at start-up, and its
    /// fx replaces `camera.focal-length-px` in the image Jacobian and the depth estimation.
    /// Frames of another size than the calibration's are bad frames. Default none.
    pub calibration: Option<PathBuf>,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            source: CameraSource::Sim,
            period_s: 0.125,
            focal_length_px: 300.0,
            size_px: 256,
            replay: None,
            replay_loop: false,
            device: PathBuf::from("/dev/video0"),
            pixel_format: PixelFormat::Yuyv,
            capture_width_px: 640,
            capture_height_px: 480,
            frame_rate_hz: 30.0,
            calibration: None,
        }
    }
}

/// `[vision]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct VisionConfig {
    /// Register against the reference frame nearest in time (needs `reference.frames`) and
    /// compose with its ξ_ref; false: always against the key. Default true.
    pub use_reference_frames: bool,
    /// When the registration against the nearest reference frame has a POC peak below this
    /// (or a confidence below `vservo_vision::CONFIDENCE_THRESHOLD`), the frame is also
    /// registered against the key and the more confident registration wins (0..1).
    /// Default 0.3.
    pub key_fallback_peak: f64,
    /// Measurements with a POC peak below this are not used for control or depth estimation
    /// (0..1). Default 0.05.
    pub min_peak: f64,
    /// Gauss-Newton refinement steps after POC (vservo-vision). Default 3.
    pub refine_iterations: usize,
    /// Register a frame from the previous frame's tracking error when that one was confident
    /// (`vservo_vision::Registrar::register_near`: rotation and scale from the prior instead of
    /// the log-polar POC, the full registration when the result is not confident). Default
    /// true.
    pub warm_start: bool,
    /// Fault injection for tests and diagnostics, s, 0..=10: the vision thread sleeps this
    /// long after each registration before publishing it, as if the vision step were that
    /// much slower (an overload test: frames are skipped and counted, the control thread keeps
    /// its rate). Never set it on a robot. Default 0.
    pub extra_delay_s: f64,
    /// Pixels to ignore (a gripper, a cable fixed in the view): a gray image where a value
    /// other than 0 marks a pixel to ignore, drawn on the camera's frames (their size, or the
    /// registration size; undistorted with `camera.calibration` when it has the frame's
    /// size, then centre-cropped like the frames). Used by the POC windowing and the
    /// refinement of every registration, in the reference frames and the camera's alike.
    /// Default none.
    pub mask: Option<PathBuf>,
    /// The camera's estimated tilt off the plane normal above which the log warns and `vservo
    /// ctl status` says so, degrees, (0, 90]: the 4-DOF model assumes the camera looks
    /// straight at the plane (estimated from the refined homographies with the focal length,
    /// `vservo_vision::Registration::mount_tilt_deg`). Default 2.
    pub max_tilt_deg: f64,
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self {
            use_reference_frames: true,
            key_fallback_peak: 0.3,
            min_peak: 0.05,
            refine_iterations: 3,
            warm_start: true,
            extra_delay_s: 0.0,
            mask: None,
            max_tilt_deg: 2.0,
        }
    }
}

/// How commands are computed and sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// The paper's §6 set-up: one command per camera frame, held until the next.
    Paper,
    /// A fast control tick: feedback on the newest measurement, feedforward evaluated every
    /// tick ahead by the robot's response lag plus the link latency.
    #[default]
    Preview,
}

/// What to do once the reference is over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum AtEnd {
    /// Keep servoing on the last reference sample (feedback only) until stopped.
    #[default]
    Hold,
    /// Servo on the last sample for `control.end-hold-s`, then send a stop and exit.
    Stop,
}

/// When motion begins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Start {
    /// For simulation only: the first start happens as soon as the link is up and the first
    /// good measurement arrived; later starts (after `Lost`, a link loss or a halt) need an
    /// explicit one. Never applies after a process restart (`vservo run` detects one with its
    /// run marker, [`crate::restart`]). Logs a warning.
    Immediate,
    /// Only after an explicit start ([`crate::Controller::start`], `vservo ctl start`).
    #[default]
    Command,
}

/// `[control]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct ControlConfig {
    /// `paper` or `preview`. Default `preview`.
    pub mode: Mode,
    /// Control tick period, s, 0.001..=1 (`preview`; `paper` sends one command per frame). A
    /// measurement also gets a tick as soon as it is published, between two periods' slots.
    /// Default 0.001.
    pub period_s: f64,
    /// Feedback gain λ, 1/s (§6.2: 1.5). Default 1.5.
    pub lambda: f64,
    /// Use the feedforward term of Eq. (7); false gives feedback only (Eq. (1)). Default true.
    pub feedforward: bool,
    /// The robot's velocity response lag, s (a first-order time constant). Default 0.05.
    pub response_lag_s: f64,
    /// One-way link latency, s, added to the preview lead. Default 0.0005.
    pub link_latency_s: f64,
    /// Velocity limits (vx, vy, vz m/s, ωz rad/s); the command is scaled, keeping its
    /// direction. Default [0.2, 0.2, 0.2, 1.0].
    pub max_velocity: [f64; 4],
    /// Acceleration limits (m/s², m/s², m/s², rad/s²). Default [2.0, 2.0, 2.0, 10.0].
    pub max_acceleration: [f64; 4],
    /// Each command's time-to-live at the robot, ms (the robot ramps to zero after it).
    /// Default 200.
    pub command_ttl_ms: u32,
    /// A running daemon whose newest usable measurement is older than this, s, stops (state
    /// `Lost`, zero velocity) until a new start. Default 0.5.
    pub max_measurement_age_s: f64,
    /// Tracking is lost when this many consecutive measurements have a POC peak below
    /// `lost-peak` or a registration confidence below `lost-confidence`: state `Lost`, zero
    /// velocity until a new start. 1..=1000. Default 3.
    pub lost_frames: u32,
    /// The POC peak (0..1) below which a measurement counts towards `lost-frames`.
    /// Default 0.1.
    pub lost_peak: f64,
    /// The registration confidence (0..1, the block-wise correlation of the aligned images)
    /// below which a measurement counts towards `lost-frames`. Unlike the peak it is not
    /// fooled by a pattern fixed in the view or a large occluder. Default 0.5
    /// (`vservo_vision::CONFIDENCE_THRESHOLD`, chosen on the registration banks).
    pub lost_confidence: f64,
    /// When motion begins: `command` (an explicit `vservo ctl start`) or `immediate`
    /// (simulation only; never after a process restart). `immediate` applies to the first
    /// start only: after `Lost`, a link loss or a `vservo ctl stop` motion resumes only on an
    /// explicit start. Default `command`.
    pub start: Start,
    /// After the reference: `hold` or `stop`. Default `hold`.
    pub at_end: AtEnd,
    /// With `at-end = "stop"`: how long to servo on the last sample before stopping, s.
    /// Default 0.5.
    pub end_hold_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Preview,
            period_s: 0.001,
            lambda: 1.5,
            feedforward: true,
            response_lag_s: 0.05,
            link_latency_s: 0.0005,
            max_velocity: [0.2, 0.2, 0.2, 1.0],
            max_acceleration: [2.0, 2.0, 2.0, 10.0],
            command_ttl_ms: 200,
            max_measurement_age_s: 0.5,
            lost_frames: 3,
            lost_peak: 0.1,
            lost_confidence: vservo_vision::CONFIDENCE_THRESHOLD,
            start: Start::Command,
            at_end: AtEnd::Hold,
            end_hold_s: 0.5,
        }
    }
}

/// How `Z0` (and `Θ0`) are obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DepthMethod {
    /// `depth.z0-m` as given.
    #[default]
    Given,
    /// RLS on the scale channel (§5.1, Eq. (14)).
    ScaleRls,
    /// RLS on the translation channel (§5.2, Eq. (15)), which also estimates `Θ0`.
    TranslationRls,
    /// The Kalman filter on `1/Z0` fusing both channels (the paper's suggested next step).
    Kalman,
}

/// `[depth]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct DepthConfig {
    /// `given`, `scale-rls`, `translation-rls` or `kalman`. Default `given`.
    pub method: DepthMethod,
    /// `Z0`, m: the key frame's depth (given), or the estimators' initial guess. Default 0.25.
    pub z0_m: f64,
    /// Standard deviation of the initial guess, m (estimators only). Default 1000 (no prior).
    pub z0_std_m: f64,
    /// `Θ0`, rad: the key frame's yaw in the robot's axes. Default 0.
    pub theta0_rad: f64,
    /// Estimate `Θ0` with the translation RLS (§5.2) instead of using `theta0-rad`.
    /// Default false.
    pub estimate_theta0: bool,
    /// RLS forgetting factor at the first update (§5.3: 0.95). Default 0.95.
    pub forgetting_lambda0: f64,
    /// RLS forgetting schedule: λ(k) = 1 − (1 − λ0)·ρ^k. Default 0.98.
    pub forgetting_rho: f64,
    /// Kalman: random walk of 1/Z0 per update, 1/m. Default 1e-5.
    pub kalman_process_std_inv_m: f64,
    /// Kalman: noise of a measured 1/κ. Default 1e-3.
    pub kalman_scale_std: f64,
    /// Kalman: noise of a measured ξx or ξy, px. Default 0.05.
    pub kalman_translation_std_px: f64,
    /// Image displacement since the first measurement below which no update is made, px.
    /// Default 2.
    pub min_displacement_px: f64,
}

impl Default for DepthConfig {
    fn default() -> Self {
        Self {
            method: DepthMethod::Given,
            z0_m: 0.25,
            z0_std_m: 1000.0,
            theta0_rad: 0.0,
            estimate_theta0: false,
            forgetting_lambda0: 0.95,
            forgetting_rho: 0.98,
            kalman_process_std_inv_m: 1e-5,
            kalman_scale_std: 1e-3,
            kalman_translation_std_px: 0.05,
            min_displacement_px: 2.0,
        }
    }
}

/// Which robot link the daemon drives (`link.kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LinkKind {
    /// `vservo`: a robot PC speaking `proto/PROTOCOL.md` at `link.robot` (sim-robot, the
    /// C reference implementation).
    #[default]
    Vservo,
    /// `ur-rtde`: a Universal Robots controller through RTDE and vservo's URScript program
    /// (the `[ur]` section).
    UrRtde,
}

impl<'de> Deserialize<'de> for LinkKind {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        // By hand, so that an unknown value names its key.
        let s = String::deserialize(d)?;
        match s.as_str() {
            "vservo" => Ok(Self::Vservo),
            "ur-rtde" => Ok(Self::UrRtde),
            other => Err(serde::de::Error::custom(format!(
                "link.kind = {other:?} is not a link: expected \"vservo\" or \"ur-rtde\""
            ))),
        }
    }
}

/// `[link]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct LinkConfig {
    /// `vservo` (the robot PC protocol at `robot`) or `ur-rtde` (a Universal Robots
    /// controller, configured in `[ur]`). Default `vservo`.
    pub kind: LinkKind,
    /// The robot PC, `host:port`. With `kind = "ur-rtde"` it is used only by
    /// `camera.source = "sim"`: the address that serves the camera frames over vservo's
    /// protocol (`sim-robot --ur`'s `--listen`); no command goes there. Default
    /// `127.0.0.1:7700`.
    pub robot: String,
    /// Name announced in the Hello. Default `vservo`.
    pub name: String,
    /// Heartbeat period, ms. Default 100.
    pub heartbeat_ms: u64,
    /// Connect timeout, ms. Default 1000.
    pub connect_timeout_ms: u64,
    /// The link is declared down when the robot has sent nothing (states, heartbeat replies)
    /// for this long, or a write has not completed in this time, ms: a pulled cable or a hung
    /// robot PC is noticed without waiting for TCP's own timeouts. Default 1000.
    pub silence_timeout_ms: u64,
    /// First reconnect delay, ms (doubles per failure). Default 100.
    pub reconnect_min_ms: u64,
    /// Largest reconnect delay, ms. Default 2000.
    pub reconnect_max_ms: u64,
    /// Largest payload accepted from the robot, bytes (a 256×256 frame is 65 568). Default
    /// 4194304.
    pub max_payload_bytes: u32,
    /// The robot's pre-shared key: a 32-byte file readable by the service user only (mode
    /// 0600; `vservo keygen FILE` writes one). Required (protocol version 2 authenticates both
    /// ends with it): `vservo run` (and `--check`) refuse to start without one (exit 78), and
    /// with one that group or others can read or write (exit 77). Not needed with `kind =
    /// "ur-rtde"` and a camera other than `sim` (no vservo-protocol connection). Default none.
    pub key_file: Option<PathBuf>,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            kind: LinkKind::Vservo,
            robot: "127.0.0.1:7700".into(),
            name: "vservo".into(),
            heartbeat_ms: 100,
            connect_timeout_ms: 1000,
            silence_timeout_ms: 1000,
            reconnect_min_ms: 100,
            reconnect_max_ms: 2000,
            max_payload_bytes: 4 << 20,
            key_file: None,
        }
    }
}

impl LinkConfig {
    /// Reads `key-file`, refusing one that group or others may read.
    ///
    /// # Errors
    /// [`ConfigError::Missing`] without a `key-file`, [`ConfigError::KeyFileMode`] for a file
    /// others can read, [`ConfigError::KeyFile`] for one that cannot be read or is not a key.
    pub fn key(&self) -> Result<vservo_proto::Psk, ConfigError> {
        let Some(path) = &self.key_file else {
            return Err(ConfigError::Missing {
                key: "link.key-file".into(),
                because: "by the authenticated link (protocol version 2)".into(),
            });
        };
        vservo_proto::read_key_file(path).map_err(|e| match e {
            vservo_proto::KeyError::Permissions { path, mode } => {
                ConfigError::KeyFileMode { path, mode }
            }
            other => ConfigError::KeyFile {
                key: "link.key-file".into(),
                message: other.to_string(),
            },
        })
    }
}

/// `[realtime]`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the control thread, 1..=99; 0 keeps the normal scheduler.
    /// Default 80.
    pub control_priority: u8,
    /// SCHED_FIFO priority of the vision thread, 0..=99. Default 70.
    pub vision_priority: u8,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            control_priority: 80,
            vision_priority: 70,
        }
    }
}

/// `[telemetry]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct TelemetryConfig {
    /// CSV file, one row per control tick; absent: no telemetry. Default absent.
    pub path: Option<PathBuf>,
    /// Rows buffered between the control thread and the writer; a full queue drops rows
    /// (counted, never blocking a tick). Default 16384.
    pub queue_rows: usize,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        Self {
            path: None,
            queue_rows: 16384,
        }
    }
}

/// `control.max-measurement-age-s` is at most this many camera periods.
pub const MAX_AGE_PERIODS: f64 = 8.0;

/// Largest λ·T_camera in paper mode (a monotone sampled loop).
pub const MAX_LAMBDA_T: f64 = 1.0;

/// The default `service.ctl-socket`.
pub const DEFAULT_CTL_SOCKET: &str = "/run/vservo/ctl.sock";

/// `[service]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct ServiceConfig {
    /// The Unix socket `vservo ctl` talks to (created mode 0660; a stale file is replaced;
    /// removed at exit). Default `/run/vservo/ctl.sock` (systemd's `RuntimeDirectory`).
    pub ctl_socket: PathBuf,
    /// Where `vservo run` keeps its run marker (`running`, written at start, removed on a
    /// clean exit): a marker found at start means the previous run died (crash, watchdog
    /// kill) and this is a restart, so `control.start = "immediate"` does not apply.
    /// Default: `$STATE_DIRECTORY` (systemd's `StateDirectory=`); without either (a manual
    /// run outside systemd) restarts cannot be detected, which is logged as a warning.
    pub state_dir: Option<PathBuf>,
    /// `host:port` serving Prometheus metrics at `/metrics` (e.g. `"127.0.0.1:9187"`; port 0
    /// picks a free one, logged). Off by default. See `vservo_daemon::http::metrics`.
    pub metrics_listen: Option<String>,
    /// `host:port` serving the live web view (e.g. `"127.0.0.1:8087"`; port 0 picks a free
    /// one, logged): the camera frame and its reference frame, the tracking error, Start and
    /// Stop. Off by default; needs `web-token-file`. See `vservo_daemon::http::web`.
    pub web_listen: Option<String>,
    /// The token the web view's Start and Stop need: a file (one line) readable by its owner
    /// and group only (mode 0640 or stricter; the package makes it root:vservo).
    pub web_token_file: Option<PathBuf>,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            ctl_socket: PathBuf::from(DEFAULT_CTL_SOCKET),
            state_dir: None,
            metrics_listen: None,
            web_listen: None,
            web_token_file: None,
        }
    }
}

/// `[safety]`: the limits that stop motion (state `Lost`, zero velocity on the tick) or cut
/// a command. See deploy/SAFETY.md for what they guarantee and what they do not.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct SafetyConfig {
    /// Running needs a robot state received within this, s, (0, 1]. Default 0.2.
    pub max_robot_state_age_s: f64,
    /// Running needs the robot's last applied command within this many commands of the last
    /// one sent, [1, 100000]. Default 100.
    pub max_unapplied_commands: u32,
    /// This many consecutive control ticks each later than one period: `Lost`, [1, 100000]
    /// (the schedule's slots; a measurement's tick between them neither counts nor clears).
    /// Default 20.
    pub max_late_ticks: u32,
    /// Largest linear speed |(vx, vy, vz)|, m/s, (0, 10]; the per-axis limits are
    /// `control.max-velocity`. Default 0.2.
    pub max_linear_speed_mps: f64,
    /// The workspace box in the robot's frame, lower corner (x, y, z), m. Default
    /// [-1, -1, 0.02].
    pub workspace_min_m: [f64; 3],
    /// The workspace box, upper corner (x, y, z), m. Default [1, 1, 2].
    pub workspace_max_m: [f64; 3],
    /// Largest distance |(x, y, z)| of the robot from its pose at the first start (the key
    /// pose), m, (0, 100]. Default 0.5.
    pub max_excursion_m: f64,
    /// Largest yaw of the robot away from its yaw at the first start, rad, (0, π].
    /// Default 1.5.
    pub max_excursion_rad: f64,
    /// Following-error bound on |ξxy_c − ξxy_ref|, px, (0, 10000]. Default 80.
    pub max_following_error_px: f64,
    /// This many consecutive measurements beyond `max-following-error-px`: `Lost`,
    /// [1, 1000]. Default 8.
    pub following_error_frames: u32,
    /// `Z0` estimates are accepted in [depth.z0-m / band, depth.z0-m × band], [1, 100].
    /// Default 4.
    pub z0_band: f64,
    /// `Θ0` estimates are accepted within this of `depth.theta0-rad`, rad, [0, π].
    /// Default 0.5.
    pub theta0_band_rad: f64,
    /// This many consecutive estimates rejected (outside the bands): `Lost`, [1, 1000].
    /// Default 8.
    pub estimate_reject_frames: u32,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            max_robot_state_age_s: 0.2,
            max_unapplied_commands: 100,
            max_late_ticks: 20,
            max_linear_speed_mps: 0.2,
            workspace_min_m: [-1.0, -1.0, 0.02],
            workspace_max_m: [1.0, 1.0, 2.0],
            max_excursion_m: 0.5,
            max_excursion_rad: 1.5,
            max_following_error_px: 80.0,
            following_error_frames: 8,
            z0_band: 4.0,
            theta0_band_rad: 0.5,
            estimate_reject_frames: 8,
        }
    }
}

impl Config {
    /// Parses TOML text (strict: unknown keys and wrong types are errors) and validates it.
    ///
    /// # Errors
    /// [`ConfigError::Parse`] or the first failed check of [`Config::validate`].
    pub fn parse(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.into(),
            message: e.to_string().trim_end().replace('\n', " | "),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads, parses and validates `path`, and resolves relative paths against its folder.
    ///
    /// # Errors
    /// [`ConfigError::Read`], [`ConfigError::Parse`] or a validation error.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let mut cfg = Self::parse(&text, &path.display().to_string())?;
        if let Some(dir) = path.parent() {
            cfg.resolve_paths(dir);
        }
        Ok(cfg)
    }

    /// Makes every relative path absolute against `dir` (the config file's folder).
    pub fn resolve_paths(&mut self, dir: &Path) {
        let fix = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = dir.join(&*p);
            }
        };
        fix(&mut self.reference.file);
        if let Some(p) = self.reference.frames.as_mut() {
            fix(p);
        }
        if let Some(p) = self.camera.replay.as_mut() {
            fix(p);
        }
        if let Some(p) = self.telemetry.path.as_mut() {
            fix(p);
        }
        fix(&mut self.service.ctl_socket);
        if let Some(p) = self.link.key_file.as_mut() {
            fix(p);
        }
        if let Some(p) = self.service.state_dir.as_mut() {
            fix(p);
        }
        if let Some(p) = self.service.web_token_file.as_mut() {
            fix(p);
        }
    }

    /// Whether a vservo-protocol connection is made, and so `link.key-file` is needed: the
    /// `vservo` link, or the `ur-rtde` link with the `sim` camera (whose frames come from
    /// `link.robot`). A `ur-rtde` link with a real camera speaks RTDE only, which has no key.
    #[must_use]
    pub fn needs_link_key(&self) -> bool {
        self.link.kind == LinkKind::Vservo || self.camera.source == CameraSource::Sim
    }

    /// The preview lead, s: how far ahead of now the feedforward term is evaluated in
    /// `preview` mode (response lag + link latency; a controller that reads commands once a
    /// cycle adds to it at run time, `ControlCore::set_controller_cycle_us`).
    #[must_use]
    pub fn preview_lead_s(&self) -> f64 {
        self.control.response_lag_s + self.control.link_latency_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lost_peak_below_min_peak_is_rejected_naming_both() {
        let err = Config::parse(
            "[reference]\nfile = \"r.csv\"\n[vision]\nmin-peak = 0.2\n[control]\nlost-peak = 0.1\n",
            "test",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("control.lost-peak") && err.contains("vision.min-peak"),
            "{err}"
        );
    }

    const MINIMAL: &str = "[reference]\nfile = \"ref.csv\"\n";

    #[test]
    fn minimal_config_takes_the_documented_defaults() {
        let cfg = Config::parse(MINIMAL, "t").unwrap();
        assert_eq!(cfg.control.mode, Mode::Preview);
        assert!((cfg.control.lambda - 1.5).abs() < 1e-12);
        assert!((cfg.camera.period_s - 0.125).abs() < 1e-12);
        assert!((cfg.control.period_s - 0.001).abs() < 1e-12);
        assert_eq!(cfg.camera.source, CameraSource::Sim);
        assert_eq!(cfg.depth.method, DepthMethod::Given);
    }

    #[test]
    fn link_kind_defaults_to_vservo_takes_ur_rtde_and_rejects_others_naming_the_key() {
        assert_eq!(
            Config::parse(MINIMAL, "t").unwrap().link.kind,
            LinkKind::Vservo
        );
        let text = format!(
            "{MINIMAL}[link]\nkind = \"ur-rtde\"\n[ur]\nhost = \"10.0.0.2\"\n\
             plane-rotation-rad = [3.141592653589793, 0.0, 0.0]\nacceleration-mps2 = 1.0\n"
        );
        let cfg = Config::parse(&text, "t").unwrap();
        assert_eq!(cfg.link.kind, LinkKind::UrRtde);
        assert_eq!(cfg.ur.host, "10.0.0.2");
        assert!((cfg.ur.acceleration_mps2 - 1.0).abs() < 1e-12);
        for bad in ["ur_rtde", "kuka", ""] {
            let text = format!("{MINIMAL}[link]\nkind = \"{bad}\"\n");
            let err = Config::parse(&text, "t").unwrap_err().to_string();
            assert!(
                err.contains("link.kind") && err.contains("\"ur-rtde\""),
                "{err}"
            );
        }
    }

    #[test]
    fn ur_section_is_validated_at_load_naming_the_key() {
        let text = format!("{MINIMAL}[ur]\nspeedl-time-s = 5.0\n");
        let err = Config::parse(&text, "t").unwrap_err().to_string();
        assert!(
            err.contains("ur.speedl-time-s") && err.contains("0.002..=0.1"),
            "{err}"
        );
        let text = format!("{MINIMAL}[ur]\nhost = \" \"\n");
        let err = Config::parse(&text, "t").unwrap_err().to_string();
        assert!(err.contains("ur.host"), "{err}");
        let text = format!("{MINIMAL}[ur]\nwatchdog = 3\n");
        let err = Config::parse(&text, "t").unwrap_err().to_string();
        assert!(err.contains("watchdog"), "{err}");
    }

    #[test]
    fn a_ur_link_needs_the_link_key_only_for_the_sim_camera() {
        let sim = format!("{MINIMAL}[link]\nkind = \"ur-rtde\"\n");
        let cfg = Config::parse(&sim, "t").unwrap();
        assert!(cfg.needs_link_key());
        let err = cfg.check_key_file().unwrap_err().to_string();
        assert!(err.contains("link.key-file"), "{err}");
        let v4l2 = format!("{sim}[camera]\nsource = \"v4l2\"\nsize-px = 256\n");
        let cfg = Config::parse(&v4l2, "t").unwrap();
        assert!(!cfg.needs_link_key());
        cfg.check_key_file().unwrap();
        let vservo = format!("{MINIMAL}[camera]\nsource = \"v4l2\"\nsize-px = 256\n");
        let cfg = Config::parse(&vservo, "t").unwrap();
        assert!(cfg.needs_link_key());
        assert!(cfg.check_key_file().is_err());
    }

    #[test]
    fn unknown_key_is_an_error_naming_it() {
        let text = format!("{MINIMAL}[control]\nlamda = 1.0\n");
        let err = Config::parse(&text, "t").unwrap_err().to_string();
        assert!(err.contains("lamda"), "{err}");
    }

    #[test]
    fn out_of_range_names_key_and_range() {
        let text = format!("{MINIMAL}[control]\nlambda = -1.0\n");
        let err = Config::parse(&text, "t").unwrap_err().to_string();
        assert!(
            err.contains("control.lambda") && err.contains("[0, 100]"),
            "{err}"
        );
        let text = format!("{MINIMAL}[control]\nperiod-s = 0.0001\n");
        let err = Config::parse(&text, "t").unwrap_err().to_string();
        assert!(
            err.contains("control.period-s") && err.contains("[0.001, 1]"),
            "{err}"
        );
    }

    #[test]
    fn vision_extra_delay_defaults_to_zero_and_is_range_checked() {
        let cfg = Config::parse(MINIMAL, "t").unwrap();
        assert!(cfg.vision.extra_delay_s.abs() < f64::EPSILON);
        let text = format!("{MINIMAL}[vision]\nextra-delay-s = 0.2\n");
        let cfg = Config::parse(&text, "t").unwrap();
        assert!((cfg.vision.extra_delay_s - 0.2).abs() < 1e-12);
        for bad in ["-0.1", "11.0", "nan"] {
            let text = format!("{MINIMAL}[vision]\nextra-delay-s = {bad}\n");
            let err = Config::parse(&text, "t").unwrap_err().to_string();
            assert!(
                err.contains("vision.extra-delay-s") && err.contains("[0, 10] s"),
                "{bad}: {err}"
            );
        }
    }

    #[test]
    fn replay_needs_a_folder() {
        let text = format!("{MINIMAL}[camera]\nsource = \"replay\"\n");
        let err = Config::parse(&text, "t").unwrap_err().to_string();
        assert!(err.contains("camera.replay"), "{err}");
    }

    #[test]
    fn the_shipped_config_parses() {
        let text = include_str!("../../../../config/vservo.toml");
        Config::parse(text, "config/vservo.toml").unwrap();
    }

    #[test]
    fn the_shipped_config_waits_for_an_operator_start() {
        let text = include_str!("../../../../config/vservo.toml");
        let cfg = Config::parse(text, "config/vservo.toml").unwrap();
        assert_eq!(cfg.control.start, Start::Command);
        assert!(
            text.lines()
                .all(|l| l.starts_with('#') || !l.contains("immediate")),
            "the shipped config must not set start = \"immediate\""
        );
        assert_eq!(
            Config::parse(MINIMAL, "t").unwrap().control.start,
            Start::Command
        );
    }

    fn rule_of(text: &str) -> String {
        match Config::parse(text, "t").unwrap_err() {
            ConfigError::Rule { rule, .. } => rule,
            other => panic!("not a rule: {other}"),
        }
    }

    #[test]
    fn lambda_50_in_paper_mode_breaks_the_stability_rule() {
        let text = format!("{MINIMAL}[control]\nmode = \"paper\"\nlambda = 50.0\n");
        assert_eq!(rule_of(&text), "lambda-times-camera-period-stable");
        let err = Config::parse(&text, "t").unwrap_err().to_string();
        assert!(
            err.contains("6.250") && err.contains("control.lambda"),
            "{err}"
        );
        // The paper's λ = 1.5 (λT = 0.19) is fine; preview mode is not sampled at T.
        Config::parse(
            &format!("{MINIMAL}[control]\nmode = \"paper\"\nlambda = 1.5\n"),
            "t",
        )
        .unwrap();
    }

    #[test]
    fn a_measurement_age_of_30_s_is_refused() {
        let text = format!("{MINIMAL}[control]\nmax-measurement-age-s = 30\n");
        let err = Config::parse(&text, "t").unwrap_err().to_string();
        assert!(err.contains("control.max-measurement-age-s"), "{err}");
        // In range but more than 8 camera periods: the rule.
        let text = format!("{MINIMAL}[control]\nmax-measurement-age-s = 1.5\n");
        assert_eq!(rule_of(&text), "measurement-age-within-camera-periods");
        let text = format!("{MINIMAL}[control]\nmax-measurement-age-s = 0.1\n");
        assert_eq!(rule_of(&text), "measurement-age-within-camera-periods");
    }

    #[test]
    fn a_ttl_not_longer_than_the_command_interval_is_refused() {
        let text = format!("{MINIMAL}[control]\nmode = \"paper\"\ncommand-ttl-ms = 100\n");
        assert_eq!(rule_of(&text), "ttl-longer-than-command-interval");
        let cfg = Config::parse(MINIMAL, "t").unwrap();
        assert!(cfg.check_robot_watchdog(250).is_ok());
        let err = cfg.check_robot_watchdog(150).unwrap_err().to_string();
        assert!(err.contains("ttl-within-robot-watchdog"), "{err}");
    }

    #[test]
    fn the_control_period_must_sit_well_inside_watchdogsec() {
        let cfg = Config::parse(MINIMAL, "t").unwrap();
        assert!(
            cfg.check_watchdog(std::time::Duration::from_secs(2))
                .is_ok()
        );
        let err = cfg
            .check_watchdog(std::time::Duration::from_millis(5))
            .unwrap_err()
            .to_string();
        assert!(err.contains("control-period-inside-watchdog"), "{err}");
    }
}

//! The daemon's configuration: strict TOML (unknown keys are errors), validated at start.
//!
//! `config/vservo.toml` in the repository documents every key with its unit and default; the
//! field docs here say the same. Relative paths are resolved against the config file's folder
//! ([`Config::resolve_paths`]).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::ConfigError;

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
    /// Depth `Z0` and key yaw `Θ0` of the Jacobian (Eq. 12), given or estimated (§5).
    #[serde(default)]
    pub depth: DepthConfig,
    /// The robot link.
    #[serde(default)]
    pub link: LinkConfig,
    /// Real-time priorities.
    #[serde(default)]
    pub realtime: RealtimeConfig,
    /// Telemetry CSV.
    #[serde(default)]
    pub telemetry: TelemetryConfig,
    /// The service layer: the `vservo ctl` socket.
    #[serde(default)]
    pub service: ServiceConfig,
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
    /// Focal length f, px (Eq. 12). Default 300.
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
    /// When the registration against the nearest reference frame has a POC peak below this,
    /// the frame is also registered against the key and the higher peak wins (0..1).
    /// Default 0.3.
    pub key_fallback_peak: f64,
    /// Measurements with a POC peak below this are not used for control or depth estimation
    /// (0..1). Default 0.05.
    pub min_peak: f64,
    /// Gauss-Newton refinement steps after POC (vservo-vision). Default 3.
    pub refine_iterations: usize,
    /// Fault injection for tests and diagnostics, s, 0..=10: the vision thread sleeps this
    /// long after each registration before publishing it, as if the vision step were that
    /// much slower (an overload test: frames are skipped and counted, the control thread keeps
    /// its rate). Never set it on a robot. Default 0.
    pub extra_delay_s: f64,
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self {
            use_reference_frames: true,
            key_fallback_peak: 0.3,
            min_peak: 0.05,
            refine_iterations: 3,
            extra_delay_s: 0.0,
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
    /// The first start happens as soon as the link is up and the first good measurement
    /// arrived; later starts (after `Lost`, a link loss or a halt) need an explicit one.
    #[default]
    Immediate,
    /// Only after an explicit start ([`crate::DaemonHandle::start`], `vservo ctl start`).
    Command,
}

/// `[control]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct ControlConfig {
    /// `paper` or `preview`. Default `preview`.
    pub mode: Mode,
    /// Control tick period, s, 0.001..=1 (`preview`; `paper` sends one command per frame but
    /// still checks for new frames at this period). Default 0.001.
    pub period_s: f64,
    /// Feedback gain λ, 1/s (§6.2: 1.5). Default 1.5.
    pub lambda: f64,
    /// Use the feedforward term of Eq. (7); false gives feedback only (Eq. 1). Default true.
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
    /// `lost-peak`: state `Lost`, zero velocity until a new start. 1..=1000. Default 3.
    pub lost_frames: u32,
    /// The POC peak (0..1) below which a measurement counts towards `lost-frames`.
    /// Default 0.1.
    pub lost_peak: f64,
    /// When motion begins: `immediate` or `command`. `immediate` applies to the first start
    /// only: after `Lost`, a link loss or a `vservo ctl stop` motion resumes only on an
    /// explicit start. Default `immediate`.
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
            start: Start::Immediate,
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
    /// RLS on the scale channel (§5.1, Eq. 14).
    ScaleRls,
    /// RLS on the translation channel (§5.2, Eq. 15), which also estimates `Θ0`.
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

/// `[link]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct LinkConfig {
    /// The robot PC, `host:port`. Default `127.0.0.1:7700`.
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
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            robot: "127.0.0.1:7700".into(),
            name: "vservo".into(),
            heartbeat_ms: 100,
            connect_timeout_ms: 1000,
            silence_timeout_ms: 1000,
            reconnect_min_ms: 100,
            reconnect_max_ms: 2000,
            max_payload_bytes: 4 << 20,
        }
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

/// The default `service.ctl-socket`.
pub const DEFAULT_CTL_SOCKET: &str = "/run/vservo/ctl.sock";

/// `[service]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, rename_all = "kebab-case", deny_unknown_fields)]
pub struct ServiceConfig {
    /// The Unix socket `vservo ctl` talks to (created mode 0660; a stale file is replaced;
    /// removed at exit). Default `/run/vservo/ctl.sock` (systemd's `RuntimeDirectory`).
    pub ctl_socket: PathBuf,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            ctl_socket: PathBuf::from(DEFAULT_CTL_SOCKET),
        }
    }
}

fn range_err(key: &str, value: impl std::fmt::Display, range: &str) -> ConfigError {
    ConfigError::OutOfRange {
        key: key.into(),
        value: value.to_string(),
        range: range.into(),
    }
}

/// Checks `lo <= v <= hi` (closed) and finiteness.
fn check(key: &str, v: f64, lo: f64, hi: f64, range: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(range_err(key, v, range))
    }
}

/// Checks `lo < v <= hi` and finiteness.
fn check_open(key: &str, v: f64, lo: f64, hi: f64, range: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v > lo && v <= hi {
        Ok(())
    } else {
        Err(range_err(key, v, range))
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
    }

    /// Checks every value against its allowed range; the error names the key and the range.
    ///
    /// # Errors
    /// The first [`ConfigError::OutOfRange`] or [`ConfigError::Missing`].
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = &self.camera;
        check_open("camera.period-s", c.period_s, 0.0, 10.0, "(0, 10] s")?;
        check_open(
            "camera.focal-length-px",
            c.focal_length_px,
            0.0,
            1e6,
            "(0, 1e6] px",
        )?;
        if !(32..=4096).contains(&c.size_px) {
            return Err(range_err("camera.size-px", c.size_px, "[32, 4096] px"));
        }
        if c.source == CameraSource::Replay && c.replay.is_none() {
            return Err(ConfigError::Missing {
                key: "camera.replay".into(),
                because: "when camera.source = \"replay\"".into(),
            });
        }
        if c.source == CameraSource::V4l2 {
            if c.capture_width_px < c.size_px as u32 {
                return Err(range_err(
                    "camera.capture-width-px",
                    c.capture_width_px,
                    "[camera.size-px, 65535] px",
                ));
            }
            if c.capture_height_px < c.size_px as u32 {
                return Err(range_err(
                    "camera.capture-height-px",
                    c.capture_height_px,
                    "[camera.size-px, 65535] px",
                ));
            }
        }
        let v = &self.vision;
        check(
            "vision.key-fallback-peak",
            v.key_fallback_peak,
            0.0,
            1.0,
            "[0, 1]",
        )?;
        check("vision.min-peak", v.min_peak, 0.0, 1.0, "[0, 1]")?;
        if v.refine_iterations > 20 {
            return Err(range_err(
                "vision.refine-iterations",
                v.refine_iterations,
                "[0, 20]",
            ));
        }
        check(
            "vision.extra-delay-s",
            v.extra_delay_s,
            0.0,
            10.0,
            "[0, 10] s",
        )?;
        let k = &self.control;
        check("control.period-s", k.period_s, 0.001, 1.0, "[0.001, 1] s")?;
        check("control.lambda", k.lambda, 0.0, 100.0, "[0, 100] 1/s")?;
        check(
            "control.response-lag-s",
            k.response_lag_s,
            0.0,
            1.0,
            "[0, 1] s",
        )?;
        check(
            "control.link-latency-s",
            k.link_latency_s,
            0.0,
            1.0,
            "[0, 1] s",
        )?;
        for (i, &x) in k.max_velocity.iter().enumerate() {
            check_open(
                &format!("control.max-velocity[{i}]"),
                x,
                0.0,
                10.0,
                "(0, 10] m/s or rad/s",
            )?;
        }
        for (i, &x) in k.max_acceleration.iter().enumerate() {
            check_open(
                &format!("control.max-acceleration[{i}]"),
                x,
                0.0,
                1000.0,
                "(0, 1000] m/s² or rad/s²",
            )?;
        }
        if !(1..=10_000).contains(&k.command_ttl_ms) {
            return Err(range_err(
                "control.command-ttl-ms",
                k.command_ttl_ms,
                "[1, 10000] ms",
            ));
        }
        check_open(
            "control.max-measurement-age-s",
            k.max_measurement_age_s,
            0.0,
            60.0,
            "(0, 60] s",
        )?;
        if !(1..=1000).contains(&k.lost_frames) {
            return Err(range_err(
                "control.lost-frames",
                k.lost_frames,
                "[1, 1000] frames",
            ));
        }
        check("control.lost-peak", k.lost_peak, 0.0, 1.0, "[0, 1]")?;
        // A frame too weak to be used must also count towards Lost, or a run of such frames
        // would neither steer nor stop the robot.
        if k.lost_peak < self.vision.min_peak {
            return Err(range_err(
                "control.lost-peak",
                k.lost_peak,
                &format!("[vision.min-peak = {}, 1]", self.vision.min_peak),
            ));
        }
        check(
            "control.end-hold-s",
            k.end_hold_s,
            0.0,
            3600.0,
            "[0, 3600] s",
        )?;
        let d = &self.depth;
        check_open("depth.z0-m", d.z0_m, 0.0, 1000.0, "(0, 1000] m")?;
        check_open("depth.z0-std-m", d.z0_std_m, 0.0, 1e6, "(0, 1e6] m")?;
        check(
            "depth.theta0-rad",
            d.theta0_rad,
            -std::f64::consts::PI,
            std::f64::consts::PI,
            "[-π, π] rad",
        )?;
        check_open(
            "depth.forgetting-lambda0",
            d.forgetting_lambda0,
            0.0,
            1.0,
            "(0, 1]",
        )?;
        check("depth.forgetting-rho", d.forgetting_rho, 0.0, 1.0, "[0, 1]")?;
        check(
            "depth.kalman-process-std-inv-m",
            d.kalman_process_std_inv_m,
            0.0,
            1e3,
            "[0, 1000] 1/m",
        )?;
        check_open(
            "depth.kalman-scale-std",
            d.kalman_scale_std,
            0.0,
            1.0,
            "(0, 1]",
        )?;
        check_open(
            "depth.kalman-translation-std-px",
            d.kalman_translation_std_px,
            0.0,
            100.0,
            "(0, 100] px",
        )?;
        check(
            "depth.min-displacement-px",
            d.min_displacement_px,
            0.0,
            1000.0,
            "[0, 1000] px",
        )?;
        let l = &self.link;
        if l.robot.trim().is_empty() || !l.robot.contains(':') {
            return Err(range_err(
                "link.robot",
                format!("{:?}", l.robot),
                "host:port",
            ));
        }
        if !(1..=60_000).contains(&l.heartbeat_ms) {
            return Err(range_err(
                "link.heartbeat-ms",
                l.heartbeat_ms,
                "[1, 60000] ms",
            ));
        }
        if l.silence_timeout_ms <= l.heartbeat_ms || l.silence_timeout_ms > 60_000 {
            return Err(range_err(
                "link.silence-timeout-ms",
                l.silence_timeout_ms,
                "(heartbeat-ms, 60000] ms",
            ));
        }
        if !(1..=60_000).contains(&l.connect_timeout_ms) {
            return Err(range_err(
                "link.connect-timeout-ms",
                l.connect_timeout_ms,
                "[1, 60000] ms",
            ));
        }
        if !(1..=60_000).contains(&l.reconnect_min_ms) {
            return Err(range_err(
                "link.reconnect-min-ms",
                l.reconnect_min_ms,
                "[1, 60000] ms",
            ));
        }
        if l.reconnect_max_ms < l.reconnect_min_ms || l.reconnect_max_ms > 600_000 {
            return Err(range_err(
                "link.reconnect-max-ms",
                l.reconnect_max_ms,
                "[link.reconnect-min-ms, 600000] ms",
            ));
        }
        if !(1024..=16 << 20).contains(&l.max_payload_bytes) {
            return Err(range_err(
                "link.max-payload-bytes",
                l.max_payload_bytes,
                "[1024, 16777216] bytes",
            ));
        }
        let r = &self.realtime;
        if r.control_priority > 99 {
            return Err(range_err(
                "realtime.control-priority",
                r.control_priority,
                "[0, 99]",
            ));
        }
        if r.vision_priority > 99 {
            return Err(range_err(
                "realtime.vision-priority",
                r.vision_priority,
                "[0, 99]",
            ));
        }
        if self.service.ctl_socket.as_os_str().is_empty() {
            return Err(range_err("service.ctl-socket", "\"\"", "a socket path"));
        }
        if !(16..=1 << 22).contains(&self.telemetry.queue_rows) {
            return Err(range_err(
                "telemetry.queue-rows",
                self.telemetry.queue_rows,
                "[16, 4194304] rows",
            ));
        }
        Ok(())
    }

    /// Checks that the files and devices the config names exist (the `--check` of `vservo
    /// run`), after [`Config::resolve_paths`].
    ///
    /// # Errors
    /// [`ConfigError::NoSuchFile`] naming the key.
    pub fn check_files(&self) -> Result<(), ConfigError> {
        let need = |key: &str, p: &Path| {
            if p.exists() {
                Ok(())
            } else {
                Err(ConfigError::NoSuchFile {
                    key: key.into(),
                    path: p.display().to_string(),
                })
            }
        };
        need("reference.file", &self.reference.file)?;
        if let Some(p) = &self.reference.frames {
            need("reference.frames", p)?;
        }
        match self.camera.source {
            CameraSource::Replay => {
                if let Some(p) = &self.camera.replay {
                    need("camera.replay", p)?;
                }
            }
            CameraSource::V4l2 => need("camera.device", &self.camera.device)?,
            CameraSource::Sim => {}
        }
        if let Some(p) = &self.telemetry.path {
            let dir = p.parent().filter(|d| !d.as_os_str().is_empty());
            if let Some(dir) = dir {
                need("telemetry.path (its folder)", dir)?;
            }
        }
        Ok(())
    }

    /// The preview lead, s: how far ahead of now the feedforward term is evaluated in
    /// `preview` mode (response lag + link latency).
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
        let text = include_str!("../../../config/vservo.toml");
        Config::parse(text, "config/vservo.toml").unwrap();
    }
}

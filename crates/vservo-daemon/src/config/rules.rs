//! The rules a [`Config`] must meet: each value's range, the cross-key rules (the control
//! law's limits against the camera period, the watchdogs, the safety envelope), and the checks
//! that need the file system (reference, frames, key file).

use std::path::Path;

use super::{CameraSource, Config, MAX_AGE_PERIODS, MAX_LAMBDA_T, Mode};
use crate::error::ConfigError;

fn range_err(key: &str, value: impl std::fmt::Display, range: &str) -> ConfigError {
    ConfigError::OutOfRange {
        key: key.into(),
        value: value.to_string(),
        range: range.into(),
    }
}

/// `Ok` when `p` exists, else [`ConfigError::NoSuchFile`] naming `key`.
fn need(key: &str, p: &Path) -> Result<(), ConfigError> {
    if p.exists() {
        Ok(())
    } else {
        Err(ConfigError::NoSuchFile {
            key: key.into(),
            path: p.display().to_string(),
        })
    }
}

/// Shortest web token accepted, characters.
pub const MIN_TOKEN_LEN: usize = 16;

/// A `host:port` listen address (`None` when unset).
fn listen_addr(key: &str, v: Option<&str>) -> Result<Option<std::net::SocketAddr>, ConfigError> {
    v.map(|text| {
        text.parse().map_err(|_| {
            range_err(
                key,
                format!("{text:?}"),
                "an IP address and port, e.g. \"127.0.0.1:9187\"",
            )
        })
    })
    .transpose()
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
    /// The checked `[ur]` section's plane-to-base map.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] naming the `ur.` key.
    pub fn ur_plane_map(&self) -> Result<vservo_rtde::PlaneMap, ConfigError> {
        use vservo_rtde::UrConfigError;
        self.ur.validate().map_err(|e| match e {
            UrConfigError::OutOfRange { key, value, range } => {
                range_err(&format!("ur.{key}"), value, range)
            }
            UrConfigError::EmptyHost => range_err("ur.host", "\"\"", "a host name or address"),
            other => range_err("ur", other, "see the [ur] documentation"),
        })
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
        check_open(
            "camera.frame-rate-hz",
            self.camera.frame_rate_hz,
            0.0,
            1000.0,
            "(0, 1000] Hz",
        )?;
        check_open(
            "vision.max-tilt-deg",
            v.max_tilt_deg,
            0.0,
            90.0,
            "(0, 90] degrees",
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
            2.0,
            "(0, 2] s",
        )?;
        if !(1..=1000).contains(&k.lost_frames) {
            return Err(range_err(
                "control.lost-frames",
                k.lost_frames,
                "[1, 1000] frames",
            ));
        }
        check("control.lost-peak", k.lost_peak, 0.0, 1.0, "[0, 1]")?;
        check(
            "control.lost-confidence",
            k.lost_confidence,
            0.0,
            1.0,
            "[0, 1]",
        )?;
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
        self.validate_safety()?;
        // Checked whatever the link kind, so a bad [ur] block is found before it is used.
        self.ur_plane_map()?;
        self.cross_check()?;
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
        self.validate_http()?;
        if !(16..=1 << 22).contains(&self.telemetry.queue_rows) {
            return Err(range_err(
                "telemetry.queue-rows",
                self.telemetry.queue_rows,
                "[16, 4194304] rows",
            ));
        }
        Ok(())
    }

    fn validate_safety(&self) -> Result<(), ConfigError> {
        let s = &self.safety;
        check_open(
            "safety.max-robot-state-age-s",
            s.max_robot_state_age_s,
            0.0,
            1.0,
            "(0, 1] s",
        )?;
        let counts = [
            (
                "safety.max-unapplied-commands",
                s.max_unapplied_commands,
                100_000,
            ),
            ("safety.max-late-ticks", s.max_late_ticks, 100_000),
            (
                "safety.following-error-frames",
                s.following_error_frames,
                1000,
            ),
            (
                "safety.estimate-reject-frames",
                s.estimate_reject_frames,
                1000,
            ),
        ];
        for (key, v, hi) in counts {
            if !(1..=hi).contains(&v) {
                return Err(range_err(key, v, &format!("[1, {hi}]")));
            }
        }
        check_open(
            "safety.max-linear-speed-mps",
            s.max_linear_speed_mps,
            0.0,
            10.0,
            "(0, 10] m/s",
        )?;
        for i in 0..3 {
            let (lo, hi) = (s.workspace_min_m[i], s.workspace_max_m[i]);
            check(
                &format!("safety.workspace-min-m[{i}]"),
                lo,
                -100.0,
                100.0,
                "[-100, 100] m",
            )?;
            if !(hi.is_finite() && hi > lo && hi <= 100.0) {
                return Err(range_err(
                    &format!("safety.workspace-max-m[{i}]"),
                    hi,
                    "(safety.workspace-min-m, 100] m",
                ));
            }
        }
        check_open(
            "safety.max-excursion-m",
            s.max_excursion_m,
            0.0,
            100.0,
            "(0, 100] m",
        )?;
        check_open(
            "safety.max-excursion-rad",
            s.max_excursion_rad,
            0.0,
            std::f64::consts::PI,
            "(0, π] rad",
        )?;
        check_open(
            "safety.max-following-error-px",
            s.max_following_error_px,
            0.0,
            1e4,
            "(0, 10000] px",
        )?;
        check("safety.z0-band", s.z0_band, 1.0, 100.0, "[1, 100]")?;
        check(
            "safety.theta0-band-rad",
            s.theta0_band_rad,
            0.0,
            std::f64::consts::PI,
            "[0, π] rad",
        )
    }

    /// The rules between keys: each error names the rule.
    fn cross_check(&self) -> Result<(), ConfigError> {
        let k = &self.control;
        let t_cam = self.camera.period_s;
        let rule = |rule: &str, detail: String| {
            Err(ConfigError::Rule {
                rule: rule.into(),
                detail,
            })
        };
        // A measurement is replaced every camera period: an age bound below one period makes
        // every measurement stale before the next, one of many periods lets the robot drive
        // blind for that long.
        if k.max_measurement_age_s < t_cam || k.max_measurement_age_s > MAX_AGE_PERIODS * t_cam {
            return rule(
                "measurement-age-within-camera-periods",
                format!(
                    "control.max-measurement-age-s = {} s must be within [1, {MAX_AGE_PERIODS}] \
                     camera periods (camera.period-s = {t_cam} s): [{t_cam}, {}] s",
                    k.max_measurement_age_s,
                    MAX_AGE_PERIODS * t_cam
                ),
            );
        }
        // Paper mode samples the loop at the camera period: e(k+1) = (1 − λT) e(k) (Eq. (1)
        // held for T) is monotone for λT <= 1 and unstable beyond 2.
        let lt = k.lambda * t_cam;
        if k.mode == Mode::Paper && lt > MAX_LAMBDA_T {
            return rule(
                "lambda-times-camera-period-stable",
                format!(
                    "control.lambda × camera.period-s = {} × {t_cam} = {lt:.3} exceeds \
                     {MAX_LAMBDA_T} in paper mode (the sampled loop overshoots beyond 1, is \
                     unstable beyond 2)",
                    k.lambda
                ),
            );
        }
        let interval_s = match k.mode {
            Mode::Paper => t_cam,
            Mode::Preview => k.period_s,
        };
        if f64::from(k.command_ttl_ms) * 1e-3 <= interval_s {
            return rule(
                "ttl-longer-than-command-interval",
                format!(
                    "control.command-ttl-ms = {} ms must exceed the command interval ({} ms in \
                     {:?} mode), or every command expires before the next",
                    k.command_ttl_ms,
                    interval_s * 1e3,
                    k.mode
                ),
            );
        }
        Ok(())
    }

    /// Checks the control period against systemd's `WatchdogSec` (`watchdog`): the period
    /// must be at most a tenth of it, so a loop that keeps its period pings well in time.
    ///
    /// # Errors
    /// [`ConfigError::Rule`] `control-period-inside-watchdog`.
    pub fn check_watchdog(&self, watchdog: std::time::Duration) -> Result<(), ConfigError> {
        let late = self.control.period_s * f64::from(self.safety.max_late_ticks);
        if self.control.period_s * 10.0 > watchdog.as_secs_f64()
            || late > watchdog.as_secs_f64() / 2.0
        {
            return Err(ConfigError::Rule {
                rule: "control-period-inside-watchdog".into(),
                detail: format!(
                    "control.period-s = {} s must be at most WatchdogSec/10 and \
                     period × safety.max-late-ticks = {late} s at most WatchdogSec/2 \
                     (WatchdogSec = {:?})",
                    self.control.period_s, watchdog
                ),
            });
        }
        Ok(())
    }

    /// Checks the command TTL against the robot's announced command watchdog.
    ///
    /// # Errors
    /// [`ConfigError::Rule`] `ttl-within-robot-watchdog`.
    pub fn check_robot_watchdog(&self, watchdog_ms: u32) -> Result<(), ConfigError> {
        if watchdog_ms > 0 && self.control.command_ttl_ms > watchdog_ms {
            return Err(ConfigError::Rule {
                rule: "ttl-within-robot-watchdog".into(),
                detail: format!(
                    "control.command-ttl-ms = {} ms exceeds the robot's command watchdog \
                     ({watchdog_ms} ms): a lost link would keep the robot moving longer than \
                     its own watchdog allows",
                    self.control.command_ttl_ms
                ),
            });
        }
        Ok(())
    }

    /// `service.metrics-listen`, `service.web-listen` and `service.web-token-file`.
    fn validate_http(&self) -> Result<(), ConfigError> {
        let sv = &self.service;
        let metrics = listen_addr("service.metrics-listen", sv.metrics_listen.as_deref())?;
        let web = listen_addr("service.web-listen", sv.web_listen.as_deref())?;
        if let (Some(m), Some(w)) = (metrics, web)
            && m == w
            && m.port() != 0
        {
            return Err(ConfigError::Rule {
                rule: "metrics-and-web-on-different-ports".into(),
                detail: format!("service.metrics-listen and service.web-listen are both {m}"),
            });
        }
        if web.is_some() && sv.web_token_file.is_none() {
            return Err(ConfigError::Missing {
                key: "service.web-token-file".into(),
                because:
                    "by service.web-listen (the web view's Start and Stop need a token); write \
                          a random line to a file of mode 0640"
                        .into(),
            });
        }
        Ok(())
    }

    /// Reads `service.web-token-file` (after [`Config::resolve_paths`]): its first line,
    /// at least [`MIN_TOKEN_LEN`] characters, from a file others cannot read.
    ///
    /// # Errors
    /// [`ConfigError::Missing`] when unset, [`ConfigError::SecretFileMode`] for a file others
    /// may read or write, [`ConfigError::KeyFile`] for one that cannot be read or is too short.
    pub fn web_token(&self) -> Result<String, ConfigError> {
        use std::os::unix::fs::PermissionsExt;
        const KEY: &str = "service.web-token-file";
        let Some(path) = &self.service.web_token_file else {
            return Err(ConfigError::Missing {
                key: KEY.into(),
                because: "by service.web-listen".into(),
            });
        };
        need(KEY, path)?;
        let bad = |message: String| ConfigError::KeyFile {
            key: KEY.into(),
            message: format!("{}: {message}", path.display()),
        };
        let meta = std::fs::metadata(path).map_err(|e| bad(e.to_string()))?;
        let mode = meta.permissions().mode() & 0o7777;
        if mode & 0o007 != 0 {
            return Err(ConfigError::SecretFileMode {
                key: KEY.into(),
                path: path.display().to_string(),
                mode,
            });
        }
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let token = text.lines().next().unwrap_or("").trim().to_owned();
        if token.chars().count() < MIN_TOKEN_LEN {
            return Err(bad(format!(
                "the token (its first line) has {} characters, at least {MIN_TOKEN_LEN} are \
                 needed (e.g. `head -c 24 /dev/urandom | base64`)",
                token.chars().count()
            )));
        }
        // An HTTP header carries it: printable ASCII without spaces.
        if !token.chars().all(|c| c.is_ascii_graphic()) {
            return Err(bad(
                "the token must be printable ASCII without spaces (it travels in an HTTP \
                 header), e.g. `head -c 24 /dev/urandom | base64`"
                    .into(),
            ));
        }
        Ok(token)
    }

    /// Checks that the files and devices the config names exist (the `--check` of `vservo
    /// run`), after [`Config::resolve_paths`]; the key file is [`Config::check_key_file`]'s.
    ///
    /// # Errors
    /// [`ConfigError::NoSuchFile`] naming the key.
    pub fn check_files(&self) -> Result<(), ConfigError> {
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
        if let Some(p) = &self.camera.calibration {
            need("camera.calibration", p)?;
        }
        if let Some(p) = &self.vision.mask {
            need("vision.mask", p)?;
        }
        if let Some(p) = &self.telemetry.path {
            let dir = p.parent().filter(|d| !d.as_os_str().is_empty());
            if let Some(dir) = dir {
                need("telemetry.path (its folder)", dir)?;
            }
        }
        Ok(())
    }

    /// Checks that `link.key-file` is set, exists and is a key only its owner can read, where
    /// one is needed ([`Config::needs_link_key`]; otherwise `Ok` without looking). A
    /// separate step from [`Config::check_files`]: the key is provisioned on the machine
    /// (`vservo keygen`), not shipped with the configuration, so `vservo run --check` only
    /// warns about a missing one while `vservo run` refuses to start.
    ///
    /// # Errors
    /// [`ConfigError::Missing`], [`ConfigError::NoSuchFile`], [`ConfigError::KeyFileMode`] or
    /// [`ConfigError::KeyFile`].
    pub fn check_key_file(&self) -> Result<(), ConfigError> {
        if !self.needs_link_key() {
            return Ok(());
        }
        match &self.link.key_file {
            Some(p) => need("link.key-file", p)?,
            None => {
                return Err(ConfigError::Missing {
                    key: "link.key-file".into(),
                    because: "by the authenticated link (protocol version 2); create the \
                              robot's key with `vservo keygen FILE` and copy it to the robot PC"
                        .into(),
                });
            }
        }
        self.link.key()?;
        Ok(())
    }
}

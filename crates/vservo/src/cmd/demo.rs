//! `vservo demo`: the whole system on one machine, the paper's §6 experiment in closed loop.
//!
//! 1. **Teach**: renders a teaching video with sim-robot's virtual camera along a smooth motion
//!    from the key pose ([`trajectory::Trajectory`]), and extracts the reference ξ_ref(t) from
//!    it with `vservo-reference` (key and relay frames, zero-phase smoothed dξ_ref/dt).
//! 2. **Run** three times from the key pose, each against a fresh in-process sim-robot on a
//!    loopback port (the real TCP link and wire format), with the daemon's threads started as a
//!    library: λ = 1.5, 125 ms camera with 30 ms latency and sensor noise, Z0 estimated online:
//!    - `feedback`: Eq. (1), one command per frame (`control.mode = "paper"`, no feedforward);
//!    - `feedforward`: Eq. (7) in the paper's mode (one command per frame, held);
//!    - `preview`: Eq. (7) in vservo's default mode (1 ms control tick, feedforward evaluated
//!      ahead by the robot's lag).
//! 3. **Measure** each run against the simulator's *true* pose (its pose log, converted to
//!    features with DESIGN.md §1 relative to the key pose), not against the daemon's own
//!    measurement: RMS and max of `ξ_true(t) − ξ_ref(t)` per component after the start-up
//!    transient ([`vservo_testkit::analysis`], the code the end-to-end tests check). Prints a
//!    table; writes figures, telemetry, pose logs and `summary.json`.
//!
//! Settings: `config/demo.toml`, compiled in (`--config` reads another copy).
//!
//! `--reference FILE` skips teaching and follows an existing reference. The daemon registers
//! camera frames against the teaching frames, so it also needs them: `--frames PATH` (a folder
//! of images, a Y4M file or a video, one frame per reference row), by default the `teach/`
//! folder next to FILE (what a previous `vservo demo` wrote). Without frames, the first camera
//! frame becomes the key. Either way the reference must have been taught over the same texture
//! (`--texture`) starting at demo.toml's `teach.key-pose`, which is where the runs start and
//! what the true features are taken relative to.

mod figures;
mod teach;
mod trajectory;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use serde::Deserialize;
use sim_robot::loopback::Loopback;
use sim_robot::render::{Camera, Texture};
use sim_robot::server::SimConfig;
use vservo_control::Pose;
use vservo_daemon::config::{AtEnd, CameraSource, Mode};
use vservo_daemon::vision::ReferenceFrames;
use vservo_daemon::{Config, Daemon, Options};
use vservo_reference::Reference;

use sim_robot::pose_log::PoseLog;
use vservo_daemon::telemetry;
use vservo_testkit::analysis::{self, Stats};

pub use self::trajectory::Trajectory;
use figures::write_figures;
use teach::{load_taught, teach};

/// The built-in settings (config/demo.toml).
const DEFAULT_SETTINGS: &str = include_str!("../../../../config/demo.toml");

/// Command-line arguments of `vservo demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The taught motion (default: demo.toml's `teach.trajectory`, spiral).
    #[arg(long, value_enum)]
    pub trajectory: Option<Trajectory>,
    /// Length of the teaching video, s, (0, 120] and longer than the start-up transient
    /// (default: demo.toml's `teach.duration-s`, 10).
    #[arg(long, value_parser = super::positive_up_to(120.0))]
    pub duration: Option<f64>,
    /// Texture image for the plane (any format the `image` crate reads; `sim.texel-m` metres
    /// per texel). Default: the built-in procedural texture.
    #[arg(long)]
    pub texture: Option<PathBuf>,
    /// Follow this reference file instead of teaching a new one (see the module docs: needs
    /// the same texture and key pose; the teaching frames come from --frames).
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// With --reference: the teaching frames (folder, Y4M or video), one per reference row.
    /// Default: `teach/` next to the reference file, if present.
    #[arg(long, requires = "reference")]
    pub frames: Option<PathBuf>,
    /// Output folder (created). Default: a new `vservo-demo-YYYYmmdd-HHMMSS` (UTC) folder in
    /// the current directory.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Demo settings (TOML, as config/demo.toml). Default: the built-in copy.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run the loop under a real camera's nuisances (sim-robot's `--realism`: a light
    /// dimming to 65 % and back with a turning shading ramp, 20 ms exposure blur from the
    /// arm's velocity, a hand crossing the view for 2 s every 10 s, JPEG quality 60). The
    /// teaching video stays clean: the reference was taught in good conditions.
    #[arg(long)]
    pub realism: bool,
}

/// demo.toml.
#[derive(Debug, Clone, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
struct Settings {
    teach: Teach,
    sim: Sim,
    analysis: Analysis,
    daemon: toml::Table,
    /// `--realism` (not a demo.toml key).
    #[serde(skip)]
    realism: bool,
}

/// demo.toml `[teach]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
struct Teach {
    trajectory: Trajectory,
    duration_s: f64,
    period_s: f64,
    key_pose: [f64; 4],
    filter: String,
    noise_seed: u64,
}

/// demo.toml `[sim]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
struct Sim {
    texture_seed: u64,
    texel_m: f64,
    focal_length_px: f64,
    size_px: usize,
    supersample: usize,
    noise_gray: f64,
    capture_latency_s: f64,
    lag_s: f64,
    seed: u64,
}

/// demo.toml `[analysis]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
struct Analysis {
    transient_s: f64,
    timeout_margin_s: f64,
}

impl Settings {
    fn parse(text: &str, origin: &str) -> anyhow::Result<Self> {
        let s: Self =
            toml::from_str(text).with_context(|| format!("{origin}: bad demo settings"))?;
        let t = &s.teach;
        if !(t.duration_s > 0.0 && t.duration_s <= 120.0) {
            bail!(
                "{origin}: teach.duration-s must be in (0, 120], not {}",
                t.duration_s
            );
        }
        if !(t.period_s > 0.0 && t.period_s <= 1.0) {
            bail!(
                "{origin}: teach.period-s must be in (0, 1], not {}",
                t.period_s
            );
        }
        if !(t.key_pose.iter().all(|v| v.is_finite()) && t.key_pose[2] > 0.0) {
            bail!("{origin}: teach.key-pose needs finite values and Z > 0");
        }
        if !(s.analysis.transient_s >= 0.0 && s.analysis.transient_s < t.duration_s) {
            bail!(
                "{origin}: analysis.transient-s ({}) must be in [0, teach.duration-s)",
                s.analysis.transient_s
            );
        }
        Ok(s)
    }

    fn key(&self) -> Pose {
        let k = self.teach.key_pose;
        Pose::new(k[0], k[1], k[2], k[3])
    }

    fn camera(&self) -> Camera {
        Camera {
            width: self.sim.size_px,
            height: self.sim.size_px,
            focal_px: self.sim.focal_length_px,
            supersample: self.sim.supersample,
            noise_sigma: self.sim.noise_gray,
        }
    }
}

/// The three runs: name, mode, feedforward, label.
const RUNS: [(&str, Mode, bool, &str); 3] = [
    ("feedback", Mode::Paper, false, "feedback only (Eq. (1))"),
    (
        "feedforward",
        Mode::Paper,
        true,
        "feedforward, paper mode (Eq. (7))",
    ),
    ("preview", Mode::Preview, true, "feedforward, preview mode"),
];

/// The teaching material: the reference, its frames, and the truth when the demo taught it.
struct Taught {
    reference: Reference,
    frames: Option<ReferenceFrames>,
    /// Whether the demo rendered the video (so the teaching poses are known).
    rendered: bool,
    relays: usize,
}

/// One finished run.
struct RunResult {
    name: &'static str,
    label: &'static str,
    stats: Stats,
    z0_m: f64,
    tracking: analysis::Tracking,
    frames_processed: u64,
    vision_errors: u64,
    wall_s: f64,
}

/// Days since 1970-01-01 to (year, month, day), proleptic Gregorian (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// `vservo-demo-YYYYmmdd-HHMMSS` (UTC) in the current directory, with a suffix if taken.
fn default_out() -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (y, mo, d) = civil_from_days((secs / 86_400) as i64);
    let s = secs % 86_400;
    let base = format!(
        "vservo-demo-{y:04}{mo:02}{d:02}-{:02}{:02}{:02}",
        s / 3600,
        s / 60 % 60,
        s % 60
    );
    let mut out = PathBuf::from(&base);
    let mut k = 2;
    while out.exists() {
        out = PathBuf::from(format!("{base}-{k}"));
        k += 1;
    }
    out
}

/// The link key of the demo's robot and daemon, `out/link.key`: created (mode 0600) on first
/// use, read after.
fn demo_key(out: &Path) -> anyhow::Result<vservo_proto::Psk> {
    let path = out.join("link.key");
    let key = if path.exists() {
        vservo_proto::read_key_file(&path)?
    } else {
        vservo_proto::write_new_key_file(&path)?
    };
    Ok(key)
}

/// The daemon's configuration of one run: demo.toml's `[daemon]` plus the demo's settings.
fn daemon_config(
    s: &Settings,
    out: &Path,
    name: &str,
    mode: Mode,
    feedforward: bool,
    robot: &str,
) -> anyhow::Result<Config> {
    let mut table = s.daemon.clone();
    let mut reference = toml::Table::new();
    reference.insert(
        "file".into(),
        out.join("reference.csv").display().to_string().into(),
    );
    table.insert("reference".into(), reference.into());
    let text = toml::to_string(&table).context("demo.toml [daemon]")?;
    let mut cfg =
        Config::parse(&text, "demo settings [daemon]").map_err(|e| anyhow::anyhow!("{e}"))?;
    cfg.camera.source = CameraSource::Sim;
    cfg.camera.period_s = s.teach.period_s;
    cfg.camera.focal_length_px = s.sim.focal_length_px;
    cfg.camera.size_px = s.sim.size_px;
    cfg.control.mode = mode;
    cfg.control.feedforward = feedforward;
    cfg.control.at_end = AtEnd::Stop;
    cfg.link.robot = robot.to_owned();
    cfg.link.key_file = Some(out.join("link.key"));
    cfg.telemetry.path = Some(out.join(format!("telemetry-{name}.csv")));
    cfg.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(cfg)
}

/// One run against a fresh in-process sim-robot.
fn run_once(
    s: &Settings,
    texture: &Texture,
    taught: &Taught,
    out: &Path,
    grid: &[f64],
    (name, mode, feedforward, label): (&'static str, Mode, bool, &'static str),
) -> anyhow::Result<RunResult> {
    let started = Instant::now();
    let pose_log = out.join(format!("pose-{name}.csv"));
    let mut sim = SimConfig::with_texture(texture.clone(), demo_key(out)?);
    sim.initial_pose = vservo_testkit::wire_pose(&s.key());
    sim.camera = s.camera();
    sim.camera_period_s = s.teach.period_s;
    sim.capture_latency_s = s.sim.capture_latency_s;
    sim.robot.lag_s = s.sim.lag_s;
    sim.seed = s.sim.seed;
    sim.pose_log = Some(pose_log.clone());
    if s.realism {
        sim.nuisances = sim_robot::realism::Nuisances::realism();
    }
    let robot = Loopback::start(sim).context("cannot start sim-robot on loopback")?;
    let addr = robot.addr();

    let cfg = daemon_config(s, out, name, mode, feedforward, &addr.to_string())?;
    let telemetry = cfg.telemetry.path.clone().unwrap_or_default();
    let frames = taught.frames.clone();
    let handle = Daemon::start(
        cfg,
        Options {
            reference: Some(taught.reference.clone()),
            frames,
            ..Options::default()
        },
    )?;
    let limit = Duration::from_secs_f64(taught.reference.duration() + s.analysis.timeout_margin_s);
    let mut timed_out = false;
    while !handle.is_finished() {
        if started.elapsed() > limit && !timed_out {
            timed_out = true;
            handle.controller().stop();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let summary = handle.wait()?;
    robot.stop().context("sim-robot")?;
    if timed_out {
        bail!(
            "run {name} did not finish within {:.0} s (state {})",
            limit.as_secs_f64(),
            summary.final_state.as_str()
        );
    }

    let log = PoseLog::load(&pose_log)?;
    let rows = telemetry::read(&telemetry)?;
    let start_us = telemetry::motion_start_us(&rows)
        .with_context(|| format!("{}: the daemon never reached Running", telemetry.display()))?;
    let window = (s.analysis.transient_s, taught.reference.end());
    let tracking = analysis::tracking(
        grid,
        &taught.reference,
        &log,
        start_us,
        &s.key(),
        s.sim.focal_length_px,
        window,
    );
    Ok(RunResult {
        name,
        label,
        stats: tracking.stats,
        z0_m: summary.z0_m,
        tracking,
        frames_processed: summary.frames_processed,
        vision_errors: summary.vision_errors,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

fn stats_json(s: &Stats) -> serde_json::Value {
    let obj = |v: [f64; 4]| serde_json::json!({"xi_x": v[0], "xi_y": v[1], "inv_kappa": v[2], "theta": v[3]});
    serde_json::json!({"rms": obj(s.rms), "max": obj(s.max)})
}

/// Logs warnings and errors to stderr (RUST_LOG overrides), so the daemon's and sim-robot's
/// info lines do not drown the table.
fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init()
        .ok();
}

/// Runs `vservo demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let started = Instant::now();
    init_logging();
    let mut s = match &args.config {
        Some(p) => Settings::parse(
            &std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?,
            &p.display().to_string(),
        )?,
        None => Settings::parse(DEFAULT_SETTINGS, "built-in config/demo.toml")?,
    };
    if let Some(t) = args.trajectory {
        s.teach.trajectory = t;
    }
    s.realism = args.realism;
    if let Some(d) = args.duration {
        if !(d > s.analysis.transient_s && d <= 120.0) {
            bail!(
                "--duration {d}: must exceed the start-up transient ({} s) and be at most 120 s",
                s.analysis.transient_s
            );
        }
        s.teach.duration_s = d;
    }
    let out = args.out.clone().unwrap_or_else(default_out);
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    let out = out.canonicalize()?;
    println!("vservo demo: writing to {}", out.display());

    let texture = match &args.texture {
        Some(p) => Texture::from_file(p, s.sim.texel_m)?,
        None => Texture::procedural(s.sim.texture_seed),
    };
    let t_teach = Instant::now();
    let taught = match &args.reference {
        Some(file) => {
            let t = load_taught(file, args.frames.as_deref(), s.sim.size_px)?;
            println!(
                "reference {}: {} samples over {:.2} s, {} relay frames",
                file.display(),
                t.reference.len(),
                t.reference.duration(),
                t.relays
            );
            t
        }
        None => {
            let t = teach(&s, &texture, &out)?;
            println!(
                "teaching video: {} {} frames ({} over {:.1} s) rendered and extracted in {:.1} s, \
                 {} relay frames",
                t.reference.len(),
                s.teach.trajectory.name(),
                s.teach.trajectory.name(),
                t.reference.duration(),
                t_teach.elapsed().as_secs_f64(),
                t.relays
            );
            t
        }
    };
    if taught.reference.duration() <= s.analysis.transient_s {
        bail!(
            "the reference lasts {:.2} s, not more than the start-up transient ({} s)",
            taught.reference.duration(),
            s.analysis.transient_s
        );
    }

    // A common 10 ms grid of reference time for the analysis and the figures.
    let end = taught.reference.end();
    let grid: Vec<f64> = (0..=(end * 100.0).round() as usize)
        .map(|k| k as f64 * 0.01)
        .collect();
    let mut results = Vec::new();
    for spec in RUNS {
        let r = run_once(&s, &texture, &taught, &out, &grid, spec)?;
        println!(
            "run {:<12} {:.1} s, {} frames registered{}",
            r.name,
            r.wall_s,
            r.frames_processed,
            if r.vision_errors > 0 {
                format!(", {} not registered", r.vision_errors)
            } else {
                String::new()
            }
        );
        results.push(r);
    }

    // Table.
    let z0_true = s.key().z();
    println!(
        "\nTracking error against the true pose, t_ref in [{:.1}, {:.1}] s \
         (ξx, ξy px; 1/κ in %; θ in deg):",
        s.analysis.transient_s, end
    );
    println!(
        "{:<34} {:>7} {:>7} {:>7} {:>7}   {:>7} {:>7} {:>7} {:>7}   {:>7}",
        "run", "rms ξx", "rms ξy", "1/κ %", "θ deg", "max ξx", "max ξy", "1/κ %", "θ deg", "Z0 [m]"
    );
    for r in &results {
        let (a, b) = (r.stats.rms, r.stats.max);
        println!(
            "{:<34} {:>7.3} {:>7.3} {:>7.3} {:>7.3}   {:>7.3} {:>7.3} {:>7.3} {:>7.3}   {:>7.4}",
            r.label,
            a[0],
            a[1],
            a[2] * 100.0,
            a[3].to_degrees(),
            b[0],
            b[1],
            b[2] * 100.0,
            b[3].to_degrees(),
            r.z0_m
        );
    }
    let fb = &results[0].stats.rms;
    for r in &results[1..] {
        println!(
            "{:<34} ratio to feedback: ξx {:.4}, ξy {:.4}, 1/κ {:.3}, θ {:.3}",
            r.name,
            r.stats.rms[0] / fb[0],
            r.stats.rms[1] / fb[1],
            r.stats.rms[2] / fb[2],
            r.stats.rms[3] / fb[3]
        );
    }
    let z0_estimate = results[2].z0_m;
    println!(
        "relay frames: {}; Z0 estimated online: {:.4} m (preview run), true {:.4} m ({:+.2} %)",
        taught.relays,
        z0_estimate,
        z0_true,
        (z0_estimate / z0_true - 1.0) * 100.0
    );

    // summary.json
    let mut runs = serde_json::Map::new();
    for r in &results {
        runs.insert(r.name.into(), stats_json(&r.stats));
    }
    let summary = serde_json::json!({
        "runs": runs,
        "relays": taught.relays,
        "z0_estimate": z0_estimate,
        "z0_true": z0_true,
        "realism": s.realism,
    });
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&summary)? + "\n",
    )?;

    if let Err(e) = write_figures(&s, &taught, &grid, &results, &out) {
        eprintln!("warning: figures not written: {e:#}");
    }
    println!(
        "wrote {0}/summary.json, figures (frames.png, reference, tracking, error .svg/.png), \
         telemetry-*.csv, pose-*.csv{1}; {2:.1} s in all",
        out.display(),
        if args.reference.is_none() {
            ", reference.csv, teach/"
        } else {
            ""
        },
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

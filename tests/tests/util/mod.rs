//! Shared helpers of the end-to-end tests: the real binaries, a sim-robot child process, a
//! rendered teaching video with its extracted reference, and the analysis of a run against the
//! simulator's true pose (DESIGN.md §1).
#![allow(dead_code, reason = "each test binary uses a different subset")]

use std::path::{Path, PathBuf};

use sim_robot::render::{Camera, Renderer, Texture};
use vservo_control::{Pose, geometry, unwrap_near};
use vservo_reference::{ExtractConfig, FrameSource, Reference};

/// Focal length of the camera, px (§6 and the bank).
pub const F_PX: f64 = 300.0;
/// Image size, px (§6: 256×256).
pub const SIZE: usize = 256;
/// sim-robot's default texture seed: the teaching video must show the same plane.
pub const TEXTURE_SEED: u64 = 7;
/// Camera and teaching-video period, s (§6.2).
pub const PERIOD_S: f64 = 0.125;

mod bins;
pub use bins::bin;
mod procfs;
mod sim_process;
pub use sim_process::SimRobot;
mod vservo_run;
pub mod wire;

#[allow(unused_imports, reason = "each test binary uses a different subset")]
pub use procfs::memory_kib;
#[allow(unused_imports, reason = "each test binary uses a different subset")]
pub use vservo_run::{VservoRun, ctl, wait_until};

/// The `vservo` binary under test, for [`vservo_run`].
fn vservo_bin() -> PathBuf {
    bin("vservo")
}

/// A fresh temporary folder for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vservo-e2e-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

impl SimRobot {
    /// Starts sim-robot at `pose` with `--pose-log pose_log` (defaults otherwise: 125 ms
    /// camera, 30 ms capture latency, sensor noise 1.5 gray levels, 50 ms actuator lag).
    pub fn start(pose: &Pose, pose_log: &Path) -> Self {
        Self::start_with(pose, pose_log, "127.0.0.1:0", &[])
    }

    /// As [`SimRobot::start`], listening on `listen`, with extra arguments (fault flags).
    pub fn start_with(pose: &Pose, pose_log: &Path, listen: &str, extra: &[&str]) -> Self {
        let p = format!("{},{},{},{}", pose.x(), pose.y(), pose.z(), pose.theta());
        let (log, seed) = (
            pose_log.to_str().expect("UTF-8 path"),
            TEXTURE_SEED.to_string(),
        );
        let mut args = vec!["--listen", listen, "--pose", &p, "--pose-log", log];
        args.extend(["--texture-seed", &seed]);
        args.extend(extra);
        Self::spawn(&bin("sim-robot"), &args)
    }
}

/// A teaching video rendered along `motion` (t ↦ pose, from the key pose) with sim-robot's
/// camera model, saved as `dir/teach/frame_NNNN.png`, and its reference extracted with
/// vservo-reference (zero-phase Savitzky-Golay derivative), saved as `dir/reference.csv`.
pub struct Teaching {
    /// The frames folder.
    pub frames: PathBuf,
    /// The reference file.
    pub reference_file: PathBuf,
    /// The reference.
    pub reference: Reference,
}

/// Renders and extracts a teaching video of `duration_s` (see [`Teaching`]).
pub fn teach(dir: &Path, duration_s: f64, motion: impl Fn(f64) -> Pose) -> Teaching {
    let frames = dir.join("teach");
    std::fs::create_dir_all(&frames).unwrap();
    let camera = Camera {
        width: SIZE,
        height: SIZE,
        focal_px: F_PX,
        ..Camera::default()
    };
    let mut renderer = Renderer::new(camera, Texture::procedural(TEXTURE_SEED), 11);
    let n = (duration_s / PERIOD_S).round() as usize;
    let mut px = vec![0u8; SIZE * SIZE];
    for i in 0..=n {
        let p = motion(i as f64 * PERIOD_S);
        let pose = vservo_proto::Pose {
            x: p.x(),
            y: p.y(),
            z: p.z(),
            theta: p.theta(),
        };
        renderer.render(&pose, &mut px);
        image::GrayImage::from_raw(SIZE as u32, SIZE as u32, px.clone())
            .unwrap()
            .save(frames.join(format!("frame_{i:04}.png")))
            .unwrap();
    }
    let mut cfg = ExtractConfig::new(SIZE);
    cfg.period_s = PERIOD_S;
    cfg.focal_px = Some(F_PX);
    cfg.filter = "savitzky-golay:7:2".parse().unwrap();
    let mut source = FrameSource::open(&frames).unwrap();
    let extraction = vservo_reference::extract(&mut source, cfg, |_| {}).unwrap();
    let reference_file = dir.join("reference.csv");
    extraction.reference.save(&reference_file).unwrap();
    Teaching {
        frames,
        reference_file,
        reference: extraction.reference,
    }
}

/// A CSV file: header names and rows of fields.
pub struct Csv {
    /// Column names.
    pub header: Vec<String>,
    /// Rows.
    pub rows: Vec<Vec<String>>,
}

impl Csv {
    /// Reads `path`.
    pub fn load(path: &Path) -> Self {
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut lines = text.lines();
        let header = lines
            .next()
            .unwrap_or_default()
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect();
        Self { header, rows }
    }

    /// Index of column `name`.
    pub fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    }

    /// Column `name` of `row` as a number.
    pub fn num(&self, row: &[String], name: &str) -> f64 {
        row[self.col(name)].parse().unwrap()
    }
}

/// sim-robot's pose log: (t_us, [x, y, z, θ]).
pub fn pose_log(path: &Path) -> Vec<(u64, [f64; 4])> {
    let csv = Csv::load(path);
    let mut log: Vec<(u64, [f64; 4])> = csv
        .rows
        .iter()
        .map(|r| {
            let v = |i: usize| r[i].parse::<f64>().unwrap();
            (r[0].parse().unwrap(), [v(1), v(2), v(3), v(4)])
        })
        .collect();
    log.dedup_by_key(|(t, _)| *t);
    log
}

/// The true pose at `t_us` (linear interpolation in the pose log); `None` outside it.
pub fn pose_at(log: &[(u64, [f64; 4])], t_us: f64) -> Option<Pose> {
    let i = log.partition_point(|(t, _)| (*t as f64) < t_us);
    if i == 0 || i >= log.len() {
        return None;
    }
    let ((ta, a), (tb, b)) = (log[i - 1], log[i]);
    let w = (t_us - ta as f64) / (tb - ta) as f64;
    let p = |k: usize| a[k] + (b[k] - a[k]) * w;
    Some(Pose::new(p(0), p(1), p(2), p(3)))
}

/// The true feature of `pose` relative to `key` (DESIGN.md §1), θ unwrapped next to `near`.
pub fn true_feature(key: &Pose, pose: &Pose, near_theta: f64) -> [f64; 4] {
    let xi = geometry::feature(key, pose, F_PX);
    [
        xi.xi_x(),
        xi.xi_y(),
        xi.inv_kappa(),
        unwrap_near(xi.theta(), near_theta),
    ]
}

/// RMS per component (ξx, ξy px; 1/κ; θ rad).
pub type Rms = [f64; 4];

/// One daemon run analysed against the truth.
#[derive(Debug, Clone, Copy)]
pub struct RunAnalysis {
    /// RMS tracking error `ξ_true(t) − ξ_ref(t)` after the start-up transient.
    pub tracking_rms: Rms,
    /// Samples of the tracking error.
    pub tracking_samples: usize,
    /// RMS of the daemon's measured ξ_c minus the truth at its capture time.
    pub measurement_rms: Rms,
    /// Measurements compared.
    pub measurements: usize,
    /// The final Z0 in the telemetry, m.
    pub z0_m: f64,
}

/// Analyses a run from its telemetry and sim-robot's pose log: the tracking error every 10 ms
/// of reference time in `[transient_s, reference end]`, and every distinct measurement ξ_c
/// against the true feature at its capture time.
pub fn analyse(
    telemetry: &Path,
    pose_log_path: &Path,
    reference: &Reference,
    key: &Pose,
    transient_s: f64,
) -> RunAnalysis {
    let tel = Csv::load(telemetry);
    let log = pose_log(pose_log_path);
    let state = tel.col("state");
    let first_running = tel
        .rows
        .iter()
        .find(|r| r[state] == "Running")
        .expect("the daemon never reached Running");
    let start_us = tel.num(first_running, "t_us") - tel.num(first_running, "t_ref_s") * 1e6;

    let (mut sq, mut n) = ([0.0f64; 4], 0usize);
    let steps = ((reference.end() - transient_s) * 100.0).floor() as usize;
    for k in 0..=steps {
        let t = transient_s + k as f64 * 0.01;
        let Some(pose) = pose_at(&log, start_us + t * 1e6) else {
            continue;
        };
        let xi_ref = reference.evaluate(t).xi;
        let truth = true_feature(key, &pose, xi_ref.theta());
        for (c, s) in sq.iter_mut().enumerate() {
            *s += (truth[c] - xi_ref.0[c]).powi(2);
        }
        n += 1;
    }
    let tracking_rms = sq.map(|s| (s / n.max(1) as f64).sqrt());

    let (mut sq_m, mut m) = ([0.0f64; 4], 0usize);
    let mut seen = std::collections::BTreeSet::new();
    let names = ["xi_c_x", "xi_c_y", "xi_c_inv_kappa", "xi_c_theta"];
    for r in &tel.rows {
        let capture = tel.num(r, "capture_us");
        if capture == 0.0 || !seen.insert(capture as u64) {
            continue;
        }
        let Some(pose) = pose_at(&log, capture) else {
            continue;
        };
        let xi_c: Vec<f64> = names.iter().map(|c| tel.num(r, c)).collect();
        let truth = true_feature(key, &pose, xi_c[3]);
        for (c, s) in sq_m.iter_mut().enumerate() {
            *s += (xi_c[c] - truth[c]).powi(2);
        }
        m += 1;
    }
    let measurement_rms = sq_m.map(|s| (s / m.max(1) as f64).sqrt());
    let z0_m = tel.num(tel.rows.last().expect("telemetry rows"), "z0_m");
    RunAnalysis {
        tracking_rms,
        tracking_samples: n,
        measurement_rms,
        measurements: m,
        z0_m,
    }
}

/// A reference that holds the key pose (ξ = identity, dξ/dt = 0) for 1 s, saved as
/// `dir/hold.csv`. With `control.at-end = "hold"` and no `reference.frames` (the key is the
/// first camera frame) the daemon servoes on the key for as long as it runs: a stationary
/// workload (a registration per camera frame, every control tick, telemetry, the link).
pub fn hold_reference(dir: &Path) -> PathBuf {
    use vservo_reference::{Metadata, Sample};
    let samples = (0..=8)
        .map(|i| Sample {
            t: f64::from(i) * PERIOD_S,
            xi: vservo_control::Feature::KEY,
            dxi: vservo_control::Feature::new(0.0, 0.0, 0.0, 0.0),
            peak: 1.0,
            relay: 0,
            interpolated: false,
        })
        .collect();
    let reference = Reference::new(Metadata::new(SIZE, SIZE, PERIOD_S), samples).unwrap();
    let path = dir.join("hold.csv");
    reference.save(&path).unwrap();
    path
}

/// A `vservo run` configuration in `dir/vservo.toml` for the fault and soak tests: the
/// `reference` file without frames, the sim camera, preview mode at 1 kHz, `Z0` given,
/// `start = "immediate"`, `at-end = "hold"`, a fast reconnect, normal scheduling, telemetry in
/// `dir/telemetry.csv` and the control socket `dir/ctl.sock` (where [`VservoRun`] expects
/// them); `vision` and `control` are extra lines for those sections.
pub fn fault_config(
    dir: &Path,
    reference: &Path,
    robot: &str,
    vision: &str,
    control: &str,
) -> PathBuf {
    let config = dir.join("vservo.toml");
    std::fs::write(
        &config,
        format!(
            "[reference]\nfile = \"{}\"\n\
             [camera]\nsource = \"sim\"\nperiod-s = {PERIOD_S}\nfocal-length-px = {F_PX}\n\
             size-px = {SIZE}\n\
             [vision]\n{vision}\n\
             [control]\nmode = \"preview\"\nperiod-s = 0.001\nstart = \"immediate\"\n\
             at-end = \"hold\"\n{control}\n\
             [depth]\nmethod = \"given\"\nz0-m = 0.25\n\
             [link]\nrobot = \"{robot}\"\nreconnect-min-ms = 50\nreconnect-max-ms = 200\n\
             [realtime]\ncontrol-priority = 0\nvision-priority = 0\n\
             [telemetry]\npath = \"{}\"\n\
             [service]\nctl-socket = \"{}\"\n",
            reference.display(),
            dir.join("telemetry.csv").display(),
            dir.join("ctl.sock").display()
        ),
    )
    .unwrap();
    config
}

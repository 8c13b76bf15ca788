//! Helpers shared by the integration tests that run the real binaries: temp folders, the
//! sim-robot binary, a rendered teaching video and its reference, CSV and pose-log readers.
#![allow(dead_code, reason = "each test binary uses a different subset")]

use std::path::{Path, PathBuf};

use sim_robot::render::{Camera, Renderer, Texture};
use vservo_control::Pose;
use vservo_reference::{ExtractConfig, FrameSource};

pub const F_PX: f64 = 300.0;
pub const SIZE: usize = 256;
/// sim-robot's default texture seed: the teaching video must show the same plane.
pub const TEXTURE_SEED: u64 = 7;
pub const KEY: [f64; 4] = [0.0, 0.0, 0.25, 0.0];
/// Length of the taught motion, s.
pub const TEACH_S: f64 = 3.0;

pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vservo-test-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The taught motion: a smooth start-stop move in all four DOF from the key pose.
pub fn taught_pose(t: f64) -> Pose {
    let s = (1.0 - (std::f64::consts::PI * (t / TEACH_S).clamp(0.0, 1.0)).cos()) / 2.0;
    Pose::new(
        KEY[0] + 0.015 * s,
        KEY[1] - 0.010 * s,
        KEY[2] + 0.010 * s,
        KEY[3] + 0.10 * s,
    )
}

#[path = "../../../../tests/tests/util/bins.rs"]
mod bins;

/// The real sim-robot binary (built like in the e2e tests; see `bins`).
pub fn sim_robot_bin() -> PathBuf {
    bins::bin("sim-robot")
}

#[path = "../../../../tests/tests/util/sim_process.rs"]
mod sim_process;
pub use sim_process::SimRobot;

impl SimRobot {
    /// sim-robot on a free loopback port at the key pose, logging its true pose.
    pub fn start(pose_log: &Path) -> Self {
        Self::start_with(pose_log, "127.0.0.1:0", &[])
    }

    /// sim-robot listening on `listen` with extra arguments (fault flags).
    pub fn start_with(pose_log: &Path, listen: &str, extra: &[&str]) -> Self {
        let pose = format!("{},{},{},{}", KEY[0], KEY[1], KEY[2], KEY[3]);
        let (log, seed) = (
            pose_log.to_str().expect("UTF-8 path"),
            TEXTURE_SEED.to_string(),
        );
        let mut args = vec!["--listen", listen, "--pose", &pose, "--pose-log", log];
        args.extend(["--texture-seed", &seed]);
        args.extend(extra);
        Self::spawn(&sim_robot_bin(), &args)
    }
}

/// Renders the teaching frames with sim-robot's camera model and extracts the reference with
/// vservo-reference (zero-phase derivative filter). Returns (frames dir, reference file).
pub fn teach(dir: &Path) -> (PathBuf, PathBuf) {
    let frames = dir.join("teach");
    std::fs::create_dir_all(&frames).unwrap();
    let camera = Camera {
        width: SIZE,
        height: SIZE,
        focal_px: F_PX,
        ..Camera::default()
    };
    let mut renderer = Renderer::new(camera, Texture::procedural(TEXTURE_SEED), 11);
    let n = (TEACH_S / 0.125).round() as usize;
    let mut px = vec![0u8; SIZE * SIZE];
    for i in 0..=n {
        let p = taught_pose(i as f64 * 0.125);
        let pose = vservo_proto::Pose {
            x: p.x(),
            y: p.y(),
            z: p.z(),
            theta: p.theta(),
        };
        renderer.render(&pose, &mut px);
        image::GrayImage::from_raw(SIZE as u32, SIZE as u32, px.clone())
            .unwrap()
            .save(frames.join(format!("f{i:04}.png")))
            .unwrap();
    }
    let mut cfg = ExtractConfig::new(SIZE);
    cfg.period_s = 0.125;
    cfg.focal_px = Some(F_PX);
    cfg.filter = "savitzky-golay:7:2".parse().unwrap();
    let mut source = FrameSource::open(&frames).unwrap();
    let extraction = vservo_reference::extract(&mut source, cfg, |_| {}).unwrap();
    let reference = dir.join("reference.csv");
    extraction.reference.save(&reference).unwrap();
    (frames, reference)
}

#[path = "../../../../tests/tests/util/vservo_run.rs"]
mod vservo_run;
#[allow(unused_imports, reason = "each test binary uses a different subset")]
pub use vservo_run::{VservoRun, ctl, wait_until};

/// The `vservo` binary under test, for [`vservo_run`].
fn vservo_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_vservo"))
}

pub fn parse_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

pub fn col(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"))
}

/// The true pose at `t_us`, linearly interpolated in sim-robot's pose log.
pub fn pose_at(log: &[(u64, [f64; 4])], t_us: u64) -> Option<Pose> {
    let i = log.partition_point(|(t, _)| *t < t_us);
    if i == 0 || i >= log.len() {
        return None;
    }
    let ((ta, a), (tb, b)) = (log[i - 1], log[i]);
    let w = (t_us - ta) as f64 / (tb - ta).max(1) as f64;
    let p: Vec<f64> = (0..4).map(|k| a[k] + (b[k] - a[k]) * w).collect();
    Some(Pose::new(p[0], p[1], p[2], p[3]))
}

/// sim-robot's pose log: (t_us, [x, y, z, θ], [vx, vy, vz, ωz], mode).
pub type PoseRow = (u64, [f64; 4], [f64; 4], String);

/// Reads a pose log written by `sim-robot --pose-log` (after it exited).
pub fn read_pose_log(path: &Path) -> Vec<PoseRow> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() < 10 {
                return None;
            }
            let v = |i: usize| f[i].parse::<f64>().unwrap();
            Some((
                f[0].parse().unwrap(),
                [v(1), v(2), v(3), v(4)],
                [v(5), v(6), v(7), v(8)],
                f[9].to_string(),
            ))
        })
        .collect()
}

/// The daemon config the service and safety tests use: the rendered reference and its frames,
/// the sim camera, a control socket and telemetry in `dir`; `control` and `link` are extra
/// lines for those sections.
pub fn write_config(
    dir: &Path,
    (frames, reference): &(PathBuf, PathBuf),
    robot: &str,
    control: &str,
    link: &str,
) -> PathBuf {
    let config = dir.join("vservo.toml");
    std::fs::write(
        &config,
        format!(
            "[reference]\nfile = \"{}\"\nframes = \"{}\"\n\
             [camera]\nsource = \"sim\"\nfocal-length-px = {F_PX}\nsize-px = {SIZE}\n\
             [control]\nmode = \"preview\"\n{control}\n\
             [depth]\nmethod = \"given\"\nz0-m = {}\n\
             [link]\nrobot = \"{robot}\"\nreconnect-min-ms = 50\nreconnect-max-ms = 200\n{link}\n\
             [telemetry]\npath = \"{}\"\n\
             [service]\nctl-socket = \"{}\"\n",
            reference.display(),
            frames.display(),
            KEY[2],
            dir.join("telemetry.csv").display(),
            dir.join("ctl.sock").display()
        ),
    )
    .unwrap();
    config
}

/// Telemetry as rows of (column name → text).
pub struct Telemetry {
    /// Column names.
    pub header: Vec<String>,
    /// The rows.
    pub rows: Vec<Vec<String>>,
}

impl Telemetry {
    /// Reads `dir/telemetry.csv`.
    pub fn read(dir: &Path) -> Self {
        let (header, rows) = parse_csv(&dir.join("telemetry.csv"));
        Self { header, rows }
    }

    /// A column's text in row `i`.
    pub fn s(&self, i: usize, name: &str) -> &str {
        &self.rows[i][col(&self.header, name)]
    }

    /// A column's number in row `i`.
    pub fn f(&self, i: usize, name: &str) -> f64 {
        self.s(i, name).parse().unwrap()
    }

    /// Index of the first row at or after `from` in `state`.
    pub fn first(&self, from: usize, state: &str) -> Option<usize> {
        (from..self.rows.len()).find(|&i| self.s(i, "state") == state)
    }

    /// Whether row `i` commands a zero velocity.
    pub fn v_zero(&self, i: usize) -> bool {
        ["v_x", "v_y", "v_z", "w_z"]
            .iter()
            .all(|c| self.f(i, c) == 0.0)
    }
}

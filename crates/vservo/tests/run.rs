//! `vservo run` end to end: the real `vservo` binary against the real `sim-robot` binary on
//! loopback with the sim camera (issue 6), plus `--check` and bad-config exit codes.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use sim_robot::render::{Camera, Renderer, Texture};
use vservo_control::{Pose, geometry};
use vservo_reference::{ExtractConfig, FrameSource};

const F_PX: f64 = 300.0;
const SIZE: usize = 256;
/// sim-robot's default texture seed: the teaching video must show the same plane.
const TEXTURE_SEED: u64 = 7;
const KEY: [f64; 4] = [0.0, 0.0, 0.25, 0.0];
/// Length of the taught motion, s.
const TEACH_S: f64 = 3.0;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vservo-run-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The taught motion: a smooth start-stop move in all four DOF from the key pose.
fn taught_pose(t: f64) -> Pose {
    let s = (1.0 - (std::f64::consts::PI * (t / TEACH_S).clamp(0.0, 1.0)).cos()) / 2.0;
    Pose::new(
        KEY[0] + 0.015 * s,
        KEY[1] - 0.010 * s,
        KEY[2] + 0.010 * s,
        KEY[3] + 0.10 * s,
    )
}

/// The sim-robot binary next to this test's executable (target/<profile>/sim-robot), built
/// once with `$CARGO build -p sim-robot` if it is not there yet.
fn sim_robot_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let exe = std::env::current_exe().unwrap();
        // target/<profile>/deps/run-HASH -> target/<profile>/sim-robot
        let profile_dir = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
        let bin = profile_dir.join("sim-robot");
        if !bin.exists() {
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
            let mut cmd = Command::new(cargo);
            cmd.args(["build", "-p", "sim-robot", "--bin", "sim-robot"]);
            if profile_dir.file_name().is_some_and(|n| n == "release") {
                cmd.arg("--release");
            }
            let status = cmd.status().expect("cargo runs");
            assert!(status.success(), "building sim-robot failed");
        }
        assert!(bin.exists(), "no sim-robot binary at {}", bin.display());
        bin
    })
}

struct SimRobot {
    child: Child,
    addr: String,
}

impl SimRobot {
    fn start(pose_log: &Path) -> Self {
        let pose = format!("{},{},{},{}", KEY[0], KEY[1], KEY[2], KEY[3]);
        let mut child = Command::new(sim_robot_bin())
            .args(["--listen", "127.0.0.1:0", "--pose", &pose, "--pose-log"])
            .arg(pose_log)
            .args(["--texture-seed", &TEXTURE_SEED.to_string()])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("sim-robot starts");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let addr = line
            .trim()
            .strip_prefix("sim-robot listening on ")
            .unwrap_or_else(|| panic!("unexpected sim-robot output {line:?}"))
            .to_string();
        Self { child, addr }
    }
}

impl Drop for SimRobot {
    fn drop(&mut self) {
        // SIGTERM so it flushes the pose log.
        // The child's pid fits an i32 on Linux.
        let pid = i32::try_from(self.child.id()).unwrap();
        Command::new("kill")
            .args(["-TERM", &pid.to_string()])
            .status()
            .ok();
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

/// Renders the teaching frames with sim-robot's camera model and extracts the reference with
/// vservo-reference (zero-phase derivative filter). Returns (frames dir, reference file).
fn teach(dir: &Path) -> (PathBuf, PathBuf) {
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

fn parse_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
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

fn col(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"))
}

/// The true pose at `t_us`, linearly interpolated in sim-robot's pose log.
fn pose_at(log: &[(u64, [f64; 4])], t_us: u64) -> Option<Pose> {
    let i = log.partition_point(|(t, _)| *t < t_us);
    if i == 0 || i >= log.len() {
        return None;
    }
    let ((ta, a), (tb, b)) = (log[i - 1], log[i]);
    let w = (t_us - ta) as f64 / (tb - ta).max(1) as f64;
    let p: Vec<f64> = (0..4).map(|k| a[k] + (b[k] - a[k]) * w).collect();
    Some(Pose::new(p[0], p[1], p[2], p[3]))
}

#[test]
fn follows_a_rendered_reference_with_the_real_binaries() {
    let dir = temp_dir("e2e");
    let (frames, reference) = teach(&dir);
    let pose_log = dir.join("pose.csv");
    let telemetry = dir.join("telemetry.csv");
    let sim = SimRobot::start(&pose_log);
    let config = dir.join("vservo.toml");
    std::fs::write(
        &config,
        format!(
            "[reference]\nfile = \"{}\"\nframes = \"{}\"\n\
             [camera]\nsource = \"sim\"\nfocal-length-px = {F_PX}\nsize-px = {SIZE}\n\
             [control]\nmode = \"preview\"\nat-end = \"stop\"\nend-hold-s = 1.0\n\
             [depth]\nmethod = \"given\"\nz0-m = {}\n\
             [link]\nrobot = \"{}\"\n\
             [telemetry]\npath = \"{}\"\n",
            reference.display(),
            frames.display(),
            KEY[2],
            sim.addr,
            telemetry.display()
        ),
    )
    .unwrap();
    let started = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["run", "--config"])
        .arg(&config)
        .env("RUST_LOG", "info")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "vservo run failed: {stderr}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap())
        .unwrap_or_else(|e| panic!("{e}: {stdout}"));
    println!("run took {:?}; summary {summary}", started.elapsed());
    for l in stderr
        .lines()
        .filter(|l| l.contains("SCHED_FIFO") || l.contains("state "))
    {
        println!("daemon: {l}");
    }
    drop(sim); // flushes the pose log

    // Telemetry: one row per control tick, none dropped.
    let (header, rows) = parse_csv(&telemetry);
    let ticks = summary["ticks"].as_u64().unwrap();
    assert_eq!(summary["telemetry_dropped"].as_u64(), Some(0));
    assert_eq!(rows.len() as u64, ticks, "rows vs ticks");
    assert!(
        ticks > 3500,
        "only {ticks} ticks for a {TEACH_S} s reference + 1 s hold"
    );
    assert_eq!(summary["final_state"].as_str(), Some("Stopped"));

    // The robot moved along the reference: final feature error small, and the final true
    // pose is the taught end pose.
    let get = |r: &[String], name: &str| r[col(&header, name)].parse::<f64>().unwrap();
    let running: Vec<&Vec<String>> = rows
        .iter()
        .filter(|r| r[col(&header, "state")] == "Running")
        .collect();
    assert!(running.len() > 3000);
    let last = running.last().unwrap();
    let final_err = ((get(last, "e_x")).powi(2) + get(last, "e_y").powi(2)).sqrt();
    println!(
        "final feature error: |e_xy| = {final_err:.3} px, e_1/κ = {:.2e}, e_θ = {:.2e} rad",
        get(last, "e_inv_kappa"),
        get(last, "e_theta")
    );
    assert!(final_err < 0.5, "final ξxy error {final_err} px");
    assert!(get(last, "e_inv_kappa").abs() < 2e-3 && get(last, "e_theta").abs() < 2e-3);

    let log: Vec<(u64, [f64; 4])> = std::fs::read_to_string(&pose_log)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let v = |i: usize| f[i].parse::<f64>().unwrap();
            (f[0].parse().unwrap(), [v(1), v(2), v(3), v(4)])
        })
        .collect();
    let end = log.last().unwrap().1;
    let goal = taught_pose(TEACH_S);
    let miss = [
        end[0] - goal.x(),
        end[1] - goal.y(),
        end[2] - goal.z(),
        end[3] - goal.theta(),
    ];
    println!("final pose minus taught end pose: {miss:?} (m, m, m, rad)");
    assert!(miss[..3].iter().all(|d| d.abs() < 5e-4) && miss[3].abs() < 5e-3);

    // The measured ξ_c agrees with the truth from sim-robot's pose at each capture time.
    let key = Pose::new(KEY[0], KEY[1], KEY[2], KEY[3]);
    let mut seen = std::collections::BTreeSet::new();
    let (mut sq, mut worst, mut n) = (0.0f64, 0.0f64, 0usize);
    let (mut sq_k, mut sq_t) = (0.0f64, 0.0f64);
    for r in &rows {
        let capture: u64 = r[col(&header, "capture_us")].parse().unwrap();
        if capture == 0 || !seen.insert(capture) {
            continue;
        }
        let Some(p) = pose_at(&log, capture) else {
            continue;
        };
        let truth = geometry::feature(&key, &p, F_PX);
        let d = ((get(r, "xi_c_x") - truth.xi_x()).powi(2)
            + (get(r, "xi_c_y") - truth.xi_y()).powi(2))
        .sqrt();
        sq += d * d;
        sq_k += (get(r, "xi_c_inv_kappa") - truth.inv_kappa()).powi(2);
        sq_t += (get(r, "xi_c_theta") - truth.theta()).powi(2);
        worst = worst.max(d);
        n += 1;
    }
    let rms = (sq / n as f64).sqrt();
    println!(
        "ξ_c vs truth over {n} frames: ξxy RMS {rms:.4} px, max {worst:.4} px; 1/κ RMS {:.2e}; \
         θ RMS {:.2e} rad",
        (sq_k / n as f64).sqrt(),
        (sq_t / n as f64).sqrt()
    );
    assert!(n >= 25, "only {n} measurements");
    assert!(
        rms < 0.1 && worst < 0.3,
        "ξ_c disagrees with the truth: RMS {rms}, max {worst}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

fn run_check(config_text: &str, name: &str) -> std::process::Output {
    let dir = temp_dir(name);
    std::fs::write(dir.join("reference.csv"), "unused").unwrap();
    let config = dir.join("vservo.toml");
    std::fs::write(&config, config_text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["run", "--check", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    std::fs::remove_dir_all(&dir).ok();
    out
}

#[test]
fn check_accepts_a_valid_config_and_exits_0() {
    let out = run_check("[reference]\nfile = \"reference.csv\"\n", "check-ok");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("configuration OK"));
}

#[test]
fn check_accepts_the_shipped_config_except_for_its_missing_reference() {
    // config/vservo.toml names reference.csv beside it, which the repository does not ship:
    // exit 78 naming `reference.file` (not a parse or range error).
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/vservo.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["run", "--check", "--config"])
        .arg(&shipped)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(
        err.contains("reference.file") && err.contains("no such file"),
        "{err}"
    );
}

#[test]
fn out_of_range_value_exits_78_naming_key_and_range() {
    let out = run_check(
        "[reference]\nfile = \"reference.csv\"\n[control]\nlambda = 250.0\n",
        "range",
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(
        err.contains("control.lambda") && err.contains("[0, 100]"),
        "{err}"
    );
}

#[test]
fn unknown_key_exits_78_naming_it() {
    let out = run_check(
        "[reference]\nfile = \"reference.csv\"\n[control]\nlamda = 1.5\n",
        "unknown",
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(err.contains("lamda"), "{err}");
}

#[test]
fn missing_named_file_exits_78() {
    let out = run_check(
        "[reference]\nfile = \"reference.csv\"\nframes = \"no-such-folder\"\n",
        "missing",
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(err.contains("reference.frames"), "{err}");
}

#[test]
fn missing_config_file_exits_78() {
    let out = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["run", "--check", "--config", "/no/such/vservo.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
}

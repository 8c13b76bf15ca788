//! `vservo run` end to end: the real `vservo` binary against the real `sim-robot` binary on
//! loopback with the sim camera (issue 6), plus `--check` and bad-config exit codes.

mod util;

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use util::*;
use vservo_control::{Pose, geometry};

#[test]
fn follows_a_rendered_reference_with_the_real_binaries() {
    let dir = temp_dir("e2e");
    let taught = teach(&dir);
    let pose_log = dir.join("pose.csv");
    let telemetry = dir.join("telemetry.csv");
    let sim = SimRobot::start(&pose_log);
    let config = write_config(
        &dir,
        &taught,
        &sim.addr,
        "at-end = \"stop\"\nend-hold-s = 1.0",
        "",
    );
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

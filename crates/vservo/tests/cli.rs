//! The `vservo` binary's general CLI and `vservo register` / `vservo bench` end to end.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use sim_robot::render::{Camera, Renderer, Texture};
use vservo_proto::Pose;

fn vservo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(args)
        .output()
        .expect("vservo runs")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vservo-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn save_view(path: &Path, pose: &Pose, size: usize) {
    let camera = Camera {
        width: size,
        height: size,
        ..Camera::default()
    };
    let mut r = Renderer::new(camera, Texture::procedural(5), 3);
    let mut px = vec![0u8; size * size];
    r.render(pose, &mut px);
    image::GrayImage::from_raw(size as u32, size as u32, px)
        .unwrap()
        .save(path)
        .unwrap();
}

#[test]
fn help_and_version() {
    let out = vservo(&["--help"]);
    assert!(out.status.success());
    let help = String::from_utf8(out.stdout).unwrap();
    for sub in ["register", "bench", "sim"] {
        assert!(help.contains(sub), "--help lists {sub}:\n{help}");
    }
    let out = vservo(&["--version"]);
    assert!(out.status.success());
    assert_eq!(
        String::from_utf8(out.stdout).unwrap().trim(),
        format!("vservo {}", env!("CARGO_PKG_VERSION"))
    );
}

#[test]
fn register_json_recovers_the_rendered_motion() {
    let dir = temp_dir("register");
    let (key, cur) = (dir.join("key.png"), dir.join("cur.png"));
    let k = Pose {
        x: 0.0,
        y: 0.0,
        z: 0.25,
        theta: 0.0,
    };
    let c = Pose {
        x: 0.004,
        y: -0.002,
        z: 0.26,
        theta: 2.5,
    };
    save_view(&key, &k, 256);
    save_view(&cur, &c, 256);
    let out = vservo(&[
        "register",
        key.to_str().unwrap(),
        cur.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(stdout.trim()).expect("exactly one JSON object");
    // DESIGN.md §1 with Θ0 = 0: ξxy = (f/Z0)·ΔXY, 1/κ = Z/Z0, θ = Θ0 - Θ wrapped to (-π, π].
    let f = 300.0 / 0.25;
    let expect = [
        ("xi_x", 0.004 * f, 0.05),
        ("xi_y", -0.002 * f, 0.05),
        ("inv_kappa", 0.26 / 0.25, 5e-4),
        ("theta", -2.5, 1e-3),
    ];
    for (key, want, tol) in expect {
        let got = v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} missing in {stdout}"));
        assert!((got - want).abs() < tol, "{key}: {got} vs {want}");
    }
    assert!(v["peak"].as_f64().unwrap() > 0.2);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn register_bad_input_is_one_line_and_non_zero() {
    let dir = temp_dir("register-bad");
    let small = dir.join("small.png");
    save_view(
        &small,
        &Pose {
            x: 0.0,
            y: 0.0,
            z: 0.25,
            theta: 0.0,
        },
        64,
    );
    let text = dir.join("not-an-image.png");
    std::fs::write(&text, "hello").unwrap();
    let missing = dir.join("missing.png");
    for (a, b, what) in [
        (&missing, &small, "missing.png"),
        (&text, &small, "not-an-image.png"),
        (&small, &small, "small.png"),
    ] {
        let out = vservo(&["register", a.to_str().unwrap(), b.to_str().unwrap()]);
        assert!(!out.status.success(), "{what} must fail");
        let err = String::from_utf8(out.stderr).unwrap();
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
        assert!(err.contains(what), "names the file: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bench_json_reports_the_three_stages() {
    let out = vservo(&["bench", "--size", "64", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(v["size"].as_u64(), Some(64));
    let (fft, poc, reg) = (
        v["fft_us"].as_f64().unwrap(),
        v["poc_us"].as_f64().unwrap(),
        v["register_us"].as_f64().unwrap(),
    );
    assert!(fft > 0.0 && poc > fft && reg > poc, "{v}");
}

/// A telemetry CSV in the daemon's own format: the reference moves, the measurement lags.
fn telemetry(rows: usize) -> String {
    let header = vservo_daemon::telemetry::HEADER;
    let mut out = format!("{header}\n");
    for i in 0..rows {
        let t = i as f64 * 0.001;
        let value = |name: &str| -> String {
            match name {
                "t_us" => format!("{}", 1_000_000 + i * 1000),
                "state" => if i < 10 { "Idle" } else { "Running" }.into(),
                "capture_us" => {
                    if i < 5 {
                        "0".into()
                    } else {
                        format!("{}", 1_000_000 + i * 1000 - 30_000)
                    }
                }
                "xi_ref_x" => format!("{}", 10.0 * t),
                "xi_c_x" => format!("{}", 10.0 * (t - 0.03)),
                "xi_ref_inv_kappa" | "xi_c_inv_kappa" => "1".into(),
                "relay" | "latency_us" | "processing_us" => "0".into(),
                "sent" => "true".into(),
                _ => "0.5".into(),
            }
        };
        let row: Vec<String> = header.split(',').map(value).collect();
        out.push_str(&row.join(","));
        out.push('\n');
    }
    out
}

#[test]
fn plot_draws_tracking_and_velocity_figures_from_telemetry() {
    let dir = temp_dir("plot");
    let csv = dir.join("telemetry.csv");
    std::fs::write(&csv, telemetry(200)).unwrap();
    let out_dir = dir.join("figs");
    let out = vservo(&[
        "plot",
        csv.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("195 ticks"),
        "ticks without a measurement are skipped"
    );
    for f in [
        "tracking.svg",
        "tracking.png",
        "velocity.svg",
        "velocity.png",
    ] {
        let len = std::fs::metadata(out_dir.join(f))
            .map(|m| m.len())
            .unwrap_or(0);
        assert!(len > 1000, "{f}: {len} bytes");
    }
    let svg = std::fs::read_to_string(out_dir.join("tracking.svg")).unwrap();
    // plotters draws a dashed line as separate short segments: far more polylines than the eight
    // solid curves would give.
    let polylines = svg.matches("<polyline").count();
    assert!(
        polylines > 40,
        "the reference is dashed: {polylines} polylines"
    );
    let out = vservo(&[
        "plot",
        csv.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
        "--running-only",
    ]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("190 ticks"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn plot_rejects_a_file_that_is_not_telemetry() {
    let dir = temp_dir("plot-bad");
    let csv = dir.join("bad.csv");
    std::fs::write(&csv, "a,b,c\n1,2,3\n").unwrap();
    let out = vservo(&[
        "plot",
        csv.to_str().unwrap(),
        "--out",
        dir.join("o").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("bad.csv") && err.contains("no column \"t_us\""),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

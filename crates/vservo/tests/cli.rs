//! The `vservo` binary's general CLI and `vservo register` / `vservo bench` end to end.

use std::path::Path;
use std::process::{Command, Output};

use sim_robot::render::{Camera, Renderer, Texture};
use vservo_proto::Pose;
use vservo_testkit::temp_dir;

fn vservo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(args)
        .output()
        .expect("vservo runs")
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
    let confidence = v["confidence"].as_f64().expect("confidence in the JSON");
    assert!(
        (vservo_vision::CONFIDENCE_THRESHOLD..=1.0).contains(&confidence),
        "a correct registration is trusted: {confidence}"
    );

    // An all-zero mask ignores nothing: the same answer. A mask of the wrong size is refused
    // with one line naming the file.
    let (none, small) = (dir.join("none.png"), dir.join("small-mask.png"));
    image::GrayImage::new(256, 256).save(&none).unwrap();
    image::GrayImage::new(64, 64).save(&small).unwrap();
    let (k, c) = (key.to_str().unwrap(), cur.to_str().unwrap());
    let out = vservo(&["register", k, c, "--json", "--mask", none.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let masked: serde_json::Value =
        serde_json::from_str(String::from_utf8(out.stdout).unwrap().trim()).unwrap();
    assert_eq!(masked["xi_x"], v["xi_x"]);
    let out = vservo(&["register", k, c, "--mask", small.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(err.contains("small-mask.png"), "names the file: {err}");

    // A calibration without distortion changes nothing; a broken one is one line naming it.
    let (cal, bad) = (dir.join("camera.yaml"), dir.join("bad.yaml"));
    std::fs::write(
        &cal,
        "image_width: 256\nimage_height: 256\ncamera_matrix:\n  rows: 3\n  cols: 3\n  \
         data: [300, 0, 127.5, 0, 300, 127.5, 0, 0, 1]\ndistortion_model: plumb_bob\n\
         distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0, 0, 0, 0, 0]\n",
    )
    .unwrap();
    std::fs::write(&bad, "camera_matrix:\n  data: [1, 2]\n").unwrap();
    let out = vservo(&[
        "register",
        k,
        c,
        "--json",
        "--calibration",
        cal.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let calibrated: serde_json::Value =
        serde_json::from_str(String::from_utf8(out.stdout).unwrap().trim()).unwrap();
    assert!((calibrated["xi_x"].as_f64().unwrap() - v["xi_x"].as_f64().unwrap()).abs() < 1e-6);
    let out = vservo(&["register", k, c, "--calibration", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(
        err.contains("bad.yaml") && err.contains("camera_matrix"),
        "names file and key: {err}"
    );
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
    // The stage times are medians of wall time over up to half a second each, so a test beside
    // this one in the same binary can load both cores for the whole of one stage (seen once in
    // CI: `fft_us` at 3x its usual 10 µs at 64², level with the POC's 33 µs). The fields are
    // checked on every run; their order must hold in one of three.
    let mut last = String::new();
    for _ in 0..3 {
        match stage_order(&bench_json()) {
            Ok(()) => return,
            Err(e) => last = e,
        }
    }
    panic!("the stage times are out of order in three runs; the last: {last}");
}

/// `vservo bench --size 64 --json`'s object, every field present and a number.
fn bench_json() -> serde_json::Value {
    let out = vservo(&["bench", "--size", "64", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(v["size"].as_u64(), Some(64));
    for key in [
        "fft_us",
        "real_fft_us",
        "poc_us",
        "register_us",
        "register_near_us",
        "register_near_idle_us",
        "register_track_us",
    ] {
        assert!(v[key].as_f64().is_some(), "{key} missing: {v}");
    }
    v
}

/// Whether the stage times of [`bench_json`]'s object are in the order of their work.
fn stage_order(v: &serde_json::Value) -> Result<(), String> {
    let t = |key: &str| v[key].as_f64().unwrap_or(f64::NAN);
    let (fft, poc, reg) = (t("fft_us"), t("poc_us"), t("register_us"));
    let checks = [
        (fft > 0.0 && poc > fft && reg > poc, "fft < poc < register"),
        // From a prior: a Step 4 and a refinement at least, more than a translation. (Whether
        // it is cheaper than the registration depends on the pair: at 64² the benchmark pair
        // does not register confidently, so the prior's attempt is followed by the full
        // registration; criterion's `register_near_256` measures the tracking case.)
        (t("register_near_us") > poc, "poc < register_near"),
        // The same registration after a camera period asleep: the same work, never less than
        // a POC.
        (t("register_near_idle_us") > poc, "poc < register_near_idle"),
        // A tracking loop's pair: Step 4 without its warp, still a POC and a refinement.
        (t("register_track_us") > poc, "poc < register_track"),
        // The real-input transform: about half the complex one, below a POC.
        (
            t("real_fft_us") > 0.0 && t("real_fft_us") < poc,
            "0 < real_fft < poc",
        ),
    ];
    match checks.iter().find(|(ok, _)| !ok) {
        Some((_, what)) => Err(format!("not {what}: {v}")),
        None => Ok(()),
    }
}

/// `EX_USAGE` of sysexits.h, the exit code of a bad command line.
const EX_USAGE: i32 = 64;

/// Asserts a usage error: exit 64, one short message on stderr naming `what`, no abort.
fn assert_usage_error(args: &[&str], what: &[&str]) {
    let out = vservo(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(EX_USAGE), "{args:?}: {err}");
    for w in what {
        assert!(
            err.contains(w),
            "{args:?}: stderr does not name {w:?}: {err}"
        );
    }
    assert!(
        !err.contains("memory allocation") && !err.contains("panicked"),
        "{args:?}: {err}"
    );
    assert!(out.stdout.is_empty(), "{args:?}: printed a result");
}

#[test]
fn cli_numbers_out_of_range_exit_64_before_anything_is_allocated() {
    let dir = temp_dir("ranges");
    let (key, cur) = (dir.join("key.png"), dir.join("cur.png"));
    let pose = Pose {
        x: 0.0,
        y: 0.0,
        z: 0.25,
        theta: 0.0,
    };
    save_view(&key, &pose, 64);
    save_view(&cur, &pose, 64);
    let (k, c) = (key.to_str().unwrap(), cur.to_str().unwrap());
    // Issue 17: this aborted with "memory allocation of 40000800000 bytes failed" (exit 134).
    assert_usage_error(
        &["register", k, c, "--size", "100000"],
        &["--size", "100000", "[32, 4096]"],
    );
    assert_usage_error(
        &["register", k, c, "--size", "0"],
        &["--size", "[32, 4096]"],
    );
    assert_usage_error(&["register", k, c, "--size=-3"], &["--size", "-3"]);
    // In range but larger than the images: named, before the registrar is planned.
    assert_usage_error(
        &["register", k, c, "--size", "128"],
        &["--size 128", "key.png", "64x64"],
    );
    assert_usage_error(&["bench", "--size", "100000"], &["--size", "[32, 4096]"]);
    assert_usage_error(
        &["extract", k, "-o", "x.csv", "--size", "5000"],
        &["--size", "[32, 4096]"],
    );
    assert_usage_error(
        &["extract", k, "-o", "x.csv", "--period", "0"],
        &["--period", "(0, 10]"],
    );
    assert_usage_error(
        &["extract", k, "-o", "x.csv", "--relay-threshold", "NaN"],
        &["--relay-threshold"],
    );
    assert_usage_error(
        &["extract", k, "-o", "x.csv", "--focal-px=-300"],
        &["--focal-px"],
    );
    assert_usage_error(&["demo", "--duration", "1e9"], &["--duration", "(0, 120]"]);
    assert_usage_error(
        &["run", "--check", "--log-level", "loud=="],
        &["--log-level"],
    );
    // A bad flag is a usage error too (clap's own exit 2 otherwise).
    assert_usage_error(&["sim", "paper-4.3", "--output", "x"], &["--output"]);
    assert!(!std::path::Path::new("x.csv").exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn flags_are_spelled_alike_across_subcommands() {
    // Folders: `--out DIR` (extract's figures: `--plot DIR`); a written file: `-o, --output FILE`.
    let help = |sub: &str| {
        let out = vservo(&[sub, "--help"]);
        assert!(out.status.success());
        String::from_utf8(out.stdout).unwrap()
    };
    for sub in ["sim", "plot", "demo"] {
        let h = help(sub);
        assert!(h.contains("--out <DIR>"), "{sub} --help:\n{h}");
        assert!(!h.contains("--output"), "{sub} --help:\n{h}");
    }
    let h = help("extract");
    assert!(h.contains("-o, --output <FILE>"), "{h}");
    assert!(h.contains("--plot <DIR>"), "{h}");
    assert!(help("ctl").contains("--socket <PATH>"));
    let h = help("run");
    for flag in [
        "--config <CONFIG>",
        "--ctl-socket <PATH>",
        "--log-level <FILTER>",
    ] {
        assert!(h.contains(flag), "run --help lacks {flag}:\n{h}");
    }
    assert!(h.contains("/etc/vservo/vservo.toml"), "{h}");
}

/// A telemetry file written by the daemon's own writer: the reference moves, the measurement
/// lags; the first 5 ticks have no measurement, the first 10 are Idle.
fn write_telemetry(path: &Path, rows: usize) {
    use std::sync::Arc;
    use vservo_daemon::State;
    use vservo_daemon::control::Row;
    use vservo_daemon::telemetry::{TelemetrySink, TelemetryWriter};
    let sink = Arc::new(TelemetrySink::new(rows));
    let writer = TelemetryWriter::start(path, sink.clone()).unwrap();
    for i in 0..rows {
        let t = i as f64 * 0.001;
        let t_us = 1_000_000 + i as u64 * 1000;
        sink.push(Row {
            tick: i as u64 + 1,
            t_us,
            t_ref_s: 0.5,
            state: if i < 10 { State::Idle } else { State::Running },
            xi_ref: [10.0 * t, 0.5, 1.0, 0.5],
            xi_c: [10.0 * (t - 0.03), 0.5, 1.0, 0.5],
            capture_us: if i < 5 { 0 } else { t_us - 30_000 },
            error: [0.5; 4],
            v: [0.5; 4],
            peak: 0.5,
            relay: 0,
            latency_us: 0,
            processing_us: 0,
            z0_m: 0.5,
            theta0_rad: 0.5,
            sent: true,
        });
    }
    assert_eq!(writer.finish().unwrap(), rows as u64);
    assert_eq!(sink.dropped(), 0);
}

#[test]
fn plot_draws_tracking_and_velocity_figures_from_telemetry() {
    let dir = temp_dir("plot");
    let csv = dir.join("telemetry.csv");
    write_telemetry(&csv, 200);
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
        err.contains("bad.csv:1") && err.contains("not a vservo telemetry header"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// A fake daemon on a control socket in `dir` answering every request with `answer`.
fn fake_daemon(dir: &Path, answer: &'static str) -> std::path::PathBuf {
    use std::io::{BufRead, BufReader, Write};
    let socket = dir.join("ctl.sock");
    let listener = std::os::unix::net::UnixListener::bind(&socket).unwrap();
    std::thread::spawn(move || {
        for stream in listener.incoming().map_while(Result::ok) {
            let mut line = String::new();
            BufReader::new(&stream).read_line(&mut line).ok();
            (&stream).write_all(answer.as_bytes()).ok();
        }
    });
    socket
}

#[test]
fn ctl_refuses_a_daemon_of_another_reply_version_naming_both() {
    let dir = temp_dir("ctl-version");
    // The replies of a daemon from before the typed replies: no version field.
    let socket = fake_daemon(&dir, "{\"ok\":true,\"state\":\"Idle\"}\n");
    let out = vservo(&["ctl", "status", "--socket", socket.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("version 1 (no version field)") && err.contains("this vservo ctl version 2"),
        "{err}"
    );
}

#[test]
fn ctl_status_with_a_malformed_status_field_is_unreadable_not_ok() {
    let dir = temp_dir("ctl-malformed");
    // Version and ok right, but `tick` is not a number: the status fields do not parse.
    let socket = fake_daemon(
        &dir,
        "{\"version\":2,\"ok\":true,\"state\":\"Idle\",\"tick\":\"x\"}\n",
    );
    let out = vservo(&["ctl", "status", "--socket", socket.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("unreadable answer"), "{err}");
}

#[test]
fn ctl_prints_a_typed_refusal_and_exits_1() {
    let dir = temp_dir("ctl-refusal");
    let socket = fake_daemon(
        &dir,
        "{\"version\":2,\"ok\":false,\"state\":\"LinkDown\",\"refusal\":\"not started: the robot link is down\"}\n",
    );
    let out = vservo(&["ctl", "start", "--socket", socket.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("vservo ctl start: not started: the robot link is down (state LinkDown)"),
        "{err}"
    );
}

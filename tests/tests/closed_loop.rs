//! The paper's §6 experiment in closed loop (issue 8), with the real binaries on loopback:
//! `sim-robot` (virtual camera with 30 ms latency and sensor noise, 50 ms actuator lag, true
//! pose logged) and `vservo run`, following a reference extracted from a rendered teaching
//! video. λ = 1.5, 125 ms camera period, Z0 estimated online (Kalman, initial guess 0.4 m for a
//! true 0.25 m). Three runs from the key pose:
//! - feedback only (Eq. (1), one command per frame);
//! - feedforward in the paper's mode (Eq. (7), one command per frame, held);
//! - feedforward in the preview mode (1 ms control tick, feedforward ahead by the robot lag).
//!
//! The taught motion is a constant-speed move like the paper's (§6: "reference move is constant
//! velocity move"), bent into an arc so that the velocity direction keeps changing, moving in
//! all four DOF at once. On a straight line the held command of the paper's mode is exact and
//! both feedforward modes are about 500 times better than feedback only; on the arc the paper
//! mode's hold + latency + lag (about 0.15 s) costs roughly ω·0.15 of the feedback-only error
//! (about 0.09 here at ω = 0.6 rad/s; 0.19 on the demo's 5 s spiral), while the preview mode
//! stays near 0.005. Tracking errors are measured against the simulator's *true* pose (pose
//! log → features, DESIGN.md §1), not the daemon's measurement, after a 2 s start-up
//! transient.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use vservo_control::Pose;
use vservo_testkit::{F_PX, KEY, RunAnalysis, SIZE, SimRobot, Teaching};

/// Length of the taught motion, s.
const TEACH_S: f64 = 6.0;
/// Start-up transient left out of the tracking error, s.
const TRANSIENT_S: f64 = 2.0;

/// Radius of the arc, m.
const ARC_R_M: f64 = 0.03;
/// Angular rate along the arc, rad/s (18 mm/s, 22 px/s in the image at the key depth).
const ARC_W: f64 = 0.6;

/// The taught motion: an arc at constant speed through the key pose, rising 3 mm/s in Z and
/// turning 0.05 rad/s in Θ.
fn taught_pose(t: f64) -> Pose {
    let a = ARC_W * t;
    Pose::new(
        KEY.x() + ARC_R_M * (a.cos() - 1.0),
        KEY.y() + ARC_R_M * a.sin(),
        KEY.z() + 0.003 * t,
        KEY.theta() + 0.05 * t,
    )
}

/// One `vservo run` against a fresh sim-robot; returns the analysis.
fn run(dir: &Path, teaching: &Teaching, name: &str, control: &str) -> RunAnalysis {
    run_with(dir, teaching, name, control, &[])
}

/// As [`run`], with sim-robot started with `sim_args` (its camera's nuisances).
fn run_with(
    dir: &Path,
    teaching: &Teaching,
    name: &str,
    control: &str,
    sim_args: &[&str],
) -> RunAnalysis {
    let pose_log = dir.join(format!("pose-{name}.csv"));
    let telemetry = dir.join(format!("telemetry-{name}.csv"));
    let sim = SimRobot::start_with(&KEY, &pose_log, "127.0.0.1:0", sim_args);
    let config = dir.join(format!("{name}.toml"));
    std::fs::write(
        &config,
        format!(
            "[reference]\nfile = \"{}\"\nframes = \"{}\"\n\
             [camera]\nsource = \"sim\"\nperiod-s = 0.125\nfocal-length-px = {F_PX}\n\
             size-px = {SIZE}\n\
             [control]\nlambda = 1.5\nperiod-s = 0.001\nstart = \"immediate\"\n\
             at-end = \"stop\"\nend-hold-s = 0.5\n{}\n\
             [depth]\nmethod = \"kalman\"\nz0-m = 0.4\n\
             [link]\nrobot = \"{}\"\nkey-file = \"{}\"\n\
             [realtime]\ncontrol-priority = 0\nvision-priority = 0\n\
             {safety}\
             [telemetry]\npath = \"{}\"\n",
            teaching.reference_file.display(),
            teaching.frames.display(),
            vservo_testkit::loaded_machine_control(control),
            sim.addr,
            vservo_testkit::wire::test_key_file(dir).display(),
            telemetry.display(),
            safety = vservo_testkit::LOADED_MACHINE_SAFETY
        ),
    )
    .unwrap();
    let started = Instant::now();
    let out = vservo_testkit::output_within(
        Command::new(vservo_testkit::bin("vservo"))
            .args(["run", "--config"])
            .arg(&config)
            .env("RUST_LOG", "warn"),
        Duration::from_secs(180),
    );
    assert!(
        out.status.success(),
        "vservo run ({name}) failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    sim.stop(); // flushes the pose log
    let a = vservo_testkit::analyse(
        &telemetry,
        &pose_log,
        &teaching.reference,
        &KEY,
        TRANSIENT_S,
    );
    println!(
        "{name:<12} {:.1} s: tracking RMS ξx {:.4} px, ξy {:.4} px, 1/κ {:.2e}, θ {:.2e} rad \
         ({} samples); Z0 {:.4} m",
        started.elapsed().as_secs_f64(),
        a.tracking_rms[0],
        a.tracking_rms[1],
        a.tracking_rms[2],
        a.tracking_rms[3],
        a.tracking_samples,
        a.z0_m
    );
    assert!(
        a.tracking_samples > 300,
        "{name}: {} samples",
        a.tracking_samples
    );
    a
}

#[test]
fn feedforward_beats_feedback_like_figs_13_14_and_the_measurement_matches_the_truth() {
    let dir = vservo_testkit::temp_dir("closed-loop");
    let teaching = vservo_testkit::teach(&dir, TEACH_S, taught_pose);
    let feedback = run(
        &dir,
        &teaching,
        "feedback",
        "mode = \"paper\"\nfeedforward = false",
    );
    let paper = run(
        &dir,
        &teaching,
        "feedforward",
        "mode = \"paper\"\nfeedforward = true",
    );
    let preview = run(
        &dir,
        &teaching,
        "preview",
        "mode = \"preview\"\nfeedforward = true",
    );

    let names = ["ξx", "ξy", "1/κ", "θ"];
    let ratio = |a: &RunAnalysis, k: usize| a.tracking_rms[k] / feedback.tracking_rms[k];
    for (label, a) in [
        ("feedforward/feedback", &paper),
        ("preview/feedback", &preview),
    ] {
        let r: Vec<String> = (0..4)
            .map(|k| format!("{} {:.4}", names[k], ratio(a, k)))
            .collect();
        println!("{label}: {}", r.join(", "));
    }
    // The comparison must be meaningful: feedback only lags visibly (≈ v/|λ + iω| ≈ 13 px).
    assert!(
        feedback.tracking_rms[0] > 3.0 && feedback.tracking_rms[1] > 3.0,
        "feedback-only error implausibly small: {:?}",
        feedback.tracking_rms
    );
    for (k, name) in names.iter().enumerate().take(2) {
        assert!(
            ratio(&paper, k) <= 0.2,
            "feedforward (paper mode) {name} ratio {:.4} > 1/5",
            ratio(&paper, k)
        );
        assert!(
            ratio(&preview, k) <= 0.03,
            "preview {name} ratio {:.4} > 3/100",
            ratio(&preview, k)
        );
    }
    for (k, name) in names.iter().enumerate().skip(2) {
        assert!(
            ratio(&paper, k) <= 1.0 && ratio(&preview, k) <= 1.0,
            "feedforward worse than feedback on {name}: paper {:.3}, preview {:.3}",
            ratio(&paper, k),
            ratio(&preview, k)
        );
    }

    // Z0 was estimated online from the wrong initial guess.
    for (name, a) in [
        ("feedback", &feedback),
        ("feedforward", &paper),
        ("preview", &preview),
    ] {
        assert!(
            (a.z0_m - KEY.z()).abs() < 0.02 * KEY.z(),
            "{name}: Z0 {:.4} m, true {}",
            a.z0_m,
            KEY.z()
        );
    }

    // The daemon's online ξ_c agrees with the truth at each capture time, within the
    // registration accuracy: 0.1 px, 0.05 % in scale, 0.05°.
    for (name, a) in [
        ("feedback", &feedback),
        ("feedforward", &paper),
        ("preview", &preview),
    ] {
        let m = a.measurement_rms;
        let xy = m[0].hypot(m[1]);
        println!(
            "{name:<12} ξ_c vs truth over {} frames: ξxy RMS {xy:.4} px (ξx {:.4}, ξy {:.4}), \
             1/κ RMS {:.4} %, θ RMS {:.4}°",
            a.measurements,
            m[0],
            m[1],
            m[2] * 100.0,
            m[3].to_degrees()
        );
        assert!(
            a.measurements >= 40,
            "{name}: only {} measurements",
            a.measurements
        );
        assert!(xy < 0.1, "{name}: ξ_c vs truth ξxy RMS {xy} px");
        assert!(m[2] < 5e-4, "{name}: ξ_c vs truth 1/κ RMS {}", m[2]);
        assert!(
            m[3].to_degrees() < 0.05,
            "{name}: ξ_c vs truth θ RMS {}°",
            m[3].to_degrees()
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Mean POC peak of the measurements a run's telemetry holds (one row per tick: the rows whose
/// capture time changes).
fn mean_peak(telemetry: &Path) -> f64 {
    let text = std::fs::read_to_string(telemetry).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (capture, peak) = (col("capture_us"), col("peak"));
    let (mut last, mut sum, mut n) = ("", 0.0, 0usize);
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        if f[capture] != last && f[capture] != "0" {
            last = f[capture];
            if let Ok(p) = f[peak].parse::<f64>() {
                sum += p;
                n += 1;
            }
        }
    }
    sum / n.max(1) as f64
}

/// Issue 14: the whole loop under a real camera's nuisances (sim-robot `--realism`: the light
/// dimming to 65 % with a turning shading ramp, 20 ms exposure blur from the arm's velocity,
/// a hand crossing the view from 5 s, JPEG 60): both feedforward modes keep tracking, within
/// the clean runs' bounds, and the measurement stays near the truth. The nuisances did reach
/// the camera: the POC peaks are lower than a clean camera's.
#[test]
fn the_loop_tracks_under_a_real_cameras_nuisances() {
    let dir = vservo_testkit::temp_dir("closed-loop-realism");
    let teaching = vservo_testkit::teach(&dir, TEACH_S, taught_pose);
    let clean = run(
        &dir,
        &teaching,
        "preview-clean",
        "mode = \"preview\"\nfeedforward = true",
    );
    let clean_peak = mean_peak(&dir.join("telemetry-preview-clean.csv"));
    for (name, control, bound_px) in [
        (
            "preview-realism",
            "mode = \"preview\"\nfeedforward = true",
            0.1,
        ),
        ("paper-realism", "mode = \"paper\"\nfeedforward = true", 3.0),
    ] {
        let a = run_with(&dir, &teaching, name, control, &["--realism"]);
        let m = a.measurement_rms;
        let peak = mean_peak(&dir.join(format!("telemetry-{name}.csv")));
        println!(
            "{name}: tracking RMS ξx {:.4} ξy {:.4} px (clean preview {:.4} {:.4}); ξ_c vs truth \
             ξx {:.4} ξy {:.4} px, 1/κ {:.4} %; mean peak {peak:.3} (clean {clean_peak:.3})",
            a.tracking_rms[0],
            a.tracking_rms[1],
            clean.tracking_rms[0],
            clean.tracking_rms[1],
            m[0],
            m[1],
            m[2] * 100.0
        );
        assert!(
            peak < 0.9 * clean_peak,
            "{name}: peaks {peak:.3} against {clean_peak:.3}: the nuisances are not on"
        );
        for k in 0..2 {
            assert!(
                a.tracking_rms[k] < bound_px,
                "{name}: tracking RMS {:.4} px > {bound_px}",
                a.tracking_rms[k]
            );
        }
        assert!(m[0].hypot(m[1]) < 0.1, "{name}: ξ_c vs truth {m:?}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

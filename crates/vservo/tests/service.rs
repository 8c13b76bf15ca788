//! The service layer of issue 7 with the real binaries on loopback: systemd's notify protocol
//! under a fake `NOTIFY_SOCKET`, the `vservo ctl` socket, start gating and SIGTERM.

mod util;

use std::os::unix::net::UnixDatagram;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;
use sim_robot::pose_log::{PoseLog, Row as PoseRow};
use util::{TEACH_S, first_row, taught_pose};
use vservo_daemon::State;
use vservo_proto::now_us;
use vservo_testkit::{KEY, SimRobot, VservoRun, ctl, teach, temp_dir, wait_until, write_config};

/// The `status --json` answer has every documented key with the right type.
fn assert_status_shape(v: &Value) {
    assert_eq!(v["ok"], true, "{v}");
    let state = v["state"].as_str().expect("state");
    assert!(
        ["Idle", "Running", "Lost", "LinkDown", "Stopped"].contains(&state),
        "{v}"
    );
    assert!(v["link"]["up"].is_boolean(), "{v}");
    assert!(
        v["link"]["connects"].is_u64() && v["link"]["rtt_us"].is_u64(),
        "{v}"
    );
    for key in ["error", "xi_c"] {
        for c in ["xi_x", "xi_y", "inv_kappa", "theta"] {
            assert!(v[key][c].is_f64(), "{key}.{c}: {v}");
        }
    }
    for key in ["peak", "z0_m", "theta0_rad", "t_ref_s"] {
        assert!(v[key].is_f64(), "{key}: {v}");
    }
    for key in [
        "version",
        "relay",
        "tick",
        "frames_processed",
        "frames_received",
        "frames_skipped",
        "vision_errors",
        "late_key_sets",
        "warm_starts",
    ] {
        assert!(v[key].is_u64(), "{key}: {v}");
    }
    for path in ["capture_to_command", "arrival_to_command"] {
        for key in ["count", "p50_us", "p99_us", "max_us"] {
            assert!(
                v["latency"][path][key].is_u64(),
                "latency.{path}.{key}: {v}"
            );
        }
    }
    assert!(
        v["measured"].is_boolean() && v["can_start"].is_boolean(),
        "{v}"
    );
    assert!(
        v["lost"].is_null() || v["lost"]["reason"].is_string(),
        "{v}"
    );
}

#[test]
fn under_systemd_ready_watchdog_idle_until_ctl_start_follows_and_sigterm_stops() {
    let dir = temp_dir("service");
    let taught = teach(&dir, TEACH_S, taught_pose);
    let pose_log = dir.join("pose.csv");
    let sim = SimRobot::start(&KEY, &pose_log);
    let config = write_config(&dir, &taught, &sim.addr, "start = \"command\"", "");

    // A fake systemd: a datagram socket collecting (arrival, message).
    let notify_path = dir.join("notify.sock");
    let notify = UnixDatagram::bind(&notify_path).unwrap();
    notify
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let messages = Arc::new(Mutex::new(Vec::<(Instant, String)>::new()));
    let collector = {
        let messages = messages.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 512];
            let quiet_until = |m: &Mutex<Vec<(Instant, String)>>| {
                m.lock()
                    .unwrap()
                    .iter()
                    .any(|(_, s)| s.contains("STOPPING=1"))
            };
            let started = Instant::now();
            while started.elapsed() < Duration::from_secs(40) {
                match notify.recv(&mut buf) {
                    Ok(n) => {
                        let text = String::from_utf8_lossy(&buf[..n]).into_owned();
                        messages.lock().unwrap().push((Instant::now(), text));
                    }
                    Err(_) if quiet_until(&messages) => break,
                    Err(_) => {}
                }
            }
        })
    };
    let spawned = Instant::now();
    let mut daemon = VservoRun::start(
        &dir,
        &config,
        &[
            ("NOTIFY_SOCKET", notify_path.to_str().unwrap()),
            ("WATCHDOG_USEC", "400000"),
        ],
    );
    let ready = |m: &Mutex<Vec<(Instant, String)>>| {
        m.lock()
            .unwrap()
            .iter()
            .find(|(_, s)| s == "READY=1")
            .map(|(t, _)| *t)
    };
    assert!(
        wait_until(Duration::from_secs(10), || ready(&messages).is_some()),
        "no READY=1\n{}",
        daemon.stderr()
    );
    println!(
        "READY=1 {:?} after spawn",
        ready(&messages).unwrap() - spawned
    );
    // READY=1 means the threads are up and the link connected or retrying: the socket answers.
    let status = daemon.status();
    assert_status_shape(&status);

    // Start gating: connected, measuring, but idle and not moving until `vservo ctl start`.
    let status = wait_until(Duration::from_secs(5), || {
        let s = daemon.status();
        s["link"]["up"] == true && s["measured"] == true
    });
    assert!(status, "never connected and measuring\n{}", daemon.stderr());
    std::thread::sleep(Duration::from_millis(1000));
    let idle = daemon.status();
    assert_eq!(idle["state"], "Idle", "{idle}");
    assert_status_shape(&idle);
    let human = daemon.ctl(&["status"]);
    let text = String::from_utf8_lossy(&human.stdout);
    assert!(
        human.status.success() && text.contains("state      Idle") && text.contains("Z0"),
        "{text}"
    );
    let start_us = now_us();
    daemon.start_motion(Duration::from_secs(5));
    let running = daemon.wait_state("Running", Duration::from_secs(2));
    assert_status_shape(&running);

    // Follow the reference for 1.5 s (to mid-motion, where the robot is fastest), then SIGTERM.
    std::thread::sleep(Duration::from_millis(1500));
    let mid = daemon.status();
    assert_eq!(mid["state"], "Running", "{mid}");
    assert!(
        mid["measured"] == true && mid["peak"].as_f64().unwrap() > 0.1,
        "{mid}"
    );
    // The live latency figures: one sample per frame followed by a command, both measured at
    // the same command.
    let live = &mid["latency"];
    let live_count = live["arrival_to_command"]["count"].as_u64().unwrap();
    assert!(live_count >= 5, "{mid}");
    assert_eq!(
        live["capture_to_command"]["count"].as_u64(),
        Some(live_count)
    );
    let p50 = live["arrival_to_command"]["p50_us"].as_u64().unwrap();
    assert!(p50 > 0 && p50 <= live["arrival_to_command"]["p99_us"].as_u64().unwrap());
    let term_us = now_us();
    let term = Instant::now();
    daemon.signal("TERM");
    let exit = daemon.wait(Duration::from_secs(5));
    let exit_after = term.elapsed();
    assert_eq!(exit.code(), Some(0), "{}", daemon.stderr());
    assert!(!dir.join("ctl.sock").exists(), "control socket left behind");
    collector.join().unwrap();
    // Let the robot's actuator lag play out in the pose log, then flush it.
    std::thread::sleep(Duration::from_millis(1000));
    drop(sim);

    // The notify messages: READY=1, WATCHDOG=1 about every WATCHDOG_USEC / 2, STOPPING=1.
    let messages = messages.lock().unwrap().clone();
    let ready_at = ready(&Mutex::new(messages.clone())).unwrap();
    let dogs: Vec<Instant> = messages
        .iter()
        .filter(|(t, s)| s == "WATCHDOG=1" && *t > ready_at)
        .map(|(t, _)| *t)
        .collect();
    let gaps: Vec<f64> = dogs
        .windows(2)
        .map(|w| (w[1] - w[0]).as_secs_f64())
        .collect();
    let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
    let worst = gaps.iter().copied().fold(0.0, f64::max);
    println!(
        "WATCHDOG=1 x{}: mean interval {:.1} ms, max {:.1} ms (WATCHDOG_USEC 400 ms)",
        dogs.len(),
        mean * 1e3,
        worst * 1e3
    );
    assert!(gaps.len() >= 10, "{messages:?}");
    assert!((mean - 0.2).abs() < 0.02, "mean watchdog interval {mean} s");
    assert!(
        worst < 0.4,
        "a watchdog gap of {worst} s would trip systemd"
    );
    assert!(
        messages.iter().any(|(_, s)| s == "STOPPING=1"),
        "{messages:?}"
    );

    // The robot: still before the start; moved after; zero velocity soon after SIGTERM.
    let log = PoseLog::load(&pose_log).unwrap();
    let log = log.rows();
    let key = [KEY.x(), KEY.y(), KEY.z(), KEY.theta()];
    let before: Vec<&PoseRow> = log.iter().filter(|r| r.t_us < start_us).collect();
    assert!(
        before.len() > 100,
        "only {} pose rows before start",
        before.len()
    );
    for r in &before {
        let (t, p, v, mode) = (r.t_us, r.pose, r.velocity, &r.mode);
        assert!(
            v.iter().all(|x| *x == 0.0) && mode == "Idle",
            "moved before start at {t}: {p:?} {v:?} {mode}"
        );
        assert!((0..4).all(|k| (p[k] - key[k]).abs() < 1e-12), "{p:?}");
    }
    let at_term = log.iter().rfind(|r| r.t_us <= term_us).unwrap();
    let moved = ((at_term.pose[0] - key[0]).powi(2) + (at_term.pose[1] - key[1]).powi(2)).sqrt();
    let speed_at_term = at_term.velocity[0].hypot(at_term.velocity[1]);
    println!(
        "at SIGTERM: moved {:.2} mm from the key, speed {:.2} mm/s",
        moved * 1e3,
        speed_at_term * 1e3
    );
    assert!(moved > 2e-3 && speed_at_term > 2e-3, "{at_term:?}");
    let stopped = log
        .iter()
        .find(|r| r.t_us > term_us && r.mode == "Stopped")
        .unwrap_or_else(|| panic!("sim-robot never got a Stop"));
    let still = log
        .iter()
        .find(|r| r.t_us > term_us && r.velocity.iter().all(|x| x.abs() < 1e-5))
        .expect("the robot never came to rest");
    let stop_ms = (stopped.t_us - term_us) as f64 * 1e-3;
    let still_ms = (still.t_us - term_us) as f64 * 1e-3;
    println!(
        "SIGTERM -> robot mode Stopped {stop_ms:.0} ms, -> |v| < 1e-5 {still_ms:.0} ms, \
         -> exit {exit_after:?}"
    );
    assert!(
        stop_ms < 300.0,
        "Stop reached the robot {stop_ms} ms after SIGTERM"
    );
    assert!(
        still_ms < 1000.0,
        "robot at rest {still_ms} ms after SIGTERM"
    );
    assert!(
        log.iter()
            .filter(|r| r.t_us > still.t_us)
            .all(|r| r.velocity.iter().all(|x| x.abs() < 1e-5))
    );

    // Following: the tracking error while running was small (ξ_c − ξ_ref, px).
    let tel = vservo_daemon::telemetry::read(&dir.join("telemetry.csv")).unwrap();
    let summary = daemon.summary();
    assert_eq!(
        tel.len() as u64,
        summary["ticks"].as_u64().unwrap(),
        "flushed"
    );
    assert_eq!(summary["final_state"], "Stopped");
    assert_eq!(tel[tel.len() - 1].state, State::Stopped);
    // The exit summary's latency figures cover at least what `status` showed mid-run, and no
    // reference frame's key was set on the latency path (issue 16).
    let count = |k: &str| summary[k]["count"].as_u64().unwrap();
    assert!(count("arrival_to_command") >= live_count, "{summary}");
    assert_eq!(count("capture_to_command"), count("arrival_to_command"));
    assert_eq!(summary["late_key_sets"], 0, "{summary}");
    let first_run = first_row(&tel, 0, State::Running).unwrap();
    let errs: Vec<f64> = (first_run..tel.len())
        .filter(|&i| tel[i].state == State::Running && tel[i].t_ref_s > 0.5)
        .map(|i| tel[i].error[0].hypot(tel[i].error[1]))
        .collect();
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
    println!(
        "tracking while running: |e_xy| RMS {rms:.3} px over {} ticks",
        errs.len()
    );
    assert!(errs.len() > 500 && rms < 1.0, "RMS {rms} px");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn ctl_without_a_daemon_is_one_clear_line_and_a_nonzero_exit() {
    let dir = temp_dir("ctl-none");
    // No socket at all.
    let out = ctl(&dir.join("nothing.sock"), &["status"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(69), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("no vservo daemon at") && err.contains("nothing.sock"),
        "{err}"
    );
    // A stale socket file nobody listens on.
    let stale = dir.join("stale.sock");
    drop(std::os::unix::net::UnixListener::bind(&stale).unwrap());
    let out = ctl(&stale, &["start", "--json"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(69), "{err}");
    assert!(
        err.contains("stale socket") && out.stdout.is_empty(),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn status_json_shape_and_refused_start_without_a_robot() {
    let dir = temp_dir("ctl-shape");
    let taught = teach(&dir, TEACH_S, taught_pose);
    // A port nobody listens on: the link keeps retrying.
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let robot = closed.local_addr().unwrap().to_string();
    drop(closed);
    // A stale socket file from a dead daemon is replaced.
    drop(std::os::unix::net::UnixListener::bind(dir.join("ctl.sock")).unwrap());
    let config = write_config(&dir, &taught, &robot, "start = \"command\"", "");
    let mut daemon = VservoRun::start(&dir, &config, &[]);
    let status = daemon.wait_state("LinkDown", Duration::from_secs(10));
    assert_status_shape(&status);
    assert_eq!(status["link"]["up"], false);
    assert_eq!(status["measured"], false);
    assert_eq!(status["can_start"], false);
    // The socket is 0660.
    let mode = std::os::unix::fs::PermissionsExt::mode(
        &std::fs::metadata(&daemon.socket).unwrap().permissions(),
    );
    assert_eq!(mode & 0o777, 0o660, "{mode:o}");
    // A start cannot succeed: refused with the reason, exit 1, state unchanged.
    let out = daemon.ctl(&["start", "--json"]);
    assert_eq!(out.status.code(), Some(1));
    let answer: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(answer["ok"], false);
    assert!(
        answer["refusal"].as_str().unwrap().contains("link is down"),
        "{answer}"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    // A second daemon on the same socket is refused rather than stealing it.
    let second = std::process::Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["run", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert_eq!(second.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&second.stderr).contains("another vservo daemon"));
    // SIGINT: exit 0 with the link down too.
    daemon.signal("INT");
    assert_eq!(
        daemon.wait(Duration::from_secs(5)).code(),
        Some(0),
        "{}",
        daemon.stderr()
    );
    std::fs::remove_dir_all(&dir).ok();
}

//! Issue 12 with the real binaries: motion only on an operator's start. A crash and restart
//! never moves the robot until `vservo ctl start` (the run marker), the shipped config waits
//! for a start (sim-robot's pose log), and dangerous configs exit 78 naming the rule.

mod util;

use std::time::Duration;

use sim_robot::pose_log::{PoseLog, Row as PoseRow};
use util::{TEACH_S, taught_pose};
use vservo_proto::now_us;
use vservo_testkit::{KEY, SimRobot, VservoRun, pose_miss, teach, temp_dir, write_config};

/// The largest distance (m) of the logged poses in `[from_us, to_us]` from the first of them.
fn max_motion(log: &[PoseRow], from_us: u64, to_us: u64) -> (usize, f64) {
    let rows: Vec<_> = log
        .iter()
        .filter(|r| r.t_us >= from_us && r.t_us <= to_us)
        .collect();
    let Some(first) = rows.first() else {
        return (0, 0.0);
    };
    let d = rows
        .iter()
        .map(|r| {
            (0..3)
                .map(|k| (r.pose[k] - first.pose[k]).powi(2))
                .sum::<f64>()
                .sqrt()
                .max((r.pose[3] - first.pose[3]).abs())
        })
        .fold(0.0, f64::max);
    (rows.len(), d)
}

#[test]
fn row_crash_and_restart_moves_nothing_until_ctl_start() {
    let dir = temp_dir("crash-restart");
    let taught = teach(&dir, TEACH_S, taught_pose);
    let pose_log = dir.join("pose.csv");
    let sim = SimRobot::start(&KEY, &pose_log);
    // A simulation config with start = "immediate": the first run moves by itself.
    let config = write_config(&dir, &taught, &sim.addr, "start = \"immediate\"", "");
    let state = dir.join("state");
    std::fs::create_dir_all(&state).unwrap();
    let env = [("STATE_DIRECTORY", state.to_str().unwrap())];
    let mut first = VservoRun::start(&dir, &config, &env);
    first.wait_state("Running", Duration::from_secs(10));
    std::thread::sleep(Duration::from_millis(300));
    // A crash (as a panic's abort or the watchdog's SIGKILL would): no clean exit.
    first.signal("KILL");
    first.wait(Duration::from_secs(5));
    assert!(
        state.join("running").exists(),
        "the run marker must survive a crash"
    );
    // The robot's command watchdog (250 ms) stops it.
    std::thread::sleep(Duration::from_millis(600));

    let from_us = now_us();
    let mut second = VservoRun::start(&dir, &config, &env);
    let idle = second.wait_state("Idle", Duration::from_secs(10));
    // Ready to move (link up, fresh good measurements), yet it waits for the operator.
    second.wait_can_start(Duration::from_secs(5));
    for _ in 0..15 {
        let s = second.status();
        assert_eq!(
            s["state"], "Idle",
            "moved after a restart without a start: {s}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let before_start = second.status();
    let to_us = now_us();
    second.start_motion(Duration::from_secs(10));
    second.wait_state("Running", Duration::from_secs(1));
    std::thread::sleep(Duration::from_millis(300));
    second.signal("TERM");
    assert_eq!(second.wait(Duration::from_secs(5)).code(), Some(0));
    assert!(
        !state.join("running").exists(),
        "a clean exit removes the run marker"
    );
    let log = second.stderr();
    assert!(log.contains("restart detected"), "{log}");
    drop(sim);
    let (rows, moved) = max_motion(PoseLog::load(&pose_log).unwrap().rows(), from_us, to_us);
    assert!(rows > 100, "too few pose rows ({rows})");
    assert!(moved < 1e-6, "the robot moved {moved} m before ctl start");
    let ticks = before_start["tick"].as_u64().unwrap_or(0);
    println!(
        "| crash (SIGKILL) and restart, start = \"immediate\" | Idle until ctl start | {ticks} \
         ticks idle with can_start = true (first status {}) | pose log: {moved:.1e} m over \
         {rows} rows before the start |",
        idle["tick"]
    );
}

#[test]
fn the_shipped_config_leaves_the_robot_where_it_is_until_ctl_start() {
    let dir = temp_dir("shipped");
    let taught = teach(&dir, TEACH_S, taught_pose);
    let reference = &taught.reference_file;
    let pose_log = dir.join("pose.csv");
    let sim = SimRobot::start(&KEY, &pose_log);
    let shipped = include_str!("../../../config/vservo.toml");
    let text = shipped
        .replace(
            "file = \"reference.csv\"",
            &format!("file = \"{}\"", reference.display()),
        )
        .replace(
            "robot = \"127.0.0.1:7700\"",
            &format!("robot = \"{}\"", sim.addr),
        )
        .replace(
            "key-file = \"/etc/vservo/link.key\"",
            &format!(
                "key-file = \"{}\"",
                vservo_testkit::wire::test_key_file(&dir).display()
            ),
        )
        .replace(
            "ctl-socket = \"/run/vservo/ctl.sock\"",
            &format!("ctl-socket = \"{}\"", dir.join("ctl.sock").display()),
        );
    // Only the paths and the address differ from the shipped file.
    assert_eq!(
        text.lines().filter(|l| !shipped.contains(*l)).count(),
        4,
        "{text}"
    );
    let config = dir.join("vservo.toml");
    std::fs::write(&config, text).unwrap();
    let mut daemon = VservoRun::start(&dir, &config, &[]);
    daemon.wait_state("Idle", Duration::from_secs(10));
    daemon.wait_can_start(Duration::from_secs(5));
    let from_us = now_us();
    for _ in 0..15 {
        assert_eq!(daemon.status()["state"], "Idle");
        std::thread::sleep(Duration::from_millis(100));
    }
    let to_us = now_us();
    daemon.start_motion(Duration::from_secs(10));
    daemon.wait_state("Running", Duration::from_secs(1));
    std::thread::sleep(Duration::from_millis(300));
    daemon.signal("TERM");
    assert_eq!(daemon.wait(Duration::from_secs(5)).code(), Some(0));
    drop(sim);
    let log = PoseLog::load(&pose_log).unwrap();
    let log = log.rows();
    let (rows, moved) = max_motion(log, 0, to_us);
    assert!(rows > 100, "too few pose rows ({rows})");
    assert!(moved < 1e-6, "the robot moved {moved} m before ctl start");
    let modes: Vec<&str> = log
        .iter()
        .filter(|r| r.t_us >= from_us && r.t_us <= to_us)
        .map(|r| r.mode.as_str())
        .collect();
    assert!(modes.iter().all(|m| *m == "Idle"), "{modes:?}");
}

/// A robot PC whose clock is three minutes off, ahead and then behind (`sim-robot
/// --clock-offset-s`): the daemon maps the robot's timestamps to its own clock and stamps its
/// commands on the robot's (the heartbeats' offset estimate), so the robot's acceptance window
/// (250 ms around its own clock) admits them and the run follows the reference to its end, as
/// with a synchronised robot. Stamped on the daemon's clock every command would be ignored:
/// the robot would not move and the daemon would go Lost (commands not applied).
#[test]
fn row_robot_clock_offset_by_minutes_still_tracks_end_to_end() {
    for offset_s in ["180", "-180"] {
        let dir = temp_dir(&format!("clock-offset{offset_s}"));
        let taught = teach(&dir, TEACH_S, taught_pose);
        let pose_log = dir.join("pose.csv");
        let sim = SimRobot::start_with(
            &KEY,
            &pose_log,
            "127.0.0.1:0",
            &["--clock-offset-s", offset_s],
        );
        // The measurement-age limit is the test configs' 1 s (LOADED_MACHINE_MAX_AGE): with
        // two daemon-and-simulator pairs on CI's 2-core machine, frames arrived 0.3 s late.
        let control = "start = \"command\"\nat-end = \"stop\"\nend-hold-s = 0.5";
        let config = write_config(&dir, &taught, &sim.addr, control, "");
        let mut run = VservoRun::start(&dir, &config, &[]);
        run.wait_can_start(Duration::from_secs(20));
        run.start_motion(Duration::from_secs(10));
        run.follow_to_end(Duration::from_secs(30));
        drop(sim); // flushes the pose log
        let log = PoseLog::load(&pose_log).unwrap();
        let end = log.rows().last().expect("pose rows").pose;
        let miss = pose_miss(end, &taught_pose(TEACH_S));
        println!(
            "| robot clock {offset_s} s off | tracks | final pose minus taught end pose {miss:.5?} \
             (m, m, m, rad) |"
        );
        assert!(
            miss[..3].iter().all(|d| d.abs() < 5e-4) && miss[3].abs() < 5e-3,
            "offset {offset_s} s: {miss:?}"
        );
    }
}

fn check(dir_name: &str, text: &str) -> std::process::Output {
    let dir = temp_dir(dir_name);
    std::fs::write(dir.join("reference.csv"), "").unwrap();
    let config = dir.join("vservo.toml");
    std::fs::write(&config, text).unwrap();
    std::process::Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["run", "--check", "--config"])
        .arg(&config)
        .output()
        .unwrap()
}

#[test]
fn lambda_50_in_paper_mode_exits_78_naming_the_rule() {
    let out = check(
        "lambda50",
        "[reference]\nfile = \"reference.csv\"\n[control]\nmode = \"paper\"\nlambda = 50.0\n",
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(err.contains("lambda-times-camera-period-stable"), "{err}");
}

#[test]
fn a_measurement_age_of_30_s_exits_78_naming_the_key() {
    let out = check(
        "age30",
        "[reference]\nfile = \"reference.csv\"\n[control]\nmax-measurement-age-s = 30\n",
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(err.contains("max-measurement-age-s"), "{err}");
}

#[test]
fn a_usage_error_exits_64() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["run", "--no-such-flag"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(64));
}

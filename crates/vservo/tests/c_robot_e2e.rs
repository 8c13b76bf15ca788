//! `vservo run` drives the C reference robot server (`proto/c/robot_server.c`, built here: a
//! second implementation of the robot side) through a start, a reference and a stop, over the
//! authenticated link; the pose the C server reports follows the taught motion.
//!
//! The C server has no camera, so the daemon's camera replays the teaching video in step with
//! the reference (`camera.source = "replay"`): the measured error stays near zero and the
//! robot is driven by the feedforward of Eq. (7). This checks the link, the handshake, the
//! command path (units, frames, sequence numbers, TTLs), the start and the final Stop against
//! an independent robot implementation, not the visual feedback (sim-robot's tests do that).

mod util;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use util::{TEACH_S, taught_pose};
use vservo_testkit::{F_PX, KEY, SIZE, teach, temp_dir, wire};

/// Builds robot_server.c (C99, warnings as errors, libcrypto).
fn build_server(dir: &Path) -> std::path::PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../proto/c/robot_server.c");
    let exe = dir.join("robot_server");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let out = Command::new(&cc)
        .args([
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Wpedantic",
            "-Werror",
            "-O2",
            "-o",
        ])
        .arg(&exe)
        .arg(&src)
        .args(["-lcrypto", "-lm"])
        .output()
        .unwrap_or_else(|e| panic!("the C compiler {cc:?} is needed: {e}"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    exe
}

#[test]
fn vservo_run_drives_the_c_robot_server_through_start_reference_and_stop() {
    let dir = temp_dir("c-robot");
    let taught = teach(&dir, TEACH_S, taught_pose);
    let (frames, reference) = (&taught.frames, &taught.reference_file);
    let key = wire::test_key_file(&dir);
    let pose_log = dir.join("c-pose.csv");
    let exe = build_server(&dir);
    let pose = format!("{},{},{},{}", KEY.x(), KEY.y(), KEY.z(), KEY.theta());
    let mut server = Command::new(&exe)
        .args(["--listen", "127.0.0.1:0", "--key-file"])
        .arg(&key)
        .args(["--pose", &pose, "--pose-log"])
        .arg(&pose_log)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(dir.join("server.txt")).unwrap())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(server.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let addr = line
        .trim()
        .strip_prefix("robot_server listening on ")
        .expect("the server's address")
        .to_owned();
    let config = dir.join("vservo-c.toml");
    std::fs::write(
        &config,
        format!(
            "[reference]\nfile = \"{}\"\nframes = \"{}\"\n\
             [camera]\nsource = \"replay\"\nreplay = \"{}\"\nperiod-s = 0.125\n\
             focal-length-px = {F_PX}\nsize-px = {SIZE}\n\
             [control]\nmode = \"preview\"\nstart = \"immediate\"\nat-end = \"stop\"\n\
             end-hold-s = 0.3\n{max_age}\n\
             [depth]\nmethod = \"given\"\nz0-m = {}\n\
             [link]\nrobot = \"{addr}\"\nkey-file = \"{}\"\n\
             [realtime]\ncontrol-priority = 0\nvision-priority = 0\n\
             {safety}\
             [service]\nctl-socket = \"{}\"\n",
            reference.display(),
            frames.display(),
            frames.display(),
            KEY.z(),
            key.display(),
            dir.join("ctl.sock").display(),
            safety = vservo_testkit::LOADED_MACHINE_SAFETY,
            max_age = vservo_testkit::LOADED_MACHINE_MAX_AGE
        ),
    )
    .unwrap();
    let out = vservo_testkit::output_within(
        Command::new(env!("CARGO_BIN_EXE_vservo"))
            .args(["run", "--config"])
            .arg(&config)
            .env("RUST_LOG", "info"),
        Duration::from_secs(180),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "vservo run failed: {stderr}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap())
        .unwrap_or_else(|e| panic!("{e}: {stdout}"));
    println!("summary {summary}");
    assert_eq!(summary["final_state"], "Stopped", "{stderr}");
    assert_eq!(summary["connects"], 1);
    assert!(stderr.contains("authenticated"), "{stderr}");
    std::thread::sleep(Duration::from_millis(300));
    Command::new("kill")
        .args(["-TERM", &server.id().to_string()])
        .status()
        .unwrap();
    assert!(server.wait().unwrap().success());

    // The C server's own log: t_us, x, y, z, theta, mode.
    let rows: Vec<(u64, [f64; 4], u32)> = std::fs::read_to_string(&pose_log)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let v = |i: usize| f[i].parse::<f64>().unwrap();
            (
                f[0].parse().unwrap(),
                [v(1), v(2), v(3), v(4)],
                f[5].parse().unwrap(),
            )
        })
        .collect();
    assert!(rows.len() > 200, "{} states", rows.len());
    // The start: the first state in mode Moving (1); the stop: the last state is Stopped (3).
    let start = rows.iter().position(|r| r.2 == 1).expect("the robot moved");
    assert_eq!(rows.last().unwrap().2, 3, "the run ended with a Stop");
    let t0 = rows[start].0;
    let full = [0.015, 0.010, 0.010, 0.10]; // the taught displacement per DOF
    let mut worst = [0.0f64; 4];
    for (t_us, p, _) in &rows[start..] {
        let t = (t_us - t0) as f64 / 1e6;
        let want = taught_pose(t);
        let want = [want.x(), want.y(), want.z(), want.theta()];
        for k in 0..4 {
            worst[k] = worst[k].max((p[k] - want[k]).abs() / full[k]);
        }
    }
    let end = rows.last().unwrap().1;
    let goal = taught_pose(TEACH_S);
    let miss = vservo_testkit::pose_miss(end, &goal);
    println!(
        "C server's pose vs the taught motion: worst deviation {worst:.3?} of the travel; \
         end miss {miss:.5?}"
    );
    for k in 0..4 {
        assert!(
            worst[k] < 0.10,
            "DOF {k} strays {:.0} % of its travel from the reference",
            worst[k] * 100.0
        );
        assert!(
            miss[k].abs() < 0.05 * full[k],
            "DOF {k} ends {:.5} from the taught end pose",
            miss[k]
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

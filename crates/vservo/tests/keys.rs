//! The link key: `vservo keygen FILE` writes 32 random bytes with mode 0600 and never over an
//! existing file; `vservo run` refuses a key file others can read (exit 77 naming the file and
//! its mode, as ssh does) and a config without one (exit 78); a daemon with another key than
//! the robot's never brings the link up and says why, and with the robot's key it does.

mod util;

use std::os::unix::fs::PermissionsExt;
use std::process::Command;
use std::time::Duration;

use util::{TEACH_S, taught_pose};
use vservo_testkit::{KEY, SimRobot, VservoRun, teach, temp_dir, wait_until, wire, write_config};

fn vservo() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vservo"))
}

#[test]
fn keygen_writes_32_random_bytes_with_mode_0600_and_never_overwrites() {
    let dir = temp_dir("keygen");
    let (a, b) = (dir.join("a.key"), dir.join("b.key"));
    for f in [&a, &b] {
        let out = vservo().arg("keygen").arg(f).output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let meta = std::fs::metadata(f).unwrap();
        assert_eq!(meta.len(), 32);
        assert_eq!(meta.permissions().mode() & 0o777, 0o600);
    }
    assert_ne!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        "two keys differ"
    );
    let before = std::fs::read(&a).unwrap();
    let out = vservo().arg("keygen").arg(&a).output().unwrap();
    assert!(
        !out.status.success(),
        "an existing key file is not replaced"
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("a.key"));
    assert_eq!(std::fs::read(&a).unwrap(), before);
    std::fs::remove_dir_all(&dir).ok();
}

fn check(dir: &std::path::Path, link: &str) -> std::process::Output {
    std::fs::write(dir.join("reference.csv"), "unused").unwrap();
    let config = dir.join("vservo.toml");
    std::fs::write(
        &config,
        format!("[reference]\nfile = \"reference.csv\"\n[link]\n{link}\n"),
    )
    .unwrap();
    vservo()
        .args(["run", "--check", "--config"])
        .arg(&config)
        .output()
        .unwrap()
}

#[test]
fn a_key_file_others_can_read_exits_77_naming_file_and_mode() {
    let dir = temp_dir("key-mode");
    let key = wire::test_key_file(&dir);
    for mode in [0o644, 0o640, 0o604, 0o660] {
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(mode)).unwrap();
        let out = check(&dir, "key-file = \"link.key\"");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(77), "mode {mode:o}: {err}");
        assert!(
            err.contains(&key.display().to_string()) && err.contains(&format!("{mode:04o}")),
            "the error names the file and its mode: {err}"
        );
    }
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    let out = check(&dir, "key-file = \"link.key\"");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o400)).unwrap();
    let out = check(&dir, "key-file = \"link.key\"");
    assert_eq!(
        out.status.code(),
        Some(0),
        "read-only for the owner is fine"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_missing_or_malformed_key_file_exits_78_naming_the_key() {
    let dir = temp_dir("key-missing");
    let out = check(&dir, "");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(
        err.contains("link.key-file") && err.contains("keygen"),
        "{err}"
    );
    // A key file that is not there yet: `--check` only warns (the key is provisioned on the
    // machine, not shipped with the configuration), `vservo run` refuses to start.
    check(&dir, "key-file = \"nope.key\"");
    let out = vservo()
        .args(["run", "--config"])
        .arg(dir.join("vservo.toml"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
    assert!(String::from_utf8_lossy(&out.stderr).contains("link.key-file"));
    let short = dir.join("short.key");
    wire::write_key_file(&short, &[1; 32]);
    std::fs::write(&short, [1u8; 16]).unwrap();
    let out = check(&dir, "key-file = \"short.key\"");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(err.contains("16 bytes"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn sim_robot_with_key_a_refuses_a_daemon_with_key_b_and_accepts_key_a() {
    let dir = temp_dir("key-ab");
    let taught = teach(&dir, TEACH_S, taught_pose);
    let sim = SimRobot::start(&KEY, &dir.join("pose.csv")); // the test key ("A")
    let config = write_config(&dir, &taught, &sim.addr, "start = \"command\"", "");
    // Key B in the daemon's config.
    let key_b = wire::write_key_file(&dir.join("b.key"), &[0xbb; 32]);
    let text = std::fs::read_to_string(&config).unwrap();
    let text_b = text.replace(
        &format!("key-file = \"{}\"", dir.join("link.key").display()),
        &format!("key-file = \"{}\"", key_b.display()),
    );
    assert_ne!(text, text_b);
    let config_b = dir.join("vservo-b.toml");
    std::fs::write(&config_b, text_b).unwrap();
    let run = VservoRun::start(&dir, &config_b, &[]);
    assert!(
        wait_until(Duration::from_secs(5), || run
            .stderr()
            .contains("AuthFailed")),
        "the daemon logs why the robot refused it: {}",
        run.stderr()
    );
    let status = run.status();
    assert_eq!(status["link"]["up"], false, "{status}");
    assert_eq!(status["link"]["connects"], 0, "{status}");
    assert!(
        run.stderr().contains("link.key-file"),
        "the log line points at the key: {}",
        run.stderr()
    );
    drop(run);
    let run = VservoRun::start(&dir, &config, &[]);
    assert!(
        wait_until(Duration::from_secs(5), || run.status()["link"]["up"]
            == true),
        "with key A the link comes up: {}",
        run.status()
    );
    assert!(run.stderr().contains("authenticated"), "{}", run.stderr());
    std::fs::remove_dir_all(&dir).ok();
}

/// sim-robot started with `sim_args`, and a daemon config for it (operator start, so nothing
/// moves).
fn robot_and_config(
    name: &str,
    sim_args: &[&str],
) -> (std::path::PathBuf, SimRobot, std::path::PathBuf) {
    let dir = temp_dir(name);
    let taught = teach(&dir, TEACH_S, taught_pose);
    let sim = SimRobot::start_with(&KEY, &dir.join("pose.csv"), "127.0.0.1:0", sim_args);
    let config = write_config(&dir, &taught, &sim.addr, "start = \"command\"", "");
    (dir, sim, config)
}

/// sim-robot's handshake timeout in `an_attacker_connecting_first_does_not_keep_the_daemon_out`,
/// ms: the daemon must be served within half of it.
const STALLED_HANDSHAKE_MS: u64 = 20_000;

/// sim-robot's silence timeout in these tests, ms: long enough that the daemon, started right
/// after the silent controller authenticated, connects while that one still holds control
/// (and is refused Busy) even on a loaded machine, where its start-up can take most of a second.
const SILENCE_MS: u64 = 1500;

#[test]
fn a_half_open_controller_keeps_the_daemon_out_only_for_the_silence_timeout() {
    let (dir, sim, config) = robot_and_config(
        "key-half-open",
        &["--silence-timeout-ms", &SILENCE_MS.to_string()],
    );
    // A controller with the key that authenticates and then goes silent without closing (a
    // crashed daemon's half-open socket).
    let mut old = wire::Peer::connect(&sim.addr);
    old.hello();
    let silent_since = std::time::Instant::now();
    let run = VservoRun::start(&dir, &config, &[]);
    assert!(
        wait_until(Duration::from_secs(8), || run.status()["link"]["up"]
            == true),
        "the daemon took over: {}",
        run.stderr()
    );
    let took = silent_since.elapsed();
    // Not before the silence timeout; after it, at most one reconnect interval
    // (reconnect-max-ms 200) and a loaded machine's slack.
    assert!(
        took >= Duration::from_millis(SILENCE_MS - 50)
            && took < Duration::from_millis(SILENCE_MS + 200 + 1500),
        "took {took:?}"
    );
    assert!(
        run.stderr().contains("Busy"),
        "it was refused as Busy first"
    );
    drop(old);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_attacker_connecting_first_does_not_keep_the_daemon_out() {
    // The stalled handshakes below would hold a robot that serves one connection at a time for
    // this long each, far beyond the daemon's start-up even on a loaded machine.
    let (dir, sim, config) = robot_and_config(
        "key-attacker-first",
        &["--handshake-timeout-ms", &STALLED_HANDSHAKE_MS.to_string()],
    );
    // Stalled handshakes (a Hello without Auth, a partial header) and a wrong-key controller.
    let mut stalled = std::net::TcpStream::connect(&sim.addr).unwrap();
    let mut hello = Vec::new();
    vservo_proto::encode_plain(
        &vservo_proto::Message::Hello(vservo_proto::Hello {
            protocol_version: vservo_proto::PROTOCOL_VERSION,
            role: vservo_proto::Role::Controller,
            peer_name: "squatter".into(),
            limits: vservo_proto::RobotLimits::default(),
            nonce: [7; 32],
        }),
        &mut hello,
    )
    .unwrap();
    std::io::Write::write_all(&mut stalled, &hello).unwrap();
    let _partial = {
        let mut s = std::net::TcpStream::connect(&sim.addr).unwrap();
        std::io::Write::write_all(&mut s, b"VS").unwrap();
        s
    };
    let mut wrong = wire::Peer::connect(&sim.addr).with_key([9; 32]);
    assert!(wrong.handshake().is_err());
    let t0 = std::time::Instant::now();
    let run = VservoRun::start(&dir, &config, &[]);
    assert!(
        wait_until(Duration::from_millis(STALLED_HANDSHAKE_MS / 2), || run
            .status()["link"]["up"]
            == true),
        "the daemon is served while the stalled handshakes last: {}",
        run.stderr()
    );
    assert_eq!(run.status()["link"]["connects"], 1);
    println!("daemon in control {:?} after start", t0.elapsed());
    drop(stalled);
    std::fs::remove_dir_all(&dir).ok();
}

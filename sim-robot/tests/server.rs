//! The real `sim-robot` binary on loopback: kinematics, watchdog, camera stream, one controller
//! at a time, and bad input.

use std::path::Path;
use std::time::{Duration, Instant};

use vservo_proto::{
    Hello, Message, Mode, RejectCode, RobotLimits, Role, Twist, VelocityCommand, encode, now_us,
};

#[path = "../../tests/tests/util/sim_process.rs"]
mod sim_process;
use sim_process::SimRobot as Sim;

impl Sim {
    /// sim-robot on a free loopback port with `extra` arguments.
    fn start(extra: &[&str]) -> Self {
        let mut args = vec!["--listen", "127.0.0.1:0"];
        args.extend(extra);
        Self::spawn(Path::new(env!("CARGO_BIN_EXE_sim-robot")), &args)
    }
}

#[path = "../../tests/tests/util/wire.rs"]
mod wire;
use wire::Peer as Client;

#[path = "../../tests/tests/util/procfs.rs"]
mod procfs;

#[test]
fn constant_velocity_moves_the_pose_by_v_t_then_the_watchdog_stops() {
    let sim = Sim::start(&["--camera-period", "0", "--lag", "0.05"]);
    let mut c = Client::connect(&sim.addr);
    let hello = c.hello();
    assert_eq!(hello.role, Role::Robot);
    assert_eq!(hello.limits.watchdog_ms, 250);
    let start = c.next_state();
    let v = Twist {
        vx: 0.04,
        vy: -0.03,
        vz: 0.01,
        wz: 0.2,
    };
    let t0 = Instant::now();
    let mut seq = 0;
    let mut last = start;
    while t0.elapsed() < Duration::from_secs(1) {
        seq += 1;
        c.send(&Message::Command(VelocityCommand {
            seq,
            send_time_us: now_us(),
            twist: v,
            ttl_ms: 250,
        }));
        // Read what arrived meanwhile; commands go out every ~20 ms.
        let until = Instant::now() + Duration::from_millis(20);
        while Instant::now() < until {
            if let Ok(Some(Message::State(s))) = c.recv(Duration::from_millis(5)) {
                last = s;
            }
        }
    }
    assert_eq!(last.mode, Mode::Moving);
    // Displacement under a first-order lag τ from rest: v·(T - τ(1 - e^{-T/τ})).
    let t = (last.time_us - start.time_us) as f64 / 1e6;
    let tau = 0.05;
    let eff = t - tau * (1.0 - (-t / tau).exp());
    let d = [
        (last.pose.x - start.pose.x, v.vx),
        (last.pose.y - start.pose.y, v.vy),
        (last.pose.z - start.pose.z, v.vz),
        (last.pose.theta - start.pose.theta, v.wz),
    ];
    for (moved, speed) in d {
        // Tolerance: the first command's arrival time is known to a few ms only.
        assert!(
            (moved - speed * eff).abs() <= 0.03 * speed.abs() * t + 0.01 * speed.abs(),
            "moved {moved}, expected {} over {t} s",
            speed * eff
        );
    }
    // Stop sending: the watchdog (250 ms) must stop the robot.
    let silent = Instant::now();
    let stopped = loop {
        let s = c.next_state();
        if s.mode == Mode::WatchdogStop {
            break s;
        }
        assert!(
            silent.elapsed() < Duration::from_millis(400),
            "no WatchdogStop within 400 ms: {s:?}"
        );
    };
    assert!(
        silent.elapsed() >= Duration::from_millis(200),
        "stopped too early"
    );
    // And the velocity ramps to zero.
    std::thread::sleep(Duration::from_millis(400));
    let rest = c.latest_state();
    assert!(
        rest.velocity.vx.abs() < 1e-3 && rest.velocity.wz.abs() < 1e-3,
        "{rest:?} after {stopped:?}"
    );
}

#[test]
fn camera_frames_stream_at_the_period_with_capture_times() {
    let sim = Sim::start(&[
        "--camera-period",
        "0.1",
        "--capture-latency",
        "0.03",
        "--size",
        "64",
    ]);
    let mut c = Client::connect(&sim.addr);
    c.hello();
    let mut frames = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(3);
    while frames.len() < 4 && Instant::now() < deadline {
        if let Ok(Some(Message::Frame(f))) = c.recv(Duration::from_millis(50)) {
            frames.push((f, now_us()));
        }
    }
    assert_eq!(frames.len(), 4);
    for (f, arrived) in &frames {
        assert_eq!((f.width, f.height, f.pixels.len()), (64, 64, 64 * 64));
        let latency = arrived.saturating_sub(f.capture_time_us);
        assert!((25_000..200_000).contains(&latency), "latency {latency} µs");
    }
    let gap = frames[3].0.capture_time_us - frames[2].0.capture_time_us;
    assert!((80_000..130_000).contains(&gap), "period {gap} µs");
}

#[test]
fn a_second_controller_is_refused_and_the_first_is_unaffected() {
    let sim = Sim::start(&["--camera-period", "0"]);
    let mut first = Client::connect(&sim.addr);
    first.hello();
    let mut second = Client::connect(&sim.addr);
    match second.recv(Duration::from_secs(2)) {
        Ok(Some(Message::Reject(r))) => assert_eq!(r.code, RejectCode::Busy),
        other => panic!("expected a Busy reject, got {other:?}"),
    }
    assert!(
        second.drain_until_closed(Duration::from_secs(3)).1,
        "the second connection is closed"
    );
    first.next_state();
}

/// Sends `bytes` after the handshake and checks: a Fault (or Reject) arrives, the connection is
/// closed, and a new client is served.
fn bad_input_closes_and_server_survives(addr: &str, bytes: &[u8], half_close: bool, what: &str) {
    // The previous call's last client closed its end itself: wait for the robot to see that.
    let mut c = Client::connect_when_free(addr);
    c.send_raw(bytes);
    if half_close {
        c.stream.shutdown(std::net::Shutdown::Write).unwrap();
    }
    let (msgs, closed) = c.drain_until_closed(Duration::from_secs(3));
    assert!(closed, "{what}: connection not closed");
    assert!(
        msgs.iter()
            .any(|m| matches!(m, Message::Fault(f) if f.code == vservo_proto::FaultCode::Protocol)),
        "{what}: no Protocol fault before close: {msgs:?}"
    );
    drop(c);
    // The next client is served at once: the slot is freed before the close is visible.
    let mut next = Client::connect(addr);
    next.hello();
    next.next_state();
}

#[test]
fn bad_input_gives_a_typed_error_and_the_server_keeps_serving() {
    let sim = Sim::start(&["--camera-period", "0"]);
    let mut good = Vec::new();
    encode(
        &Message::Command(VelocityCommand {
            seq: 1,
            send_time_us: 0,
            twist: Twist::default(),
            ttl_ms: 100,
        }),
        &mut good,
    )
    .unwrap();

    let mut bad = good.clone();
    bad[0..4].copy_from_slice(b"XXXX");
    bad_input_closes_and_server_survives(&sim.addr, &bad, false, "wrong magic");

    let mut bad = good.clone();
    bad[8..12].copy_from_slice(&(10u32 << 20).to_le_bytes());
    bad_input_closes_and_server_survives(&sim.addr, &bad[..16], false, "oversize length");

    // A header claiming 4 GiB: refused from the header alone, nothing allocated for it.
    let pid = sim.pid();
    let (_, peak_before) = procfs::memory_kib(pid);
    let mut bad = good.clone();
    bad[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
    bad_input_closes_and_server_survives(&sim.addr, &bad[..16], false, "4 GiB length");
    let (_, peak_after) = procfs::memory_kib(pid);
    assert!(
        peak_after.saturating_sub(peak_before) < 16 << 10,
        "sim-robot's peak memory grew from {peak_before} to {peak_after} KiB"
    );

    let mut bad = good.clone();
    bad[30] ^= 0xff;
    bad_input_closes_and_server_survives(&sim.addr, &bad, false, "bad CRC");

    bad_input_closes_and_server_survives(
        &sim.addr,
        &good[..good.len() - 5],
        true,
        "truncated frame",
    );

    let mut bad = good.clone();
    bad[4] = 9;
    bad_input_closes_and_server_survives(&sim.addr, &bad, false, "wrong version");

    // A Hello of another version is refused with VersionMismatch. The previous client closed
    // its end itself, so the slot may still be held for a moment: Busy until the robot sees it.
    let deadline = Instant::now() + Duration::from_secs(3);
    let mut c = loop {
        let mut c = Client::connect(&sim.addr);
        c.send(&Message::Hello(Hello {
            protocol_version: 2,
            role: Role::Controller,
            peer_name: "future".into(),
            limits: RobotLimits::default(),
        }));
        match c.recv(Duration::from_secs(2)) {
            Ok(Some(Message::Reject(r))) if r.code == RejectCode::Busy => {
                assert!(Instant::now() < deadline, "the robot stayed busy for 3 s");
                std::thread::sleep(Duration::from_millis(10));
            }
            Ok(Some(Message::Reject(r))) => {
                assert_eq!(r.code, RejectCode::VersionMismatch);
                break c;
            }
            other => panic!("expected VersionMismatch, got {other:?}"),
        }
    };
    assert!(c.drain_until_closed(Duration::from_secs(3)).1);
}

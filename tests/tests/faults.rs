//! Faults beyond the safety rules (issue 8), each through the real binaries on loopback:
//!
//! - garbage, truncated and oversize frames from the robot: a fake robot PC in the test does the
//!   Hello handshake like sim-robot, then sends a bad frame; the real `vservo run` drops the
//!   connection with a log line naming the problem, stays up, reconnects, its memory stays
//!   bounded, and after the faults it follows a real sim-robot on the same address. (The other
//!   direction, bad bytes *to* sim-robot, is `sim-robot/tests/server.rs`.)
//! - a second controller connecting to sim-robot is refused (`Reject Busy`) while the daemon
//!   follows, and the daemon's run is unaffected;
//! - overload: the vision step slowed beyond the camera period (`vision.extra-delay-s`):
//!   frames are skipped and counted (`vservo ctl status --json`, the summary line), the control
//!   thread keeps its 1 kHz, the telemetry shows the older measurements;
//! - soak: ten minutes of simulated time of the control core against sim-robot's kinematics
//!   (no allocation after warm-up, no drift of the tracking error or of the tick's compute
//!   time), and a real-time soak of the real binaries (no growth of memory or latency between
//!   the first and the last third). The real soak lasts `VSERVO_SOAK_S` seconds (default 24);
//!   the full ten minutes:
//!
//!   ```sh
//!   VSERVO_SOAK_S=600 cargo test -p vservo-testkit --test faults soak
//!   ```
//!
//! The daemon runs on a reference that holds the key pose, without reference frames (the key
//! is the first camera frame): a stationary workload, so any growth is a leak or a slow-down.

#[global_allocator]
static ALLOC: vservo_testkit::alloc::CountingAlloc = vservo_testkit::alloc::CountingAlloc;

use std::net::TcpListener;
use std::path::Path;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use vservo_control::{Pose, geometry};
use vservo_daemon::State;
use vservo_daemon::config::Config;
use vservo_daemon::control::{Command, ControlCore, Measurement, Row};
use vservo_daemon::link::velocity_command;
use vservo_proto::{Message, RobotState, Twist, VelocityCommand, now_us};
use vservo_reference::Reference;
use vservo_testkit::probe::TickProbe;
use vservo_testkit::wire::Peer;
use vservo_testkit::{KEY, SimRobot, VservoRun};

/// The tests run one at a time (2 cores): those that assert timing must not share the machine
/// with another daemon and simulator, or with the CPU-bound simulated soak.
static TIMING: Mutex<()> = Mutex::new(());

fn timing_lock() -> std::sync::MutexGuard<'static, ()> {
    TIMING.lock().unwrap_or_else(PoisonError::into_inner)
}

/// `dir/telemetry.csv`, read by the daemon's own reader.
fn telemetry(dir: &Path) -> Vec<Row> {
    vservo_daemon::telemetry::read(&dir.join("telemetry.csv")).unwrap_or_else(|e| panic!("{e}"))
}

/// The `q`-quantile (0..=1) of `v` (sorted in place).
fn quantile<T: Copy + PartialOrd>(v: &mut [T], q: f64) -> T {
    assert!(!v.is_empty(), "no samples");
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// The rows at which a new measurement was first used (its capture time changed).
fn first_uses(rows: &[Row]) -> Vec<Row> {
    rows.windows(2)
        .filter(|w| w[1].capture_us != 0 && w[1].capture_us != w[0].capture_us)
        .map(|w| w[1])
        .collect()
}

/// The `k`-th (0-based) log line of the link's connection errors, if logged yet.
fn link_error(stderr: &str, k: usize) -> Option<String> {
    stderr
        .lines()
        .filter(|l| l.contains("vservo_daemon::link") && l.contains("retrying in"))
        .nth(k)
        .map(str::to_string)
}

/// A valid robot state frame, sealed as the fake robot's next frame.
fn state_frame(robot: &mut Peer) -> Vec<u8> {
    robot.frame(&Message::State(RobotState {
        seq: 1,
        time_us: now_us(),
        ..RobotState::default()
    }))
}

/// A frame header (valid magic and version, the fake robot's next sequence number) of `kind`
/// claiming a payload of `len` bytes, and nothing after it.
fn header_claiming(robot: &Peer, kind: u16, len: u32) -> Vec<u8> {
    let mut f = Vec::new();
    f.extend_from_slice(b"VSRV");
    f.extend_from_slice(&vservo_proto::PROTOCOL_VERSION.to_le_bytes());
    f.extend_from_slice(&kind.to_le_bytes());
    f.extend_from_slice(&len.to_le_bytes());
    let seq = robot.session.as_ref().map_or(1, |s| s.sealer.next_seq());
    f.extend_from_slice(&seq.to_le_bytes());
    f
}

/// Builds a fault's bytes in the fake robot's session.
type Bytes = Box<dyn Fn(&mut Peer) -> Vec<u8>>;

/// One bad frame from the fake robot, and what the daemon must log about it.
struct BadFrame {
    what: &'static str,
    bytes: Bytes,
    /// The fake robot closes its end after sending.
    then_close: bool,
    /// Text the daemon's log line must contain.
    logged: &'static str,
    /// Check the daemon's peak memory across this one.
    memory: bool,
}

fn bad_frames() -> Vec<BadFrame> {
    let mut garbage = b"GET / HTTP/1.1\r\nHost: robot\r\n\r\n".to_vec();
    let mut x = 0x2545_f491_4f6c_dd1du64;
    garbage.extend((0..4000).map(|_| {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x.to_le_bytes()[0]
    }));
    // A camera frame whose pixel count claims 4 GiB inside a 40-byte payload with a valid tag.
    let mut lying = Vec::new();
    lying.extend_from_slice(&1u64.to_le_bytes());
    lying.extend_from_slice(&now_us().to_le_bytes());
    lying.extend_from_slice(&65536u32.to_le_bytes());
    lying.extend_from_slice(&65536u32.to_le_bytes());
    lying.extend_from_slice(&(1u64 << 32).to_le_bytes());
    lying.extend_from_slice(&[0u8; 8]);
    let f = |what, bytes: Bytes, then_close, logged, memory| BadFrame {
        what,
        bytes,
        then_close,
        logged,
        memory,
    };
    vec![
        f(
            "garbage",
            Box::new(move |_| garbage.clone()),
            false,
            "bad magic",
            false,
        ),
        f(
            "wrong version",
            Box::new(|r| {
                let mut b = state_frame(r);
                b[4] = 9;
                b
            }),
            false,
            "speaks protocol version 9",
            false,
        ),
        f(
            "bad tag",
            Box::new(|r| {
                let mut b = state_frame(r);
                b[40] ^= 0x5a;
                b
            }),
            false,
            "bad tag",
            false,
        ),
        f(
            "replayed state",
            Box::new(|r| {
                let b = state_frame(r);
                [b.clone(), b].concat()
            }),
            false,
            "replayed or reordered",
            false,
        ),
        f(
            "truncated frame, then close",
            Box::new(|r| state_frame(r)[..40].to_vec()),
            true,
            "in the middle of a frame (40 bytes",
            false,
        ),
        f(
            "header claiming 100 MiB",
            Box::new(|r| header_claiming(r, 4, 100 << 20)),
            false,
            "payload of 104857600 bytes exceeds the maximum of 4194304",
            true,
        ),
        f(
            "header claiming 4 GiB",
            Box::new(|r| header_claiming(r, 4, u32::MAX)),
            false,
            "payload of 4294967295 bytes exceeds the maximum",
            true,
        ),
        f(
            "pixel count claiming 4 GiB",
            Box::new(move |r| {
                let mut out = Vec::new();
                let s = r.session.as_mut().expect("after the handshake");
                s.sealer.seal_payload(5, &lying, &mut out);
                out
            }),
            false,
            "Frame payload does not decode",
            true,
        ),
        f(
            "a command from the robot",
            Box::new(|r| {
                r.frame(&Message::Command(VelocityCommand {
                    seq: 1,
                    send_time_us: 0,
                    twist: Twist::default(),
                    ttl_ms: 100,
                }))
            }),
            false,
            "unexpected Command from the robot",
            false,
        ),
    ]
}

#[test]
fn bad_frames_from_the_robot_drop_the_connection_with_a_logged_error_and_the_daemon_recovers() {
    let _serial = timing_lock();
    let dir = vservo_testkit::temp_dir("faults-bad-frames");
    let reference = vservo_testkit::hold_reference(&dir);
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let config = vservo_testkit::fault_config(&dir, &reference, &addr, "", "");
    let mut daemon = VservoRun::start(&dir, &config, &[("RUST_LOG", "info")]);
    let faults = bad_frames();
    let mut worst_growth_kib = 0u64;
    for (k, fault) in faults.iter().enumerate() {
        let what = fault.what;
        let mut robot = Peer::accept(&listener, Duration::from_secs(10)).unwrap_or_else(|| {
            panic!(
                "{what}: the daemon did not (re)connect\n{}",
                daemon.stderr()
            )
        });
        robot.answer_hello();
        // The daemon's heartbeats show the session is up before the fault.
        match robot.recv(Duration::from_secs(2)) {
            Ok(Some(Message::Heartbeat(_))) => {}
            other => panic!("{what}: expected a heartbeat, got {other:?}"),
        }
        let before = vservo_testkit::memory_kib(daemon.pid());
        let bytes = (fault.bytes)(&mut robot);
        robot.send_raw(&bytes);
        if fault.then_close {
            robot.stream.shutdown(std::net::Shutdown::Write).unwrap();
        }
        let (_, closed) = robot.drain_until_closed(Duration::from_secs(3));
        assert!(closed, "{what}: the daemon did not drop the connection");
        let mut line = None;
        assert!(
            vservo_testkit::wait_until(Duration::from_secs(3), || {
                line = link_error(&daemon.stderr(), k);
                line.is_some()
            }),
            "{what}: no log line about the dropped connection\n{}",
            daemon.stderr()
        );
        let line = line.unwrap();
        assert!(
            line.contains(fault.logged),
            "{what}: the log line does not say {:?}: {line}",
            fault.logged
        );
        assert!(
            daemon.is_running(),
            "{what}: the daemon died\n{}",
            daemon.stderr()
        );
        let after = vservo_testkit::memory_kib(daemon.pid());
        println!(
            "{what}: dropped; RSS {} -> {} KiB, peak {} -> {} KiB; logged: {}",
            before.0,
            after.0,
            before.1,
            after.1,
            line.split("link to").nth(1).unwrap_or(&line)
        );
        if fault.memory {
            let growth = after.1.saturating_sub(before.1);
            worst_growth_kib = worst_growth_kib.max(growth);
            assert!(
                growth < 16 << 10,
                "{what}: peak memory grew by {growth} KiB"
            );
        }
    }
    // The daemon still works: a real sim-robot on the same address, followed to Running.
    drop(listener);
    let sim = SimRobot::start_with(&KEY, &dir.join("pose.csv"), &addr, &[]);
    let status = daemon.wait_state("Running", Duration::from_secs(15));
    assert_eq!(status["link"]["up"], true, "{status}");
    assert_eq!(
        status["link"]["connects"].as_u64(),
        Some(faults.len() as u64 + 1),
        "{status}"
    );
    let processed = status["frames_processed"].as_u64().unwrap();
    assert!(vservo_testkit::wait_until(Duration::from_secs(3), || {
        daemon.status()["frames_processed"].as_u64().unwrap_or(0) >= processed + 4
    }));
    daemon.signal("TERM");
    assert!(daemon.wait(Duration::from_secs(10)).success());
    drop(sim);
    let log = daemon.stderr();
    assert!(!log.contains("panic"), "{log}");
    let summary = daemon.summary();
    assert_eq!(summary["connects"], faults.len() as u64 + 1, "{summary}");
    println!(
        "{} bad frames survived; worst peak-memory growth across an oversize claim {} KiB",
        faults.len(),
        worst_growth_kib
    );
}

/// A robot PC that hangs while its kernel keeps the TCP connection open (it reads, it never
/// answers): the daemon must notice the silence itself (`link.silence-timeout-ms`, 1 s by
/// default), drop the link (LinkDown: stop, a new start needed) and reconnect — TCP alone would
/// keep the dead link "up" for many minutes.
#[test]
fn a_silent_robot_is_noticed_within_the_silence_timeout_and_the_link_reconnects() {
    let _serial = timing_lock();
    let dir = vservo_testkit::temp_dir("faults-silent");
    let reference = vservo_testkit::hold_reference(&dir);
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let config = vservo_testkit::fault_config(&dir, &reference, &addr, "", "");
    let mut daemon = VservoRun::start(&dir, &config, &[("RUST_LOG", "info")]);
    let mut robot = Peer::accept(&listener, Duration::from_secs(10)).expect("the daemon connects");
    robot.answer_hello();
    let silent_since = Instant::now();
    // Read (heartbeats) but never write, until the daemon gives up on us.
    let (_, closed) = robot.drain_until_closed(Duration::from_secs(5));
    let noticed = silent_since.elapsed();
    assert!(
        closed,
        "the daemon kept a silent link open for 5 s\n{}",
        daemon.stderr()
    );
    assert!(
        noticed >= Duration::from_millis(900) && noticed < Duration::from_millis(2500),
        "dropped after {noticed:?}; the silence timeout is 1 s"
    );
    let mut line = None;
    assert!(vservo_testkit::wait_until(Duration::from_secs(3), || {
        line = link_error(&daemon.stderr(), 0);
        line.is_some()
    }));
    let line = line.unwrap();
    assert!(line.contains("silent for 1000 ms"), "{line}");
    // It reconnects.
    let mut again =
        Peer::accept(&listener, Duration::from_secs(10)).expect("the daemon reconnects");
    again.answer_hello();
    println!("silent robot dropped after {noticed:?}: {line}");
    daemon.signal("TERM");
    assert!(daemon.wait(Duration::from_secs(10)).success());
}

#[test]
fn a_second_controller_is_refused_busy_and_the_running_daemon_is_unaffected() {
    let _serial = timing_lock();
    let dir = vservo_testkit::temp_dir("faults-second-controller");
    let reference = vservo_testkit::hold_reference(&dir);
    let sim = SimRobot::start(&KEY, &dir.join("pose.csv"));
    let config = vservo_testkit::fault_config(&dir, &reference, &sim.addr, "", "");
    let mut daemon = VservoRun::start(&dir, &config, &[]);
    daemon.wait_state("Running", Duration::from_secs(15));
    let probe = TickProbe::start();
    std::thread::sleep(Duration::from_millis(500));
    let from_us = now_us();
    let ticks0 = daemon.status()["tick"].as_u64().unwrap();
    for attempt in 0..3 {
        // Even with the key, a second controller is refused while the daemon holds the robot.
        let mut second = Peer::connect(&sim.addr);
        assert!(
            second.hello_or_busy().is_none(),
            "attempt {attempt}: expected Reject Busy"
        );
        assert!(
            second.drain_until_closed(Duration::from_secs(3)).1,
            "attempt {attempt}: the second connection stays open"
        );
        let s = daemon.status();
        assert_eq!(s["state"], "Running", "attempt {attempt}: {s}");
        assert_eq!(s["link"]["up"], true, "{s}");
        assert_eq!(s["link"]["connects"], 1, "{s}");
    }
    std::thread::sleep(Duration::from_secs(1));
    let s = daemon.status();
    let to_us = now_us();
    let probe = probe.finish();
    assert!(s["tick"].as_u64().unwrap() > ticks0 + 500, "{s}");
    assert_eq!(s["state"], "Running", "{s}");
    assert_eq!(s["link"]["connects"], 1, "{s}");
    daemon.signal("TERM");
    assert!(daemon.wait(Duration::from_secs(10)).success());
    let rows: Vec<Row> = telemetry(&dir)
        .into_iter()
        .filter(|r| (from_us..=to_us).contains(&r.t_us))
        .collect();
    let rate = rows.len() as f64 / ((to_us - from_us) as f64 * 1e-6);
    // A control thread held up by the refusals would lose far more; a loaded 2-core machine's
    // stalls cost tens of ms (the budget: 100 ms in 1.5 s, less what the machine took from a
    // plain 1 kHz loop in the test meanwhile).
    let floor = probe.rate_floor(from_us, to_us);
    assert!(
        rate > floor,
        "{rate:.0} ticks/s while refusing (floor {floor:.0}; a plain 1 kHz loop here: {:.0})",
        probe.rate(from_us, to_us)
    );
    assert!(
        rows.iter().all(|r| r.state == State::Running),
        "left Running meanwhile"
    );
    let max_gap = rows
        .windows(2)
        .map(|w| w[1].t_us - w[0].t_us)
        .max()
        .unwrap();
    assert!(max_gap < 150_000, "a {max_gap} µs gap in the ticks");
    let log = daemon.stderr();
    let since_running = &log[log.find("-> Running").expect("never Running")..];
    assert!(
        !since_running.contains("LinkDown") && link_error(&log, 0).is_none(),
        "the daemon's link was disturbed:\n{log}"
    );
    println!(
        "3 second controllers refused; the daemon ran {rate:.0} ticks/s ({} telemetry rows), \
         largest gap {max_gap} µs",
        rows.len()
    );
}

#[test]
fn overload_a_vision_step_slower_than_the_camera_skips_and_counts_frames_at_full_control_rate() {
    let _serial = timing_lock();
    let dir = vservo_testkit::temp_dir("faults-overload");
    let reference = vservo_testkit::hold_reference(&dir);
    let sim = SimRobot::start(&KEY, &dir.join("pose.csv"));
    // 0.2 s on top of a registration, every 0.125 s frame: about every other frame is
    // skipped. A measurement is then up to about 0.6 s old when replaced, over the default
    // staleness limit (0.5 s), so the limit is raised: this test is about the counts and rates.
    let config = vservo_testkit::fault_config(
        &dir,
        &reference,
        &sim.addr,
        "extra-delay-s = 0.2",
        "max-measurement-age-s = 1.0",
    );
    let mut daemon = VservoRun::start(&dir, &config, &[]);
    daemon.wait_state("Running", Duration::from_secs(15));
    let probe = TickProbe::start();
    let (from_us, t0) = (now_us(), Instant::now());
    std::thread::sleep(Duration::from_secs(6));
    let status = daemon.status();
    let to_us = now_us();
    let probe = probe.finish();
    let elapsed = t0.elapsed().as_secs_f64();
    assert_eq!(status["state"], "Running", "{status}");
    let live_skipped = status["frames_skipped"].as_u64().unwrap();
    assert!(
        live_skipped > 0,
        "ctl status shows no skipped frames: {status}"
    );
    daemon.signal("TERM");
    assert!(daemon.wait(Duration::from_secs(10)).success());
    let s = daemon.summary();
    let n = |k: &str| s[k].as_u64().unwrap_or_else(|| panic!("{k}: {s}"));
    let (received, processed, skipped) = (
        n("frames_received"),
        n("frames_processed"),
        n("frames_skipped"),
    );
    let p99_lateness = s["tick_lateness"]["p99_us"].as_u64().unwrap();
    let log = daemon.stderr();
    assert!(log.contains("vision.extra-delay-s = 0.2"), "{log}");
    // One registration per 0.2 s + registration time, one frame per 0.125 s: at most 5/8 of
    // the frames can be registered.
    assert!(
        skipped * 10 >= received * 3 && processed * 10 <= received * 7,
        "{received} frames received, {processed} registered, {skipped} skipped"
    );
    assert!(processed + skipped <= received + 1, "{s}");
    assert_eq!(n("telemetry_dropped"), 0, "{s}");
    // Were the control thread waiting on the 0.2 s vision step, ticks would be ~200 ms late;
    // the bound separates that from scheduling noise on a loaded 2-core machine (the tick
    // jitter itself is measured by the daemon's criterion benchmark, not here).
    assert!(p99_lateness < 50_000, "tick lateness p99 {p99_lateness} µs");

    let rows: Vec<Row> = telemetry(&dir)
        .into_iter()
        .filter(|r| (from_us..=to_us).contains(&r.t_us))
        .collect();
    let rate = rows.len() as f64 / elapsed;
    assert!(
        rows.iter().all(|r| r.state == State::Running),
        "left Running under overload"
    );
    let floor = probe.rate_floor(from_us, to_us);
    assert!(
        (floor..=1050.0).contains(&rate),
        "{rate:.0} telemetry rows (control ticks) per second (floor {floor:.0}; a plain 1 kHz \
         loop here: {:.0})",
        probe.rate(from_us, to_us)
    );
    let uses = first_uses(&rows);
    let mut interval: Vec<u64> = uses
        .windows(2)
        .map(|w| w[1].capture_us - w[0].capture_us)
        .collect();
    let mut processing: Vec<u64> = uses.iter().map(|r| r.processing_us).collect();
    let mut latency: Vec<u64> = rows.iter().map(|r| r.latency_us).collect();
    let interval_p50 = quantile(&mut interval, 0.5);
    let processing_min = quantile(&mut processing, 0.0);
    let latency_max = quantile(&mut latency, 1.0);
    println!(
        "overload (0.2 s extra per registration, 0.125 s camera) over {elapsed:.1} s: \
         {received} frames received, {processed} registered, {skipped} skipped \
         ({live_skipped} in ctl status); control {rate:.0} ticks/s, tick lateness p99 \
         {p99_lateness} µs; measurements every {interval_p50} µs (p50), arrival to first use \
         ≥ {processing_min} µs, age up to {latency_max} µs"
    );
    assert!(
        interval_p50 >= 240_000,
        "measurements every {interval_p50} µs"
    );
    assert!(
        processing_min >= 200_000,
        "arrival to command {processing_min} µs"
    );
    assert!(latency_max >= 400_000, "measurement age {latency_max} µs");
}

// ---- Soak ----------------------------------------------------------------------------------

/// A 600 s reference of a smooth periodic motion: a 20 mm circle every 10 s, ±5 mm in Z and
/// ±0.1 rad in Θ, sampled at 125 ms like a teaching video.
fn soak_reference(duration_s: f64) -> Reference {
    let w = 2.0 * std::f64::consts::PI / 10.0;
    vservo_testkit::model::reference_of(duration_s, |t| {
        let rate = [
            -0.02 * w * (w * t).sin(),
            0.02 * w * (w * t).cos(),
            0.005 * 0.5 * w * (0.5 * w * t).cos(),
            0.1 * 0.3 * w * (0.3 * w * t).cos(),
        ];
        (soak_pose(t), rate)
    })
}

fn soak_pose(t: f64) -> Pose {
    let w = 2.0 * std::f64::consts::PI / 10.0;
    Pose::new(
        KEY.x() + 0.02 * ((w * t).cos() - 1.0),
        KEY.y() + 0.02 * (w * t).sin(),
        KEY.z() + 0.005 * (0.5 * w * t).sin(),
        KEY.theta() + 0.1 * (0.3 * w * t).sin(),
    )
}

#[test]
fn soak_ten_minutes_of_simulated_time_allocate_nothing_and_neither_error_nor_tick_time_drift() {
    let _serial = timing_lock();
    use sim_robot::kinematics::Robot;
    const DURATION_S: f64 = 600.0;
    const WINDOWS: usize = 10;
    let text = format!(
        "[reference]\nfile = \"soak.csv\"\n[camera]\nfocal-length-px = {}\n\
         [depth]\nmethod = \"kalman\"\nz0-m = 0.4\n\
         [control]\nlambda = 1.5\nperiod-s = 0.001\nat-end = \"hold\"\nstart = \"immediate\"\n\
         max-acceleration = [20.0, 20.0, 20.0, 50.0]\n",
        vservo_testkit::F_PX
    );
    let cfg = Config::parse(&text, "soak").unwrap();
    let reference = Arc::new(soak_reference(DURATION_S + 1.0));
    let mut core = ControlCore::new(&cfg, reference.clone()).unwrap();
    let mut robot = Robot::new(
        vservo_testkit::model::unlimited_robot(),
        vservo_testkit::wire_pose(&KEY),
    );
    let truth = |p: vservo_proto::Pose| {
        geometry::feature(
            &KEY,
            &Pose::new(p.x, p.y, p.z, p.theta),
            vservo_testkit::F_PX,
        )
    };
    // Registration noise (0.05 px, 1e-4 in 1/κ and θ), from a fixed-seed xorshift.
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut noise = move |sigma: f64| {
        let mut u = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        // Sum of 12 uniforms: near-Gaussian, unit variance.
        sigma * ((0..12).map(|_| u()).sum::<f64>() - 6.0)
    };
    let base_us = 1_000_000_000u64;
    let ticks = (DURATION_S * 1000.0) as u64;
    let window_ticks = ticks / WINDOWS as u64;
    let mut tick_ns: Vec<u32> = Vec::with_capacity(ticks as usize);
    let (mut err_sq, mut err_n) = ([0.0f64; WINDOWS], [0u64; WINDOWS]);
    let mut pending: Option<Measurement> = None;
    let mut allocs_after_warmup = 0u64;
    let (mut t0_us, mut seq) = (None, 0u64);
    let started = Instant::now();
    for k in 0..ticks {
        let now = base_us + k * 1000;
        if k > 0 {
            robot.step(k as f64 * 1e-3, 1e-3);
        }
        if k.is_multiple_of(125) {
            seq += 1;
            let mut xi = truth(robot.pose());
            xi.0[0] += noise(0.05);
            xi.0[1] += noise(0.05);
            xi.0[2] += noise(1e-4);
            xi.0[3] += noise(1e-4);
            pending = Some(Measurement {
                feature: xi,
                capture_us: now,
                arrival_us: now + 30_000,
                published_us: now + 30_000,
                peak: 0.9,
                confidence: 0.95,
                relay: 0,
                frame_seq: seq,
            });
        }
        let measurement = pending.take_if(|m| m.arrival_us <= now);
        let input = vservo_testkit::model::tick_input(k, now, &robot, measurement);
        let t = Instant::now();
        let mut out = None;
        let n = vservo_testkit::alloc::allocations(|| out = Some(core.tick(&input)));
        tick_ns.push(u32::try_from(t.elapsed().as_nanos()).unwrap_or(u32::MAX));
        if k >= 10_000 {
            allocs_after_warmup += n;
        }
        let out = out.unwrap();
        if let Command::Velocity(v) = out.command {
            robot.command(&velocity_command(k, now, &v, 1000), k as f64 * 1e-3);
        }
        if out.state == State::Running {
            t0_us.get_or_insert(now);
        }
        if let Some(t0) = t0_us {
            let t = (now - t0) as f64 * 1e-6;
            // After a 5 s start-up transient (Z0 converging from 0.4 m).
            if t >= 5.0 && k.is_multiple_of(10) {
                let e = truth(robot.pose()).xi_xy() - reference.evaluate(t).xi.xi_xy();
                let w = (k / window_ticks) as usize;
                err_sq[w] += e.norm_squared();
                err_n[w] += 1;
            }
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let rms: Vec<f64> = (0..WINDOWS)
        .map(|w| (err_sq[w] / err_n[w].max(1) as f64).sqrt())
        .collect();
    let per_window = |w: usize, q: f64| {
        let lo = w * window_ticks as usize;
        let mut v = tick_ns[lo..lo + window_ticks as usize].to_vec();
        quantile(&mut v, q)
    };
    let (p50_first, p50_last) = (per_window(0, 0.5), per_window(WINDOWS - 1, 0.5));
    let (p99_first, p99_last) = (per_window(0, 0.99), per_window(WINDOWS - 1, 0.99));
    println!(
        "simulated soak: {DURATION_S} s ({ticks} ticks) in {wall:.1} s; allocations after \
         warm-up {allocs_after_warmup}; RMS ξxy tracking error per minute (px) {:?}; tick \
         compute p50 {p50_first} -> {p50_last} ns, p99 {p99_first} -> {p99_last} ns \
         (first -> last minute); Z0 {:.4} m",
        rms.iter().map(|r| format!("{r:.4}")).collect::<Vec<_>>(),
        core.z0_m()
    );
    assert_eq!(allocs_after_warmup, 0, "the control tick allocated");
    assert!(err_n[0] > 1000 && err_n[WINDOWS - 1] > 5000, "{err_n:?}");
    let first = rms[0];
    for (w, r) in rms.iter().enumerate() {
        assert!(
            *r <= 1.25 * first + 0.01 && *r < 0.5,
            "minute {w}: RMS {r} px vs {first} px in the first"
        );
    }
    assert!(
        (core.z0_m() - KEY.z()).abs() < 0.01 * KEY.z(),
        "Z0 drifted to {}",
        core.z0_m()
    );
    assert!(
        f64::from(p50_last) <= 2.0 * f64::from(p50_first) + 1000.0,
        "tick compute time grew: p50 {p50_first} -> {p50_last} ns"
    );
}

/// `VSERVO_SOAK_S` (default 24 s): how long the real-binary soak runs.
fn soak_seconds() -> f64 {
    match std::env::var("VSERVO_SOAK_S") {
        Ok(s) => s
            .parse::<f64>()
            .ok()
            .filter(|s| *s >= 9.0)
            .unwrap_or_else(|| panic!("VSERVO_SOAK_S={s:?}: expected seconds, at least 9")),
        Err(_) => 24.0,
    }
}

#[test]
fn soak_real_binaries_memory_and_latency_do_not_grow() {
    let _serial = timing_lock();
    let soak_s = soak_seconds();
    let dir = vservo_testkit::temp_dir("faults-soak");
    let reference = vservo_testkit::hold_reference(&dir);
    let sim = SimRobot::start(&KEY, &dir.join("pose.csv"));
    // The staleness limit is the test configs' 1 s (LOADED_MACHINE_MAX_AGE): CI's VM has
    // stalled this pair for 0.8 s, a correct stop that is not what the soak measures (growth).
    let config = vservo_testkit::fault_config(&dir, &reference, &sim.addr, "", "");
    let mut daemon = VservoRun::start(&dir, &config, &[]);
    daemon.wait_state("Running", Duration::from_secs(15));
    let probe = TickProbe::start();
    // Warm-up: threads, buffers and the first registrations.
    std::thread::sleep(Duration::from_secs(2));
    let (from_us, t0) = (now_us(), Instant::now());
    let mut memory: Vec<(f64, u64, u64)> = Vec::new(); // (s, daemon RSS, sim-robot RSS) KiB
    while t0.elapsed().as_secs_f64() < soak_s {
        memory.push((
            t0.elapsed().as_secs_f64(),
            vservo_testkit::memory_kib(daemon.pid()).0,
            vservo_testkit::memory_kib(sim.pid()).0,
        ));
        std::thread::sleep(Duration::from_millis(500));
    }
    let to_us = now_us();
    let probe = probe.finish();
    let status = daemon.status();
    assert_eq!(status["state"], "Running", "{status}");
    daemon.signal("TERM");
    assert!(daemon.wait(Duration::from_secs(20)).success());
    let summary = daemon.summary();
    assert_eq!(summary["telemetry_dropped"], 0, "{summary}");
    assert_eq!(summary["connects"], 1, "{summary}");

    let third_s = soak_s / 3.0;
    let mean_rss = |lo: f64, hi: f64, which: usize| {
        let v: Vec<u64> = memory
            .iter()
            .filter(|m| (lo..hi).contains(&m.0))
            .map(|m| if which == 0 { m.1 } else { m.2 })
            .collect();
        v.iter().sum::<u64>() / v.len().max(1) as u64
    };
    let rows: Vec<Row> = telemetry(&dir)
        .into_iter()
        .filter(|r| (from_us..to_us).contains(&r.t_us))
        .collect();
    assert!(
        rows.iter().all(|r| r.state == State::Running),
        "left Running during the soak"
    );
    let third_us = (to_us - from_us) / 3;
    let in_third = |r: &Row, k: u64| (r.t_us - from_us) / third_us.max(1) == k;
    struct Third {
        rows_per_s: f64,
        tick_gap_p99_us: u64,
        processing_p50_us: u64,
        processing_p99_us: u64,
        latency_p99_us: u64,
        error_rms_px: f64,
    }
    let third = |k: u64| {
        let part: Vec<Row> = rows.iter().copied().filter(|r| in_third(r, k)).collect();
        let mut gaps: Vec<u64> = part.windows(2).map(|w| w[1].t_us - w[0].t_us).collect();
        let uses = first_uses(&part);
        let mut processing: Vec<u64> = uses.iter().map(|r| r.processing_us).collect();
        let mut latency: Vec<u64> = uses.iter().map(|r| r.latency_us).collect();
        let e2: f64 = uses
            .iter()
            .map(|r| r.error[0].powi(2) + r.error[1].powi(2))
            .sum();
        Third {
            rows_per_s: part.len() as f64 / (third_us as f64 * 1e-6),
            tick_gap_p99_us: quantile(&mut gaps, 0.99),
            processing_p50_us: quantile(&mut processing.clone(), 0.5),
            processing_p99_us: quantile(&mut processing, 0.99),
            latency_p99_us: quantile(&mut latency, 0.99),
            error_rms_px: (e2 / uses.len().max(1) as f64).sqrt(),
        }
    };
    let (first, last) = (third(0), third(2));
    let rss = |which| {
        (
            mean_rss(0.0, third_s, which),
            mean_rss(2.0 * third_s, soak_s, which),
        )
    };
    let (daemon_rss, sim_rss) = (rss(0), rss(1));
    println!(
        "real soak {soak_s:.0} s, first third -> last third: daemon RSS {} -> {} KiB, \
         sim-robot RSS {} -> {} KiB; ticks/s {:.0} -> {:.0}; tick gap p99 {} -> {} µs; \
         arrival-to-command p50 {} -> {} µs, p99 {} -> {} µs; capture-to-command p99 {} -> {} \
         µs; measured error RMS {:.4} -> {:.4} px; summary tick lateness p99 {} µs",
        daemon_rss.0,
        daemon_rss.1,
        sim_rss.0,
        sim_rss.1,
        first.rows_per_s,
        last.rows_per_s,
        first.tick_gap_p99_us,
        last.tick_gap_p99_us,
        first.processing_p50_us,
        last.processing_p50_us,
        first.processing_p99_us,
        last.processing_p99_us,
        first.latency_p99_us,
        last.latency_p99_us,
        first.error_rms_px,
        last.error_rms_px,
        summary["tick_lateness"]["p99_us"],
    );
    for (who, (a, b)) in [("vservo", daemon_rss), ("sim-robot", sim_rss)] {
        assert!(b <= a + 2048, "{who}: RSS grew from {a} to {b} KiB");
    }
    // The rate may fall only as far as the machine's own (a plain 1 kHz loop in the test over
    // the same third): a starved VM is not a slow-down of the daemon.
    let last_third = (from_us + 2 * third_us, to_us);
    let (probe_first, probe_last) = (
        probe.rate(from_us, from_us + third_us),
        probe.rate(last_third.0, last_third.1),
    );
    let floor = probe.rate_floor(last_third.0, last_third.1);
    assert!(
        (last.rows_per_s >= 0.95 * first.rows_per_s || last.rows_per_s >= 0.95 * probe_last)
            && last.rows_per_s > floor,
        "control rate fell: {:.0} -> {:.0} ticks/s (floor {floor:.0}; a plain 1 kHz loop \
         here: {probe_first:.0} -> {probe_last:.0})",
        first.rows_per_s,
        last.rows_per_s
    );
    assert!(
        last.tick_gap_p99_us <= 2 * first.tick_gap_p99_us + 1000,
        "tick gap p99 grew: {} -> {} µs",
        first.tick_gap_p99_us,
        last.tick_gap_p99_us
    );
    assert!(
        last.processing_p50_us <= first.processing_p50_us * 5 / 4 + 2000,
        "arrival-to-command p50 grew: {} -> {} µs",
        first.processing_p50_us,
        last.processing_p50_us
    );
    assert!(
        last.latency_p99_us <= first.latency_p99_us * 3 / 2 + 5000,
        "capture-to-command p99 grew: {} -> {} µs",
        first.latency_p99_us,
        last.latency_p99_us
    );
    assert!(
        last.error_rms_px <= 1.5 * first.error_rms_px + 0.05,
        "the measured error grew: {:.4} -> {:.4} px",
        first.error_rms_px,
        last.error_rms_px
    );
}

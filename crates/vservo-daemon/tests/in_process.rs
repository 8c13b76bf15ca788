//! The daemon as a library, started in-process with a config struct against an in-process
//! sim-robot (how `vservo demo` runs it): the link reconnects after the robot drops it, a stop
//! ends the run with a Stop, and a measurement gets its control tick at once.

use std::time::{Duration, Instant};

use sim_robot::loopback::Loopback;
use vservo_daemon::{Daemon, DaemonHandle, Options, State};
use vservo_testkit::{in_process_config, link_key_file, small_sim, still_reference};

/// The daemon started in-process on a still 10 s reference at 128 px.
fn start_still(cfg: vservo_daemon::Config) -> DaemonHandle {
    Daemon::start(
        cfg,
        Options {
            reference: Some(still_reference(128, 10.0)),
            ..Options::default()
        },
    )
    .unwrap()
}

#[test]
fn link_reconnects_after_the_robot_drops_it_and_stop_ends_the_run() {
    let (key_file, key) = link_key_file("in-process-reconnect");
    let mut sim = small_sim(key);
    sim.faults.close_after_s = Some(0.8);
    let robot = Loopback::start(sim).unwrap();
    let cfg = in_process_config(
        128,
        &robot.addr().to_string(),
        &key_file,
        "start = \"immediate\"",
        "reconnect-min-ms = 50\nreconnect-max-ms = 200",
        "",
    );
    let handle = start_still(cfg);
    let deadline = Instant::now() + Duration::from_secs(8);
    let mut saw_running = false;
    let mut saw_down_after_running = false;
    while Instant::now() < deadline {
        let s = handle.controller().snapshot();
        saw_running |= s.state == State::Running;
        saw_down_after_running |= saw_running && s.state == State::LinkDown;
        if saw_down_after_running && s.state == State::Running {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let summary = handle.shutdown().unwrap();
    robot.stop().unwrap();
    println!("{summary:?}");
    assert!(
        saw_down_after_running,
        "never saw the link go down while running"
    );
    assert!(summary.connects >= 2, "connects {}", summary.connects);
    assert_eq!(summary.final_state, State::Stopped);
    assert!(summary.frames_processed > 0 && summary.commands > 0);
}

#[test]
fn a_measurement_gets_its_control_tick_at_once_not_at_the_next_slot() {
    // A 50 ms control period and a 125 ms camera: waiting for the next slot, a measurement
    // would be handed over after 12.5 ms on average (the frames fall at two phases of the
    // schedule, 25 ms apart, whatever the start's phase). Woken by the vision thread, the
    // control thread takes it within its wake-up time; the bound is 5 ms.
    let period_ms = 50.0;
    let (key_file, key) = link_key_file("in-process-handoff");
    let robot = Loopback::start(small_sim(key)).unwrap();
    let cfg = in_process_config(
        128,
        &robot.addr().to_string(),
        &key_file,
        &format!("start = \"immediate\"\nperiod-s = {}", period_ms * 1e-3),
        "",
        "",
    );
    let handle = start_still(cfg);
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline && handle.controller().snapshot().frames.processed < 16 {
        std::thread::sleep(Duration::from_millis(20));
    }
    let summary = handle.shutdown().unwrap();
    robot.stop().unwrap();
    println!("{summary:?}");
    let handoff = summary.handoff;
    assert!(
        handoff.count >= 12,
        "{} measurements handed over",
        handoff.count
    );
    let bound_us = period_ms * 1e3 / 10.0;
    assert!(
        handoff.mean_us < bound_us,
        "handoff mean {:.0} us (p50 {} us): measurements waited for the slots of the \
         {period_ms} ms period",
        handoff.mean_us,
        handoff.p50_us
    );
}

#[test]
fn the_latency_figures_count_frames_taken_while_running_not_the_wait_for_a_start() {
    // start = "command": the frames before the start are registered and held, and the start
    // comes 110 ms after one of them (the camera's period is 125 ms). The first command is
    // computed from that frame; its 110 ms are the operator's wait, not the daemon's latency,
    // and every frame taken while running is well within it (a debug build's registration at
    // 128 px included).
    let (key_file, key) = link_key_file("in-process-start-wait");
    let robot = Loopback::start(small_sim(key)).unwrap();
    let cfg = in_process_config(
        128,
        &robot.addr().to_string(),
        &key_file,
        "start = \"command\"",
        "",
        "",
    );
    let handle = start_still(cfg);
    let ctl = handle.controller().clone();
    let processed = || ctl.snapshot().frames.processed;
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline && !(processed() >= 3 && ctl.snapshot().can_start) {
        std::thread::sleep(Duration::from_millis(2));
    }
    let before = processed();
    while Instant::now() < deadline && processed() == before {
        std::thread::sleep(Duration::from_millis(1));
    }
    std::thread::sleep(Duration::from_millis(110));
    ctl.start();
    let started = processed();
    while Instant::now() < deadline && processed() < started + 5 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let summary = handle.shutdown().unwrap();
    robot.stop().unwrap();
    println!("{summary:?}");
    let a = summary.arrival_to_command;
    assert!(a.count >= 4, "{} frames commanded", a.count);
    assert!(
        a.max_us < 100_000,
        "arrival to command max {} us: the wait for the start counted as latency",
        a.max_us
    );
}

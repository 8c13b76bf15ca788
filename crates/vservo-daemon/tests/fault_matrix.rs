//! The fault matrix of issue 12 (deploy/SAFETY.md), in simulated time: the control core at
//! 1 kHz, sim-robot's kinematic model (50 ms lag), a camera every 125 ms with 30 ms latency,
//! robot states at 100 Hz, the daemon's clock ([`DaemonClock`]) on a fake time source and the
//! robot's timestamps mapped through the heartbeat [`OffsetEstimator`], as in the daemon.
//!
//! Each row: no motion before a start; Running; the fault; the tick it is seen is `Lost` with
//! a zero velocity; nothing but zero velocity until a new start, which resumes. Each test
//! prints its row with the reaction in ticks (1 tick = 1 ms). The process-level rows (crash
//! and restart, idle ctl client) are in `ctl_idle_client.rs` and crates/vservo/tests.

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::time::Duration;

use common::{F_PX, KEY, reference};
use sim_robot::kinematics::{Robot, RobotParams};
use vservo_control::nalgebra::Vector4;
use vservo_control::{Feature, Pose, geometry};
use vservo_daemon::State;
use vservo_daemon::clock::{DaemonClock, OffsetEstimator, TimeSource};
use vservo_daemon::config::Config;
use vservo_daemon::control::{
    Command, ControlCore, LostReason, Measurement, TickInput, TickOutput,
};
use vservo_daemon::link::velocity_command;
use vservo_proto::{Mode, RobotLimits, RobotState};

const BASE_US: u64 = 1_700_000_000_000_000;

/// A wall clock the test steps and a monotonic clock it advances.
#[derive(Debug, Default)]
struct FakeHost {
    wall_us: AtomicI64,
    mono_us: AtomicU64,
}

impl TimeSource for FakeHost {
    fn wall_us(&self) -> u64 {
        self.wall_us.load(Ordering::Relaxed) as u64
    }
    fn monotonic(&self) -> Duration {
        Duration::from_micros(self.mono_us.load(Ordering::Relaxed))
    }
}

/// The faults a row injects (all off by default).
#[derive(Debug, Default, Clone)]
struct Faults {
    fault_message: bool,
    mode: Option<Mode>,
    states_off: bool,
    applied_frozen: Option<u64>,
    pose: Option<vservo_proto::Pose>,
    feature_offset_px: f64,
    late: bool,
    link_down: bool,
    /// The robot is held (it applies commands but does not move).
    blocked: bool,
}

struct Sim {
    core: ControlCore,
    robot: Robot,
    clock: DaemonClock<FakeHost>,
    k: u64,
    pending: Vec<(u64, Measurement)>,
    frame_seq: u64,
    /// The robot's clock minus the true time, µs.
    robot_offset_us: i64,
    estimator: OffsetEstimator,
    faults: Faults,
    start: bool,
    commands: Vec<Command>,
}

fn config(extra_control: &str, extra: &str) -> Config {
    Config::parse(
        &format!(
            "[reference]\nfile = \"r.csv\"\n[camera]\nfocal-length-px = {F_PX}\n\
             [control]\nmax-acceleration = [20.0, 20.0, 20.0, 50.0]\n{extra_control}\n{extra}"
        ),
        "fault-matrix",
    )
    .unwrap()
}

impl Sim {
    fn new(cfg: &Config) -> Self {
        let params = RobotParams {
            lag_s: 0.05,
            limits: RobotLimits {
                max_linear_mps: 1.0,
                max_angular_rps: 5.0,
                max_linear_accel: 50.0,
                max_angular_accel: 100.0,
                watchdog_ms: 250,
            },
        };
        let key = vservo_proto::Pose {
            x: KEY.x(),
            y: KEY.y(),
            z: KEY.z(),
            theta: KEY.theta(),
        };
        let host = FakeHost::default();
        host.wall_us.store(BASE_US as i64, Ordering::Relaxed);
        Self {
            core: ControlCore::new(cfg, Arc::new(reference(80, 256))).unwrap(),
            robot: Robot::new(params, key),
            clock: DaemonClock::new(host),
            k: 0,
            pending: Vec::new(),
            frame_seq: 0,
            robot_offset_us: 0,
            estimator: OffsetEstimator::new(),
            faults: Faults::default(),
            start: false,
            commands: Vec::new(),
        }
    }

    /// The robot's clock at true time `t_us`.
    fn remote(&self, t_us: u64) -> u64 {
        (t_us as i64 + self.robot_offset_us) as u64
    }

    fn truth(p: vservo_proto::Pose) -> Feature {
        geometry::feature(&KEY, &Pose::new(p.x, p.y, p.z, p.theta), F_PX)
    }

    /// One 1 ms tick.
    fn tick(&mut self) -> TickOutput {
        let k = self.k;
        self.k += 1;
        let host = self.clock.source();
        host.mono_us.store(k * 1000, Ordering::Relaxed);
        host.wall_us.fetch_add(1000, Ordering::Relaxed);
        let now = self.clock.now_us();
        let t = k as f64 * 1e-3;
        if k > 0 && !self.faults.blocked {
            self.robot.step(t, 1e-3);
        }
        // A heartbeat every 100 ms, 400 µs round trip.
        if k.is_multiple_of(100) {
            let remote = self.remote(now + 200);
            self.estimator.sample(now, remote, now + 400);
        }
        if k.is_multiple_of(125) {
            self.frame_seq += 1;
            let mut xi = Self::truth(self.robot.pose());
            xi.0[0] += self.faults.feature_offset_px;
            let remote_capture = self.remote(now);
            self.pending.push((
                remote_capture,
                Measurement {
                    feature: xi,
                    capture_us: 0,
                    arrival_us: now + 30_000,
                    published_us: now + 30_000,
                    peak: 0.9,
                    confidence: 0.95,
                    relay: 0,
                    frame_seq: self.frame_seq,
                },
            ));
        }
        let due = self.pending.iter().position(|(_, m)| m.arrival_us <= now);
        let measurement = due.map(|i| {
            let (remote, mut m) = self.pending.remove(i);
            m.capture_us = self.estimator.to_local(remote, m.arrival_us);
            m
        });
        let robot_state = (k.is_multiple_of(10) && !self.faults.states_off).then(|| {
            let remote = self.remote(now);
            RobotState {
                seq: k,
                time_us: self.estimator.to_local(remote, now),
                pose: self.faults.pose.unwrap_or(self.robot.pose()),
                velocity: self.robot.velocity(),
                mode: self.faults.mode.unwrap_or(self.robot.mode()),
                last_command_seq: self
                    .faults
                    .applied_frozen
                    .unwrap_or(self.robot.last_command_seq()),
            }
        });
        let out = self.core.tick(&TickInput {
            now_us: now,
            link_up: !self.faults.link_down,
            start: std::mem::take(&mut self.start),
            stop: false,
            measurement,
            robot_state,
            robot_fault: std::mem::take(&mut self.faults.fault_message),
            late: self.faults.late,
            extra: false,
        });
        if !self.faults.link_down {
            match out.command {
                Command::Velocity(v) => {
                    let cmd = velocity_command(out.seq, now, &v, 200);
                    self.robot.command(&cmd, t);
                }
                Command::Stop => self.robot.stop(),
                Command::None => {}
            }
        } else {
            self.robot.connection_lost();
        }
        self.commands.push(out.command);
        out
    }

    fn run(&mut self, ticks: u64) -> Vec<TickOutput> {
        (0..ticks).map(|_| self.tick()).collect()
    }
}

fn is_zero(c: &Command) -> bool {
    matches!(c, Command::Velocity(v) if *v == Vector4::zeros()) || *c == Command::Stop
}

fn moving(c: &Command) -> bool {
    matches!(c, Command::Velocity(v) if *v != Vector4::zeros())
}

/// No motion before a start, then Running for 1 s. Returns the sim.
fn started(cfg: &Config) -> Sim {
    let mut sim = Sim::new(cfg);
    let key = sim.robot.pose();
    for out in sim.run(300) {
        assert_eq!(out.state, State::Idle, "moved before a start");
        assert!(!moving(&out.command));
    }
    assert_eq!(sim.robot.pose(), key, "the robot moved before a start");
    sim.start = true;
    for out in sim.run(1000) {
        assert_eq!(out.state, State::Running, "{:?}", sim.core.lost_reason());
    }
    assert!(
        sim.commands.iter().rev().take(100).any(moving),
        "not moving after 1 s of Running"
    );
    sim
}

/// Injects `faults` until the core leaves Running (at most `limit` ticks); asserts a zero
/// velocity on that tick, then, with the fault cleared, nothing but zero for 0.5 s and a
/// resumption on a new start. Returns the reaction in ticks and the reason.
fn fault_row(
    name: &str,
    mut sim: Sim,
    faults: Faults,
    limit: u64,
    mut clear: impl FnMut(&mut Sim),
) -> (u64, LostReason) {
    sim.faults = faults.clone();
    let mut reaction = None;
    for i in 0..limit {
        if i > 0 {
            // One-shot faults only once.
            sim.faults.fault_message = false;
        }
        let out = sim.tick();
        if out.state != State::Running {
            assert_eq!(out.state, State::Lost, "{name}");
            assert!(
                is_zero(&out.command),
                "{name}: commanded {:?} on the tick the fault was seen",
                out.command
            );
            reaction = Some(i);
            break;
        }
    }
    let reaction = reaction.unwrap_or_else(|| panic!("{name}: never left Running"));
    let reason = sim.core.lost_reason().expect("a reason");
    sim.faults = Faults::default();
    clear(&mut sim);
    for out in sim.run(500) {
        assert_eq!(out.state, State::Lost, "{name}: resumed without a start");
        assert!(
            out.command == Command::None || is_zero(&out.command),
            "{name}: {:?} while Lost",
            out.command
        );
    }
    sim.start = true;
    let out = sim.tick();
    assert_eq!(
        out.state,
        State::Running,
        "{name}: a new start did not resume: {:?}",
        sim.core.lost_reason()
    );
    println!(
        "| {name} | Lost ({}) | {reaction} ticks | zero velocity on that tick; resumed only on a new start |",
        LostReason::code_name(reason.code())
    );
    (reaction, reason)
}

#[test]
fn row_robot_reports_fault() {
    let sim = started(&config("", ""));
    let faults = Faults {
        fault_message: true,
        ..Faults::default()
    };
    let (ticks, reason) = fault_row("robot sends a Fault message", sim, faults, 10, |_| {});
    assert_eq!((ticks, reason), (0, LostReason::RobotFault));
}

#[test]
fn row_robot_reports_mode_fault_or_stopped() {
    for mode in [Mode::Fault, Mode::Stopped, Mode::WatchdogStop] {
        let sim = started(&config("", ""));
        let faults = Faults {
            mode: Some(mode),
            ..Faults::default()
        };
        let (ticks, reason) = fault_row(
            &format!("robot reports mode {mode:?}"),
            sim,
            faults,
            20,
            |_| {},
        );
        // Seen with the next state (100 Hz).
        assert!(ticks < 10, "{ticks}");
        assert_eq!(reason, LostReason::RobotMode { mode });
    }
}

#[test]
fn row_robot_states_stop_while_the_link_stays_up() {
    // The link's silence timer counts complete frames only (link tests); here the core sees
    // no state although the link is up (bytes trickling, or heartbeats only).
    let sim = started(&config("", ""));
    let faults = Faults {
        states_off: true,
        ..Faults::default()
    };
    let (ticks, reason) = fault_row("robot states stop, link up", sim, faults, 500, |_| {});
    // The last state is up to 10 ms old at the onset; 200 ms is the bound.
    assert!((190..=201).contains(&ticks), "{ticks}");
    assert!(matches!(reason, LostReason::RobotStateStale { .. }));
}

#[test]
fn row_applied_command_number_stalls() {
    let mut sim = started(&config("", ""));
    let frozen = sim.robot.last_command_seq();
    sim.faults.applied_frozen = Some(frozen);
    let faults = sim.faults.clone();
    let (ticks, reason) = fault_row("applied-command number stalls", sim, faults, 500, |_| {});
    // 100 commands at 1 kHz, seen with the next state.
    assert!((95..=115).contains(&ticks), "{ticks}");
    assert!(matches!(
        reason,
        LostReason::CommandsNotApplied { max: 100, .. }
    ));
}

#[test]
fn row_workspace_exit_cuts_the_command_then_lost_outside() {
    // The taught motion goes +x at 4 mm/s; the box ends 3 mm from the key.
    let x_max = KEY.x() + 0.003;
    let cfg = config(
        "",
        &format!("[safety]\nworkspace-max-m = [{x_max}, 1.0, 2.0]\n"),
    );
    let mut sim = started(&cfg);
    // 2 s more: the command's +x part is cut before the robot leaves the box.
    for out in sim.run(2000) {
        assert_eq!(out.state, State::Running);
    }
    let x = sim.robot.pose().x;
    assert!(x <= x_max + 1e-4, "the robot left the box: x = {x}");
    let faults = Faults {
        pose: Some(vservo_proto::Pose {
            x: x_max + 0.01,
            ..sim.robot.pose()
        }),
        ..Faults::default()
    };
    let (ticks, reason) = fault_row("robot outside the workspace box", sim, faults, 20, |_| {});
    assert!(ticks < 10, "{ticks}");
    assert!(matches!(reason, LostReason::Workspace { axis: 0, .. }));
}

#[test]
fn row_excursion_limit_cuts_then_lost_beyond() {
    let cfg = config("", "[safety]\nmax-excursion-m = 0.004\n");
    let mut sim = started(&cfg);
    for out in sim.run(2000) {
        assert_eq!(out.state, State::Running);
    }
    let p = sim.robot.pose();
    let d = ((p.x - KEY.x()).powi(2) + (p.y - KEY.y()).powi(2) + (p.z - KEY.z()).powi(2)).sqrt();
    assert!(d <= 0.004 + 2e-4, "beyond the excursion: {d}");
    let faults = Faults {
        pose: Some(vservo_proto::Pose {
            x: KEY.x() + 0.01,
            ..p
        }),
        ..Faults::default()
    };
    let (ticks, reason) = fault_row("robot beyond the excursion limit", sim, faults, 20, |_| {});
    assert!(ticks < 10, "{ticks}");
    assert!(matches!(reason, LostReason::Excursion { .. }));
}

#[test]
fn row_following_error() {
    // The robot is held (blocked by an obstacle, a brake): it applies the commands but stays
    // while the reference moves on at about 5 px/s.
    let cfg = config("", "[safety]\nmax-following-error-px = 2.0\n");
    let sim = started(&cfg);
    let faults = Faults {
        blocked: true,
        ..Faults::default()
    };
    let (ticks, reason) = fault_row(
        "following error (robot held; 2 px for 8 frames)",
        sim,
        faults,
        5000,
        |_| {},
    );
    // About 0.4 s to build up 2 px, then 8 frames (7 camera periods after the first).
    assert!((7 * 125..=16 * 125).contains(&ticks), "{ticks}");
    assert!(matches!(
        reason,
        LostReason::FollowingError { frames: 8, .. }
    ));
}

#[test]
fn row_z0_estimate_running_away() {
    // A prior 8 times the true depth (0.25 m) and a band of 2: every estimate heads for
    // 0.25 m, outside [1, 4] m, and is rejected.
    let cfg = config(
        "",
        "[depth]\nmethod = \"translation-rls\"\nz0-m = 2.0\nz0-std-m = 10.0\n\
         [safety]\nz0-band = 2.0\n",
    );
    let mut sim = Sim::new(&cfg);
    sim.run(300);
    sim.start = true;
    let (mut first_reject, mut lost) = (None, None);
    for i in 0..20_000u64 {
        let out = sim.tick();
        assert!(
            (1.0..=4.0).contains(&sim.core.z0_m()),
            "an out-of-band Z0 was applied: {}",
            sim.core.z0_m()
        );
        if sim.core.rejected_estimates() > 0 {
            first_reject.get_or_insert(i);
        }
        if out.state == State::Lost {
            assert!(is_zero(&out.command));
            lost = Some(i);
            break;
        }
    }
    let (first, lost) = (
        first_reject.expect("nothing rejected"),
        lost.expect("never Lost"),
    );
    assert!(matches!(
        sim.core.lost_reason(),
        Some(LostReason::EstimateOutOfBand { frames: 8, .. })
    ));
    for out in sim.run(500) {
        assert_eq!(out.state, State::Lost);
    }
    println!(
        "| Z0 estimate running away (prior 2 m, truth 0.25 m, band ×2) | Lost \
         (estimate-out-of-band) | {} ticks from the first rejected estimate (8 rejections, one \
         per frame; Z0 in use stayed in [1, 4] m, last {:.3} m) | zero velocity on that tick; resumed only on a new start |",
        lost - first,
        sim.core.z0_m()
    );
    assert!(lost - first <= 8 * 125 + 10, "{}", lost - first);
}

#[test]
fn row_overrunning_control_loop() {
    let sim = started(&config("", ""));
    let faults = Faults {
        late: true,
        ..Faults::default()
    };
    let (ticks, reason) = fault_row(
        "control loop overruns (every tick late)",
        sim,
        faults,
        100,
        |_| {},
    );
    // The 20th consecutive late tick.
    assert_eq!(ticks, 19);
    assert_eq!(reason, LostReason::LoopOverrun { ticks: 20 });
}

#[test]
fn row_robot_restarts_with_a_new_time_base() {
    let mut sim = started(&config("", ""));
    sim.faults.link_down = true;
    let out = sim.tick();
    // Nothing can be sent on a dead link: the robot's own watchdog stops it.
    assert_eq!((out.state, out.command), (State::LinkDown, Command::None));
    // The robot PC is back with a clock an hour behind; a new session estimates afresh.
    sim.faults.link_down = false;
    sim.robot_offset_us = -3_600_000_000;
    sim.estimator = OffsetEstimator::new();
    // A restarted robot: its applied-command counter starts again at 0.
    sim.robot = Robot::new(sim.robot.params().clone(), sim.robot.pose());
    assert_eq!(sim.robot.last_command_seq(), 0);
    for out in sim.run(500) {
        assert_eq!(
            out.state,
            State::Idle,
            "moved without a start after a reconnect"
        );
        assert!(!moving(&out.command));
    }
    sim.start = true;
    for out in sim.run(2000) {
        assert_eq!(out.state, State::Running, "{:?}", sim.core.lost_reason());
    }
    println!(
        "| robot restarts with a new time base (1 h behind) | LinkDown, then Idle | 0 ticks \
         (nothing sendable; robot watchdog) | estimators reset; resumed only on a new start, \
         then tracks |"
    );
}

/// Runs 3 s of motion after a start; `at_1s` acts on the sim one second in.
fn commands_with(robot_offset_us: i64, at_1s: impl FnOnce(&mut Sim)) -> Vec<Command> {
    let mut sim = Sim::new(&config("", ""));
    sim.robot_offset_us = robot_offset_us;
    sim.run(300);
    sim.start = true;
    sim.run(1000);
    at_1s(&mut sim);
    for out in sim.run(2000) {
        assert_eq!(out.state, State::Running, "{:?}", sim.core.lost_reason());
    }
    sim.commands
}

#[test]
fn row_host_clock_steps_change_no_command() {
    let reference = commands_with(0, |_| {});
    for step_us in [1_000_000i64, -1_000_000] {
        let stepped = commands_with(0, |sim| {
            sim.clock
                .source()
                .wall_us
                .fetch_add(step_us, Ordering::Relaxed);
        });
        assert_eq!(
            stepped, reference,
            "a host clock step of {step_us} µs changed commands"
        );
        println!(
            "| host clock step {:+} s while Running | no change | - | all 3300 commands \
             identical to the run without a step |",
            step_us / 1_000_000
        );
    }
}

#[test]
fn row_robot_clock_offset_by_minutes_still_tracks() {
    let reference = commands_with(0, |_| {});
    for offset_s in [180i64, -180] {
        let offset = commands_with(offset_s * 1_000_000, |_| {});
        assert_eq!(
            offset, reference,
            "a robot clock {offset_s} s off changed commands"
        );
        println!(
            "| robot clock offset by {offset_s:+} s | no change | - | timestamps mapped \
             through the heartbeat offset; commands identical to a synchronised robot |"
        );
    }
}

#[test]
fn a_start_ramps_from_the_robots_measured_velocity() {
    let mut sim = started(&config("", ""));
    // Halt: the robot still moves a little while it ramps down.
    sim.core.halt();
    sim.tick();
    sim.run(5);
    let v = sim.robot.velocity();
    assert!(v.vx.abs() > 1e-5, "{v:?}");
    sim.start = true;
    let out = sim.tick();
    let Command::Velocity(c) = out.command else {
        panic!("{:?}", out.command)
    };
    // The first command after the start is within one 1 ms acceleration step of the
    // measured velocity (20 m/s² × 1 ms = 0.02 m/s), not of zero.
    let measured = sim.core.state();
    assert_eq!(measured, State::Running);
    assert!((c[0] - v.vx).abs() <= 0.02 + 1e-9, "{} vs {}", c[0], v.vx);
}

//! The closed loop in simulated time (no threads, no sockets): a reference computed from a known
//! motion with the exact geometry, and sim-robot's kinematics with limits that never act.

use sim_robot::kinematics::{Robot, RobotParams};
use vservo_control::{Feature, Jacobian, Pose, geometry};
use vservo_daemon::control::{Measurement, TickInput};
use vservo_proto::{RobotLimits, RobotState};
use vservo_reference::{Metadata, Reference, Sample};

use crate::{F_PX, KEY, PERIOD_S, SIZE};

/// The reference of `motion` (t ↦ (pose, its rate [ẋ, ẏ, ż, θ̇])) over `duration_s`, sampled at
/// [`PERIOD_S`] like a teaching video: ξ from the exact geometry relative to [`KEY`]
/// (DESIGN.md §1), dξ/dt the key pose's interaction matrix times the rate, for a
/// [`SIZE`]² camera at [`F_PX`].
#[must_use]
pub fn reference_of(duration_s: f64, motion: impl Fn(f64) -> (Pose, [f64; 4])) -> Reference {
    let j = Jacobian::new(F_PX, KEY.z(), KEY.theta()).expect("the key pose has Z > 0");
    let n = (duration_s / PERIOD_S).round() as usize;
    let samples = (0..=n)
        .map(|i| {
            let t = i as f64 * PERIOD_S;
            let (pose, rate) = motion(t);
            Sample {
                t,
                xi: geometry::feature(&KEY, &pose, F_PX),
                dxi: Feature(j.matrix() * vservo_control::nalgebra::Vector4::from(rate)),
                peak: 1.0,
                relay: 0,
                confidence: Some(1.0),
                interpolated: false,
            }
        })
        .collect();
    Reference::new(Metadata::new(SIZE, SIZE, PERIOD_S), samples).expect("a valid reference")
}

/// sim-robot's 50 ms actuator lag with limits wide enough never to act.
#[must_use]
pub fn unlimited_robot() -> RobotParams {
    RobotParams {
        lag_s: 0.05,
        limits: RobotLimits {
            max_linear_mps: 1.0,
            max_angular_rps: 5.0,
            max_linear_accel: 50.0,
            max_angular_accel: 100.0,
            watchdog_ms: 1000,
        },
    }
}

/// The input of control tick `k` at `now_us` with the link up and no operator request: the
/// `measurement` due now, if any, and the robot's state every 10th tick (1 ms ticks: 100 Hz, as
/// sim-robot reports it).
#[must_use]
pub fn tick_input(
    k: u64,
    now_us: u64,
    robot: &Robot,
    measurement: Option<Measurement>,
) -> TickInput {
    let robot_state = k.is_multiple_of(10).then(|| RobotState {
        seq: k,
        time_us: now_us,
        pose: robot.pose(),
        velocity: robot.velocity(),
        mode: robot.mode(),
        last_command_seq: robot.last_command_seq(),
    });
    TickInput {
        measurement,
        robot_state,
        ..TickInput::at(now_us)
    }
}

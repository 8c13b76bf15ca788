//! The example messages documented in PROTOCOL.md, shared by the golden-vector test and the
//! `golden` example that prints them.

#![allow(dead_code, reason = "each test binary uses a part of the examples")]

use vservo_proto::{
    CameraFrame, Fault, FaultCode, Heartbeat, Hello, Message, Mode, Pose, Reject, RejectCode,
    RobotLimits, RobotState, Role, Stop, Twist, VelocityCommand,
};

/// The documented command (also used by the C header test).
pub fn command() -> VelocityCommand {
    VelocityCommand {
        seq: 42,
        send_time_us: 1_000_000,
        twist: Twist {
            vx: 0.01,
            vy: -0.02,
            vz: 0.005,
            wz: 0.1,
        },
        ttl_ms: 250,
    }
}

/// The documented state (also used by the C header test).
pub fn state() -> RobotState {
    RobotState {
        seq: 7,
        time_us: 2_500_000,
        pose: Pose {
            x: 0.1,
            y: -0.05,
            z: 0.25,
            theta: 0.5,
        },
        velocity: Twist {
            vx: 0.01,
            vy: 0.0,
            vz: -0.001,
            wz: 0.02,
        },
        mode: Mode::Moving,
        last_command_seq: 42,
    }
}

/// Every documented example, with its name in PROTOCOL.md.
pub fn all() -> Vec<(&'static str, Message)> {
    vec![
        (
            "hello",
            Message::Hello(Hello {
                protocol_version: 1,
                role: Role::Robot,
                peer_name: "sim".into(),
                limits: RobotLimits {
                    max_linear_mps: 0.5,
                    max_angular_rps: 1.0,
                    max_linear_accel: 2.0,
                    max_angular_accel: 4.0,
                    watchdog_ms: 250,
                },
            }),
        ),
        (
            "reject",
            Message::Reject(Reject {
                code: RejectCode::Busy,
                reason: "busy".into(),
            }),
        ),
        ("command", Message::Command(command())),
        ("state", Message::State(state())),
        (
            "frame",
            Message::Frame(CameraFrame {
                seq: 3,
                capture_time_us: 125_000,
                width: 2,
                height: 2,
                pixels: vec![0, 64, 128, 255],
            }),
        ),
        (
            "stop",
            Message::Stop(Stop {
                seq: 43,
                time_us: 1_125_000,
            }),
        ),
        (
            "heartbeat",
            Message::Heartbeat(Heartbeat {
                seq: 9,
                time_us: 3_000_000,
            }),
        ),
        (
            "fault",
            Message::Fault(Fault {
                code: FaultCode::Protocol,
                text: "bad crc".into(),
            }),
        ),
    ]
}

/// Hex bytes, 16 a line, separated by spaces.
pub fn hex_lines(bytes: &[u8]) -> String {
    bytes
        .chunks(16)
        .map(|line| {
            line.iter()
                .map(|b| format!("{b:02x}"))
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect::<Vec<_>>()
        .join("\n")
}

//! `sim-robot`: a simulated robot PC for vservo.
//!
//! It stands in for the paper's RTLinux robot PC in tests and the demo: a TCP server
//! ([`server::run`]) speaking the `vservo-proto` wire format, 4-DOF kinematics with actuator lag
//! and limits and a command watchdog ([`kinematics`]), and a virtual camera ([`render`]) that
//! renders what a pinhole camera at the robot's true pose sees of a textured plane. It is not a
//! physics engine: no dynamics beyond a first-order lag, no collisions.
//!
//! With `--ur` it is a Universal Robots controller instead ([`ur`]): RTDE and a program port,
//! the same kinematics, and an executor for vservo's own URScript program only; its virtual
//! camera is served by the same server as a camera only ([`server::run_camera`]: the
//! authenticated handshake and the frames, no states, commands ignored).

pub mod kinematics;
pub mod loopback;
pub mod pose_log;
pub mod realism;
pub mod render;
pub mod server;
pub mod ur;

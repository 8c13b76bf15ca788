//! `sim-robot`: a simulated robot PC for vservo.
//!
//! It stands in for the paper's RTLinux robot PC in tests and the demo: a TCP server
//! ([`server::run`]) speaking the `vservo-proto` wire format, 4-DOF kinematics with actuator lag
//! and limits and a command watchdog ([`kinematics`]), and a virtual camera ([`render`]) that
//! renders what a pinhole camera at the robot's true pose sees of a textured plane. It is not a
//! physics engine: no dynamics beyond a first-order lag, no collisions.

pub mod kinematics;
pub mod render;
pub mod server;

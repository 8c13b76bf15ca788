//! `sim-robot`: a simulated robot PC for vservo.
//!
//! It stands in for the paper's RTLinux robot PC in tests and the demo: a TCP server speaking the
//! `vservo-proto` wire format, 4-DOF kinematics with actuator lag and limits, a command watchdog,
//! and a virtual camera ([`render`]) that renders what a pinhole camera at the robot's true pose
//! sees of a textured plane.

pub mod render;

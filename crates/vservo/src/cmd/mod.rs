//! The subcommands of `vservo`, one module each.

pub mod bench;
pub mod register;
pub mod sim;

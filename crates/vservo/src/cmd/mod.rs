//! The subcommands of `vservo`, one module each.

pub mod bench;
pub mod ctl;
pub mod demo;
pub mod extract;
pub mod plot;
pub mod register;
pub mod run;
pub mod sim;

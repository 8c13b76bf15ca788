//! `vservo-daemon`: the vservo daemon core, as a library the `vservo run` binary (and the demo,
//! and tests) start in-process.
//!
//! What it does (DESIGN.md §5): a **vision thread** registers the newest camera frame against
//! the reference frame nearest in time (or the key) with `vservo-vision` and publishes
//! {ξ_c, capture time, peak, relay} ([`vision`]); a lock-free single-slot **handoff**
//! ([`handoff::Mailbox`]) gives the **control thread** the newest measurement without blocking
//! either side, and wakes it for a tick at once; the control thread ([`control::ControlCore`])
//! runs Eq. (7) (Eq. (1) with the feedforward term off) with `J_const` of Eq. (12), velocity
//! and acceleration limits, online `Z0`/`Θ0` estimation (§5), in the paper's per-frame mode or
//! the default lag-preview mode,
//! and hands commands to the **link thread** ([`link`]: tokio TCP client, handshake, heartbeat,
//! reconnect with backoff, robot state back to control; or, with `link.kind = "ur-rtde"`,
//! [`ur_link`]: a Universal Robots controller through RTDE behind the same
//! [`link::LinkShared`]). Camera sources are `sim` (frames over
//! the link), `replay` and `v4l2` ([`camera`]). Every control tick becomes a telemetry CSV row
//! written by its own thread ([`telemetry`]). Configuration is strict TOML ([`config`]).
//!
//! The safety rules live in the control core's [`State`] machine (module [`control`]): idle
//! until a start, `Lost` (zero velocity within the tick) on a stale measurement or a low POC
//! peak for N frames, `LinkDown` on link loss, and every resumption needs a new start. The
//! service layer is here too, for the `vservo run` binary to wire up: the `vservo ctl` socket
//! ([`ctl`]), the systemd notify protocol ([`notify`]); signal handling and the panic hook are
//! the binary's. Hooks for other embedders: [`Daemon::start`], [`Controller::start`],
//! [`Controller::halt`] and [`Controller::stop`] (through [`DaemonHandle::controller`]),
//! [`DaemonHandle::wait_ready`] and [`Options::on_tick`].
//!
//! The control core is pure (no clock, no threads), so it can be driven in simulated time:
//!
//! ```
//! use std::sync::Arc;
//! use vservo_control::Feature;
//! use vservo_daemon::config::Config;
//! use vservo_daemon::control::{Command, ControlCore, Measurement, State, TickInput};
//! use vservo_reference::{Metadata, Reference, Sample};
//!
//! // A reference that moves 10 px/s along ξx for 2 s.
//! let samples = (0..=16)
//!     .map(|i| {
//!         let t = f64::from(i) * 0.125;
//!         Sample {
//!             t,
//!             xi: Feature::new(10.0 * t, 0.0, 1.0, 0.0),
//!             dxi: Feature::new(10.0, 0.0, 0.0, 0.0),
//!             peak: 1.0,
//!             relay: 0,
//!             confidence: Some(1.0),
//!             interpolated: false,
//!         }
//!     })
//!     .collect();
//! let reference = Reference::new(Metadata::new(256, 256, 0.125), samples)?;
//! // The simulation start gate (the default, "command", waits for an operator's start).
//! let cfg = Config::parse(
//!     "[reference]\nfile = \"unused.csv\"\n[control]\nstart = \"immediate\"\n",
//!     "example",
//! )?;
//! let mut core = ControlCore::new(&cfg, Arc::new(reference))?;
//!
//! let m = Measurement {
//!     feature: Feature::KEY,
//!     capture_us: 1_000_000,
//!     arrival_us: 1_030_000,
//!     published_us: 1_032_000,
//!     peak: 0.9,
//!     confidence: 0.95,
//!     relay: 0,
//!     frame_seq: 1,
//! };
//! // The robot reports its state every tick: at rest, inside the workspace.
//! let robot = |now_us| vservo_proto::RobotState {
//!     time_us: now_us,
//!     pose: vservo_proto::Pose { x: 0.0, y: 0.0, z: 0.25, theta: 0.0 },
//!     ..Default::default()
//! };
//! let tick = |now_us, measurement| TickInput {
//!     measurement,
//!     robot_state: Some(robot(now_us)),
//!     ..TickInput::at(now_us)
//! };
//! // The first usable measurement opens the (immediate) start gate.
//! let out = core.tick(&tick(1_033_000, Some(m)));
//! assert_eq!(out.state, State::Running);
//! // Preview mode: the feedforward term pushes along +X (ξx = (f/Z0)·X at Θ0 = 0).
//! let out = core.tick(&tick(1_034_000, None));
//! let Command::Velocity(v) = out.command else { panic!("no command") };
//! assert!(v[0] > 0.0 && v[1].abs() < 1e-12);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod camera;
pub mod clock;
pub mod config;
pub mod control;
mod controller;
pub mod ctl;
mod daemon;
pub mod error;
pub mod handoff;
pub mod http;
pub mod link;
pub mod notify;
pub mod restart;
pub mod stats;
pub mod status;
pub mod telemetry;
mod threads;
pub mod ur_link;
pub mod vision;

pub use config::Config;
pub use control::{State, TickHook};
pub use controller::{Controller, Request};
pub use daemon::{Daemon, DaemonHandle, Options};
pub use error::{ConfigError, DaemonError};
pub use status::{FrameCounts, Latency, LinkStatus, Snapshot, Summary};

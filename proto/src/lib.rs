//! `vservo-proto`: the wire format of the link between vservo and the robot PC.
//!
//! Pure data in, data out: this crate frames and parses messages and does no I/O (the daemon and
//! `sim-robot` own their sockets). Every frame is a fixed 16-byte header followed by a payload:
//!
//! | bytes | field | |
//! |---|---|---|
//! | 0..4 | magic | `b"VSRV"` |
//! | 4..6 | version | `u16` LE, [`PROTOCOL_VERSION`] |
//! | 6..8 | kind | `u16` LE, [`Kind`] |
//! | 8..12 | payload length | `u32` LE |
//! | 12..16 | CRC-32 (IEEE) | `u32` LE, over bytes 0..12 then the payload |
//!
//! The payload is the message encoded with bincode 2 in fixed-width little-endian form (see
//! `PROTOCOL.md` beside this crate for every message byte by byte, with golden vectors).
//!
//! Times are microseconds since the UNIX epoch ([`now_us`]).
//!
//! The [`Decoder`] is incremental: [`Decoder::decode`] returns `Ok(None)` while a frame is
//! incomplete and an error when the bytes can never become a valid frame. It checks the length
//! against its maximum before waiting for (or allocating) the payload and never panics.
//!
//! ```
//! use vservo_proto::{encode, Decoder, Message, Twist, VelocityCommand};
//!
//! let msg = Message::Command(VelocityCommand {
//!     seq: 1,
//!     send_time_us: 1_000,
//!     twist: Twist { vx: 0.01, vy: 0.0, vz: 0.0, wz: 0.0 },
//!     ttl_ms: 250,
//! });
//! let mut wire = Vec::new();
//! encode(&msg, &mut wire).unwrap();
//! let decoder = Decoder::default();
//! assert!(decoder.decode(&wire[..10]).unwrap().is_none()); // incomplete, not an error
//! let (back, used) = decoder.decode(&wire).unwrap().unwrap();
//! assert_eq!((back, used), (msg, wire.len()));
//! ```

mod clock;
mod frame;
mod message;

pub use clock::now_us;

pub use frame::{
    DEFAULT_MAX_PAYLOAD, Decoder, HEADER_LEN, Header, MAGIC, PROTOCOL_VERSION, ProtoError, encode,
    encode_payload,
};
pub use message::{
    CameraFrame, Fault, FaultCode, Heartbeat, Hello, Kind, Message, Mode, Pose, Reject, RejectCode,
    RobotLimits, RobotState, Role, Stop, Twist, VelocityCommand,
};

//! The systemd notify protocol (`sd_notify`): `READY=1`, `WATCHDOG=1`, `STOPPING=1` as datagrams
//! to `$NOTIFY_SOCKET`. Without that variable (not under systemd) [`Notifier::from_env`] gives
//! `None` and the caller sends nothing.
//!
//! The watchdog is on when `WATCHDOG_USEC` is set and `WATCHDOG_PID` is unset or this
//! process's id (as `sd_watchdog_enabled`); systemd expects a `WATCHDOG=1` more often than
//! every `WATCHDOG_USEC`, and [`Notifier::watchdog_interval`] is half of it, as `sd_notify(3)`
//! recommends.

use std::io;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::Duration;

/// A connection to systemd's notification socket.
#[derive(Debug)]
pub struct Notifier {
    socket: UnixDatagram,
    addr: SocketAddr,
    watchdog: Option<Duration>,
}

impl Notifier {
    /// Reads `NOTIFY_SOCKET` (a path, or `@name` for an abstract socket) and `WATCHDOG_USEC`.
    /// `Ok(None)` when not started by systemd.
    ///
    /// # Errors
    /// The socket cannot be created or the address is invalid.
    pub fn from_env() -> io::Result<Option<Self>> {
        let Some(path) = std::env::var_os("NOTIFY_SOCKET") else {
            return Ok(None);
        };
        let bytes = path.as_encoded_bytes();
        let addr = match bytes.strip_prefix(b"@") {
            Some(name) => SocketAddr::from_abstract_name(name)?,
            None => SocketAddr::from_pathname(&path)?,
        };
        let for_us = std::env::var("WATCHDOG_PID")
            .ok()
            .is_none_or(|pid| pid.trim().parse::<u32>().ok() == Some(std::process::id()));
        let watchdog = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.trim().parse::<u64>().ok())
            .filter(|&us| us > 0 && for_us)
            .map(Duration::from_micros);
        Ok(Some(Self {
            socket: UnixDatagram::unbound()?,
            addr,
            watchdog,
        }))
    }

    /// The interval at which [`Notifier::watchdog`] should be called: half of systemd's
    /// `WatchdogSec`, or `None` when the watchdog is off.
    pub fn watchdog_interval(&self) -> Option<Duration> {
        self.watchdog.map(|d| d / 2)
    }

    fn send(&self, msg: &[u8]) -> io::Result<()> {
        self.socket.send_to_addr(msg, &self.addr).map(|_| ())
    }

    /// Startup is complete.
    ///
    /// # Errors
    /// The datagram could not be sent.
    pub fn ready(&self) -> io::Result<()> {
        self.send(b"READY=1")
    }

    /// Keep-alive; allocates nothing (one `sendto` to the stored address), so it can be
    /// called from the control loop.
    ///
    /// # Errors
    /// The datagram could not be sent.
    pub fn watchdog(&self) -> io::Result<()> {
        self.send(b"WATCHDOG=1")
    }

    /// Shutdown has begun.
    ///
    /// # Errors
    /// The datagram could not be sent.
    pub fn stopping(&self) -> io::Result<()> {
        self.send(b"STOPPING=1")
    }

    /// A one-line status for `systemctl status` (allocates: not for the control loop).
    ///
    /// # Errors
    /// The datagram could not be sent.
    pub fn status(&self, text: &str) -> io::Result<()> {
        self.send(format!("STATUS={text}").as_bytes())
    }
}

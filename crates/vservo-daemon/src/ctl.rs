//! The control socket `vservo ctl` talks to: a local Unix stream socket
//! (`service.ctl-socket`, default `/run/vservo/ctl.sock`).
//!
//! [`CtlSocket::bind`] creates it with mode 0660 (owner and group; under systemd the group is
//! `vservo`), replacing a stale socket file left by a dead daemon but refusing to take over
//! one a live daemon still listens on; [`CtlServer`] serves it on its own thread and removes
//! the file when dropped.
//!
//! # Protocol
//! One connection per request. The client sends one request line (`status`, `start` or
//! `stop`, at most 256 bytes, `\n`-terminated), the daemon answers one JSON object on one line
//! and closes. Every answer has `"ok"` (bool) and `"state"` (`Idle`, `Running`, `Lost`,
//! `LinkDown`, `Stopped`); a refused request adds `"error"` (text).
//! - `status`: `{"ok":true,"state":..,"link":{"up":bool,"connects":n,"rtt_us":n},
//!   "error":{"xi_x":px,"xi_y":px,"inv_kappa":..,"theta":rad},"xi_c":{same keys},"peak":..,
//!   "relay":n,"measured":bool,"z0_m":m,"theta0_rad":rad,"t_ref_s":s,"ticks":n,
//!   "frames_processed":n,"can_start":bool,"lost":null|{"reason":"low-peak"|"stale",
//!   "text":..},"frames_received":n,"frames_skipped":n,"vision_errors":n}` — `error` is
//!   ξ_c − ξ_ref of the newest measurement (θ wrapped); `frames_skipped` counts frames
//!   replaced before the vision thread got to them (vision slower than the camera).
//! - `start`: opens the start gate and waits (up to 0.5 s) for the control thread to act;
//!   `ok` is true when the state is then `Running`, otherwise `error` says why (link down,
//!   no fresh measurement with a good peak, stopped for good).
//! - `stop`: halts ([`Controller::halt`]): one Stop to the robot, state `Stopped`, the daemon
//!   keeps running and a `start` resumes. (SIGTERM ends the daemon.)
//! - anything else: `{"ok":false,"state":..,"error":"unknown request ..."}`.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use serde_json::{Value, json};
use tracing::{info, warn};

use crate::control::{LostReason, State};
use crate::daemon::{Controller, Snapshot};
use crate::error::DaemonError;

/// Longest request line accepted, bytes.
pub const MAX_REQUEST: usize = 256;

/// How long a `start` or `stop` waits for the control thread.
const APPLY_TIMEOUT: Duration = Duration::from_millis(500);

/// A bound control socket, not yet served.
#[derive(Debug)]
pub struct CtlSocket {
    listener: UnixListener,
    path: PathBuf,
}

impl CtlSocket {
    /// Binds `path` with mode 0660. A socket file nobody listens on (a previous daemon died)
    /// is removed first.
    ///
    /// # Errors
    /// [`DaemonError::SocketInUse`] if a daemon answers on `path`; [`DaemonError::Io`] if the
    /// path exists and is not a socket, or it cannot be bound or chmod-ed.
    pub fn bind(path: &Path) -> Result<Self, DaemonError> {
        let io = |source| DaemonError::Io {
            path: path.to_path_buf(),
            source,
        };
        if let Ok(meta) = std::fs::symlink_metadata(path) {
            if !meta.file_type().is_socket() {
                return Err(io(std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    "exists and is not a socket; not replacing it",
                )));
            }
            if UnixStream::connect(path).is_ok() {
                return Err(DaemonError::SocketInUse(path.to_path_buf()));
            }
            info!("removing stale control socket {}", path.display());
            std::fs::remove_file(path).map_err(io)?;
        }
        let listener = UnixListener::bind(path).map_err(io)?;
        let sock = Self {
            listener,
            path: path.to_path_buf(),
        };
        // `sock` removes the file if this fails.
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660)).map_err(io)?;
        Ok(sock)
    }

    /// The socket's path.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Serves requests for `ctl` on a new thread until the returned server is dropped.
    ///
    /// # Errors
    /// [`DaemonError::Thread`] if the thread cannot be started.
    pub fn serve(self, ctl: Controller) -> Result<CtlServer, DaemonError> {
        let quit = Arc::new(AtomicBool::new(false));
        let path = self.path.clone();
        let q = quit.clone();
        let thread = std::thread::Builder::new()
            .name("vservo-ctl".into())
            .spawn(move || {
                let sock = self;
                for conn in sock.listener.incoming() {
                    if q.load(Ordering::Acquire) {
                        break;
                    }
                    match conn {
                        Ok(stream) => {
                            if let Err(e) = serve_one(stream, &ctl) {
                                warn!("control socket: {e}");
                            }
                        }
                        Err(e) => {
                            warn!("control socket: accept: {e}");
                            std::thread::sleep(Duration::from_millis(50));
                        }
                    }
                }
                // `sock` drops here and removes the file.
            })
            .map_err(|source| DaemonError::Thread {
                name: "ctl",
                source,
            })?;
        Ok(CtlServer {
            path,
            quit,
            thread: Some(thread),
        })
    }
}

impl Drop for CtlSocket {
    fn drop(&mut self) {
        std::fs::remove_file(&self.path).ok();
    }
}

/// The control socket being served; dropping it stops the thread and removes the file.
#[derive(Debug)]
pub struct CtlServer {
    path: PathBuf,
    quit: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl CtlServer {
    /// The socket's path.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for CtlServer {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            // Wake the blocking accept.
            if UnixStream::connect(&self.path).is_ok() {
                t.join().ok();
            }
        }
        std::fs::remove_file(&self.path).ok();
    }
}

fn serve_one(stream: UnixStream, ctl: &Controller) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(1)))?;
    stream.set_write_timeout(Some(Duration::from_secs(1)))?;
    let mut line = String::new();
    BufReader::new((&stream).take(MAX_REQUEST as u64)).read_line(&mut line)?;
    let answer = respond(line.trim(), ctl);
    let mut w = &stream;
    w.write_all(answer.to_string().as_bytes())?;
    w.write_all(b"\n")?;
    w.flush()
}

/// The answer to one request line (see the module docs).
#[must_use]
pub fn respond(request: &str, ctl: &Controller) -> Value {
    match request {
        "status" => {
            let mut v = status_json(&ctl.snapshot());
            let f = ctl.frames();
            v["frames_received"] = f.received.into();
            v["frames_skipped"] = f.skipped.into();
            v["vision_errors"] = f.vision_errors.into();
            v
        }
        "start" => {
            if ctl.status().state != State::Running {
                ctl.start();
                if !ctl.wait_applied(APPLY_TIMEOUT) {
                    return refused(ctl, "the control thread did not answer".into());
                }
            }
            let s = ctl.snapshot();
            if s.status.state == State::Running {
                info!("control socket: start");
                json!({"ok": true, "state": "Running"})
            } else {
                let why = if s.stopped_for_good {
                    "not started: the run is over (stopped for good)".to_string()
                } else if !s.status.link_up {
                    "not started: the robot link is down".to_string()
                } else if !s.measured {
                    "not started: no measurement yet".to_string()
                } else {
                    format!(
                        "not started: no fresh measurement with a good POC peak (last peak {:.3})",
                        s.peak
                    )
                };
                refused(ctl, why)
            }
        }
        "stop" => {
            ctl.halt();
            if !ctl.wait_applied(APPLY_TIMEOUT) {
                return refused(ctl, "the control thread did not answer".into());
            }
            info!("control socket: stop");
            let state = ctl.status().state;
            json!({"ok": state == State::Stopped, "state": state.as_str()})
        }
        other => refused(
            ctl,
            format!("unknown request {other:?}; expected status, start or stop"),
        ),
    }
}

fn refused(ctl: &Controller, error: String) -> Value {
    json!({"ok": false, "state": ctl.status().state.as_str(), "error": error})
}

fn feature_json(v: &[f64; 4]) -> Value {
    json!({"xi_x": v[0], "xi_y": v[1], "inv_kappa": v[2], "theta": v[3]})
}

/// The `status` answer.
#[must_use]
pub fn status_json(s: &Snapshot) -> Value {
    let lost = s.lost.map_or(
        Value::Null,
        |r: LostReason| json!({"reason": LostReason::code_name(r.code()), "text": r.to_string()}),
    );
    json!({
        "ok": true,
        "state": s.status.state.as_str(),
        "link": {"up": s.status.link_up, "connects": s.connects, "rtt_us": s.rtt_us},
        "error": feature_json(&s.error),
        "xi_c": feature_json(&s.xi_c),
        "peak": s.peak,
        "relay": s.relay,
        "measured": s.measured,
        "z0_m": s.status.z0_m,
        "theta0_rad": s.theta0_rad,
        "t_ref_s": s.t_ref_s,
        "ticks": s.status.ticks,
        "frames_processed": s.status.frames_processed,
        "can_start": s.can_start,
        "lost": lost,
    })
}

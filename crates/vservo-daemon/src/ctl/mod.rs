//! The control socket `vservo ctl` talks to: a local Unix stream socket
//! (`service.ctl-socket`, default `/run/vservo/ctl.sock`).
//!
//! [`CtlSocket::bind`] creates it with mode 0660 (owner and group; under systemd the group is
//! `vservo`), replacing a stale socket file left by a dead daemon but refusing to take over
//! one a live daemon still listens on; [`CtlServer`] serves it on its own thread and removes
//! the file when dropped.
//!
//! Each connection is served on its own thread (at most [`MAX_CLIENTS`] at once; more are
//! answered with an error and closed), so an idle or slow client never delays another
//! client's `stop`. The caller's uid and pid (`SO_PEERCRED`) are logged with every `start`
//! and `stop`.
//!
//! # Protocol
//! One connection per request. The client sends one request line (`status`, `start` or
//! `stop`, at most 256 bytes, `\n`-terminated), the daemon answers one JSON object on one line
//! and closes: a [`Reply`] (the one type both ends use, [`reply`]). Every answer has
//! `"version"` ([`CTL_VERSION`]), `"ok"` (bool) and `"state"` (`Idle`, `Running`, `Lost`,
//! `LinkDown`, `Stopped`); a refused request adds `"refusal"` (text).
//! - `status`: adds the [`Status`] fields: `{"version":2,"ok":true,"state":..,"tick":n,
//!   "link":{"up":bool,"connects":n,"rtt_us":n},"measured":bool,
//!   "error":{"xi_x":px,"xi_y":px,"inv_kappa":..,"theta":rad},"xi_c":{same keys},"peak":..,
//!   "confidence":..,"relay":n,"z0_m":m,"theta0_rad":rad,"t_ref_s":s,"tilt_deg":deg|null,
//!   "max_tilt_deg":deg,"tilt_warning":bool,"frames_received":n,
//!   "frames_processed":n,"frames_skipped":n,"vision_errors":n,"late_key_sets":n,
//!   "warm_starts":n,
//!   "latency":{"capture_to_command":{"count":n,"p50_us":n,"p99_us":n,"max_us":n},
//!   "arrival_to_command":{same keys}},"can_start":bool,"lost":null|{"reason":"low-peak"|..,
//!   "text":..}}` — every field from the control tick `tick` (one snapshot,
//!   [`crate::Snapshot`]); `latency` holds the run's figures so far, as the exit summary
//!   reports them at the end; `error` is the tracking error ξ_c − ξ_ref of the newest
//!   measurement (θ wrapped); `frames_skipped` counts frames replaced before the vision thread
//!   got to them (vision slower than the camera); a number that is not finite is `null`.
//! - `start`: opens the start gate and waits (up to 0.5 s) for the control thread to act;
//!   `ok` is true when the state is then `Running`, otherwise `refusal` says why (link down,
//!   no fresh measurement with a good peak, stopped for good).
//! - `stop`: halts ([`Controller::halt`]): one Stop to the robot, state `Stopped`, the daemon
//!   keeps running and a `start` resumes. (SIGTERM ends the daemon.)
//! - anything else: `{"version":2,"ok":false,"state":..,"refusal":"unknown request ..."}`.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use tracing::{info, warn};

use crate::control::State;
use crate::controller::Controller;
use crate::error::DaemonError;

pub mod reply;

pub use reply::{CTL_VERSION, Reply, Status};

/// Longest request line accepted, bytes.
pub const MAX_REQUEST: usize = 256;

/// Connections served at once.
pub const MAX_CLIENTS: usize = 16;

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
                let active = Arc::new(AtomicUsize::new(0));
                for conn in sock.listener.incoming() {
                    if q.load(Ordering::Acquire) {
                        break;
                    }
                    match conn {
                        Ok(stream) => spawn_client(stream, &ctl, &active),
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

/// Serves one connection on a thread of its own, unless [`MAX_CLIENTS`] are being served.
fn spawn_client(stream: UnixStream, ctl: &Controller, active: &Arc<AtomicUsize>) {
    if active.fetch_add(1, Ordering::AcqRel) >= MAX_CLIENTS {
        active.fetch_sub(1, Ordering::AcqRel);
        warn!("control socket: {MAX_CLIENTS} clients already connected; refusing one");
        let mut w = &stream;
        let busy = Reply::refused(
            &ctl.snapshot(),
            format!("too many clients ({MAX_CLIENTS} served at once)"),
        );
        w.write_all(format!("{}\n", busy.to_line()).as_bytes()).ok();
        return;
    }
    let (ctl, done) = (ctl.clone(), active.clone());
    let spawned = std::thread::Builder::new()
        .name("vservo-ctl-client".into())
        .spawn(move || {
            if let Err(e) = serve_one(stream, &ctl) {
                warn!("control socket: {e}");
            }
            done.fetch_sub(1, Ordering::AcqRel);
        });
    if let Err(e) = spawned {
        active.fetch_sub(1, Ordering::AcqRel);
        warn!("control socket: cannot start a client thread: {e}");
    }
}

/// Who is at the other end of a Unix socket: (uid, pid) from `SO_PEERCRED`.
#[allow(unsafe_code)]
fn peer_cred(stream: &UnixStream) -> Option<(u32, i32)> {
    use std::os::fd::AsRawFd;
    let mut cred = libc::ucred {
        pid: 0,
        uid: 0,
        gid: 0,
    };
    let mut len = libc::socklen_t::try_from(std::mem::size_of::<libc::ucred>()).ok()?;
    // SAFETY: std has no stable peer-credential API (`UnixStream::peer_cred` is unstable);
    // `cred` and `len` are valid for writes of `len` bytes and the fd is open for the call.
    let rc = unsafe {
        libc::getsockopt(
            stream.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            (&raw mut cred).cast(),
            &raw mut len,
        )
    };
    (rc == 0).then_some((cred.uid, cred.pid))
}

/// Who asked, as logged with every `start` and `stop`.
#[derive(Debug, Clone, Copy)]
pub enum Caller {
    /// A client of the control socket: (uid, pid) when `SO_PEERCRED` told.
    Local(Option<(u32, i32)>),
    /// A client of the web view ([`crate::http::web`]), with the right token.
    Web(std::net::SocketAddr),
}

impl Caller {
    /// The way the request came: `control socket` or `web view`.
    #[must_use]
    pub fn channel(&self) -> &'static str {
        match self {
            Self::Local(_) => "control socket",
            Self::Web(_) => "web view",
        }
    }

    /// The local caller's (uid, pid), if known.
    #[must_use]
    pub fn cred(&self) -> Option<(u32, i32)> {
        match self {
            Self::Local(c) => *c,
            Self::Web(_) => None,
        }
    }
}

impl std::fmt::Display for Caller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Local(Some((uid, pid))) => write!(f, "uid {uid} pid {pid}"),
            Self::Local(None) => write!(f, "unknown caller"),
            Self::Web(addr) => write!(f, "client {addr}"),
        }
    }
}

fn serve_one(stream: UnixStream, ctl: &Controller) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(1)))?;
    stream.set_write_timeout(Some(Duration::from_secs(1)))?;
    let caller = Caller::Local(peer_cred(&stream));
    let mut line = String::new();
    BufReader::new((&stream).take(MAX_REQUEST as u64)).read_line(&mut line)?;
    let answer = respond(line.trim(), ctl, caller);
    let mut w = &stream;
    w.write_all(answer.to_line().as_bytes())?;
    w.write_all(b"\n")?;
    w.flush()
}

/// The answer to one request line (see the module docs); `caller` is logged with every
/// `start` and `stop`.
#[must_use]
pub fn respond(request: &str, ctl: &Controller, caller: Caller) -> Reply {
    match request {
        "status" => Reply::status(&ctl.snapshot()),
        "start" => {
            info!(
                uid = caller.cred().map(|c| c.0),
                pid = caller.cred().map(|c| c.1),
                "{}: start requested by {caller}",
                caller.channel()
            );
            let mut s = ctl.snapshot();
            if s.state != State::Running {
                let Some(applied) = ctl
                    .start()
                    .and_then(|id| ctl.wait_applied(id, APPLY_TIMEOUT))
                else {
                    return refused(ctl, "the control thread did not answer".into());
                };
                s = applied;
            }
            if s.state == State::Running {
                info!("{}: start by {caller}: Running", caller.channel());
                Reply::done(&s, true)
            } else {
                let why = if s.stopped_for_good {
                    "not started: the run is over (stopped for good)".to_string()
                } else if !s.link.up {
                    "not started: the robot link is down".to_string()
                } else if !s.measured {
                    "not started: no measurement yet".to_string()
                } else {
                    format!(
                        "not started: no fresh measurement with a good POC peak (last peak {:.3})",
                        s.peak
                    )
                };
                Reply::refused(&s, why)
            }
        }
        "stop" => {
            info!(
                uid = caller.cred().map(|c| c.0),
                pid = caller.cred().map(|c| c.1),
                "{}: stop requested by {caller}",
                caller.channel()
            );
            let Some(s) = ctl
                .halt()
                .and_then(|id| ctl.wait_applied(id, APPLY_TIMEOUT))
            else {
                return refused(ctl, "the control thread did not answer".into());
            };
            warn!(
                "{}: stop by {caller}: {}",
                caller.channel(),
                s.state.as_str()
            );
            Reply::done(&s, s.state == State::Stopped)
        }
        other => refused(
            ctl,
            format!("unknown request {other:?}; expected status, start or stop"),
        ),
    }
}

fn refused(ctl: &Controller, why: String) -> Reply {
    Reply::refused(&ctl.snapshot(), why)
}

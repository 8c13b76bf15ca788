//! The operator's remote control of a running daemon: requests (start, halt, stop) to the
//! control thread through a bounded channel, and the newest [`Snapshot`] back.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, TrySendError};

use crate::status::{Snapshot, SnapshotBoard};

/// Requests waiting for the control thread; one tick drains them all.
const QUEUE: usize = 64;

/// What an operator can ask of the control thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// Open the start gate (also resumes after `Lost`, a link loss or a halt).
    Start,
    /// One Stop to the robot and state `Stopped`; a new start resumes (`vservo ctl stop`).
    Halt,
    /// One Stop to the robot and the run ends (SIGTERM).
    Stop,
}

/// A request with its number (from 1), as the control thread receives it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Numbered {
    pub(crate) id: u64,
    pub(crate) request: Request,
}

/// A cheap, cloneable remote control of a running daemon, for the `vservo ctl` socket, signal
/// handlers and other threads; obtained from [`crate::DaemonHandle::controller`].
#[derive(Debug, Clone)]
pub struct Controller {
    requests: Sender<Numbered>,
    /// The last request number handed out; held while sending, so numbers reach the
    /// control thread in order.
    last_id: Arc<Mutex<u64>>,
    board: Arc<SnapshotBoard>,
}

impl Controller {
    /// A controller and the control thread's end of its request channel.
    pub(crate) fn new(board: Arc<SnapshotBoard>) -> (Self, Receiver<Numbered>) {
        let (tx, rx) = crossbeam_channel::bounded(QUEUE);
        let ctl = Self {
            requests: tx,
            last_id: Arc::new(Mutex::new(0)),
            board,
        };
        (ctl, rx)
    }

    /// Sends `request` to the control thread and returns its number (see
    /// [`Controller::wait_applied`]); `None` when the control thread is gone or
    /// `QUEUE` (64) requests are already waiting.
    pub fn send(&self, request: Request) -> Option<u64> {
        let mut last = self.last_id.lock().unwrap_or_else(PoisonError::into_inner);
        let id = *last + 1;
        match self.requests.try_send(Numbered { id, request }) {
            Ok(()) => {
                *last = id;
                Some(id)
            }
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => None,
        }
    }

    /// Opens the start gate ([`Request::Start`]). Ignored by a tick that cannot start (no
    /// link, no fresh good measurement; see [`Snapshot::can_start`]).
    pub fn start(&self) -> Option<u64> {
        self.send(Request::Start)
    }

    /// Halts ([`Request::Halt`]): one Stop, state `Stopped`, a new start resumes.
    pub fn halt(&self) -> Option<u64> {
        self.send(Request::Halt)
    }

    /// Ends the run ([`Request::Stop`]): one Stop, then [`crate::DaemonHandle::wait`] returns.
    pub fn stop(&self) -> Option<u64> {
        self.send(Request::Stop)
    }

    /// The newest snapshot (all fields from one tick).
    #[must_use]
    pub fn snapshot(&self) -> Snapshot {
        self.board.latest()
    }

    /// Waits (up to `timeout`) until the control thread has applied request `id` and returns
    /// the snapshot of that tick; `None` on timeout (control thread gone or stalled).
    #[must_use]
    pub fn wait_applied(&self, id: u64, timeout: Duration) -> Option<Snapshot> {
        let deadline = Instant::now() + timeout;
        loop {
            let s = self.snapshot();
            if s.requests_applied >= id {
                return Some(s);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
}

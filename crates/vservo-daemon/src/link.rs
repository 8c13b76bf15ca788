//! The robot link: a tokio TCP client on its own thread (PROTOCOL.md's session).
//!
//! Connects, exchanges Hellos, then sends the control thread's commands as soon as they are
//! queued (lock-free queue plus a `tokio::sync::Notify` wake-up), a heartbeat every
//! `link.heartbeat-ms`, and receives robot states (to the control thread, newest wins) and
//! camera frames (to the vision thread, newest wins). On any error it marks the link down,
//! waits (exponential backoff from `reconnect-min-ms` to `reconnect-max-ms`) and reconnects.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use crossbeam_queue::ArrayQueue;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::Notify;
use tracing::{info, warn};
use vservo_proto::{
    Decoder, Heartbeat, Hello, Message, PROTOCOL_VERSION, RobotLimits, RobotState, Role, Stop,
    Twist, VelocityCommand, encode, now_us,
};

use crate::camera::FrameSink;
use crate::config::LinkConfig;
use crate::handoff::Mailbox;
use crate::vision::Frame;

/// What the control thread hands to the link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outgoing {
    /// A velocity command.
    Command(VelocityCommand),
    /// A stop.
    Stop(Stop),
}

/// State shared between the link thread and the rest of the daemon.
#[derive(Debug)]
pub struct LinkShared {
    /// Commands and stops to send, oldest first (64 slots; when full the oldest is dropped).
    pub outgoing: ArrayQueue<Outgoing>,
    /// Wakes the link task when something was queued.
    pub wake: Notify,
    /// The newest robot state.
    pub states: Mailbox<RobotState>,
    /// Whether the handshake is done and the connection alive.
    pub up: AtomicBool,
    /// Whether a first connection attempt has finished (handshake done, or failed and a
    /// retry scheduled): from then on the link is "connected or retrying".
    pub tried: AtomicBool,
    /// Successful handshakes so far.
    pub connects: AtomicU64,
    /// Messages sent (commands and stops).
    pub sent: AtomicU64,
    /// Camera frames received.
    pub frames: AtomicU64,
    /// Last heartbeat round trip, µs.
    pub rtt_us: AtomicU64,
    shutdown: AtomicBool,
    shutdown_wake: Notify,
}

impl Default for LinkShared {
    fn default() -> Self {
        Self {
            outgoing: ArrayQueue::new(64),
            wake: Notify::new(),
            states: Mailbox::new(),
            up: AtomicBool::new(false),
            tried: AtomicBool::new(false),
            connects: AtomicU64::new(0),
            sent: AtomicU64::new(0),
            frames: AtomicU64::new(0),
            rtt_us: AtomicU64::new(0),
            shutdown: AtomicBool::new(false),
            shutdown_wake: Notify::new(),
        }
    }
}

impl LinkShared {
    /// Queues a message and wakes the link. Never blocks; allocation-free.
    pub fn send(&self, msg: Outgoing) {
        self.outgoing.force_push(msg);
        self.wake.notify_one();
    }

    /// Asks the link thread to send what is queued and end.
    pub fn shutdown(&self) {
        self.shutdown.store(true, Ordering::Release);
        self.shutdown_wake.notify_one();
    }

    fn is_shutdown(&self) -> bool {
        self.shutdown.load(Ordering::Acquire)
    }
}

/// Why a session ended.
#[derive(Debug, thiserror::Error)]
enum SessionError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("protocol: {0}")]
    Proto(#[from] vservo_proto::ProtoError),
    #[error("{0}")]
    Handshake(String),
    #[error("robot closed the connection")]
    Closed,
    #[error("robot closed the connection in the middle of a frame ({0} bytes of it received)")]
    Truncated(usize),
    #[error("robot silent for {0} ms (no state, no heartbeat reply)")]
    Silent(u64),
    #[error("a write to the robot did not complete within {0} ms")]
    WriteTimeout(u64),
}

/// Encodes every queued command and stop into `out` (cleared first), in queue order.
fn encode_outgoing(shared: &LinkShared, out: &mut Vec<u8>) -> Result<(), SessionError> {
    out.clear();
    while let Some(msg) = shared.outgoing.pop() {
        let m = match msg {
            Outgoing::Command(c) => Message::Command(c),
            Outgoing::Stop(s) => Message::Stop(s),
        };
        encode(&m, out)?;
        shared.sent.fetch_add(1, Ordering::Relaxed);
    }
    Ok(())
}

/// Writes `bytes` within `limit`: a robot that stops reading must not stall the link.
async fn write_within(
    wr: &mut (impl AsyncWriteExt + Unpin),
    bytes: &[u8],
    limit: Duration,
) -> Result<(), SessionError> {
    match tokio::time::timeout(limit, wr.write_all(bytes)).await {
        Ok(written) => Ok(written?),
        Err(_) => Err(SessionError::WriteTimeout(
            u64::try_from(limit.as_millis()).unwrap_or(u64::MAX),
        )),
    }
}

/// [`SessionError::Closed`], or [`SessionError::Truncated`] when part of a frame is buffered.
fn closed(buffered: usize) -> SessionError {
    if buffered == 0 {
        SessionError::Closed
    } else {
        SessionError::Truncated(buffered)
    }
}

/// Runs the link until [`LinkShared::shutdown`]; call on a dedicated thread.
pub fn run(cfg: &LinkConfig, shared: &LinkShared, frames: Option<&FrameSink>) {
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            tracing::error!("link: cannot start the runtime: {e}");
            return;
        }
    };
    rt.block_on(async {
        let mut backoff = Duration::from_millis(cfg.reconnect_min_ms);
        let max = Duration::from_millis(cfg.reconnect_max_ms);
        while !shared.is_shutdown() {
            match session(cfg, shared, frames).await {
                Ok(()) => break,
                Err((handshaken, e)) => {
                    shared.up.store(false, Ordering::Release);
                    shared.tried.store(true, Ordering::Release);
                    if handshaken {
                        backoff = Duration::from_millis(cfg.reconnect_min_ms);
                    }
                    warn!("link to {}: {e}; retrying in {backoff:?}", cfg.robot);
                }
            }
            tokio::select! {
                () = tokio::time::sleep(backoff) => {}
                () = shared.shutdown_wake.notified() => {}
            }
            backoff = (backoff * 2).min(max);
        }
        shared.up.store(false, Ordering::Release);
    });
}

async fn read_one(
    rd: &mut (impl AsyncReadExt + Unpin),
    buf: &mut Vec<u8>,
    decoder: &Decoder,
) -> Result<Message, SessionError> {
    loop {
        if let Some((msg, used)) = decoder.decode(buf)? {
            buf.drain(..used);
            return Ok(msg);
        }
        if rd.read_buf(buf).await? == 0 {
            return Err(closed(buf.len()));
        }
    }
}

/// One connection. `Err((handshake_done, why))` on failure; `Ok` after a clean shutdown.
async fn session(
    cfg: &LinkConfig,
    shared: &LinkShared,
    frames: Option<&FrameSink>,
) -> Result<(), (bool, SessionError)> {
    let early = |e: SessionError| (false, e);
    let connect = TcpStream::connect(cfg.robot.as_str());
    let stream = tokio::time::timeout(Duration::from_millis(cfg.connect_timeout_ms), connect)
        .await
        .map_err(|_| early(SessionError::Handshake("connect timed out".into())))?
        .map_err(|e| early(e.into()))?;
    stream.set_nodelay(true).ok();
    let (mut rd, mut wr) = stream.into_split();
    let decoder = Decoder::new(cfg.max_payload_bytes);
    let mut buf = Vec::with_capacity(256 << 10);
    let mut out = Vec::with_capacity(4096);
    let hello = Message::Hello(Hello {
        protocol_version: PROTOCOL_VERSION,
        role: Role::Controller,
        peer_name: cfg.name.clone(),
        limits: RobotLimits {
            max_linear_mps: 0.0,
            max_angular_rps: 0.0,
            max_linear_accel: 0.0,
            max_angular_accel: 0.0,
            watchdog_ms: 0,
        },
    });
    encode(&hello, &mut out).map_err(|e| early(e.into()))?;
    wr.write_all(&out).await.map_err(|e| early(e.into()))?;
    let answer = tokio::time::timeout(
        Duration::from_secs(5),
        read_one(&mut rd, &mut buf, &decoder),
    )
    .await
    .map_err(|_| {
        early(SessionError::Handshake(
            "no Hello from the robot within 5 s".into(),
        ))
    })?
    .map_err(early)?;
    match answer {
        Message::Hello(h) if h.role == Role::Robot => {
            info!(
                robot = %h.peer_name,
                watchdog_ms = h.limits.watchdog_ms,
                "link up to {}",
                cfg.robot
            );
        }
        Message::Reject(r) => {
            return Err(early(SessionError::Handshake(format!(
                "rejected: {:?} {}",
                r.code, r.reason
            ))));
        }
        other => {
            return Err(early(SessionError::Handshake(format!(
                "expected Hello, got {:?}",
                other.kind()
            ))));
        }
    }
    // Drop commands queued while the link was down: they are stale.
    while shared.outgoing.pop().is_some() {}
    shared.connects.fetch_add(1, Ordering::Relaxed);
    shared.up.store(true, Ordering::Release);
    shared.tried.store(true, Ordering::Release);

    let up = |e: SessionError| (true, e);
    let mut heartbeat = tokio::time::interval(Duration::from_millis(cfg.heartbeat_ms));
    heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut hb_seq = 0u64;
    let mut hb_sent_us = 0u64;
    let silence = Duration::from_millis(cfg.silence_timeout_ms);
    let mut last_rx = tokio::time::Instant::now();
    loop {
        tokio::select! {
            biased;
            () = shared.wake.notified() => {
                encode_outgoing(shared, &mut out).map_err(up)?;
                write_within(&mut wr, &out, silence).await.map_err(up)?;
            }
            () = shared.shutdown_wake.notified() => {
                encode_outgoing(shared, &mut out).map_err(up)?;
                write_within(&mut wr, &out, silence).await.map_err(up)?;
                wr.shutdown().await.ok();
                return Ok(());
            }
            read = rd.read_buf(&mut buf) => {
                if read.map_err(|e| up(e.into()))? == 0 {
                    return Err(up(closed(buf.len())));
                }
                last_rx = tokio::time::Instant::now();
                while let Some((msg, used)) = decoder.decode(&buf).map_err(|e| up(e.into()))? {
                    buf.drain(..used);
                    match msg {
                        Message::State(s) => {
                            shared.states.publish(s);
                        }
                        Message::Frame(f) => {
                            shared.frames.fetch_add(1, Ordering::Relaxed);
                            if let Some(sink) = frames {
                                sink.publish(Frame {
                                    seq: f.seq,
                                    capture_us: f.capture_time_us,
                                    arrival_us: now_us(),
                                    width: f.width as usize,
                                    height: f.height as usize,
                                    pixels: f.pixels,
                                });
                            }
                        }
                        Message::Heartbeat(h) if h.seq == hb_seq => {
                            shared.rtt_us.store(now_us().saturating_sub(hb_sent_us), Ordering::Relaxed);
                        }
                        Message::Heartbeat(_) => {}
                        Message::Fault(f) => warn!("robot reports a fault: {:?} {}", f.code, f.text),
                        other => {
                            return Err(up(SessionError::Handshake(format!(
                                "unexpected {:?} from the robot",
                                other.kind()
                            ))));
                        }
                    }
                }
            }
            _ = heartbeat.tick() => {
                if last_rx.elapsed() > silence {
                    return Err(up(SessionError::Silent(cfg.silence_timeout_ms)));
                }
                hb_seq += 1;
                hb_sent_us = now_us();
                out.clear();
                encode(&Message::Heartbeat(Heartbeat { seq: hb_seq, time_us: hb_sent_us }), &mut out)
                    .map_err(|e| up(e.into()))?;
                write_within(&mut wr, &out, silence).await.map_err(up)?;
            }
        }
    }
}

/// Convenience for tests and the daemon: the shared state in an `Arc`.
#[must_use]
pub fn shared() -> Arc<LinkShared> {
    Arc::new(LinkShared::default())
}

/// The wire command for the velocity `v = (vx, vy, vz, ωz)` (m/s, rad/s) of a control tick.
#[must_use]
pub fn velocity_command(
    seq: u64,
    send_time_us: u64,
    v: &vservo_control::nalgebra::Vector4<f64>,
    ttl_ms: u32,
) -> VelocityCommand {
    VelocityCommand {
        seq,
        send_time_us,
        twist: Twist {
            vx: v[0],
            vy: v[1],
            vz: v[2],
            wz: v[3],
        },
        ttl_ms,
    }
}

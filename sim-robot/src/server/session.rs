//! One connection: the handshake (PROTOCOL.md), then the controller's session: commands
//! admitted or refused, states and camera frames sent, heartbeats.

use std::sync::atomic::Ordering;
use std::sync::{Arc, PoisonError};
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::mpsc;
use tracing::{info, warn};
use vservo_proto::{
    CameraFrame, Decoder, Fault, FaultCode, Heartbeat, Hello, Message, PROTOCOL_VERSION,
    ProtoError, Reject, RejectCode, RobotState, Role, Sealer, Session, VelocityCommand,
    encode_plain, encode_v1_reject, establish,
};

use super::Shared;

/// The one controller slot, held by an authenticated session. Dropping it stops the robot (as
/// on a lost connection) and frees the slot; sessions drop it *before* closing their socket, so
/// a controller that sees the close can reconnect at once.
struct Slot(Arc<Shared>);

impl Slot {
    /// Takes the slot if it is free.
    fn take(shared: &Arc<Shared>) -> Option<Self> {
        (!shared.busy.swap(true, Ordering::AcqRel)).then(|| Self(shared.clone()))
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.robot().connection_lost();
        self.0.busy.store(false, Ordering::Release);
    }
}

/// Counts a connection in the handshake until dropped.
struct Handshaking(Arc<Shared>);

impl Drop for Handshaking {
    fn drop(&mut self) {
        self.0.handshaking.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Why a session ended.
#[derive(Debug, thiserror::Error)]
pub(super) enum SessionError {
    #[error("socket: {0}")]
    Io(#[from] std::io::Error),
    #[error("protocol: {0}")]
    Proto(#[from] ProtoError),
    #[error("handshake: {0}")]
    Handshake(String),
    #[error("refused: {0}")]
    Refused(String),
    #[error("controller silent for {0} ms; dropped to free the slot")]
    Silent(u64),
    #[error("closed by fault injection")]
    Injected,
    #[error("connection closed inside a frame ({0} bytes buffered)")]
    Truncated(usize),
}

/// Reads bytes until one complete unsealed frame (the handshake), an error, or EOF; returns
/// the message and the frame's bytes (for the transcript).
async fn read_plain(
    stream: &mut (impl AsyncReadExt + Unpin),
    buf: &mut Vec<u8>,
    decoder: &Decoder,
) -> Result<Option<(Message, Vec<u8>)>, SessionError> {
    loop {
        if let Some((msg, used)) = decoder.decode_plain(buf)? {
            let frame = buf.drain(..used).collect();
            return Ok(Some((msg, frame)));
        }
        if stream.read_buf(buf).await? == 0 {
            return if buf.is_empty() {
                Ok(None)
            } else {
                Err(SessionError::Truncated(buf.len()))
            };
        }
    }
}

/// Reads until one complete sealed frame.
async fn read_sealed(
    stream: &mut (impl AsyncReadExt + Unpin),
    buf: &mut Vec<u8>,
    decoder: &Decoder,
    session: &mut Session,
) -> Result<Option<Message>, SessionError> {
    loop {
        if let Some((msg, used)) = decoder.decode_sealed(buf, &mut session.opener)? {
            buf.drain(..used);
            return Ok(Some(msg));
        }
        if stream.read_buf(buf).await? == 0 {
            return if buf.is_empty() {
                Ok(None)
            } else {
                Err(SessionError::Truncated(buf.len()))
            };
        }
    }
}

async fn send(tx: &mpsc::Sender<Message>, msg: Message) {
    // A full or closed channel means the session is ending; nothing to do.
    tx.send(msg).await.ok();
}

/// Sends an unsealed Reject (or `frame` as it is) and closes.
async fn refuse(
    wr: &mut (impl AsyncWriteExt + Unpin),
    code: RejectCode,
    reason: String,
) -> SessionError {
    let mut out = Vec::new();
    if encode_plain(
        &Message::Reject(Reject {
            code,
            reason: reason.clone(),
        }),
        &mut out,
    )
    .is_ok()
    {
        wr.write_all(&out).await.ok();
    }
    wr.shutdown().await.ok();
    SessionError::Refused(format!("{code:?}: {reason}"))
}

/// The handshake up to a verified controller Auth; then, with the slot, the session.
pub(super) async fn connection(stream: TcpStream, shared: Arc<Shared>) -> Result<(), SessionError> {
    let counted = Handshaking(shared.clone());
    let (mut rd, mut wr) = stream.into_split();
    let decoder = Decoder::new(shared.cfg.max_payload);
    let mut buf = Vec::with_capacity(4096);
    let limit = Duration::from_millis(shared.cfg.handshake_timeout_ms);
    let handshake = tokio::time::timeout(
        limit,
        handshake(&mut rd, &mut wr, &mut buf, &decoder, &shared),
    )
    .await;
    drop(counted);
    let session = match handshake {
        Ok(Ok(Some(s))) => s,
        Ok(Ok(None)) => return Ok(()),
        Ok(Err(e)) => return Err(e),
        Err(_) => {
            return Err(refuse(
                &mut wr,
                RejectCode::BadHandshake,
                format!("handshake not complete within {} ms", limit.as_millis()),
            )
            .await);
        }
    };
    let (session, slot) = session;
    info!(controller = %session.1, "controller authenticated; it has control");
    run_session(rd, wr, buf, decoder, session.0, slot).await
}

/// Hello, Hello, Auth, Auth. `Ok(None)` when the peer closed before saying anything.
async fn handshake(
    rd: &mut (impl AsyncReadExt + Unpin),
    wr: &mut (impl AsyncWriteExt + Unpin),
    buf: &mut Vec<u8>,
    decoder: &Decoder,
    shared: &Arc<Shared>,
) -> Result<Option<((Session, String), Slot)>, SessionError> {
    let first = read_plain(rd, buf, decoder).await;
    let (theirs, their_frame) = match first {
        Ok(Some((Message::Hello(h), frame))) => (h, frame),
        Ok(None) => return Ok(None),
        Err(SessionError::Proto(ProtoError::UnsupportedVersion { found })) => {
            let reason = format!(
                "robot speaks protocol version {PROTOCOL_VERSION}, controller version {found}"
            );
            let mut out = Vec::new();
            if found == 1 {
                // The one frame a version-1 controller can read.
                encode_v1_reject(&reason, &mut out)?;
                wr.write_all(&out).await.ok();
                wr.shutdown().await.ok();
                return Err(SessionError::Refused(reason));
            }
            return Err(refuse(wr, RejectCode::VersionMismatch, reason).await);
        }
        Ok(Some((other, _))) => {
            let reason = format!("expected Hello, got {:?}", other.kind());
            return Err(refuse(wr, RejectCode::BadHandshake, reason).await);
        }
        Err(e) => return Err(refuse(wr, RejectCode::BadHandshake, e.to_string()).await),
    };
    if theirs.protocol_version != PROTOCOL_VERSION {
        let reason = format!(
            "robot speaks protocol version {PROTOCOL_VERSION}, controller version {}",
            theirs.protocol_version
        );
        return Err(refuse(wr, RejectCode::VersionMismatch, reason).await);
    }
    if theirs.role != Role::Controller {
        let reason = format!("expected a controller's Hello, got role {:?}", theirs.role);
        return Err(refuse(wr, RejectCode::BadHandshake, reason).await);
    }
    let nonce =
        vservo_proto::nonce().map_err(|e| SessionError::Handshake(format!("no nonce: {e}")))?;
    let ours = Hello {
        protocol_version: PROTOCOL_VERSION,
        role: Role::Robot,
        peer_name: shared.cfg.name.clone(),
        limits: shared.cfg.robot.limits,
        nonce,
    };
    let mut our_frame = Vec::new();
    encode_plain(&Message::Hello(ours.clone()), &mut our_frame)?;
    wr.write_all(&our_frame).await?;
    let mut session = establish(
        &shared.cfg.key,
        Role::Robot,
        (&theirs, &their_frame),
        (&ours, &our_frame),
    );
    match read_sealed(rd, buf, decoder, &mut session).await {
        Ok(Some(Message::Auth(a))) if session.auth_matches(&a) => {}
        Ok(Some(Message::Auth(_))) => {
            let reason = "the Auth transcript does not match the Hellos".to_owned();
            return Err(refuse(wr, RejectCode::AuthFailed, reason).await);
        }
        Ok(Some(other)) => {
            let reason = format!("expected Auth, got {:?}", other.kind());
            return Err(refuse(wr, RejectCode::BadHandshake, reason).await);
        }
        Ok(None) => return Err(SessionError::Refused("closed before its Auth".into())),
        Err(SessionError::Proto(e @ ProtoError::BadTag { .. })) => {
            let reason = format!("authentication failed (wrong key?): {e}");
            return Err(refuse(wr, RejectCode::AuthFailed, reason).await);
        }
        Err(e) => return Err(refuse(wr, RejectCode::BadHandshake, e.to_string()).await),
    }
    let Some(slot) = Slot::take(shared) else {
        // Authenticated, so it may be told why, sealed.
        let mut out = Vec::new();
        let busy = Message::Reject(Reject {
            code: RejectCode::Busy,
            reason: "another controller is connected".into(),
        });
        if session.sealer.seal(&busy, &mut out).is_ok() {
            wr.write_all(&out).await.ok();
        }
        wr.shutdown().await.ok();
        return Err(SessionError::Refused(format!(
            "{:?} is authenticated, but another controller is connected",
            theirs.peer_name
        )));
    };
    let mut out = Vec::new();
    session.seal_auth(&mut out)?;
    wr.write_all(&out).await?;
    Ok(Some(((session, theirs.peer_name), slot)))
}

async fn run_session(
    mut rd: tokio::net::tcp::OwnedReadHalf,
    mut wr: tokio::net::tcp::OwnedWriteHalf,
    mut buf: Vec<u8>,
    decoder: Decoder,
    session: Session,
    slot: Slot,
) -> Result<(), SessionError> {
    let shared = &slot.0.clone();
    let Session {
        sealer, mut opener, ..
    } = session;
    // One writer task serialises (and seals) everything we send.
    let (tx, mut rx) = mpsc::channel::<Message>(64);
    let writer = tokio::spawn(async move {
        let mut sealer: Sealer = sealer;
        let mut out = Vec::with_capacity(128 << 10);
        while let Some(msg) = rx.recv().await {
            out.clear();
            if sealer.seal(&msg, &mut out).is_err() || wr.write_all(&out).await.is_err() {
                break;
            }
        }
        wr.shutdown().await.ok();
    });

    let result = serve(&mut rd, &mut buf, &decoder, &mut opener, &tx, shared).await;
    if let Err(e @ (SessionError::Proto(_) | SessionError::Truncated(_))) = &result {
        send(
            &tx,
            Message::Fault(Fault {
                code: FaultCode::Protocol,
                text: e.to_string(),
            }),
        )
        .await;
    }
    drop(slot);
    drop(tx);
    writer.await.ok();
    result
}

/// What a session remembers of the controller's commands.
#[derive(Debug, Default)]
struct CommandGate {
    /// The highest command/stop sequence number applied.
    last_seq: u64,
    /// Whether a StaleCommand fault was reported (once per connection).
    reported: bool,
    /// Commands ignored as stale or out of order.
    ignored: u64,
    /// Whether a camera-only server logged that it ignores commands (once per connection).
    camera_only_logged: bool,
}

async fn serve(
    rd: &mut (impl AsyncReadExt + Unpin),
    buf: &mut Vec<u8>,
    decoder: &Decoder,
    opener: &mut vservo_proto::Opener,
    tx: &mpsc::Sender<Message>,
    shared: &Arc<Shared>,
) -> Result<(), SessionError> {
    let cfg = &shared.cfg;
    let mut gate = CommandGate::default();
    let silence = Duration::from_millis(cfg.silence_timeout_ms);
    let mut last_rx = tokio::time::Instant::now();
    let mut silence_check = tokio::time::interval(silence / 4);
    let connected = shared.now();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed);
    let mut state_tick =
        tokio::time::interval(Duration::from_secs_f64(1.0 / cfg.state_hz.max(0.1)));
    // A camera-only server has no arm to report.
    let states_on = shared.camera_of.is_none();
    let camera_on = cfg.camera_period_s > 0.0;
    let mut camera_tick =
        tokio::time::interval(Duration::from_secs_f64(cfg.camera_period_s.max(1e-3)));
    for t in [&mut state_tick, &mut camera_tick] {
        t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    }
    let close_at = cfg
        .faults
        .close_after_s
        .map(|s| tokio::time::Instant::now() + Duration::from_secs_f64(s));
    let close = async {
        match close_at {
            Some(at) => tokio::time::sleep_until(at).await,
            None => std::future::pending().await,
        }
    };
    tokio::pin!(close);
    let (mut state_seq, mut frame_seq) = (0u64, 0u64);
    loop {
        tokio::select! {
            () = &mut close => return Err(SessionError::Injected),
            read = rd.read_buf(buf) => {
                if read? == 0 {
                    return if buf.is_empty() { Ok(()) } else { Err(SessionError::Truncated(buf.len())) };
                }
                last_rx = tokio::time::Instant::now();
                // A bad tag or sequence number ends the session here, before the frame (or any
                // later one) is acted on.
                while let Some((msg, used)) = decoder.decode_sealed(buf, opener)? {
                    buf.drain(..used);
                    handle(msg, shared, tx, &mut gate).await;
                }
            }
            _ = silence_check.tick() => {
                if last_rx.elapsed() > silence {
                    return Err(SessionError::Silent(cfg.silence_timeout_ms));
                }
            }
            _ = state_tick.tick(), if states_on => {
                state_seq += 1;
                if cfg.faults.drop_state_fraction > 0.0 && rng.r#gen::<f64>() < cfg.faults.drop_state_fraction {
                    continue;
                }
                let state = {
                    let robot = shared.robot();
                    RobotState {
                        seq: state_seq,
                        time_us: cfg.robot_now_us(),
                        pose: robot.pose(),
                        velocity: robot.velocity(),
                        mode: robot.mode(),
                        last_command_seq: robot.last_command_seq(),
                    }
                };
                let delay = cfg.faults.delay_state_s;
                if delay > 0.0 {
                    let tx = tx.clone();
                    tokio::spawn(async move {
                        tokio::time::sleep(Duration::from_secs_f64(delay)).await;
                        send(&tx, Message::State(state)).await;
                    });
                } else {
                    send(tx, Message::State(state)).await;
                }
            }
            _ = camera_tick.tick(), if camera_on => {
                let since = shared.now() - connected;
                if cfg.faults.camera_stall_after_s.is_some_and(|s| since >= s) {
                    continue;
                }
                let occluded = cfg.faults.occlude_after_s.is_some_and(|s| {
                    since >= s && cfg.faults.occlude_for_s.is_none_or(|d| since < s + d)
                });
                frame_seq += 1;
                let capture_time_us = cfg.robot_now_us();
                let pose = shared.camera_pose();
                let velocity = shared.camera_velocity();
                let (tx, shared, seq) = (tx.clone(), shared.clone(), frame_seq);
                let deliver_at = tokio::time::Instant::now() + Duration::from_secs_f64(cfg.capture_latency_s);
                tokio::spawn(async move {
                    let frame = tokio::task::spawn_blocking(move || {
                        let cam = shared.cfg.camera.clone();
                        let mut pixels = vec![0u8; cam.width * cam.height];
                        let mut r = shared.renderer.lock().unwrap_or_else(PoisonError::into_inner);
                        if occluded {
                            r.render_occluded(&mut pixels);
                        } else if let Err(e) = r.render_real(&pose, &velocity, since, &shared.cfg.nuisances, &mut pixels) {
                            tracing::warn!("camera frame {seq}: {e}");
                        }
                        CameraFrame { seq, capture_time_us, width: cam.width as u32, height: cam.height as u32, pixels }
                    })
                    .await;
                    if let Ok(frame) = frame {
                        tokio::time::sleep_until(deliver_at).await;
                        send(&tx, Message::Frame(frame)).await;
                    }
                });
            }
        }
    }
}

/// The command to apply, or why it is ignored: out of order, or outside the acceptance window.
/// The returned command's TTL counts from now and is what is left of its TTL since it was
/// sent, capped at the watchdog (the kinematics caps it again).
fn admit(
    cmd: &VelocityCommand,
    gate: &CommandGate,
    now_us: u64,
    window_ms: u64,
    watchdog_ms: u32,
) -> Result<VelocityCommand, String> {
    if cmd.seq <= gate.last_seq {
        return Err(format!(
            "command {} is out of order (last applied {})",
            cmd.seq, gate.last_seq
        ));
    }
    let age_us = i128::from(now_us) - i128::from(cmd.send_time_us);
    let window_us = i128::from(window_ms) * 1000;
    if age_us.abs() > window_us {
        let when = if age_us >= 0 {
            format!("{} ms old", age_us / 1000)
        } else {
            format!("{} ms in the future", -age_us / 1000)
        };
        return Err(format!(
            "command {} is {when}, outside the acceptance window of {window_ms} ms",
            cmd.seq
        ));
    }
    let ttl_us = i128::from(cmd.ttl_ms.min(watchdog_ms)) * 1000;
    let left_ms = (ttl_us - age_us.max(0)) / 1000;
    if left_ms <= 0 {
        return Err(format!(
            "command {} expired in transit ({} ms old, TTL {} ms)",
            cmd.seq,
            age_us / 1000,
            cmd.ttl_ms
        ));
    }
    Ok(VelocityCommand {
        ttl_ms: u32::try_from(left_ms).unwrap_or(watchdog_ms),
        ..*cmd
    })
}

async fn handle(
    msg: Message,
    shared: &Arc<Shared>,
    tx: &mpsc::Sender<Message>,
    gate: &mut CommandGate,
) {
    match msg {
        Message::Command(_) | Message::Stop(_) if shared.camera_of.is_some() => {
            if !gate.camera_only_logged {
                gate.camera_only_logged = true;
                warn!(
                    "this port is a camera only: commands and stops are ignored (the arm is \
                     driven through its own interface)"
                );
            }
        }
        Message::Command(cmd) => {
            let watchdog = shared.cfg.robot.limits.watchdog_ms;
            match admit(
                &cmd,
                gate,
                shared.cfg.robot_now_us(),
                shared.cfg.accept_window_ms,
                watchdog,
            ) {
                Ok(fresh) => {
                    gate.last_seq = cmd.seq;
                    let ok = shared.robot().command(&fresh, shared.now());
                    if !ok {
                        send(
                            tx,
                            Message::Fault(Fault {
                                code: FaultCode::LimitExceeded,
                                text: format!(
                                    "command {} has a non-finite component; ignored",
                                    cmd.seq
                                ),
                            }),
                        )
                        .await;
                    }
                }
                Err(why) => {
                    gate.ignored += 1;
                    if !gate.reported {
                        gate.reported = true;
                        warn!("ignoring {why} (reported once per connection)");
                        send(
                            tx,
                            Message::Fault(Fault {
                                code: FaultCode::StaleCommand,
                                text: why,
                            }),
                        )
                        .await;
                    }
                }
            }
        }
        // A stop is always safe: applied whatever its age, and it orders later commands.
        Message::Stop(s) => {
            gate.last_seq = gate.last_seq.max(s.seq);
            shared.robot().stop();
        }
        Message::Heartbeat(h) => {
            send(
                tx,
                Message::Heartbeat(Heartbeat {
                    seq: h.seq,
                    time_us: shared.cfg.robot_now_us(),
                }),
            )
            .await;
        }
        Message::Fault(f) => warn!("controller reports a fault: {:?} {}", f.code, f.text),
        other => warn!("ignoring unexpected {:?} from the controller", other.kind()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vservo_proto::Twist;

    fn cmd(seq: u64, send_time_us: u64, ttl_ms: u32) -> VelocityCommand {
        VelocityCommand {
            seq,
            send_time_us,
            twist: Twist::default(),
            ttl_ms,
        }
    }

    #[test]
    fn old_future_and_out_of_order_commands_are_not_admitted() {
        let gate = CommandGate {
            last_seq: 10,
            ..CommandGate::default()
        };
        let now = 10_000_000;
        assert!(
            admit(&cmd(10, now, 100), &gate, now, 250, 250).is_err(),
            "replayed seq"
        );
        assert!(
            admit(&cmd(9, now, 100), &gate, now, 250, 250).is_err(),
            "older seq"
        );
        assert!(
            admit(&cmd(11, now - 251_000, 100), &gate, now, 250, 250).is_err(),
            "too old"
        );
        assert!(
            admit(&cmd(11, now + 251_000, 100), &gate, now, 250, 250).is_err(),
            "future"
        );
        assert!(admit(&cmd(11, now - 200_000, 250), &gate, now, 250, 250).is_ok());
    }

    #[test]
    fn ttl_counts_from_the_send_time_and_is_capped_at_the_watchdog() {
        let gate = CommandGate::default();
        let now = 10_000_000;
        // 10 s TTL, sent now: capped at the 250 ms watchdog.
        assert_eq!(
            admit(&cmd(1, now, 10_000), &gate, now, 500, 250)
                .unwrap()
                .ttl_ms,
            250
        );
        // 100 ms TTL, sent 60 ms ago: 40 ms left.
        assert_eq!(
            admit(&cmd(1, now - 60_000, 100), &gate, now, 500, 250)
                .unwrap()
                .ttl_ms,
            40
        );
        // 100 ms TTL, sent 150 ms ago (inside the window): expired, not applied.
        assert!(admit(&cmd(1, now - 150_000, 100), &gate, now, 500, 250).is_err());
    }
}

//! The robot PC: a TCP server that accepts one controller at a time, integrates its commands,
//! reports state, and streams the virtual camera.

use std::future::Future;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tracing::{info, warn};
use vservo_proto::{
    CameraFrame, Decoder, Fault, FaultCode, Heartbeat, Hello, Message, PROTOCOL_VERSION, Pose,
    ProtoError, Reject, RejectCode, RobotState, Role, encode, now_us,
};

use crate::kinematics::{Robot, RobotParams};
use crate::render::{Camera, Renderer, Texture};

/// Faults the simulator can inject, for tests.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Fraction of state messages silently dropped (0..1). Default 0.
    pub drop_state_fraction: f64,
    /// Extra delay before each state message is sent, s. Default 0.
    pub delay_state_s: f64,
    /// The camera stops streaming this long after the controller connected, s. Default never.
    pub camera_stall_after_s: Option<f64>,
    /// The connection is closed this long after the handshake, s. Default never.
    pub close_after_s: Option<f64>,
    /// The lens is covered from this time after the handshake on, s. Default never.
    pub occlude_after_s: Option<f64>,
    /// For how long the lens stays covered, s. Default for ever.
    pub occlude_for_s: Option<f64>,
}

/// Everything the simulator is configured with.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Robot limits and actuator lag.
    pub robot: RobotParams,
    /// Pose at start, m and rad. Default (0, 0, 0.25, 0).
    pub initial_pose: Pose,
    /// Physics integration rate, Hz. Default 1000.
    pub physics_hz: f64,
    /// State report rate, Hz. Default 100.
    pub state_hz: f64,
    /// Camera model.
    pub camera: Camera,
    /// Camera frame period, s; 0 turns the camera off. Default 0.125.
    pub camera_period_s: f64,
    /// Delay between exposure and delivery of a frame, s. Default 0.030.
    pub capture_latency_s: f64,
    /// What the camera looks at.
    pub texture: Texture,
    /// Seed of the sensor noise and the fault dice. Default 1.
    pub seed: u64,
    /// Injected faults.
    pub faults: Faults,
    /// Largest payload accepted from the controller, bytes. Default 64 KiB.
    pub max_payload: u32,
    /// Where to log the true pose at the state rate (CSV), if anywhere.
    pub pose_log: Option<PathBuf>,
    /// Name announced in the handshake. Default "sim-robot".
    pub name: String,
}

impl SimConfig {
    /// The defaults with the given texture.
    pub fn with_texture(texture: Texture) -> Self {
        Self {
            robot: RobotParams::default(),
            initial_pose: Pose {
                x: 0.0,
                y: 0.0,
                z: 0.25,
                theta: 0.0,
            },
            physics_hz: 1000.0,
            state_hz: 100.0,
            camera: Camera::default(),
            camera_period_s: 0.125,
            capture_latency_s: 0.030,
            texture,
            seed: 1,
            faults: Faults::default(),
            max_payload: 64 << 10,
            pose_log: None,
            name: "sim-robot".into(),
        }
    }
}

/// State shared by the physics thread and the sessions.
struct Shared {
    robot: Mutex<Robot>,
    start: Instant,
    busy: AtomicBool,
    stop: AtomicBool,
    renderer: Mutex<Renderer>,
    cfg: SimConfig,
}

impl Shared {
    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn robot(&self) -> std::sync::MutexGuard<'_, Robot> {
        // A panic elsewhere aborts the process (release profile), so poisoning is only possible
        // in tests; the robot state is still consistent (each update is a plain assignment).
        self.robot.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// Runs the simulator on `listener` until `shutdown` completes.
pub async fn run(
    listener: TcpListener,
    cfg: SimConfig,
    shutdown: impl Future<Output = ()>,
) -> std::io::Result<()> {
    let renderer = Renderer::new(cfg.camera.clone(), cfg.texture.clone(), cfg.seed);
    let shared = Arc::new(Shared {
        robot: Mutex::new(Robot::new(cfg.robot.clone(), cfg.initial_pose)),
        start: Instant::now(),
        busy: AtomicBool::new(false),
        stop: AtomicBool::new(false),
        renderer: Mutex::new(renderer),
        cfg,
    });
    let physics = {
        let shared = shared.clone();
        std::thread::Builder::new()
            .name("physics".into())
            .spawn(move || physics(&shared))?
    };
    tokio::pin!(shutdown);
    let result = loop {
        tokio::select! {
            () = &mut shutdown => break Ok(()),
            accepted = listener.accept() => {
                let (stream, peer) = match accepted {
                    Ok(a) => a,
                    Err(e) => { warn!("accept failed: {e}"); continue; }
                };
                stream.set_nodelay(true).ok();
                if shared.busy.swap(true, Ordering::AcqRel) {
                    info!(%peer, "refusing a second controller");
                    tokio::spawn(refuse(stream));
                    continue;
                }
                info!(%peer, "controller connected");
                let shared = shared.clone();
                tokio::spawn(async move {
                    match session(stream, Slot(shared)).await {
                        Ok(()) => info!(%peer, "controller disconnected"),
                        Err(e) => warn!(%peer, "session ended: {e}"),
                    }
                });
            }
        }
    };
    shared.stop.store(true, Ordering::Release);
    physics.join().ok();
    result
}

/// The one controller slot, held by a session. Dropping it stops the robot (as on a lost
/// connection) and frees the slot; sessions drop it *before* closing their socket, so a
/// controller that sees the close can reconnect at once.
struct Slot(Arc<Shared>);

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.robot().connection_lost();
        self.0.busy.store(false, Ordering::Release);
    }
}

async fn refuse(mut stream: TcpStream) {
    let mut out = Vec::new();
    let msg = Message::Reject(Reject {
        code: RejectCode::Busy,
        reason: "another controller is connected".into(),
    });
    if encode(&msg, &mut out).is_ok() {
        stream.write_all(&out).await.ok();
    }
    stream.shutdown().await.ok();
}

/// Integrates the robot at the physics rate until told to stop; logs the true pose.
fn physics(shared: &Shared) {
    let dt = 1.0 / shared.cfg.physics_hz.max(1.0);
    let log_every = (shared.cfg.physics_hz / shared.cfg.state_hz.max(1.0))
        .round()
        .max(1.0) as u64;
    let mut log = shared
        .cfg
        .pose_log
        .as_ref()
        .and_then(|p| match std::fs::File::create(p) {
            Ok(f) => {
                let mut w = std::io::BufWriter::new(f);
                writeln!(w, "t_us,x,y,z,theta,vx,vy,vz,wz,mode").ok();
                Some(w)
            }
            Err(e) => {
                warn!("cannot write pose log {}: {e}", p.display());
                None
            }
        });
    let mut steps: u64 = 0;
    while !shared.stop.load(Ordering::Acquire) {
        // Catch up with wall time in fixed steps, then sleep to the next step.
        let target = (shared.now() / dt) as u64;
        while steps < target {
            steps += 1;
            let mut robot = shared.robot();
            robot.step(steps as f64 * dt, dt);
            if steps.is_multiple_of(log_every)
                && let Some(w) = log.as_mut()
            {
                let (p, v) = (robot.pose(), robot.velocity());
                let mode = robot.mode();
                drop(robot);
                let t_us = now_us();
                writeln!(
                    w,
                    "{t_us},{},{},{},{},{},{},{},{},{mode:?}",
                    p.x, p.y, p.z, p.theta, v.vx, v.vy, v.vz, v.wz
                )
                .ok();
            }
        }
        let next = (steps + 1) as f64 * dt;
        let wait = (next - shared.now()).max(0.0);
        std::thread::sleep(Duration::from_secs_f64(wait));
    }
    if let Some(mut w) = log {
        w.flush().ok();
    }
}

/// Why a session ended.
#[derive(Debug, thiserror::Error)]
enum SessionError {
    #[error("socket: {0}")]
    Io(#[from] std::io::Error),
    #[error("protocol: {0}")]
    Proto(#[from] ProtoError),
    #[error("handshake: {0}")]
    Handshake(String),
    #[error("closed by fault injection")]
    Injected,
    #[error("connection closed inside a frame ({0} bytes buffered)")]
    Truncated(usize),
}

/// Reads bytes until one complete message, an error, or EOF.
async fn read_message(
    stream: &mut (impl AsyncReadExt + Unpin),
    buf: &mut Vec<u8>,
    decoder: &Decoder,
) -> Result<Option<Message>, SessionError> {
    loop {
        if let Some((msg, used)) = decoder.decode(buf)? {
            buf.drain(..used);
            return Ok(Some(msg));
        }
        if stream.read_buf(buf).await? == 0 {
            return if buf.is_empty() {
                Ok(None)
            } else {
                Err(SessionError::Handshake(format!(
                    "connection closed inside a frame ({} bytes)",
                    buf.len()
                )))
            };
        }
    }
}

async fn send(tx: &mpsc::Sender<Message>, msg: Message) {
    // A full or closed channel means the session is ending; nothing to do.
    tx.send(msg).await.ok();
}

async fn session(stream: TcpStream, slot: Slot) -> Result<(), SessionError> {
    let shared = &slot.0.clone();
    let (mut rd, mut wr) = stream.into_split();
    let decoder = Decoder::new(shared.cfg.max_payload);
    let mut buf = Vec::with_capacity(4096);
    let mut out = Vec::with_capacity(4096);

    // Handshake: the first frame must be a Hello of our version.
    let first = tokio::time::timeout(
        Duration::from_secs(5),
        read_message(&mut rd, &mut buf, &decoder),
    )
    .await
    .map_err(|_| SessionError::Handshake("no Hello within 5 s".into()))?;
    let reject = |code, reason: String| Message::Reject(Reject { code, reason });
    let refusal = match first {
        Ok(Some(Message::Hello(h))) if h.protocol_version == PROTOCOL_VERSION => None,
        Ok(Some(Message::Hello(h))) => Some(reject(
            RejectCode::VersionMismatch,
            format!(
                "robot speaks version {PROTOCOL_VERSION}, controller {}",
                h.protocol_version
            ),
        )),
        Err(SessionError::Proto(ProtoError::UnsupportedVersion { found })) => Some(reject(
            RejectCode::VersionMismatch,
            format!("robot speaks version {PROTOCOL_VERSION}, controller {found}"),
        )),
        Ok(Some(other)) => Some(reject(
            RejectCode::BadHandshake,
            format!("expected Hello, got {:?}", other.kind()),
        )),
        Ok(None) => return Ok(()),
        Err(e) => Some(reject(RejectCode::BadHandshake, e.to_string())),
    };
    if let Some(msg) = refusal {
        drop(slot);
        let reason = format!("{msg:?}");
        encode(&msg, &mut out)?;
        wr.write_all(&out).await?;
        wr.shutdown().await.ok();
        return Err(SessionError::Handshake(reason));
    }
    let hello = Message::Hello(Hello {
        protocol_version: PROTOCOL_VERSION,
        role: Role::Robot,
        peer_name: shared.cfg.name.clone(),
        limits: shared.cfg.robot.limits,
    });
    encode(&hello, &mut out)?;
    wr.write_all(&out).await?;

    // One writer task serialises everything we send.
    let (tx, mut rx) = mpsc::channel::<Message>(64);
    let writer = tokio::spawn(async move {
        let mut out = Vec::with_capacity(128 << 10);
        while let Some(msg) = rx.recv().await {
            out.clear();
            if encode(&msg, &mut out).is_err() || wr.write_all(&out).await.is_err() {
                break;
            }
        }
        wr.shutdown().await.ok();
    });

    let result = serve(&mut rd, &mut buf, &decoder, &tx, shared).await;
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

async fn serve(
    rd: &mut (impl AsyncReadExt + Unpin),
    buf: &mut Vec<u8>,
    decoder: &Decoder,
    tx: &mpsc::Sender<Message>,
    shared: &Arc<Shared>,
) -> Result<(), SessionError> {
    let cfg = &shared.cfg;
    let connected = shared.now();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed);
    let mut state_tick =
        tokio::time::interval(Duration::from_secs_f64(1.0 / cfg.state_hz.max(0.1)));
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
                while let Some((msg, used)) = decoder.decode(buf)? {
                    buf.drain(..used);
                    handle(msg, shared, tx).await;
                }
            }
            _ = state_tick.tick() => {
                state_seq += 1;
                if cfg.faults.drop_state_fraction > 0.0 && rng.r#gen::<f64>() < cfg.faults.drop_state_fraction {
                    continue;
                }
                let state = {
                    let robot = shared.robot();
                    RobotState {
                        seq: state_seq,
                        time_us: now_us(),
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
                let capture_time_us = now_us();
                let pose = shared.robot().pose();
                let (tx, shared, seq) = (tx.clone(), shared.clone(), frame_seq);
                let deliver_at = tokio::time::Instant::now() + Duration::from_secs_f64(cfg.capture_latency_s);
                tokio::spawn(async move {
                    let frame = tokio::task::spawn_blocking(move || {
                        let cam = shared.cfg.camera.clone();
                        let mut pixels = vec![0u8; cam.width * cam.height];
                        let mut r = shared.renderer.lock().unwrap_or_else(PoisonError::into_inner);
                        if occluded { r.render_occluded(&mut pixels) } else { r.render(&pose, &mut pixels) }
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

async fn handle(msg: Message, shared: &Arc<Shared>, tx: &mpsc::Sender<Message>) {
    match msg {
        Message::Command(cmd) => {
            let ok = shared.robot().command(&cmd, shared.now());
            if !ok {
                send(
                    tx,
                    Message::Fault(Fault {
                        code: FaultCode::LimitExceeded,
                        text: format!("command {} has a non-finite component; ignored", cmd.seq),
                    }),
                )
                .await;
            }
        }
        Message::Stop(_) => shared.robot().stop(),
        Message::Heartbeat(h) => {
            send(
                tx,
                Message::Heartbeat(Heartbeat {
                    seq: h.seq,
                    time_us: now_us(),
                }),
            )
            .await;
        }
        Message::Fault(f) => warn!("controller reports a fault: {:?} {}", f.code, f.text),
        other => warn!("ignoring unexpected {:?} from the controller", other.kind()),
    }
}

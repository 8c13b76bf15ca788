//! The robot PC: a TCP server that accepts one authenticated controller at a time (protocol
//! version 2, PROTOCOL.md's handshake), integrates its commands, reports state, and streams the
//! virtual camera.
//!
//! Every connection does the handshake on its own task; only one whose Auth verified under the
//! pre-shared key may take the controller slot, so a connection without the key (or with a
//! wrong one) is refused without disturbing the current controller. A controller silent for
//! the silence timeout is dropped, freeing the slot for a restarted daemon.
//!
//! [`run_camera`] is the same server as a camera only, for an arm simulated elsewhere (the UR
//! personality's, [`crate::ur`], whose camera is not part of RTDE): the same handshake and
//! frames, of the pose a [`PoseSource`] gives; no states, and commands are ignored.

use std::future::Future;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use tokio::net::TcpListener;
use tracing::{info, warn};
use vservo_proto::{Pose, Psk, Twist, now_us};

use crate::kinematics::{Robot, RobotParams, START_POSE};
use crate::pose_log;
use crate::realism::Nuisances;
use crate::render::{Camera, Renderer, Texture};
use session::connection;

mod session;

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
    /// A real camera's nuisances on every frame (none by default; [`Nuisances::realism`]).
    pub nuisances: Nuisances,
    /// Largest payload accepted from the controller, bytes. Default 64 KiB.
    pub max_payload: u32,
    /// Where to log the true pose at the state rate (CSV), if anywhere.
    pub pose_log: Option<PathBuf>,
    /// Name announced in the handshake. Default "sim-robot".
    pub name: String,
    /// The pre-shared key a controller must prove.
    pub key: Psk,
    /// An authenticated controller that sends nothing for this long is dropped, ms. Default
    /// 1000.
    pub silence_timeout_ms: u64,
    /// A command whose send time is further than this from the robot's clock is ignored, ms.
    /// Default 250.
    pub accept_window_ms: u64,
    /// The whole handshake must complete within this time, ms. Default 2000.
    pub handshake_timeout_ms: u64,
    /// How far the robot PC's clock is from the host's, µs (a robot PC that is not
    /// synchronised): every timestamp it sends and its acceptance window read
    /// [`SimConfig::robot_now_us`]. The pose log stays on the host's clock. Default 0.
    pub clock_offset_us: i64,
}

impl SimConfig {
    /// The robot PC's clock, µs since the UNIX epoch: the host's plus
    /// [`SimConfig::clock_offset_us`].
    #[must_use]
    pub fn robot_now_us(&self) -> u64 {
        now_us().saturating_add_signed(self.clock_offset_us)
    }

    /// The defaults with the given texture and pre-shared key.
    pub fn with_texture(texture: Texture, key: Psk) -> Self {
        Self {
            robot: RobotParams::default(),
            initial_pose: START_POSE,
            physics_hz: 1000.0,
            state_hz: 100.0,
            camera: Camera::default(),
            camera_period_s: 0.125,
            capture_latency_s: 0.030,
            texture,
            seed: 1,
            faults: Faults::default(),
            nuisances: Nuisances::default(),
            max_payload: 64 << 10,
            pose_log: None,
            name: "sim-robot".into(),
            key,
            silence_timeout_ms: 1000,
            accept_window_ms: 250,
            clock_offset_us: 0,
            handshake_timeout_ms: 2000,
        }
    }
}

/// Where a camera-only server ([`run_camera`]) takes the arm's true pose from, at each frame's
/// exposure.
pub type PoseSource = Arc<dyn Fn() -> Pose + Send + Sync>;

/// Most connections in the handshake at once; more are closed at once.
const MAX_HANDSHAKES: usize = 8;

/// State shared by the physics thread and the sessions.
struct Shared {
    robot: Mutex<Robot>,
    /// A camera-only server's pose; `None` for the robot PC with its own arm (`robot`).
    camera_of: Option<PoseSource>,
    start: Instant,
    busy: AtomicBool,
    /// Connections in the handshake, bounded so that a flood cannot exhaust the robot PC.
    handshaking: AtomicUsize,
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

    /// The pose the camera sees from now.
    fn camera_pose(&self) -> Pose {
        match &self.camera_of {
            Some(pose) => pose(),
            None => self.robot().pose(),
        }
    }

    /// The camera's velocity now (for the exposure's motion blur; none for a camera-only
    /// server, which knows only the pose).
    fn camera_velocity(&self) -> Twist {
        match &self.camera_of {
            Some(_) => Twist::default(),
            None => self.robot().velocity(),
        }
    }
}

/// Runs the simulator on `listener` until `shutdown` completes.
pub async fn run(
    listener: TcpListener,
    cfg: SimConfig,
    shutdown: impl Future<Output = ()>,
) -> std::io::Result<()> {
    run_with(listener, cfg, None, shutdown).await
}

/// Runs a camera-only server on `listener` until `shutdown` completes: the authenticated
/// handshake of [`run`] (one controller at a time, `cfg.key`), and `cfg`'s virtual camera at
/// the pose `pose` gives, with its period, latency, noise and faults. It has no arm of its
/// own: no state messages are sent, and commands and stops are ignored (logged once per
/// connection). The UR personality serves its camera this way.
pub async fn run_camera(
    listener: TcpListener,
    cfg: SimConfig,
    pose: PoseSource,
    shutdown: impl Future<Output = ()>,
) -> std::io::Result<()> {
    run_with(listener, cfg, Some(pose), shutdown).await
}

async fn run_with(
    listener: TcpListener,
    cfg: SimConfig,
    camera_of: Option<PoseSource>,
    shutdown: impl Future<Output = ()>,
) -> std::io::Result<()> {
    let renderer = Renderer::new(cfg.camera.clone(), cfg.texture.clone(), cfg.seed);
    let own_arm = camera_of.is_none();
    let shared = Arc::new(Shared {
        robot: Mutex::new(Robot::new(cfg.robot.clone(), cfg.initial_pose)),
        camera_of,
        start: Instant::now(),
        busy: AtomicBool::new(false),
        handshaking: AtomicUsize::new(0),
        stop: AtomicBool::new(false),
        renderer: Mutex::new(renderer),
        cfg,
    });
    let physics = if own_arm {
        let shared = shared.clone();
        Some(
            std::thread::Builder::new()
                .name("physics".into())
                .spawn(move || physics(&shared))?,
        )
    } else {
        None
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
                if shared.handshaking.load(Ordering::Acquire) >= MAX_HANDSHAKES {
                    warn!(%peer, "{MAX_HANDSHAKES} handshakes under way; closing a new connection");
                    continue;
                }
                shared.handshaking.fetch_add(1, Ordering::AcqRel);
                info!(%peer, "connection; handshake");
                let shared = shared.clone();
                tokio::spawn(async move {
                    match connection(stream, shared).await {
                        Ok(()) => info!(%peer, "controller disconnected"),
                        Err(e) => warn!(%peer, "connection closed: {e}"),
                    }
                });
            }
        }
    };
    shared.stop.store(true, Ordering::Release);
    if let Some(p) = physics {
        p.join().ok();
    }
    result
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
        .and_then(|p| match pose_log::Writer::create(p) {
            Ok(w) => Some(w),
            Err(e) => {
                warn!("cannot write the pose log: {e}");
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
                w.row(now_us(), &p, &v, mode).ok();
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

//! `sim-robot`: the simulated robot PC (see the library docs).

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use sim_robot::render::{Camera, Texture};
use sim_robot::server::{self, Faults, SimConfig};
use sim_robot::ur;
use vservo_proto::Pose;

/// A simulated robot PC with a virtual camera, speaking vservo's wire format; with --ur, a
/// simulated Universal Robots controller (RTDE) that runs vservo's own URScript program only,
/// not arbitrary URScript.
#[derive(Debug, Parser)]
#[command(name = "sim-robot", version, about)]
struct Args {
    /// Address to listen on (with --ur: the camera's, with --key-file only; RTDE and programs
    /// listen on its host); port 0 picks a free port (printed on stdout).
    #[arg(long, default_value = "127.0.0.1:7700")]
    listen: SocketAddr,
    /// Texture image for the plane (default: a built-in procedural texture).
    #[arg(long)]
    texture: Option<PathBuf>,
    /// Texel pitch of --texture, m.
    #[arg(long, default_value_t = 0.0005)]
    texel_m: f64,
    /// Seed of the procedural texture.
    #[arg(long, default_value_t = 7)]
    texture_seed: u64,
    /// Start pose X,Y,Z,THETA (m, m, m, rad).
    #[arg(long, value_parser = parse_pose, default_value = "0,0,0.25,0")]
    pose: Pose,
    /// Camera focal length, px.
    #[arg(long, default_value_t = 300.0)]
    focal: f64,
    /// Camera image width and height, px.
    #[arg(long, default_value_t = 256)]
    size: usize,
    /// Sub-samples per pixel along each axis.
    #[arg(long, default_value_t = 4)]
    supersample: usize,
    /// Sensor noise, gray levels (standard deviation).
    #[arg(long, default_value_t = 1.5)]
    noise: f64,
    /// Camera frame period, s (0: camera off).
    #[arg(long, default_value_t = 0.125)]
    camera_period: f64,
    /// Delay from exposure to delivery of a frame, s.
    #[arg(long, default_value_t = 0.030)]
    capture_latency: f64,
    /// Actuator lag time constant, s.
    #[arg(long, default_value_t = 0.05)]
    lag: f64,
    /// Largest linear speed, m/s.
    #[arg(long, default_value_t = 0.5)]
    max_linear: f64,
    /// Largest angular speed, rad/s.
    #[arg(long, default_value_t = 2.0)]
    max_angular: f64,
    /// Largest linear acceleration, m/s².
    #[arg(long, default_value_t = 5.0)]
    max_linear_accel: f64,
    /// Largest angular acceleration, rad/s².
    #[arg(long, default_value_t = 20.0)]
    max_angular_accel: f64,
    /// Command watchdog timeout, ms.
    #[arg(long, default_value_t = 250)]
    watchdog_ms: u32,
    /// Physics rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    physics_hz: f64,
    /// State report rate, Hz.
    #[arg(long, default_value_t = 100.0)]
    state_hz: f64,
    /// Seed of the sensor noise and fault dice.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Largest payload accepted from the controller, bytes.
    #[arg(long, default_value_t = 65536)]
    max_payload: u32,
    /// Log the true pose at the state rate to this CSV file.
    #[arg(long)]
    pose_log: Option<PathBuf>,
    /// Fault: drop this fraction (0..1) of state messages.
    #[arg(long, default_value_t = 0.0)]
    drop_states: f64,
    /// Fault: delay every state message by this many seconds.
    #[arg(long, default_value_t = 0.0)]
    delay_states: f64,
    /// Fault: the camera stops streaming this many seconds after the handshake.
    #[arg(long)]
    camera_stall_after: Option<f64>,
    /// Fault: close the connection this many seconds after the handshake.
    #[arg(long)]
    close_after: Option<f64>,
    /// Fault: cover the lens this many seconds after the handshake.
    #[arg(long)]
    occlude_after: Option<f64>,
    /// Fault: keep the lens covered this long (default: for ever).
    #[arg(long)]
    occlude_for: Option<f64>,
    /// A real camera's nuisances on every frame (the realism bank's workshop video): the light
    /// dims to 65 % and back over 8 s with a turning ±20 % shading ramp, 20 ms exposure blur
    /// from the arm's velocity, a hand crossing the view for 2 s every 10 s, JPEG quality 60.
    /// The options below change one of them.
    #[arg(long)]
    realism: bool,
    /// Nuisance: how far the light dims, 0..1 (0 = steady).
    #[arg(long)]
    light_swing: Option<f64>,
    /// Nuisance: exposure in ms (motion blur from the arm's velocity; 0 = none).
    #[arg(long)]
    exposure_ms: Option<f64>,
    /// Nuisance: radius of the crossing occluder as a fraction of the view (0 = none).
    #[arg(long)]
    occluder_radius: Option<f64>,
    /// Nuisance: JPEG quality 1..=100 of every frame (0 = none).
    #[arg(long)]
    jpeg_quality: Option<u8>,
    #[command(flatten)]
    ur: ur::UrArgs,
    /// The pre-shared key (32 bytes, mode 0600; `vservo keygen FILE`) a controller must prove.
    /// Required, except with --ur (RTDE has no authentication), where it turns on the virtual
    /// camera on --listen (camera only, vservo's protocol; the camera is not part of RTDE).
    #[arg(long, required_unless_present = "ur")]
    key_file: Option<PathBuf>,
    /// Drop an authenticated controller that sent nothing for this long, ms.
    #[arg(long, default_value_t = 1000)]
    silence_timeout_ms: u64,
    /// Close a connection that has not completed its handshake (Hello, then Auth) within this
    /// long, ms; other connections are served meanwhile.
    #[arg(long, default_value_t = 2000)]
    handshake_timeout_ms: u64,
    /// Ignore a command whose send time is further than this from the robot's clock, ms.
    #[arg(long, default_value_t = 250)]
    accept_window_ms: u64,
    /// Simulate a robot PC whose clock is this far from the host's, s (negative: behind):
    /// every timestamp it sends and its acceptance window use that clock. The pose log stays
    /// on the host's clock.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    clock_offset_s: f64,
}

fn parse_pose(s: &str) -> Result<Pose, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| format!("{x:?}: {e}")))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x, y, z, theta] if v.iter().all(|c| c.is_finite()) && z > 0.0 => {
            Ok(Pose { x, y, z, theta })
        }
        _ => Err(format!("expected X,Y,Z,THETA with Z > 0, got {s:?}")),
    }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let texture = match &args.texture {
        Some(p) => Texture::from_file(p, args.texel_m)?,
        None => Texture::procedural(args.texture_seed),
    };
    // Without a key file (only with --ur) nobody can authenticate on the vservo port: a fresh
    // random key that no controller knows.
    let key = match &args.key_file {
        Some(path) => vservo_proto::read_key_file(path)?,
        None => vservo_proto::Psk::generate()?,
    };
    let mut cfg = SimConfig::with_texture(texture, key);
    cfg.silence_timeout_ms = args.silence_timeout_ms.max(1);
    cfg.handshake_timeout_ms = args.handshake_timeout_ms.max(1);
    cfg.accept_window_ms = args.accept_window_ms;
    anyhow::ensure!(
        args.clock_offset_s.is_finite() && args.clock_offset_s.abs() <= 86_400.0,
        "--clock-offset-s {}: expected a number of seconds within ±86400",
        args.clock_offset_s
    );
    cfg.clock_offset_us = (args.clock_offset_s * 1e6).round() as i64;
    cfg.initial_pose = args.pose;
    cfg.camera = Camera {
        width: args.size,
        height: args.size,
        focal_px: args.focal,
        supersample: args.supersample,
        noise_sigma: args.noise,
    };
    cfg.nuisances = nuisances(&args)?;
    if cfg.nuisances.any() {
        tracing::info!("camera nuisances: {:?}", cfg.nuisances);
    }
    cfg.camera_period_s = args.camera_period;
    cfg.capture_latency_s = args.capture_latency;
    cfg.robot.lag_s = args.lag;
    cfg.robot.limits.max_linear_mps = args.max_linear;
    cfg.robot.limits.max_angular_rps = args.max_angular;
    cfg.robot.limits.max_linear_accel = args.max_linear_accel;
    cfg.robot.limits.max_angular_accel = args.max_angular_accel;
    cfg.robot.limits.watchdog_ms = args.watchdog_ms;
    cfg.physics_hz = args.physics_hz;
    cfg.state_hz = args.state_hz;
    cfg.seed = args.seed;
    cfg.max_payload = args.max_payload;
    cfg.pose_log = args.pose_log;
    cfg.faults = Faults {
        drop_state_fraction: args.drop_states,
        delay_state_s: args.delay_states,
        camera_stall_after_s: args.camera_stall_after,
        close_after_s: args.close_after,
        occlude_after_s: args.occlude_after,
        occlude_for_s: args.occlude_for,
    };

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    if args.ur.ur {
        let with_camera = args.key_file.is_some();
        let ur_cfg = ur::UrSimConfig {
            robot: cfg.robot.clone(),
            initial_pose: cfg.initial_pose,
            physics_hz: cfg.physics_hz,
            pose_log: cfg.pose_log.take(),
            // The camera is not part of RTDE: its frames go over vservo's authenticated
            // protocol on --listen, for a controller that holds --key-file.
            camera: with_camera.then_some(cfg),
            ..ur::UrSimConfig::default()
        };
        return Ok(rt.block_on(ur::serve(args.listen, &args.ur, ur_cfg, shutdown_signal()))?);
    }
    rt.block_on(async {
        let listener = tokio::net::TcpListener::bind(args.listen)
            .await
            .with_context(|| format!("cannot listen on {}", args.listen))?;
        let addr = listener.local_addr()?;
        let mut out = std::io::stdout();
        writeln!(out, "sim-robot listening on {addr}")?;
        out.flush()?;
        server::run(listener, cfg, shutdown_signal()).await?;
        Ok(())
    })
}

/// Completes on SIGINT or SIGTERM.
async fn shutdown_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    match signal(SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        }
        Err(_) => {
            tokio::signal::ctrl_c().await.ok();
        }
    }
}

/// The camera's nuisances of `--realism` and the options that change one of them.
fn nuisances(args: &Args) -> anyhow::Result<sim_robot::realism::Nuisances> {
    let mut n = if args.realism {
        sim_robot::realism::Nuisances::realism()
    } else {
        sim_robot::realism::Nuisances::default()
    };
    if let Some(v) = args.light_swing {
        anyhow::ensure!((0.0..=1.0).contains(&v), "--light-swing {v}: expected 0..1");
        n.light_swing = v;
    }
    if let Some(v) = args.exposure_ms {
        anyhow::ensure!(
            (0.0..=1000.0).contains(&v),
            "--exposure-ms {v}: expected 0..1000"
        );
        n.exposure_s = v * 1e-3;
    }
    if let Some(v) = args.occluder_radius {
        anyhow::ensure!(
            (0.0..=0.5).contains(&v),
            "--occluder-radius {v}: expected 0..0.5"
        );
        n.occluder_radius = v;
    }
    if let Some(v) = args.jpeg_quality {
        anyhow::ensure!(v <= 100, "--jpeg-quality {v}: expected 0..100");
        n.jpeg_quality = v;
    }
    Ok(n)
}

//! `vservo run [--config FILE] [--check] [--ctl-socket PATH]`: the daemon (vision, control, link and telemetry
//! threads; see `vservo-daemon`) as a service.
//!
//! The service layer: the `vservo ctl` socket (`service.ctl-socket`, see
//! `vservo_daemon::ctl`), systemd's notify protocol (`READY=1` once every thread is up and the
//! link is connected or retrying; `WATCHDOG=1` from the control thread every
//! `WATCHDOG_USEC / 2`; `STOPPING=1` on shutdown), and SIGTERM/SIGINT: a Stop to the robot,
//! telemetry flushed, exit 0.
//!
//! Logs: see [`super::log`] (`--log-level`, `RUST_LOG`, sd-daemon priorities under systemd).
//!
//! Exit codes: 0 after a clean run, a signal, or a valid `--check`; 78 (`EX_CONFIG`,
//! sysexits.h) for a bad configuration; 77 (`EX_NOPERM`) for a `link.key-file` that group or
//! others can read (as ssh refuses such a key); 64 (`EX_USAGE`) for a bad command line; 1 for
//! anything else. A panic aborts the process
//! ([`abort_on_panic`]).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use tokio::signal::unix::{SignalKind, signal};
use tracing::{info, warn};
use vservo_daemon::config::{DEFAULT_CTL_SOCKET, Start};
use vservo_daemon::ctl::CtlSocket;
use vservo_daemon::http::HttpListeners;
use vservo_daemon::notify::Notifier;
use vservo_daemon::restart::RunMarker;
use vservo_daemon::{ConfigError, Daemon, DaemonError, Options, TickHook};

/// `EX_CONFIG` of sysexits.h: the configuration is invalid.
pub const EX_CONFIG: u8 = 78;
/// `EX_NOPERM` of sysexits.h: the key file's permissions are too open.
pub const EX_NOPERM: u8 = 77;

/// Command-line arguments of `vservo run`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The configuration file (TOML; config/vservo.toml documents every key).
    #[arg(long, default_value = DEFAULT_CONFIG)]
    pub config: PathBuf,
    /// Only validate the configuration and that the files it names exist, then exit 0 or 78.
    #[arg(long)]
    pub check: bool,
    /// The control socket for `vservo ctl`, instead of the config's `service.ctl-socket` (e.g.
    /// a path under /tmp for a run by hand, outside systemd's /run/vservo).
    #[arg(long, value_name = "PATH")]
    pub ctl_socket: Option<PathBuf>,
    /// The robot link's key file, instead of the config's `link.key-file` (e.g. one made with
    /// `vservo keygen` for a run by hand).
    #[arg(long, value_name = "FILE")]
    pub key_file: Option<PathBuf>,
    /// Which log events to print, a `tracing` filter (error, warn, info, debug, trace, or per
    /// module: `info,vservo_daemon::link=debug`); wins over `RUST_LOG`. Default info.
    #[arg(long, value_name = "FILTER")]
    pub log_level: Option<String>,
}

/// Where `vservo run` looks for its configuration without `--config` (the packaged conffile).
pub const DEFAULT_CONFIG: &str = "/etc/vservo/vservo.toml";

/// A configuration error, carried through `anyhow` so `main` can map it to [`EX_CONFIG`].
#[derive(Debug)]
pub struct BadConfig(pub ConfigError);

impl std::fmt::Display for BadConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "bad configuration: {}", self.0)
    }
}

impl std::error::Error for BadConfig {}

/// The process exit code for an error of this subcommand: [`EX_NOPERM`] for a key file others
/// can read, [`EX_CONFIG`] for another bad configuration, 1 otherwise.
pub fn exit_code(err: &anyhow::Error) -> ExitCode {
    match err.downcast_ref::<BadConfig>() {
        Some(BadConfig(ConfigError::KeyFileMode { .. } | ConfigError::SecretFileMode { .. })) => {
            ExitCode::from(EX_NOPERM)
        }
        Some(_) => ExitCode::from(EX_CONFIG),
        None => super::exit_code(err),
    }
}

/// Installs a panic hook that logs the panic and aborts the process, whatever the build
/// profile's `panic` setting: a daemon thread that died must take the process down (systemd
/// restarts it), never leave a half-alive daemon.
pub fn abort_on_panic() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if tracing::dispatcher::has_been_set() {
            let thread = std::thread::current();
            tracing::error!(
                thread = thread.name().unwrap_or("<unnamed>"),
                "panic: {info}; aborting"
            );
        } else {
            default(info);
            eprintln!("vservo: aborting after a panic");
        }
        std::process::abort();
    }));
}

/// The control-thread hook that sends `WATCHDOG=1` every `interval`: one clock read per tick,
/// one `sendto` per interval, no allocation. Only a loop that keeps its period pings: a late
/// tick ([`vservo_daemon::control::TickOutput::late_ticks`] > 0) sends nothing, so a loop
/// that keeps overrunning is killed by systemd (and is `Lost` after `safety.max-late-ticks`).
fn watchdog_hook(notifier: Arc<Notifier>, interval: Duration) -> TickHook {
    let mut last = Instant::now();
    Box::new(move |out| {
        let now = Instant::now();
        if out.late_ticks == 0 && now.duration_since(last) >= interval {
            last = now;
            // A lost datagram only means systemd may restart us; nothing to do about it here.
            notifier.watchdog().ok();
        }
    })
}

/// Binds the control socket. A failure is an error, except for the default path (not
/// configured) with `control.start = "immediate"`, e.g. a developer run outside systemd
/// without `/run/vservo`: then a warning, and no socket.
fn bind_ctl(cfg: &vservo_daemon::Config) -> anyhow::Result<Option<CtlSocket>> {
    let path = &cfg.service.ctl_socket;
    match CtlSocket::bind(path) {
        Ok(s) => Ok(Some(s)),
        Err(e)
            if path.as_os_str() == DEFAULT_CTL_SOCKET
                && cfg.control.start == Start::Immediate
                && !matches!(e, DaemonError::SocketInUse(_)) =>
        {
            warn!("no control socket ({e}); `vservo ctl` is unavailable (set service.ctl-socket)");
            Ok(None)
        }
        Err(e) => Err(e).context("cannot create the control socket (service.ctl-socket)"),
    }
}

/// Writes the run marker and decides the start gate: `control.start = "immediate"` is for
/// simulation (a warning) and never applies after a restart (a marker left by a run that
/// died, see [`RunMarker`]): then the daemon waits for `vservo ctl start`.
fn start_gate(cfg: &mut vservo_daemon::Config) -> anyhow::Result<Option<RunMarker>> {
    let Some(dir) = RunMarker::state_dir(cfg.service.state_dir.as_deref()) else {
        if cfg.control.start == Start::Immediate {
            warn!(
                "control.start = \"immediate\" (simulation only): motion starts without an \
                 operator, and without a state directory (service.state-dir, \
                 $STATE_DIRECTORY) a restart after a crash cannot be detected"
            );
        }
        return Ok(None);
    };
    let acquired = RunMarker::acquire(&dir).context("cannot write the run marker")?;
    match (&acquired.restarted, cfg.control.start) {
        (Some(prev), Start::Immediate) => {
            warn!(
                previous = %prev,
                "restart detected ({} was left by a run that did not exit cleanly): \
                 control.start = \"immediate\" does not apply; waiting for `vservo ctl start`",
                acquired.marker.path().display()
            );
            cfg.control.start = Start::Command;
        }
        (Some(prev), Start::Command) => {
            warn!(previous = %prev, "restart detected; waiting for `vservo ctl start`");
        }
        (None, Start::Immediate) => warn!(
            "control.start = \"immediate\" (simulation only): motion starts without an operator"
        ),
        (None, Start::Command) => {}
    }
    Ok(Some(acquired.marker))
}

/// Runs `vservo run`.
///
/// # Errors
/// [`BadConfig`] for an invalid configuration or a missing file it names; other errors when
/// the daemon cannot start or fails.
pub fn run(args: Args) -> anyhow::Result<()> {
    super::log::init(args.log_level.as_deref(), "info").map_err(super::UsageError)?;
    let mut cfg = vservo_daemon::Config::load(&args.config).map_err(BadConfig)?;
    if let Some(path) = args.ctl_socket {
        cfg.service.ctl_socket = path;
    }
    if let Some(path) = args.key_file {
        cfg.link.key_file = Some(path);
    }
    cfg.check_files().map_err(BadConfig)?;
    // The calibration and the mask are read here too, so that `--check` finds a bad one.
    vservo_daemon::vision::VisionInputs::load(&cfg).map_err(BadConfig)?;
    let notifier = match Notifier::from_env() {
        Ok(n) => n.map(Arc::new),
        Err(e) => {
            warn!("NOTIFY_SOCKET is set but unusable: {e}; not notifying systemd");
            None
        }
    };
    if let Some(w) = notifier.as_ref().and_then(|n| n.watchdog_interval()) {
        // `watchdog_interval` is half of WatchdogSec.
        cfg.check_watchdog(w * 2).map_err(BadConfig)?;
    }
    if args.check {
        // The key is provisioned on the machine, not shipped with the configuration: a key
        // file that is not there yet is a warning here (`vservo run` refuses to start without
        // it); one that is there must be a key only its owner can read.
        match cfg.check_key_file() {
            Err(e @ vservo_daemon::ConfigError::NoSuchFile { .. }) => warn!(
                "{e}; `vservo run` refuses to start until it is in place (`vservo keygen FILE`)"
            ),
            other => other.map_err(BadConfig)?,
        }
        if cfg.service.web_listen.is_some() {
            cfg.web_token().map_err(BadConfig)?;
        }
        println!("{}: configuration OK", args.config.display());
        return Ok(());
    }
    cfg.check_key_file().map_err(BadConfig)?;
    let web_token = match cfg.service.web_listen {
        Some(_) => Some(cfg.web_token().map_err(BadConfig)?),
        None => None,
    };
    let marker = start_gate(&mut cfg)?;
    let on_tick = notifier.as_ref().and_then(|n| {
        let interval = n.watchdog_interval()?;
        info!("systemd watchdog: WATCHDOG=1 every {interval:?} from the control thread");
        Some(watchdog_hook(n.clone(), interval))
    });
    // Signals are caught from here on (before READY=1).
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the signal runtime")?;
    let (mut term, mut int) = {
        let _guard = rt.enter();
        (
            signal(SignalKind::terminate()).context("cannot catch SIGTERM")?,
            signal(SignalKind::interrupt()).context("cannot catch SIGINT")?,
        )
    };
    // The socket first: no thread starts (and nothing moves) if it cannot be created.
    let ctl_socket = bind_ctl(&cfg)?;
    let http = HttpListeners::bind(&cfg.service)?;
    let ready_timeout = Duration::from_millis(cfg.link.connect_timeout_ms) + Duration::from_secs(5);
    let handle = match Daemon::start(
        cfg,
        Options {
            on_tick,
            ..Options::default()
        },
    ) {
        Ok(h) => h,
        Err(DaemonError::Config(e)) => return Err(BadConfig(e).into()),
        Err(e) => return Err(e.into()),
    };
    let ctl_server = match ctl_socket {
        Some(s) => {
            let path = s.path().display().to_string();
            let server = s.serve(handle.controller().clone())?;
            info!("control socket {path} (vservo ctl --socket {path})");
            Some(server)
        }
        None => None,
    };
    let http_servers = http.serve(handle.controller(), handle.vision(), web_token)?;
    if handle.wait_ready(ready_timeout) {
        if let Some(n) = &notifier {
            n.ready().context("cannot send READY=1")?;
        }
        info!(
            state = handle.controller().snapshot().state.as_str(),
            "ready"
        );
    } else if !handle.is_finished() {
        warn!("threads not up after {ready_timeout:?}; not telling systemd READY=1");
    }
    let signalled = rt.block_on(async {
        let mut poll = tokio::time::interval(Duration::from_millis(20));
        loop {
            tokio::select! {
                _ = term.recv() => return Some("SIGTERM"),
                _ = int.recv() => return Some("SIGINT"),
                _ = poll.tick() => if handle.is_finished() { return None },
            }
        }
    });
    if let Some(n) = &notifier {
        n.stopping().ok();
    }
    let s = match signalled {
        Some(sig) => {
            warn!("{sig}: stopping the robot, flushing telemetry");
            handle.shutdown()?
        }
        None => handle.wait()?,
    };
    drop(ctl_server);
    drop(http_servers);
    if let Some(m) = marker {
        m.clean_exit();
    }
    let pct = |p: &vservo_daemon::stats::Percentiles| serde_json::json!({"count": p.count, "p50_us": p.p50_us, "p99_us": p.p99_us, "max_us": p.max_us});
    // One JSON line on stdout for scripts and tests; the logs go to stderr.
    let summary = serde_json::json!({
        "ticks": s.ticks,
        "telemetry_rows": s.telemetry_rows,
        "telemetry_dropped": s.telemetry_dropped,
        "frames_received": s.frames_received,
        "frames_processed": s.frames_processed,
        "frames_skipped": s.frames_skipped,
        "vision_errors": s.vision_errors,
        "late_key_sets": s.late_key_sets,
        "warm_starts": s.warm_starts,
        "commands": s.commands,
        "connects": s.connects,
        "tick_lateness": pct(&s.tick_lateness),
        "handoff": pct(&s.handoff),
        "capture_to_command": pct(&s.capture_to_command),
        "arrival_to_command": pct(&s.arrival_to_command),
        "final_state": s.final_state.as_str(),
        "z0_m": s.z0_m,
        "theta0_rad": s.theta0_rad,
    });
    println!("{summary}");
    Ok(())
}

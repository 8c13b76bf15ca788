//! `vservo run --config FILE [--check]`: the daemon (vision, control, link and telemetry
//! threads; see `vservo-daemon`) as a service.
//!
//! The service layer: the `vservo ctl` socket (`service.ctl-socket`, see
//! `vservo_daemon::ctl`), systemd's notify protocol (`READY=1` once every thread is up and the
//! link is connected or retrying; `WATCHDOG=1` from the control thread every
//! `WATCHDOG_USEC / 2`; `STOPPING=1` on shutdown), and SIGTERM/SIGINT: a Stop to the robot,
//! telemetry flushed, exit 0.
//!
//! Exit codes: 0 after a clean run, a signal, or a valid `--check`; 78 (`EX_CONFIG`,
//! sysexits.h) for a bad configuration; 1 for anything else. A panic aborts the process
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
use vservo_daemon::notify::Notifier;
use vservo_daemon::{ConfigError, Daemon, DaemonError, Options, TickHook};

/// `EX_CONFIG` of sysexits.h: the configuration is invalid.
pub const EX_CONFIG: u8 = 78;

/// Command-line arguments of `vservo run`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The configuration file (TOML; config/vservo.toml documents every key).
    #[arg(long)]
    pub config: PathBuf,
    /// Only validate the configuration and that the files it names exist, then exit 0 or 78.
    #[arg(long)]
    pub check: bool,
}

/// A configuration error, carried through `anyhow` so `main` can map it to [`EX_CONFIG`].
#[derive(Debug)]
pub struct BadConfig(pub ConfigError);

impl std::fmt::Display for BadConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "bad configuration: {}", self.0)
    }
}

impl std::error::Error for BadConfig {}

/// The process exit code for an error of this subcommand: [`EX_CONFIG`] for a bad
/// configuration, 1 otherwise.
pub fn exit_code(err: &anyhow::Error) -> ExitCode {
    if err.downcast_ref::<BadConfig>().is_some() {
        ExitCode::from(EX_CONFIG)
    } else {
        ExitCode::FAILURE
    }
}

/// Logs to stderr; under systemd (`JOURNAL_STREAM` set) without colours and timestamps, which
/// the journal adds itself.
fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let result = if std::env::var_os("JOURNAL_STREAM").is_some() {
        builder.with_ansi(false).without_time().try_init()
    } else {
        builder
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .try_init()
    };
    // Already initialised (e.g. by an embedding program): keep that subscriber.
    drop(result);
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
/// one `sendto` per interval, no allocation.
fn watchdog_hook(notifier: Arc<Notifier>, interval: Duration) -> TickHook {
    let mut last = Instant::now();
    Box::new(move |_| {
        let now = Instant::now();
        if now.duration_since(last) >= interval {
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

/// Runs `vservo run`.
///
/// # Errors
/// [`BadConfig`] for an invalid configuration or a missing file it names; other errors when
/// the daemon cannot start or fails.
pub fn run(args: Args) -> anyhow::Result<()> {
    init_logging();
    let cfg = vservo_daemon::Config::load(&args.config).map_err(BadConfig)?;
    cfg.check_files().map_err(BadConfig)?;
    if args.check {
        println!("{}: configuration OK", args.config.display());
        return Ok(());
    }
    let notifier = match Notifier::from_env() {
        Ok(n) => n.map(Arc::new),
        Err(e) => {
            warn!("NOTIFY_SOCKET is set but unusable: {e}; not notifying systemd");
            None
        }
    };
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
            let server = s.serve(handle.controller())?;
            info!("control socket {path} (vservo ctl --socket {path})");
            Some(server)
        }
        None => None,
    };
    if handle.wait_ready(ready_timeout) {
        if let Some(n) = &notifier {
            n.ready().context("cannot send READY=1")?;
        }
        info!(state = handle.status().state.as_str(), "ready");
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
    if let Some(sig) = signalled {
        info!("{sig}: stopping the robot, flushing telemetry");
        handle.stop();
    }
    let s = handle.wait()?;
    drop(ctl_server);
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
        "commands": s.commands,
        "connects": s.connects,
        "tick_lateness": pct(&s.tick_lateness),
        "handoff": pct(&s.handoff),
        "arrival_to_command": pct(&s.arrival_to_command),
        "final_state": s.final_state.as_str(),
        "z0_m": s.z0_m,
        "theta0_rad": s.theta0_rad,
    });
    println!("{summary}");
    Ok(())
}

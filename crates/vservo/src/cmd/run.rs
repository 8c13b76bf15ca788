//! `vservo run --config FILE [--check]`: the daemon (vision, control, link and telemetry
//! threads; see `vservo-daemon`).
//!
//! Exit codes: 0 after a clean run (or a valid `--check`), 78 (`EX_CONFIG`, sysexits.h) for a
//! bad configuration, 1 for anything else.

use std::path::PathBuf;
use std::process::ExitCode;

use vservo_daemon::{ConfigError, Daemon, DaemonError, Options};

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
    let handle = match Daemon::start(cfg, Options::default()) {
        Ok(h) => h,
        Err(DaemonError::Config(e)) => return Err(BadConfig(e).into()),
        Err(e) => return Err(e.into()),
    };
    let s = handle.wait()?;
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

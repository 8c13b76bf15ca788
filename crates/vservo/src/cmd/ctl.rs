//! `vservo ctl status|start|stop [--socket PATH] [--json]`: talks to a running daemon over its
//! control socket (the line protocol of `vservo_daemon::ctl`: one request line, one JSON
//! answer line).
//!
//! Exit codes: 0 when the daemon accepted the request; 1 when it refused it (e.g. a start
//! while tracking is lost); 69 (`EX_UNAVAILABLE`) when no daemon answers at the socket; 77
//! (`EX_NOPERM`) when the socket may not be opened. Errors are one line on stderr.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use vservo_daemon::config::DEFAULT_CTL_SOCKET;
use vservo_daemon::ctl::{CTL_VERSION, Reply, Status};

/// `EX_UNAVAILABLE` of sysexits.h: no daemon answers.
pub const EX_UNAVAILABLE: u8 = 69;
/// `EX_NOPERM` of sysexits.h: not allowed to open the socket.
pub const EX_NOPERM: u8 = 77;

/// What to ask the daemon.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Request {
    /// State, error, peak, relay, link and depth estimate.
    Status,
    /// Start (or resume after Lost, a link loss or a stop) following the reference.
    Start,
    /// Stop the robot; the daemon keeps running and a start resumes.
    Stop,
}

impl Request {
    fn as_str(self) -> &'static str {
        match self {
            Self::Status => "status",
            Self::Start => "start",
            Self::Stop => "stop",
        }
    }
}

/// Command-line arguments of `vservo ctl`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// What to ask.
    #[arg(value_enum)]
    pub request: Request,
    /// The daemon's control socket (its `service.ctl-socket`, `vservo run --ctl-socket`).
    #[arg(long, visible_alias = "ctl-socket", value_name = "PATH", default_value = DEFAULT_CTL_SOCKET)]
    pub socket: PathBuf,
    /// Print the daemon's answer as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Why `vservo ctl` failed: the message (one line) and the exit code.
#[derive(Debug)]
pub struct Failure {
    /// The one-line message.
    pub message: String,
    /// The exit code.
    pub code: u8,
}

/// Asks the daemon; its answer as the line it sent and as the typed reply.
fn ask(socket: &Path, request: Request) -> Result<(String, Reply), Failure> {
    let unavailable = |why: String| Failure {
        message: format!("no vservo daemon at {}: {why}", socket.display()),
        code: EX_UNAVAILABLE,
    };
    let stream = UnixStream::connect(socket).map_err(|e| match e.kind() {
        std::io::ErrorKind::PermissionDenied => Failure {
            message: format!(
                "permission denied on {} (the socket is mode 0660: join its group, e.g. vservo)",
                socket.display()
            ),
            code: EX_NOPERM,
        },
        std::io::ErrorKind::NotFound => unavailable("no such socket".into()),
        std::io::ErrorKind::ConnectionRefused => {
            unavailable("nothing listening (stale socket)".into())
        }
        _ => unavailable(e.to_string()),
    })?;
    let io = |e: std::io::Error| unavailable(format!("{e}"));
    stream
        .set_read_timeout(Some(Duration::from_secs(3)))
        .map_err(io)?;
    (&stream)
        .write_all(format!("{}\n", request.as_str()).as_bytes())
        .map_err(io)?;
    let mut line = String::new();
    BufReader::new(&stream).read_line(&mut line).map_err(io)?;
    if line.trim().is_empty() {
        return Err(unavailable("no answer".into()));
    }
    let line = line.trim().to_owned();
    let unreadable = |why: String| Failure {
        message: format!("unreadable answer from {}: {why}", socket.display()),
        code: 1,
    };
    let value: serde_json::Value =
        serde_json::from_str(&line).map_err(|e| unreadable(e.to_string()))?;
    match value["version"].as_u64() {
        Some(v) if v == u64::from(CTL_VERSION) => {}
        other => {
            return Err(unreadable(format!(
                "the daemon speaks control-socket version {}, this vservo ctl version \
                 {CTL_VERSION} (use the vservo binary of the running daemon)",
                other.map_or_else(|| "1 (no version field)".into(), |v| v.to_string())
            )));
        }
    }
    let reply: Reply = serde_json::from_value(value).map_err(|e| unreadable(e.to_string()))?;
    // The status fields sit beside the others: a malformed one makes them all absent.
    if request == Request::Status && reply.ok && reply.status.is_none() {
        return Err(unreadable(
            "a status reply without (readable) status fields".into(),
        ));
    }
    Ok((line, reply))
}

/// The human-readable `status`.
fn print_status(state: &str, v: &Status) {
    println!("state      {state}");
    if let Some(lost) = &v.lost {
        println!("lost       {}", lost.text);
    }
    println!(
        "link       {} ({} connect(s), heartbeat rtt {:.2} ms)",
        if v.link.up {
            "up"
        } else {
            "down (reconnecting)"
        },
        v.link.connects,
        v.link.rtt_us as f64 * 1e-3
    );
    if v.measured {
        let e = &v.error;
        println!(
            "error      ξx {:+.3} px  ξy {:+.3} px  1/κ {:+.2e}  θ {:+.2e} rad  (ξ_c − ξ_ref)",
            e.xi_x, e.xi_y, e.inv_kappa, e.theta
        );
        println!(
            "peak       {:.3}, confidence {:.3} (relay {})",
            v.peak, v.confidence, v.relay
        );
    } else {
        println!("error      - (no measurement yet)");
    }
    println!("depth      Z0 {:.4} m, Θ0 {:+.4} rad", v.z0_m, v.theta0_rad);
    if v.tilt_deg.is_finite() {
        println!(
            "tilt       {:.1}° off the plane normal{}",
            v.tilt_deg,
            if v.tilt_warning {
                format!(
                    " — WARNING: above vision.max-tilt-deg {}°, square the camera to the plane",
                    v.max_tilt_deg
                )
            } else {
                format!(" (bound {}°)", v.max_tilt_deg)
            }
        );
    } else {
        println!("tilt       - (not estimated yet: needs motion between views)");
    }
    println!(
        "reference  t_ref {:.3} s; {} ticks, {} frames",
        v.t_ref_s, v.tick, v.frames_processed
    );
    let lat = &v.latency;
    if lat.arrival_to_command.count > 0 {
        let ms = |us: u64| us as f64 * 1e-3;
        println!(
            "latency    to command: from arrival p50 {:.2} ms, p99 {:.2} ms; from capture p50 \
             {:.1} ms, p99 {:.1} ms",
            ms(lat.arrival_to_command.p50_us),
            ms(lat.arrival_to_command.p99_us),
            ms(lat.capture_to_command.p50_us),
            ms(lat.capture_to_command.p99_us)
        );
    }
}

/// Runs `vservo ctl`; the exit code follows the module docs.
pub fn run(args: &Args) -> ExitCode {
    match ask(&args.socket, args.request) {
        Ok((line, answer)) => {
            if args.json {
                println!("{line}");
            } else if let (Request::Status, true, Some(status)) =
                (args.request, answer.ok, &answer.status)
            {
                print_status(&answer.state, status);
            } else if answer.ok {
                println!("{}: state {}", args.request.as_str(), answer.state);
            }
            if answer.ok {
                ExitCode::SUCCESS
            } else {
                eprintln!(
                    "vservo ctl {}: {} (state {})",
                    args.request.as_str(),
                    answer.refusal.as_deref().unwrap_or("refused"),
                    answer.state
                );
                ExitCode::FAILURE
            }
        }
        Err(f) => {
            eprintln!("vservo ctl: {}", f.message);
            ExitCode::from(f.code)
        }
    }
}

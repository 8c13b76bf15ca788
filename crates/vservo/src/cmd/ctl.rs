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

use serde_json::Value;
use vservo_daemon::config::DEFAULT_CTL_SOCKET;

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
    /// The daemon's control socket (its `service.ctl-socket`).
    #[arg(long, default_value = DEFAULT_CTL_SOCKET)]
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

fn ask(socket: &Path, request: Request) -> Result<Value, Failure> {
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
    serde_json::from_str(line.trim()).map_err(|e| Failure {
        message: format!("unreadable answer from {}: {e}", socket.display()),
        code: 1,
    })
}

fn num(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or(f64::NAN)
}

/// The human-readable `status`.
fn print_status(v: &Value) {
    let link = &v["link"];
    let up = link["up"].as_bool().unwrap_or(false);
    println!("state      {}", v["state"].as_str().unwrap_or("?"));
    if let Some(text) = v["lost"]["text"].as_str() {
        println!("lost       {text}");
    }
    println!(
        "link       {} ({} connect(s), heartbeat rtt {:.2} ms)",
        if up { "up" } else { "down (reconnecting)" },
        link["connects"].as_u64().unwrap_or(0),
        num(link, "rtt_us") * 1e-3
    );
    if v["measured"].as_bool().unwrap_or(false) {
        let e = &v["error"];
        println!(
            "error      ξx {:+.3} px  ξy {:+.3} px  1/κ {:+.2e}  θ {:+.2e} rad  (ξ_c − ξ_ref)",
            num(e, "xi_x"),
            num(e, "xi_y"),
            num(e, "inv_kappa"),
            num(e, "theta")
        );
        println!(
            "peak       {:.3} (relay {})",
            num(v, "peak"),
            v["relay"].as_u64().unwrap_or(0)
        );
    } else {
        println!("error      - (no measurement yet)");
    }
    println!(
        "depth      Z0 {:.4} m, Θ0 {:+.4} rad",
        num(v, "z0_m"),
        num(v, "theta0_rad")
    );
    println!(
        "reference  t_ref {:.3} s; {} ticks, {} frames",
        num(v, "t_ref_s"),
        v["ticks"].as_u64().unwrap_or(0),
        v["frames_processed"].as_u64().unwrap_or(0)
    );
}

/// Runs `vservo ctl`; the exit code follows the module docs.
pub fn run(args: &Args) -> ExitCode {
    match ask(&args.socket, args.request) {
        Ok(answer) => {
            let ok = answer["ok"].as_bool().unwrap_or(false);
            if args.json {
                println!("{answer}");
            } else if args.request == Request::Status && ok {
                print_status(&answer);
            } else if ok {
                println!(
                    "{}: state {}",
                    args.request.as_str(),
                    answer["state"].as_str().unwrap_or("?")
                );
            }
            if ok {
                ExitCode::SUCCESS
            } else {
                eprintln!(
                    "vservo ctl {}: {} (state {})",
                    args.request.as_str(),
                    answer["error"].as_str().unwrap_or("refused"),
                    answer["state"].as_str().unwrap_or("?")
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

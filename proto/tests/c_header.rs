//! The C header `proto/c/vservo_proto.h` encodes and decodes commands and states byte for byte
//! like the Rust encoder. Compiles `proto/c/check.c` with the system C compiler (`cc`, or `$CC`).

mod examples;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use vservo_proto::{Message, encode};

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn wire(msg: Message) -> Vec<u8> {
    let mut out = Vec::new();
    encode(&msg, &mut out).expect("encodes");
    out
}

fn compile(dir: &Path) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("c/check.c");
    let exe = dir.join("vservo-proto-check");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let out = Command::new(&cc)
        .args([
            "-std=c99",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Wpedantic",
            "-Werror",
            "-o",
        ])
        .arg(&exe)
        .arg(&src)
        .output()
        .unwrap_or_else(|e| {
            panic!("the C compiler {cc:?} must be installed to run this test: {e}")
        });
    assert!(
        out.status.success(),
        "cc failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    exe
}

#[test]
fn c_header_matches_rust_encoder_byte_for_byte() {
    let dir = std::env::temp_dir().join(format!("vservo-proto-c-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let exe = compile(&dir);

    let command = examples::command();
    let state = examples::state();
    let cmd_wire = wire(Message::Command(command));
    let state_wire = wire(Message::State(state));

    let mut child = Command::new(&exe)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    writeln!(
        child.stdin.take().unwrap(),
        "{}\n{}",
        hex(&cmd_wire),
        hex(&state_wire)
    )
    .unwrap();
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.success(),
        "check.c failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = |key: &str| -> String {
        stdout
            .lines()
            .find_map(|l| l.strip_prefix(key).map(str::to_owned))
            .unwrap_or_else(|| panic!("no {key:?} in output:\n{stdout}"))
    };
    let t = command.twist;
    assert_eq!(
        line("command "),
        format!(
            "{} {} {:x} {:x} {:x} {:x} {}",
            command.seq,
            command.send_time_us,
            t.vx.to_bits(),
            t.vy.to_bits(),
            t.vz.to_bits(),
            t.wz.to_bits(),
            command.ttl_ms
        ),
        "C decodes the Rust command"
    );
    let (p, v) = (state.pose, state.velocity);
    assert_eq!(
        line("state "),
        format!(
            "{} {} {:x} {:x} {:x} {:x} {:x} {:x} {:x} {:x} {} {}",
            state.seq,
            state.time_us,
            p.x.to_bits(),
            p.y.to_bits(),
            p.z.to_bits(),
            p.theta.to_bits(),
            v.vx.to_bits(),
            v.vy.to_bits(),
            v.vz.to_bits(),
            v.wz.to_bits(),
            state.mode as u32,
            state.last_command_seq
        ),
        "C decodes the Rust state"
    );
    assert_eq!(
        line("reencoded-command "),
        hex(&cmd_wire),
        "C re-encodes the command"
    );
    assert_eq!(
        line("reencoded-state "),
        hex(&state_wire),
        "C re-encodes the state"
    );
    assert_eq!(
        line("example-command "),
        hex(&cmd_wire),
        "C encodes the documented command"
    );
    assert_eq!(
        line("example-state "),
        hex(&state_wire),
        "C encodes the documented state"
    );
    assert_eq!(line("errors "), "ok");
    std::fs::remove_dir_all(&dir).ok();
}

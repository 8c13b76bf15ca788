//! deploy/vservo.service: the systemd unit keeps what the daemon needs and rates 2.5 or lower in
//! `systemd-analyze security --offline=true`.

use std::path::Path;
use std::process::Command;

fn unit_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/vservo.service")
}

fn directives() -> Vec<(String, String)> {
    std::fs::read_to_string(unit_path())
        .expect("deploy/vservo.service")
        .lines()
        .map(str::trim)
        .filter(|l| !l.starts_with('#') && !l.starts_with('['))
        .filter_map(|l| l.split_once('=').map(|(k, v)| (k.to_owned(), v.to_owned())))
        .collect()
}

#[test]
fn unit_keeps_what_the_daemon_needs() {
    let d = directives();
    let has = |k: &str, v: &str| d.iter().any(|(dk, dv)| dk == k && dv.contains(v));
    for (k, v) in [
        ("Type", "notify"),
        ("WatchdogSec", "s"),
        ("Restart", "on-failure"),
        ("LimitRTPRIO", ""),
        ("User", "vservo"),
        ("NoNewPrivileges", "yes"),
        ("ProtectSystem", "strict"),
        ("ProtectHome", "yes"),
        ("PrivateTmp", "yes"),
        ("CapabilityBoundingSet", "CAP_SYS_NICE"),
        ("RestrictAddressFamilies", "AF_INET"),
        ("RestrictAddressFamilies", "AF_UNIX"),
        ("SystemCallFilter", "sched_setscheduler"),
    ] {
        assert!(has(k, v), "deploy/vservo.service lacks {k}={v}");
    }
    // Real-time priority must stay possible.
    assert!(
        !has("RestrictRealtime", "yes"),
        "RestrictRealtime=yes would forbid SCHED_FIFO"
    );
    assert!(
        !has("PrivateNetwork", "yes"),
        "the daemon needs the network to reach the robot"
    );
}

#[test]
fn unit_exposure_is_at_most_2_5() {
    let out = match Command::new("systemd-analyze")
        .args(["security", "--offline=true"])
        .arg(unit_path())
        .output()
    {
        Ok(out) => out,
        Err(e) if std::env::var_os("CI").is_none() => {
            eprintln!(
                "systemd-analyze not available here ({e}); CI installs it and runs this check"
            );
            return;
        }
        Err(e) => panic!("systemd-analyze is required in CI: {e}"),
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find(|l| l.contains("Overall exposure level"))
        .unwrap_or_else(|| {
            panic!(
                "no exposure line in:\n{text}\n{}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
    let level: f64 = line
        .split(':')
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("cannot read the level in {line:?}"));
    println!("{line}");
    assert!(level <= 2.5, "exposure {level} > 2.5: {line}");
}

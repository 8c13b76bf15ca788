//! `vservo demo` smoke test (issue 8): the real binary with a short --duration writes
//! summary.json in the documented shape, the figures and the telemetry, and the runs come out
//! in the order of the paper's claim: feedback only > feedforward (paper mode) > preview on ξx
//! and ξy.

use std::process::Command;
use std::time::Instant;

#[test]
fn demo_writes_the_summary_and_feedforward_beats_feedback() {
    let dir = vservo_testkit::temp_dir("demo");
    let out = dir.join("out");
    let vservo = vservo_testkit::bin("vservo");
    let started = Instant::now();
    let run = Command::new(vservo)
        .args(["demo", "--duration", "5", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    println!("{stdout}");
    assert!(
        run.status.success(),
        "vservo demo failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    println!(
        "vservo demo --duration 5 took {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert!(stdout.contains(&out.canonicalize().unwrap().display().to_string()));

    let text = std::fs::read_to_string(out.join("summary.json")).unwrap();
    let s: serde_json::Value = serde_json::from_str(&text).unwrap();
    let keys = |v: &serde_json::Value| -> Vec<String> {
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    };
    assert_eq!(
        keys(&s),
        ["realism", "relays", "runs", "z0_estimate", "z0_true"]
    );
    assert_eq!(s["realism"], false, "no --realism: a clean camera");
    assert_eq!(keys(&s["runs"]), ["feedback", "feedforward", "preview"]);
    let component = |run: &str, stat: &str, c: &str| -> f64 {
        s["runs"][run][stat][c]
            .as_f64()
            .unwrap_or_else(|| panic!("runs.{run}.{stat}.{c} is not a number: {text}"))
    };
    for run in ["feedback", "feedforward", "preview"] {
        assert_eq!(keys(&s["runs"][run]), ["max", "rms"]);
        for stat in ["rms", "max"] {
            assert_eq!(
                keys(&s["runs"][run][stat]),
                ["inv_kappa", "theta", "xi_x", "xi_y"]
            );
            for c in ["xi_x", "xi_y", "inv_kappa", "theta"] {
                let v = component(run, stat, c);
                assert!(v.is_finite() && v >= 0.0, "runs.{run}.{stat}.{c} = {v}");
            }
            assert!(component(run, "max", "xi_x") >= component(run, "rms", "xi_x"));
        }
    }
    assert!(s["relays"].as_u64().is_some(), "relays: {}", s["relays"]);
    let (z0, z0_true) = (
        s["z0_estimate"].as_f64().unwrap(),
        s["z0_true"].as_f64().unwrap(),
    );
    assert!((z0 / z0_true - 1.0).abs() < 0.02, "Z0 {z0} vs {z0_true}");
    for c in ["xi_x", "xi_y"] {
        let (fb, ff, pv) = (
            component("feedback", "rms", c),
            component("feedforward", "rms", c),
            component("preview", "rms", c),
        );
        assert!(
            fb > ff && ff > pv,
            "{c}: feedback {fb}, feedforward {ff}, preview {pv}"
        );
    }
    for f in [
        "frames.png",
        "reference.svg",
        "reference.png",
        "tracking.svg",
        "tracking.png",
        "error.svg",
        "error.png",
        "telemetry-feedback.csv",
        "telemetry-feedforward.csv",
        "telemetry-preview.csv",
        "pose-preview.csv",
        "reference.csv",
    ] {
        let len = std::fs::metadata(out.join(f))
            .unwrap_or_else(|e| panic!("{f}: {e}"))
            .len();
        assert!(len > 100, "{f} has {len} bytes");
    }
    std::fs::remove_dir_all(&dir).ok();
}

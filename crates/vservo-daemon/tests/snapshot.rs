//! `vservo ctl status` answers from one control tick: every field of a reply equals the
//! telemetry row of the tick the reply names, while readers hammer the status and two busy
//! threads load both cores.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::Value;
use sim_robot::loopback::Loopback;
use vservo_control::Feature;
use vservo_daemon::{Daemon, Options, State, ctl, telemetry};
use vservo_reference::{Metadata, Reference, Sample};
use vservo_testkit::{in_process_config, link_key_file, small_sim};

/// ξx moving 8 px/s for `seconds`: every field of a Running tick changes from tick to tick.
fn moving_reference(seconds: f64) -> Reference {
    let n = (seconds / 0.125) as usize;
    let samples = (0..=n)
        .map(|i| {
            let t = i as f64 * 0.125;
            Sample {
                t,
                xi: Feature::new(8.0 * t, 0.0, 1.0, 0.0),
                dxi: Feature::new(8.0, 0.0, 0.0, 0.0),
                peak: 1.0,
                relay: 0,
                confidence: Some(1.0),
                interpolated: false,
            }
        })
        .collect();
    Reference::new(Metadata::new(128, 128, 0.125), samples).unwrap()
}

/// A number of the reply; JSON has no NaN (serde_json writes null), so null reads as NaN.
fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

#[test]
fn every_field_of_a_status_reply_comes_from_the_tick_it_names() {
    let (key_file, key) = link_key_file("snapshot");
    let tel = key_file.with_file_name("telemetry.csv");
    let sim = small_sim(key);
    let robot = Loopback::start(sim).unwrap();
    let cfg = in_process_config(
        128,
        &robot.addr().to_string(),
        &key_file,
        "start = \"command\"\nat-end = \"hold\"",
        "",
        &format!(
            "[telemetry]\npath = \"{}\"\nqueue-rows = 100000\n",
            tel.display()
        ),
    );
    let handle = Daemon::start(
        cfg,
        Options {
            reference: Some(moving_reference(10.0)),
            ..Options::default()
        },
    )
    .unwrap();
    let ctl = handle.controller().clone();
    let deadline = Instant::now() + Duration::from_secs(10);
    while ctl.snapshot().state != State::Running && Instant::now() < deadline {
        if ctl.snapshot().can_start {
            ctl.start();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(ctl.snapshot().state, State::Running, "never started");

    // Load both cores, and read the status from two threads for 1.5 s.
    let stop = Arc::new(AtomicBool::new(false));
    let load: Vec<_> = (0..2)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    let readers: Vec<_> = (0..2)
        .map(|_| {
            let ctl = ctl.clone();
            std::thread::spawn(move || {
                let until = Instant::now() + Duration::from_millis(1500);
                let mut replies = Vec::new();
                while Instant::now() < until {
                    let reply = ctl::respond("status", &ctl, ctl::Caller::Local(None));
                    replies.push(serde_json::to_value(reply).unwrap());
                }
                replies
            })
        })
        .collect();
    let replies: Vec<Value> = readers
        .into_iter()
        .flat_map(|r| r.join().unwrap())
        .collect();
    stop.store(true, Ordering::Relaxed);
    for l in load {
        l.join().unwrap();
    }
    let summary = handle.shutdown().unwrap();
    robot.stop().unwrap();

    let rows = telemetry::read(&tel).unwrap();
    let by_tick: HashMap<u64, _> = rows.iter().map(|r| (r.tick, r)).collect();
    let (mut checked, mut running) = (0usize, 0usize);
    for v in &replies {
        let tick = v["tick"].as_u64().expect("a tick in every reply");
        let Some(row) = by_tick.get(&tick) else {
            continue;
        };
        let e = &v["error"];
        let c = &v["xi_c"];
        let pairs = [
            ("t_ref_s", num(&v["t_ref_s"]), row.t_ref_s),
            ("peak", num(&v["peak"]), row.peak),
            ("z0_m", num(&v["z0_m"]), row.z0_m),
            ("theta0_rad", num(&v["theta0_rad"]), row.theta0_rad),
            ("error.xi_x", num(&e["xi_x"]), row.error[0]),
            ("error.xi_y", num(&e["xi_y"]), row.error[1]),
            ("error.inv_kappa", num(&e["inv_kappa"]), row.error[2]),
            ("error.theta", num(&e["theta"]), row.error[3]),
            ("xi_c.xi_x", num(&c["xi_x"]), row.xi_c[0]),
            ("xi_c.xi_y", num(&c["xi_y"]), row.xi_c[1]),
            ("xi_c.inv_kappa", num(&c["inv_kappa"]), row.xi_c[2]),
            ("xi_c.theta", num(&c["theta"]), row.xi_c[3]),
        ];
        for (name, reply, truth) in pairs {
            assert!(
                same(reply, truth),
                "tick {tick}: {name} = {reply} in the reply, {truth} in that tick's row"
            );
        }
        assert_eq!(v["state"], row.state.as_str(), "tick {tick}: state");
        assert_eq!(v["relay"].as_u64(), Some(row.relay as u64), "tick {tick}");
        assert_eq!(v["measured"], row.capture_us != 0, "tick {tick}: measured");
        checked += 1;
        running += usize::from(row.state == State::Running);
    }
    println!(
        "{} replies, {checked} checked against their tick's telemetry row ({running} Running), \
         {} ticks, {} rows dropped",
        replies.len(),
        summary.ticks,
        summary.telemetry_dropped
    );
    assert!(checked >= 200 && running >= 200, "too few replies checked");
    if let Some(dir) = key_file.parent() {
        std::fs::remove_dir_all(dir).ok();
    }
}

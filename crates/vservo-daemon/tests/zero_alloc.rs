//! The real-time paths allocate nothing after start-up: a counting global allocator (counting
//! only on the test's own thread) around many control ticks and vision steps.

use std::sync::Arc;

use sim_robot::render::{Camera, Renderer, Texture};
use vservo_control::geometry;
use vservo_daemon::Config;
use vservo_daemon::control::{Command, ControlCore, Measurement, TickInput};
use vservo_daemon::handoff::Mailbox;
use vservo_daemon::link::{LinkShared, Outgoing, velocity_command};
use vservo_daemon::telemetry::TelemetrySink;
use vservo_daemon::vision::{Frame, ReferenceFrames, VisionStep};
use vservo_proto::RobotState;

mod common;
use common::{F_PX, KEY, pose, reference, wire};

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations;

const SIZE: usize = 128;

fn config(extra: &str) -> Config {
    Config::parse(
        &format!(
            "[reference]\nfile = \"r.csv\"\n[camera]\nsize-px = {SIZE}\n\
             [depth]\nmethod = \"kalman\"\nestimate-theta0 = true\n{extra}"
        ),
        "test",
    )
    .unwrap()
}

#[test]
fn the_counter_sees_an_allocation() {
    assert!(allocations(|| drop(std::hint::black_box(vec![1u8; 10]))) >= 1);
}

#[test]
fn control_tick_allocates_nothing_after_start_up() {
    for mode in ["preview", "paper"] {
        let cfg = config(&format!("[control]\nmode = \"{mode}\"\n"));
        let mut core = ControlCore::new(&cfg, Arc::new(reference(80, SIZE))).unwrap();
        let measurements = Mailbox::<Measurement>::new();
        let states = Mailbox::<RobotState>::new();
        let link = LinkShared::default();
        let telemetry = TelemetrySink::new(1 << 15);
        let base = 1_000_000_000u64;
        let mut tick = |k: u64| {
            let now = base + k * 1000;
            let t = k as f64 * 1e-3;
            if k.is_multiple_of(125) {
                let p = pose(t);
                measurements.publish(Measurement {
                    feature: geometry::feature(&KEY, &p, F_PX),
                    capture_us: now,
                    arrival_us: now,
                    published_us: now,
                    peak: 0.9,
                    relay: 0,
                    frame_seq: k,
                });
            }
            if k.is_multiple_of(10) {
                states.publish(RobotState {
                    seq: k,
                    time_us: now,
                    pose: wire(&pose(t)),
                    ..RobotState::default()
                });
            }
            let out = core.tick(&TickInput {
                now_us: now,
                link_up: true,
                start: false,
                stop: false,
                measurement: measurements.take(),
                robot_state: states.take(),
            });
            if let Command::Velocity(v) = out.command {
                link.send(Outgoing::Command(velocity_command(k, now, &v, 200)));
            }
            telemetry.push(out.row);
            // Keep the link queue from filling (the link thread drains it in the daemon).
            while link.outgoing.pop().is_some() {}
        };
        for k in 0..1000 {
            tick(k);
        }
        let n = allocations(|| {
            for k in 1000..11_000 {
                tick(k);
            }
        });
        assert_eq!(n, 0, "{mode}: {n} allocations in 10 000 control ticks");
        assert!(core.z0_m() > 0.0 && telemetry.dropped() == 0);
    }
}

#[test]
fn vision_step_allocates_nothing_after_start_up() {
    let n_ref = 24;
    let camera = Camera {
        width: SIZE,
        height: SIZE,
        focal_px: F_PX,
        supersample: 1,
        noise_sigma: 1.0,
    };
    let mut renderer = Renderer::new(camera, Texture::procedural(7), 1);
    let mut images = Vec::new();
    for i in 0..n_ref {
        let mut px = vec![0u8; SIZE * SIZE];
        renderer.render(&wire(&pose(i as f64 * 0.125)), &mut px);
        images.push(px);
    }
    let frames = ReferenceFrames::new(SIZE, images).unwrap();
    let cfg = config("");
    let mut step = VisionStep::new(&cfg, Arc::new(reference(n_ref, SIZE)), Some(frames)).unwrap();
    // Camera frames a little off the reference poses, at times between reference frames.
    let camera_frames: Vec<(f64, Frame)> = (0..20)
        .map(|i| {
            let t = 0.06 + i as f64 * 0.125;
            let mut p = pose(t);
            p.0[0] += 0.0005;
            let mut px = vec![0u8; SIZE * SIZE];
            renderer.render(&wire(&p), &mut px);
            let frame = Frame {
                seq: i,
                capture_us: 1,
                arrival_us: 1,
                width: SIZE,
                height: SIZE,
                pixels: px,
            };
            (t, frame)
        })
        .collect();
    // Warm-up on the first frame (plans nothing new, but touches every path once).
    step.process(&camera_frames[0].1, camera_frames[0].0)
        .unwrap();
    let mut results = Vec::with_capacity(camera_frames.len());
    let n = allocations(|| {
        for (t, f) in &camera_frames[1..] {
            let m = step.process(f, *t).unwrap();
            step.prepare(t + 0.125).unwrap();
            results.push(m);
        }
    });
    assert_eq!(
        n,
        0,
        "{n} allocations in {} vision steps",
        camera_frames.len() - 1
    );
    // And the steps measured something sensible: relays were used and ξ is right.
    assert!(results.iter().any(|m| m.relay > 0));
    for ((t, _), m) in camera_frames[1..].iter().zip(&results) {
        let mut p = pose(*t);
        p.0[0] += 0.0005;
        let truth = geometry::feature(&KEY, &p, F_PX);
        let d = (m.feature.xi_xy() - truth.xi_xy()).norm();
        assert!(
            d < 0.2,
            "t = {t}: ξ off by {d} px ({:?} vs {truth:?})",
            m.feature
        );
    }
}

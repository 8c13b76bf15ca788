//! Daemon benchmarks (issue 6): capture-to-command latency at 256×256, control tick jitter,
//! vision→control handoff latency. Besides criterion's timings each prints the median and p99
//! of its own per-event samples, since tails matter for a real-time loop.
//!
//! `cargo bench -p vservo-daemon --bench daemon`
#![expect(
    missing_docs,
    reason = "criterion's macros generate undocumented functions"
)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use sim_robot::render::{Camera, Renderer, Texture};
use vservo_daemon::Config;
use vservo_daemon::control::{Command, ControlCore, Measurement, TickInput};
use vservo_daemon::handoff::Mailbox;
use vservo_daemon::vision::{Frame, ReferenceFrames, VisionStep};
use vservo_proto::now_us;

#[path = "../tests/common/mod.rs"]
mod common;
use common::{F_PX, pose, reference, wire};

const SIZE: usize = 256;

fn report(name: &str, mut us: Vec<f64>) {
    us.sort_by(f64::total_cmp);
    let q = |p: f64| us[((p * us.len() as f64).ceil() as usize).clamp(1, us.len()) - 1];
    println!(
        "{name}: n = {}, median {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        us.len(),
        q(0.5),
        q(0.99),
        us[us.len() - 1]
    );
}

/// Frame arrival → vision step (register against the nearest reference frame, compose) →
/// handoff → control tick → command, on one thread: the computation on the latency path. The
/// daemon adds the wait for the next control tick (uniform in one period, 0..1 ms at 1 kHz).
fn capture_to_command(c: &mut Criterion) {
    let n_ref = 24;
    let camera = Camera {
        width: SIZE,
        height: SIZE,
        focal_px: F_PX,
        supersample: 1,
        noise_sigma: 1.5,
    };
    let mut renderer = Renderer::new(camera, Texture::procedural(7), 1);
    let images = (0..n_ref)
        .map(|i| {
            let mut px = vec![0u8; SIZE * SIZE];
            renderer.render(&wire(&pose(i as f64 * 0.125)), &mut px);
            px
        })
        .collect();
    let reference = Arc::new(reference(n_ref, SIZE));
    let cfg = Config::parse(
        "[reference]\nfile = \"r.csv\"\n[control]\nmode = \"preview\"\n",
        "bench",
    )
    .unwrap();
    let mut step = VisionStep::new(
        &cfg,
        reference.clone(),
        Some(ReferenceFrames::new(SIZE, images).unwrap()),
    )
    .unwrap();
    let mut core = ControlCore::new(&cfg, reference).unwrap();
    let frames: Vec<(f64, Frame)> = (0..16)
        .map(|i| {
            let t = 0.05 + i as f64 * 0.125;
            let mut px = vec![0u8; SIZE * SIZE];
            renderer.render(&wire(&pose(t)), &mut px);
            (
                t,
                Frame {
                    seq: i,
                    width: SIZE,
                    height: SIZE,
                    pixels: px,
                    ..Frame::default()
                },
            )
        })
        .collect();
    let mailbox = Mailbox::<Measurement>::new();
    let mut k = 0usize;
    let mut samples = Vec::new();
    let mut one = |samples: &mut Vec<f64>| {
        let (t, frame) = &frames[k % frames.len()];
        k += 1;
        // The relay for this frame was prepared after the previous one, as in the daemon.
        step.prepare(*t).unwrap();
        let start = Instant::now();
        let mut m = step.process(frame, *t).unwrap();
        m.capture_us = now_us();
        m.published_us = m.capture_us;
        mailbox.publish(m);
        let out = core.tick(&TickInput {
            now_us: now_us(),
            link_up: true,
            start: false,
            stop: false,
            measurement: mailbox.take(),
            robot_state: None,
        });
        assert!(matches!(out.command, Command::Velocity(_)));
        let dt = start.elapsed();
        samples.push(dt.as_secs_f64() * 1e6);
        dt
    };
    c.bench_function("capture_to_command_256", |b| {
        b.iter_custom(|iters| (0..iters).map(|_| one(&mut samples)).sum())
    });
    report("capture_to_command_256", samples);
}

/// Wake-up lateness of a 1 kHz loop with absolute deadlines (`thread::sleep`), as the control
/// thread runs (normal priority here).
fn control_tick_jitter(c: &mut Criterion) {
    let period = Duration::from_millis(1);
    let mut samples = Vec::new();
    c.bench_function("control_tick_jitter_1khz", |b| {
        b.iter_custom(|iters| {
            let mut next = Instant::now() + period;
            let mut late = Duration::ZERO;
            for _ in 0..iters {
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                }
                let l = next.elapsed();
                samples.push(l.as_secs_f64() * 1e6);
                late += l;
                next += period;
            }
            late
        })
    });
    report("control_tick_jitter_1khz (lateness)", samples);
}

/// Publish → first observation by a consumer polling the mailbox on another thread.
fn handoff_latency(c: &mut Criterion) {
    let mailbox = Arc::new(Mailbox::<(Instant, u64)>::new());
    let seen = Arc::new(Mailbox::<Duration>::new());
    let quit = Arc::new(AtomicBool::new(false));
    let consumer = {
        let (mailbox, seen, quit) = (mailbox.clone(), seen.clone(), quit.clone());
        std::thread::spawn(move || {
            while !quit.load(Ordering::Relaxed) {
                if let Some((t, _)) = mailbox.take() {
                    seen.publish(t.elapsed());
                }
                std::hint::spin_loop();
            }
        })
    };
    let mut samples = Vec::new();
    c.bench_function("handoff_latency", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for i in 0..iters {
                mailbox.publish((Instant::now(), i));
                let d = loop {
                    if let Some(d) = seen.take() {
                        break d;
                    }
                    std::hint::spin_loop();
                };
                samples.push(d.as_secs_f64() * 1e6);
                total += d;
            }
            total
        })
    });
    quit.store(true, Ordering::Relaxed);
    consumer.join().unwrap();
    report("handoff_latency", samples);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(Duration::from_secs(3));
    targets = capture_to_command, control_tick_jitter, handoff_latency
}
criterion_main!(benches);

//! Daemon benchmarks (issue 6): capture-to-command latency at 256×256, the authentication's
//! share of it (issue 13) and the web view's (issue 17), control tick jitter, vision→control handoff latency. Besides
//! criterion's timings each prints the median and p99 of its own per-event samples, since
//! tails matter for a real-time loop.
//!
//! `cargo bench -p vservo-daemon --bench daemon`
#![expect(
    missing_docs,
    reason = "criterion's macros generate undocumented functions"
)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use criterion::{BatchSize, Criterion, black_box, criterion_group, criterion_main};
use vservo_daemon::Config;
use vservo_daemon::camera::Frame;
use vservo_daemon::control::{Command, ControlCore, Measurement, TickInput};
use vservo_daemon::handoff::Mailbox;
use vservo_daemon::vision::{ReferenceFrames, ViewBoard, VisionStep};
use vservo_proto::{
    CameraFrame, Decoder, Message, Psk, SessionKeys, Twist, VelocityCommand, now_us,
};
use vservo_vision::ImageView;

#[path = "../tests/common/mod.rs"]
mod common;
use common::{pose, reference, renderer, view};

const SIZE: usize = 256;

/// Prints the samples' median, p99 and max; returns the median (NaN without samples: a bench
/// that a filter left out).
fn report(name: &str, mut us: Vec<f64>) -> f64 {
    if us.is_empty() {
        println!("{name}: not run");
        return f64::NAN;
    }
    us.sort_by(f64::total_cmp);
    let q = |p: f64| us[((p * us.len() as f64).ceil() as usize).clamp(1, us.len()) - 1];
    println!(
        "{name}: n = {}, median {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        us.len(),
        q(0.5),
        q(0.99),
        us[us.len() - 1]
    );
    q(0.5)
}

/// The latency path ([`capture_to_command_median`]) and what authentication adds to it
/// ([`tag_per_frame`]), measured in one run, and their ratio.
fn capture_to_command(c: &mut Criterion) {
    let capture_median = capture_to_command_median(c, "capture_to_command_256", "");
    // The same path with every frame registered from scratch, in the same run.
    let cold_median = capture_to_command_median(
        c,
        "capture_to_command_256_without_warm_start",
        "[vision]\nwarm-start = false\n",
    );
    println!(
        "capture_to_command with / without the warm start: {capture_median:.1} / \
         {cold_median:.1} µs = {:.3}",
        capture_median / cold_median
    );
    let tag_median = tag_per_frame(c);
    println!(
        "authentication per frame / capture_to_command: {tag_median:.1} / {capture_median:.1} µs \
         = {:.2} %",
        100.0 * tag_median / capture_median
    );
    let view_median = view_per_frame(c);
    println!(
        "web view copies per frame / capture_to_command: {view_median:.2} / \
         {capture_median:.1} µs = {:.3} %",
        100.0 * view_median / capture_median
    );
}

/// What the live web view (`service.web-listen`) adds to the vision thread per frame: copying
/// the 256×256 crop and its reference frame into a view buffer and publishing it, with a
/// reader taking each one (as the web server does). Returns the median, µs.
fn view_per_frame(c: &mut Criterion) -> f64 {
    let frame = view(&mut renderer(SIZE, 1.5), &pose(0.0), SIZE);
    let reference = view(&mut renderer(SIZE, 1.5), &pose(0.125), SIZE);
    let board = ViewBoard::new(SIZE);
    let mut samples = Vec::new();
    let mut seq = 0;
    c.bench_function("view_per_frame_256", |b| {
        b.iter(|| {
            seq += 1;
            let crop = ImageView::new(SIZE, SIZE, &frame).unwrap();
            let start = Instant::now();
            let shown = board.publish(black_box(&crop), black_box(&reference), (seq, 1, 0.9));
            samples.push(start.elapsed().as_secs_f64() * 1e6);
            board.with_latest(|v| v.frame_seq);
            shown
        })
    });
    report("view_per_frame_256", samples)
}

/// Frame arrival → vision step (register against the nearest reference frame, compose) →
/// handoff → control tick → command, on one thread: the computation on the latency path. The
/// daemon adds the wait for the next control tick (uniform in one period, 0..1 ms at 1 kHz).
/// Returns the median, µs.
fn capture_to_command_median(c: &mut Criterion, name: &str, vision: &str) -> f64 {
    let n_ref = 24;
    let mut renderer = renderer(SIZE, 1.5);
    let images = (0..n_ref)
        .map(|i| view(&mut renderer, &pose(i as f64 * 0.125), SIZE))
        .collect();
    let reference = Arc::new(reference(n_ref, SIZE));
    let cfg = Config::parse(
        &format!(
            "[reference]\nfile = \"r.csv\"\n[control]\nmode = \"preview\"\nstart = \"immediate\"\n\
             {vision}"
        ),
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
            (
                t,
                Frame {
                    seq: i,
                    width: SIZE,
                    height: SIZE,
                    pixels: view(&mut renderer, &pose(t), SIZE),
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
        // Captured, arrived and published now: the age the control tick checks is zero.
        m.capture_us = now_us();
        m.arrival_us = m.capture_us;
        m.published_us = m.capture_us;
        mailbox.publish(m);
        let now = now_us();
        let out = core.tick(&TickInput {
            measurement: mailbox.take(),
            // A robot at rest at the key pose, up to date with every command.
            robot_state: Some(vservo_proto::RobotState {
                time_us: now,
                pose: vservo_testkit::wire_pose(&pose(0.0)),
                last_command_seq: u64::MAX >> 1,
                ..Default::default()
            }),
            ..TickInput::at(now)
        });
        assert!(
            matches!(out.command, Command::Velocity(_)),
            "frame {k}: {:?} in {:?} ({:?})",
            out.command,
            core.state(),
            core.lost_reason()
        );
        let dt = start.elapsed();
        samples.push(dt.as_secs_f64() * 1e6);
        dt
    };
    c.bench_function(name, |b| {
        b.iter_custom(|iters| (0..iters).map(|_| one(&mut samples)).sum())
    });
    println!(
        "{name}: {} of {} frames warm-started",
        step.warm_starts(),
        step.processed()
    );
    report(name, samples)
}

/// What authentication adds to each camera frame on the daemon's side: opening the sealed
/// 256×256 frame (HMAC-SHA256 over 65 KiB, sequence check, payload decode) and sealing the one
/// command it leads to. Returns the median, µs.
fn tag_per_frame(c: &mut Criterion) -> f64 {
    let keys = SessionKeys::derive(&Psk::from_bytes([1; 32]), &[2; 32], &[3; 32]);
    let (mut robot_tx, _) = keys.robot();
    let (mut tx, rx) = keys.controller();
    let frame = Message::Frame(CameraFrame {
        seq: 1,
        capture_time_us: 1,
        width: SIZE as u32,
        height: SIZE as u32,
        pixels: view(&mut renderer(SIZE, 1.5), &pose(0.0), SIZE),
    });
    let mut wire = Vec::new();
    robot_tx.seal(&frame, &mut wire).unwrap();
    let command = Message::Command(VelocityCommand {
        seq: 1,
        send_time_us: 1,
        twist: Twist::default(),
        ttl_ms: 250,
    });
    let decoder = Decoder::default();
    let mut out = Vec::with_capacity(256);
    let mut samples = Vec::new();
    c.bench_function("tag_per_frame_256", |b| {
        b.iter_batched_ref(
            || rx.clone(),
            |rx| {
                let start = Instant::now();
                let (msg, _) = decoder
                    .decode_sealed(black_box(&wire), rx)
                    .unwrap()
                    .unwrap();
                out.clear();
                tx.seal(black_box(&command), &mut out).unwrap();
                samples.push(start.elapsed().as_secs_f64() * 1e6);
                msg
            },
            BatchSize::SmallInput,
        )
    });
    report("tag_per_frame_256", samples)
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

//! The real-time paths allocate nothing after start-up: a counting global allocator (counting
//! only on the test's own thread) around many control ticks and vision steps.

use std::sync::Arc;

use vservo_control::geometry;
use vservo_daemon::Config;
use vservo_daemon::camera::Frame;
use vservo_daemon::control::{Command, ControlCore, Measurement, TickInput};
use vservo_daemon::handoff::Mailbox;
use vservo_daemon::link::{LinkShared, Outgoing, velocity_command};
use vservo_daemon::telemetry::TelemetrySink;
use vservo_daemon::vision::{ReferenceFrames, ViewBoard, VisionStep};
use vservo_proto::RobotState;
use vservo_vision::ImageView;

mod common;
use common::{F_PX, KEY, pose, reference, renderer, view, wire};

#[global_allocator]
static ALLOC: vservo_testkit::alloc::CountingAlloc = vservo_testkit::alloc::CountingAlloc;
use vservo_testkit::alloc::allocations;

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
                    confidence: 0.95,
                    relay: 0,
                    frame_seq: k,
                });
            }
            if k.is_multiple_of(10) {
                states.publish(RobotState {
                    seq: k,
                    time_us: now,
                    pose: wire(&pose(t)),
                    last_command_seq: k,
                    ..RobotState::default()
                });
            }
            let out = core.tick(&TickInput {
                start: k == 1,
                measurement: measurements.take(),
                robot_state: states.take(),
                ..TickInput::at(now)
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
    let mut renderer = renderer(SIZE, 1.0);
    let images = (0..n_ref)
        .map(|i| view(&mut renderer, &pose(i as f64 * 0.125), SIZE))
        .collect();
    let frames = ReferenceFrames::new(SIZE, images).unwrap();
    let cfg = config("");
    let mut step = VisionStep::new(&cfg, Arc::new(reference(n_ref, SIZE)), Some(frames)).unwrap();
    // Camera frames a little off the reference poses, at times between reference frames.
    let camera_frames: Vec<(f64, Frame)> = (0..20)
        .map(|i| {
            let t = 0.06 + i as f64 * 0.125;
            let mut p = pose(t);
            p.0[0] += 0.0005;
            let px = view(&mut renderer, &p, SIZE);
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
    // With the web view on, each step also copies the frame and its reference frame for it;
    // a reader (here on the same thread) takes the newest now and then.
    let views = ViewBoard::new(SIZE);
    let (mut shown, mut read) = (0, 0);
    let n = allocations(|| {
        for (t, f) in &camera_frames[1..] {
            let m = step.process(f, *t).unwrap();
            // The tilt estimate, after publishing in the vision thread.
            std::hint::black_box(step.update_tilt());
            let crop = ImageView::new(SIZE, SIZE, &f.pixels).unwrap();
            shown += usize::from(views.publish(
                &crop,
                step.reference_image(m.relay),
                (m.frame_seq, m.relay, m.peak),
            ));
            if f.seq % 3 == 0 {
                read += usize::from(views.with_latest(|v| v.frame_seq) == Some(f.seq));
            }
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
    assert_eq!(
        shown,
        camera_frames.len() - 1,
        "every frame found a free view buffer"
    );
    assert!(read >= 6, "the reader saw the newest view {read} times");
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

#[test]
fn vision_step_with_a_calibration_and_a_mask_allocates_nothing_after_start_up() {
    // Camera frames larger than the window, through a (mild) plumb-bob lens, and a mask over
    // one corner of the window: the undistortion fills a buffer planned at start-up.
    let big = SIZE + 32;
    let dir = vservo_testkit::temp_dir("zero-alloc-inputs");
    let c = (big as f64 - 1.0) / 2.0;
    let cal = dir.join("camera.yaml");
    std::fs::write(
        &cal,
        format!(
            "image_width: {big}\nimage_height: {big}\ncamera_matrix:\n  data: [{F_PX}, 0, {c}, 0, \
             {F_PX}, {c}, 0, 0, 1]\ndistortion_coefficients:\n  data: [-0.05, 0.01, 0, 0, 0]\n"
        ),
    )
    .unwrap();
    let mask = dir.join("mask.png");
    let mut m = image::GrayImage::new(SIZE as u32, SIZE as u32);
    for y in 0..24 {
        for x in 0..24 {
            m.put_pixel(x, y, image::Luma([255]));
        }
    }
    m.save(&mask).unwrap();
    let mut cfg = config(&format!(
        "[vision]\nmask = {:?}\n",
        mask.display().to_string()
    ));
    cfg.camera.calibration = Some(cal);
    let n_ref = 12;
    let mut small = renderer(SIZE, 1.0);
    let images = (0..n_ref)
        .map(|i| view(&mut small, &pose(i as f64 * 0.125), SIZE))
        .collect();
    let frames = ReferenceFrames::new(SIZE, images).unwrap();
    let mut step = VisionStep::new(&cfg, Arc::new(reference(n_ref, SIZE)), Some(frames)).unwrap();
    let mut large = renderer(big, 1.0);
    let camera_frames: Vec<(f64, Frame)> = (0..8)
        .map(|i| {
            let t = 0.06 + i as f64 * 0.125;
            let frame = Frame {
                seq: i,
                capture_us: 1,
                arrival_us: 1,
                width: big,
                height: big,
                pixels: view(&mut large, &pose(t), big),
            };
            (t, frame)
        })
        .collect();
    step.process(&camera_frames[0].1, camera_frames[0].0)
        .unwrap();
    let mut results = Vec::with_capacity(camera_frames.len());
    let n = allocations(|| {
        for (t, f) in &camera_frames[1..] {
            results.push(step.process(f, *t).unwrap());
            std::hint::black_box(step.update_tilt());
            step.prepare(t + 0.125).unwrap();
        }
    });
    assert_eq!(n, 0, "{n} allocations in {} vision steps", results.len());
    // The frames were not undistorted by a perfect model of the renderer (it has no lens):
    // only that they were measured, near the truth.
    for ((t, _), m) in camera_frames[1..].iter().zip(&results) {
        let truth = geometry::feature(&KEY, &pose(*t), F_PX);
        let d = (m.feature.xi_xy() - truth.xi_xy()).norm();
        assert!(d < 1.0, "t = {t}: |e_xy| {d:.3} px");
    }
}

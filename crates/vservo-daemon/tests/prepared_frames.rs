//! Reference frames prepared ahead of the vision thread (issue 16): the keys the next capture
//! needs are set by the preparer thread, not on the latency path (`late_key_sets` stays 0),
//! by a vision step that allocates nothing per frame and holds a fixed number of registrars
//! whatever the reference's length.

use std::sync::Arc;
use std::time::{Duration, Instant};

use sim_robot::loopback::Loopback;
use vservo_control::geometry;
use vservo_daemon::camera::Frame;
use vservo_daemon::vision::{PREPARED_FRAMES, ReferenceFrames, VisionStep};
use vservo_daemon::{Config, Daemon, Options, State};
use vservo_vision::{Config as RegConfig, Registrar};

mod common;
use common::{F_PX, KEY, pose, reference, renderer, view};

#[global_allocator]
static ALLOC: vservo_testkit::alloc::CountingAlloc = vservo_testkit::alloc::CountingAlloc;
use vservo_testkit::alloc::{allocated_bytes, allocations};

const SIZE: usize = 128;
const PERIOD_S: f64 = 0.125;

fn config(extra: &str) -> Config {
    Config::parse(
        &format!("[reference]\nfile = \"r.csv\"\n[camera]\nsize-px = {SIZE}\n{extra}"),
        "test",
    )
    .unwrap()
}

/// Camera frame `i` (one every `PERIOD_S`) of the camera at `p`.
fn capture(i: u64, renderer: &mut sim_robot::render::Renderer, p: &vservo_control::Pose) -> Frame {
    Frame {
        seq: i,
        capture_us: 1_000_000_000 + (i as f64 * PERIOD_S * 1e6) as u64,
        arrival_us: 0,
        width: SIZE,
        height: SIZE,
        pixels: view(renderer, p, SIZE),
    }
}

/// A deterministic jitter in [-1, 1].
fn jitter(i: u64) -> f64 {
    let x = (i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) as f64 / (1u64 << 53) as f64;
    2.0 * x - 1.0
}

#[test]
fn the_next_captures_reference_frames_are_ready_before_it_arrives() {
    let n_ref = 161; // 20 s
    let mut renderer = renderer(SIZE, 1.0);
    let images = (0..n_ref)
        .map(|i| view(&mut renderer, &pose(i as f64 * PERIOD_S), SIZE))
        .collect();
    let frames = ReferenceFrames::new(SIZE, images).unwrap();
    let reference = Arc::new(reference(n_ref, SIZE));
    let mut step = VisionStep::new(&config(""), reference, Some(frames)).unwrap();
    step.start_preparer().unwrap();
    // Captures half-way between reference samples, where the nearest one flips with the
    // jitter (±15 ms): a preparation that guessed one frame would set about half the keys late.
    // First 8 captures with the reference clock paused (same reference time, the daemon's
    // time running on), then following the reference.
    let captures: Vec<(f64, Frame)> = (0..120u64)
        .map(|i| {
            let running = i.saturating_sub(8) as f64;
            let t = 2.0 + PERIOD_S / 2.0 + running * PERIOD_S + 0.015 * jitter(i);
            let mut p = pose(t);
            p.0[0] += 0.0005;
            (t, capture(i, &mut renderer, &p))
        })
        .collect();
    let mut results = Vec::with_capacity(captures.len());
    let one = |step: &mut VisionStep, (t, frame): &(f64, Frame)| {
        let m = step.process(frame, *t).unwrap();
        let next = step.next_capture_t(*t, PERIOD_S);
        step.prepare(next).unwrap();
        // The time between two camera frames; the daemon's vision thread never waits.
        assert!(step.wait_prepared(Duration::from_secs(5)), "preparer stuck");
        assert!(step.prepared_indices().count() <= PREPARED_FRAMES);
        assert_eq!(step.registrars(), PREPARED_FRAMES + 2);
        m
    };
    // The frames before the first (paused at its reference time, as before a start).
    step.prepare(captures[0].0).unwrap();
    assert!(step.wait_prepared(Duration::from_secs(5)));
    // Warm-up: the first frame touches every path (and the channels' first blocking wait).
    results.push(one(&mut step, &captures[0]));
    let n = allocations(|| {
        for c in &captures[1..] {
            results.push(one(&mut step, c));
        }
    });
    assert_eq!(n, 0, "{n} allocations on the vision thread's side");
    assert_eq!(step.late_key_sets(), 0, "keys set on the latency path");
    // And the measurements are right: against the reference frames, ξ within 0.2 px.
    for ((t, _), m) in captures.iter().zip(&results) {
        assert!(m.relay > 0, "t = {t}: registered against the key");
        let mut p = pose(*t);
        p.0[0] += 0.0005;
        let d = (m.feature.xi_xy() - geometry::feature(&KEY, &p, F_PX).xi_xy()).norm();
        assert!(d < 0.2, "t = {t}: ξ off by {d} px");
    }
    step.stop_preparer();
}

#[test]
fn the_vision_step_holds_a_fixed_number_of_registrars_whatever_the_reference_length() {
    let mut renderer = renderer(SIZE, 1.0);
    let image = view(&mut renderer, &KEY, SIZE);
    let registrar = allocated_bytes(|| drop(Registrar::new(RegConfig::new(SIZE, SIZE)).unwrap()));
    let bytes = |seconds: f64| {
        let n = (seconds / PERIOD_S) as usize + 1;
        let frames = ReferenceFrames::new(SIZE, vec![image.clone(); n]).unwrap();
        let reference = Arc::new(reference(n, SIZE));
        let cfg = config("");
        let mut step = None;
        let b = allocated_bytes(|| step = Some(VisionStep::new(&cfg, reference, Some(frames))));
        assert_eq!(step.unwrap().unwrap().registrars(), PREPARED_FRAMES + 2);
        b
    };
    let (short, long) = (bytes(10.0), bytes(60.0));
    // For the module docs' figure at the shipped size.
    let registrar_256 = allocated_bytes(|| drop(Registrar::new(RegConfig::new(256, 256))));
    println!(
        "registrar {SIZE}²: {registrar} B (256²: {registrar_256} B); vision step, 10 s \
         reference: {short} B, 60 s: {long} B"
    );
    // Registrars only: the key frame's, the one in use and PREPARED_FRAMES spares (the slack,
    // for the pool's own vectors, is a thirtieth of one more registrar).
    let bound = (PREPARED_FRAMES as u64 + 2) * registrar + 64 * 1024;
    assert!(long <= bound, "{long} B > {bound} B");
    assert!(
        long.abs_diff(short) < 4096,
        "10 s: {short} B, 60 s: {long} B"
    );
}

#[test]
fn a_daemon_run_with_reference_frames_sets_no_key_late() {
    let (key_file, key) = vservo_testkit::link_key_file("prepared-frames");
    let mut sim = vservo_testkit::small_sim(key);
    sim.camera.width = SIZE;
    sim.camera.height = SIZE;
    let robot = Loopback::start(sim).unwrap();
    let addr = robot.addr();
    // Reference samples every 62.5 ms against 125 ms camera frames: a capture's reference frame
    // is two after the last one's, and the first capture after the start any of the three
    // after the key.
    let reference = vservo_testkit::still_reference_every(SIZE, 10.0, 0.0625);
    let mut renderer = renderer(SIZE, 0.0);
    let image = view(&mut renderer, &KEY, SIZE);
    let frames = ReferenceFrames::new(SIZE, vec![image; reference.len()]).unwrap();
    let cfg = vservo_testkit::in_process_config(
        SIZE,
        &addr.to_string(),
        &key_file,
        "start = \"immediate\"",
        "",
        "",
    );
    let handle = Daemon::start(
        cfg,
        Options {
            reference: Some(reference),
            frames: Some(frames),
            ..Options::default()
        },
    )
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(15);
    let mut running_since = None;
    while Instant::now() < deadline {
        let s = handle.controller().snapshot();
        if s.state == State::Running {
            let since = *running_since.get_or_insert_with(Instant::now);
            if since.elapsed() > Duration::from_secs(3) {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let summary = handle.shutdown().unwrap();
    robot.stop().unwrap();
    println!("{summary:?}");
    assert!(running_since.is_some(), "never started");
    assert!(summary.frames_processed >= 20, "{summary:?}");
    assert_eq!(summary.vision_errors, 0);
    assert_eq!(summary.late_key_sets, 0, "keys set on the latency path");
    // A still view registers confidently: after the first frame, every frame warm-starts.
    assert!(
        summary.warm_starts * 10 >= summary.frames_processed * 9,
        "{summary:?}"
    );
}

/// `vision.warm-start` (issue 16): frames registered from the previous frame's tracking error
/// measure what the full registration measures, and a frame after a jump away from the
/// prediction (a prior that is wrong) is still measured right, by the fallback.
#[test]
fn warm_started_frames_measure_what_full_registrations_measure_and_a_jump_falls_back() {
    let n_ref = 41; // 5 s
    let mut renderer = renderer(SIZE, 1.0);
    let images: Vec<Vec<u8>> = (0..n_ref)
        .map(|i| view(&mut renderer, &pose(i as f64 * PERIOD_S), SIZE))
        .collect();
    // A tracking error of 1 mm in X, and from capture 20 on a jump of 6 mm and 1.5 rad, which
    // no refinement from the previous error can follow.
    let truth = |i: u64| {
        let t = 0.5 + i as f64 * PERIOD_S;
        let mut p = pose(t);
        p.0[0] += 0.001;
        if i >= 20 {
            p.0[1] += 0.006;
            p.0[3] += 1.5;
        }
        (t, p)
    };
    let captures: Vec<(f64, Frame)> = (0..28u64)
        .map(|i| {
            let (t, p) = truth(i);
            (t, capture(i, &mut renderer, &p))
        })
        .collect();
    let measure = |extra: &str| {
        let frames = ReferenceFrames::new(SIZE, images.clone()).unwrap();
        let reference = Arc::new(reference(n_ref, SIZE));
        let mut step = VisionStep::new(&config(extra), reference, Some(frames)).unwrap();
        captures
            .iter()
            .map(|(t, frame)| {
                step.prepare(*t).unwrap();
                let before = step.warm_starts();
                let m = step.process(frame, *t).unwrap();
                (m, step.warm_starts() > before)
            })
            .unzip::<_, _, Vec<_>, Vec<_>>()
    };
    let (warm, from_prior) = measure("");
    let (cold, none) = measure("[vision]\nwarm-start = false\n");
    assert!(
        none.iter().all(|w| !w),
        "warm starts with warm-start = false"
    );
    // No prior for the first capture; the jump's prior is wrong, so that frame fell back.
    assert!(!from_prior[0] && !from_prior[20], "{from_prior:?}");
    let kept = from_prior.iter().filter(|&&w| w).count();
    assert!(
        kept >= 24,
        "{kept} of {} frames warm-started",
        from_prior.len()
    );
    for (i, (w, c)) in warm.iter().zip(&cold).enumerate() {
        let (_, p) = truth(i as u64);
        let want = geometry::feature(&KEY, &p, F_PX);
        let d = (w.feature.0 - c.feature.0).abs();
        assert!(
            d[0] < 0.02 && d[1] < 0.02 && d[2] < 1e-4 && d[3] < 1e-4,
            "capture {i}: warm {:?}, full {:?}",
            w.feature,
            c.feature
        );
        let e = (w.feature.xi_xy() - want.xi_xy()).norm();
        assert!(e < 0.2, "capture {i}: ξ off by {e} px ({:?})", w.feature);
        assert!(w.confidence >= vservo_vision::CONFIDENCE_THRESHOLD, "{w:?}");
    }
}

//! The vision inputs of the configuration (issue 14): `camera.calibration` undistorts every
//! frame's registration window before it is registered (frames of a plumb-bob lens measure
//! as the ideal camera's would), its fx is the focal length used; `vision.mask` reaches every
//! registrar; a bad file of either is a start-up error naming the key and the file, and a
//! frame the calibration does not fit is a bad frame, not a panic.

use std::path::Path;
use std::sync::Arc;

use sim_robot::render::{Camera, Renderer, Texture};
use vservo_control::geometry;
use vservo_daemon::Config;
use vservo_daemon::camera::Frame;
use vservo_daemon::error::{ConfigError, DaemonError};
use vservo_daemon::vision::{ReferenceFrames, VisionInputs, VisionStep};
use vservo_testkit::lens::{opencv_yaml, through_lens};
use vservo_vision::{Calibration, Lens};

mod common;
use common::{F_PX, KEY, pose, reference, renderer, view, wire};

/// The registration window, and the camera's frames (larger: the window is their centre).
const SIZE: usize = 128;
const W: usize = 176;
const H: usize = 144;

/// The test camera's calibration as OpenCV writes it: the ideal camera is sim-robot's
/// (fx = fy = F_PX, the principal point at the frame's centre), seen through a barrel lens.
fn yaml() -> String {
    opencv_yaml(W, H, F_PX, [-0.30, 0.09, 1.0e-03, -1.5e-03, 0.0])
}

fn config(extra: &str) -> Config {
    Config::parse(
        &format!("[reference]\nfile = \"r.csv\"\n[camera]\nsize-px = {SIZE}\n{extra}"),
        "test",
    )
    .unwrap()
}

/// The camera's `W x H` frame at pose `p` through the lens.
fn distorted_frame(ideal: &mut Renderer, cal: &Calibration, p: &vservo_control::Pose) -> Vec<u8> {
    let mut img = vec![0u8; W * H];
    ideal.render(&wire(p), &mut img);
    through_lens(&img, W, H, cal)
}

fn frame(seq: u64, width: usize, height: usize, pixels: Vec<u8>) -> Frame {
    Frame {
        seq,
        capture_us: 1,
        arrival_us: 1,
        width,
        height,
        pixels,
    }
}

/// The largest |ξxy| (px) and 1/κ (%) errors of `step` over camera frames at reference
/// times between the reference frames.
fn worst_error(step: &mut VisionStep, frames: &[(f64, Frame)]) -> (f64, f64) {
    frames
        .iter()
        .map(|(t, f)| {
            let m = step.process(f, *t).expect("registered");
            let truth = geometry::feature(&KEY, &pose(*t), F_PX);
            (
                (m.feature.xi_xy() - truth.xi_xy()).norm(),
                100.0 * (m.feature.inv_kappa() / truth.inv_kappa() - 1.0).abs(),
            )
        })
        .fold((0.0, 0.0), |a, b| (a.0.max(b.0), a.1.max(b.1)))
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

#[test]
fn a_calibrated_cameras_frames_are_undistorted_before_registration() {
    let dir = vservo_testkit::temp_dir("calibration");
    let cal_path = write(&dir, "camera.yaml", &yaml());
    let cal = Calibration::from_yaml(&yaml()).unwrap();
    // The reference frames are the ideal camera's (extracted from an undistorted video).
    let n_ref = 8;
    let mut ideal_small = renderer(SIZE, 1.0);
    let images = (0..n_ref)
        .map(|i| view(&mut ideal_small, &pose(i as f64 * 0.125), SIZE))
        .collect::<Vec<_>>();
    let mut ideal = Renderer::new(
        Camera {
            width: W,
            height: H,
            focal_px: F_PX,
            supersample: 1,
            noise_sigma: 1.0,
        },
        Texture::procedural(7),
        2,
    );
    let frames: Vec<(f64, Frame)> = (0..6)
        .map(|i| {
            let t = 0.06 + i as f64 * 0.125;
            (
                t,
                frame(i, W, H, distorted_frame(&mut ideal, &cal, &pose(t))),
            )
        })
        .collect();
    let run = |extra: &str| {
        let cfg = config(extra);
        let inputs = VisionInputs::load(&cfg).unwrap();
        let fx = inputs.fx;
        let refs = ReferenceFrames::new(SIZE, images.clone()).unwrap();
        let mut step =
            VisionStep::with_inputs(&cfg, Arc::new(reference(n_ref, SIZE)), Some(refs), inputs)
                .unwrap();
        (worst_error(&mut step, &frames), fx, step)
    };
    let (calibrated, fx, mut step) = run(&format!("calibration = {cal_path:?}\n"));
    let (raw, no_fx, _) = run("");
    println!(
        "worst |e_xy|, |e_scale|: calibrated {:.3} px, {:.3} %; the distorted crop {:.3} px, \
         {:.3} %",
        calibrated.0, calibrated.1, raw.0, raw.1
    );
    assert_eq!(fx, Some(F_PX));
    assert_eq!(no_fx, None);
    assert!(
        calibrated.0 < 0.1 && calibrated.1 < 0.05,
        "calibrated frames off by {calibrated:?}"
    );
    // The barrel lens shrinks the view toward its border: a scale error without the table.
    assert!(
        raw.1 > 3.0 * calibrated.1 && raw.1 > 0.1,
        "the lens should matter: {raw:?} without the calibration"
    );
    // A frame of another size than the calibration's is a bad frame (the vision thread turns
    // it into a NaN measurement, which stops the robot), and the next good one measures.
    let wrong = frame(99, W - 2, H, vec![128; (W - 2) * H]);
    let e = step.process(&wrong, 0.3).unwrap_err();
    assert!(matches!(e, DaemonError::Camera(_)), "{e}");
    assert!(e.to_string().contains("174x144"), "{e}");
    assert!(worst_error(&mut step, &frames[..1]).0 < 0.1);
}

#[test]
fn bad_calibration_and_mask_files_are_start_up_errors_naming_them() {
    let dir = vservo_testkit::temp_dir("vision-inputs");
    let load = |extra: &str| VisionInputs::load(&config(extra)).map(|_| ()).unwrap_err();
    let says = |e: &ConfigError, key: &str, what: &str| {
        let s = e.to_string();
        assert!(
            matches!(e, ConfigError::BadFile { .. }) && s.contains(key) && s.contains(what),
            "{s}"
        );
    };
    // A calibration without its image size (the remap table is built before the first frame),
    // one that is not a calibration, one for frames smaller than the window.
    let no_size = yaml()
        .lines()
        .filter(|l| !l.starts_with("image_"))
        .collect::<Vec<_>>()
        .join("\n");
    let p = write(&dir, "no-size.yaml", &no_size);
    says(
        &load(&format!("calibration = {p:?}\n")),
        "camera.calibration",
        "image size",
    );
    let p = write(&dir, "garbage.yaml", "not: a calibration\n");
    says(
        &load(&format!("calibration = {p:?}\n")),
        "camera.calibration",
        "garbage.yaml",
    );
    let small = yaml()
        .replace(&format!("image_width: {W}"), "image_width: 100")
        .replace(&format!("image_height: {H}"), "image_height: 100");
    let p = write(&dir, "small.yaml", &small);
    says(
        &load(&format!("calibration = {p:?}\n")),
        "camera.calibration",
        "smaller",
    );
    // A mask that is not an image, one smaller than the window.
    let p = write(&dir, "mask.png", "not a png");
    says(
        &load(&format!("[vision]\nmask = {p:?}\n")),
        "vision.mask",
        "not a readable image",
    );
    let small = dir.join("small.png");
    image::GrayImage::new(64, 64).save(&small).unwrap();
    says(
        &load(&format!(
            "[vision]\nmask = {:?}\n",
            small.display().to_string()
        )),
        "vision.mask",
        "smaller than the registration window",
    );
    // A mask that leaves less than a quarter of the view: refused when the registrars are
    // planned, so it did reach them.
    let full = dir.join("full.png");
    image::GrayImage::from_pixel(SIZE as u32, SIZE as u32, image::Luma([255]))
        .save(&full)
        .unwrap();
    let cfg = config(&format!(
        "[vision]\nmask = {:?}\n",
        full.display().to_string()
    ));
    let e = VisionStep::new(&cfg, Arc::new(reference(4, SIZE)), None).unwrap_err();
    assert!(
        matches!(&e, DaemonError::Config(ConfigError::BadFile { key, .. }) if key == "vision.mask"),
        "{e}"
    );
    // A missing file is found by the file check (`vservo run --check`) first.
    let r = write(&dir, "r.csv", "");
    let cfg = Config::parse(
        &format!("[reference]\nfile = {r:?}\n[vision]\nmask = \"/nonexistent/mask.png\"\n"),
        "test",
    )
    .unwrap();
    assert!(
        matches!(cfg.check_files(), Err(ConfigError::NoSuchFile { key, .. }) if key == "vision.mask")
    );
}

/// Issue 14: the daemon estimates the camera's tilt from the frames it registers (median of
/// the recent confident ones, with `camera.focal-length-px`): the realism bank's tilted mount
/// (2-5°) shows above the default `vision.max-tilt-deg`, an untilted one below.
#[test]
fn the_vision_step_estimates_the_mount_tilt_of_its_frames() {
    let Some(dir) = vservo_testkit::pairs::realism_bank() else {
        return;
    };
    let pairs = vservo_testkit::pairs::load(&dir);
    for (group, tilted) in [("tilt", true), ("illumination", false)] {
        let p = pairs.iter().find(|p| p.group == group).expect("pair");
        let cfg = Config::parse(
            &format!(
                "[reference]\nfile = \"r.csv\"\n[camera]\nsize-px = {}\nfocal-length-px = 300\n",
                p.w
            ),
            "test",
        )
        .unwrap();
        let refs = ReferenceFrames::new(p.w, vec![p.key.clone()]).unwrap();
        let mut step = VisionStep::new(&cfg, Arc::new(reference(1, p.w)), Some(refs)).unwrap();
        assert_eq!(step.update_tilt(), None, "no estimate before a frame");
        let m = step
            .process(&frame(1, p.w, p.h, p.cur.clone()), 0.0)
            .unwrap();
        let tilt = step.update_tilt();
        println!("{group}: confidence {:.3}, tilt {tilt:?}", m.confidence);
        let t = tilt.expect("a confident registration with motion shows a tilt");
        if tilted {
            assert!((1.5..=5.5).contains(&t), "{group}: {t}");
            assert!(t > cfg.vision.max_tilt_deg);
        } else {
            assert!(t < cfg.vision.max_tilt_deg, "{group}: {t}");
        }
    }
}

/// Issue 16: the registrars take the lens that the teaching video's extraction fixed (the
/// reference's `lens_k`, the same camera), none with `camera.calibration` (its frames are
/// undistorted), and estimate it in every registration when the reference has none; k is
/// scaled to this window when the reference's is another size; a `lens_k` beyond the
/// registration's reach is a start-up error naming the file and the key.
#[test]
fn the_references_lens_is_applied_unless_the_calibration_undistorts_the_frames() {
    let dir = vservo_testkit::temp_dir("lens");
    let cal_path = write(&dir, "camera.yaml", &yaml());
    let with_lens_of = |k: Option<f64>, window: usize| {
        let r = reference(4, window);
        let mut meta = r.metadata().clone();
        meta.lens_k = k;
        Arc::new(vservo_reference::Reference::new(meta, r.samples().to_vec()).unwrap())
    };
    let step_of = |extra: &str, k: Option<f64>, window: usize| {
        let cfg = config(extra);
        let inputs = VisionInputs::load(&cfg).unwrap();
        VisionStep::with_inputs(&cfg, with_lens_of(k, window), None, inputs)
    };
    let step = |extra: &str, k: Option<f64>| step_of(extra, k, SIZE);
    // k is relative to half the window: a reference extracted at twice this window's size
    // has a lens four times as strong in its terms.
    assert_eq!(
        step_of("", Some(0.04), 2 * SIZE).unwrap().lens(),
        Lens::Known(0.01)
    );
    let calibrated = format!("calibration = {cal_path:?}\n");
    assert_eq!(step("", Some(0.03)).unwrap().lens(), Lens::Known(0.03));
    assert_eq!(step("", None).unwrap().lens(), Lens::PerRegistration);
    assert_eq!(
        step(&calibrated, Some(0.03)).unwrap().lens(),
        Lens::Known(0.0)
    );
    for bad in [0.5, -0.3] {
        let e = step("", Some(bad)).unwrap_err();
        let named = matches!(&e, DaemonError::Config(ConfigError::BadFile { key, .. })
            if key == "reference.file");
        assert!(named, "{e}");
        let msg = e.to_string();
        assert!(msg.contains("lens_k") && msg.contains("r.csv"), "{msg}");
    }
}

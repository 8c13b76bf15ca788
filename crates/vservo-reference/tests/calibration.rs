//! `vservo extract --calibration` (issue 14): a teaching video through a plumb-bob lens,
//! extracted with the camera's calibration, gives the reference of the ideal camera; its fx
//! is the reference's focal length; a calibration of another frame size is an error naming
//! the frame, not a wrong reference.

use sim_robot::render::{Camera, Renderer, Texture};
use vservo_control::{Pose, geometry};
use vservo_reference::{ExtractConfig, Extractor, ReferenceError};
use vservo_testkit::lens::{opencv_yaml, through_lens};
use vservo_testkit::{F_PX, KEY, wire_pose};
use vservo_vision::{Calibration, ImageView};

const SIZE: usize = 128;
const W: usize = 176;
const H: usize = 144;

/// A short teaching motion: down by 8 %, a turn of 0.1 rad and a few millimetres sideways.
fn pose(i: usize) -> Pose {
    let s = i as f64 / 15.0;
    Pose::new(0.004 * s, -0.003 * s, 0.25 + 0.02 * s, 0.1 * s)
}

/// The worst |e_xy| (px) and |e_scale| (%) of an extraction of `frames` against the truth.
fn extract(
    frames: &[Vec<u8>],
    cal: Option<Calibration>,
) -> Result<(f64, f64, Option<f64>), ReferenceError> {
    let mut cfg = ExtractConfig::new(SIZE);
    cfg.calibration = cal;
    let mut ex = Extractor::new(cfg)?;
    for f in frames {
        ex.push(&ImageView::new(W, H, f).unwrap())?;
    }
    let out = ex.finish(None)?;
    let mut worst = (0.0f64, 0.0f64);
    for (i, s) in out.reference.samples().iter().enumerate() {
        let truth = geometry::feature(&KEY, &pose(i), F_PX);
        worst.0 = worst.0.max((s.xi.xi_xy() - truth.xi_xy()).norm());
        worst.1 = worst
            .1
            .max(100.0 * (s.xi.inv_kappa() / truth.inv_kappa() - 1.0).abs());
    }
    Ok((worst.0, worst.1, out.reference.metadata().focal_px))
}

#[test]
fn a_video_through_a_calibrated_lens_extracts_the_ideal_cameras_reference() {
    let cal =
        Calibration::from_yaml(&opencv_yaml(W, H, F_PX, [-0.3, 0.09, 1e-3, -1.5e-3, 0.0])).unwrap();
    let camera = Camera {
        width: W,
        height: H,
        focal_px: F_PX,
        supersample: 2,
        noise_sigma: 1.0,
    };
    let mut renderer = Renderer::new(camera, Texture::procedural(7), 3);
    let frames: Vec<Vec<u8>> = (0..16)
        .map(|i| {
            let mut img = vec![0u8; W * H];
            renderer.render(&wire_pose(&pose(i)), &mut img);
            through_lens(&img, W, H, &cal)
        })
        .collect();
    let (xy, scale, focal) = extract(&frames, Some(cal)).unwrap();
    let (raw_xy, raw_scale, raw_focal) = extract(&frames, None).unwrap();
    println!(
        "worst |e_xy|, |e_scale|: calibrated {xy:.3} px, {scale:.3} %; uncalibrated {raw_xy:.3} \
         px, {raw_scale:.3} %"
    );
    assert!(
        xy < 0.15 && scale < 0.1,
        "calibrated: {xy:.3} px, {scale:.3} %"
    );
    assert!(
        raw_xy + raw_scale > 3.0 * (xy + scale),
        "the lens should matter without the calibration: {raw_xy:.3} px, {raw_scale:.3} %"
    );
    assert_eq!((focal, raw_focal), (Some(F_PX), None));

    // A calibration made at another frame size: an error at the first frame, naming it.
    let other = Calibration::from_yaml(&opencv_yaml(640, 480, F_PX, [0.0; 5])).unwrap();
    let e = extract(&frames, Some(other)).unwrap_err();
    assert!(
        matches!(e, ReferenceError::Calibration { index: 0, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("640"), "{e}");
}

/// Frame times pushed by hand must increase: a repeated or backward time (a broken video's
/// timestamps) is an error naming the frame, not a reference with a zero interval.
#[test]
fn frame_times_that_do_not_increase_are_an_error_naming_the_frame() {
    let mut renderer = Renderer::new(
        Camera {
            width: SIZE,
            height: SIZE,
            focal_px: F_PX,
            supersample: 1,
            noise_sigma: 1.0,
        },
        Texture::procedural(7),
        3,
    );
    let mut frame = |i: usize| {
        let mut img = vec![0u8; SIZE * SIZE];
        renderer.render(&wire_pose(&pose(i)), &mut img);
        img
    };
    let mut ex = Extractor::new(ExtractConfig::new(SIZE)).unwrap();
    for (i, t) in [(0, 0.0), (1, 0.1)] {
        ex.push_at(&ImageView::new(SIZE, SIZE, &frame(i)).unwrap(), t)
            .unwrap();
    }
    for bad in [0.1, 0.05, f64::NAN] {
        let e = ex
            .push_at(&ImageView::new(SIZE, SIZE, &frame(2)).unwrap(), bad)
            .unwrap_err();
        assert!(
            matches!(e, ReferenceError::TimeNotIncreasing { index: 2, .. }),
            "{e}"
        );
    }
}

//! `vservo extract --calibration` (issue 14): a teaching video through a plumb-bob lens,
//! extracted with the camera's calibration, gives the reference of the ideal camera; its fx
//! is the reference's focal length; a calibration of another frame size is an error naming
//! the frame, not a wrong reference.

use sim_robot::render::{Camera, Renderer, Texture};
use vservo_control::{Pose, geometry};
use vservo_reference::extract::MAX_LENS_FRAMES;
use vservo_reference::{ExtractConfig, Extractor, ReferenceError};
use vservo_testkit::lens::{opencv_yaml, similarity_through_lens, through_lens};
use vservo_testkit::{F_PX, KEY, wire_pose};
use vservo_vision::{Calibration, Feature, ImageView};

const SIZE: usize = 128;
const W: usize = 176;
const H: usize = 144;

/// The `W x H` camera of the lens tests.
fn camera() -> Camera {
    Camera {
        width: W,
        height: H,
        focal_px: F_PX,
        supersample: 2,
        noise_sigma: 1.0,
    }
}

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
    extract_with(frames, cfg, |i| geometry::feature(&KEY, &pose(i), F_PX))
        .map(|(xy, scale, focal, _)| (xy, scale, focal))
}

/// An extraction's lens: the k fixed, the registrations it is the median of, the k stored.
type LensOutcome = (Option<f64>, usize, Option<f64>);

/// Worst |e_xy| (px) and |e_scale| (%) over the frames against `truth` (frame index → ξ), the
/// focal length stored and the extraction's (lens k, registrations it is the median of, the k
/// stored in the reference's metadata).
fn extract_with(
    frames: &[Vec<u8>],
    cfg: ExtractConfig,
    truth: impl Fn(usize) -> Feature,
) -> Result<(f64, f64, Option<f64>, LensOutcome), ReferenceError> {
    let mut ex = Extractor::new(cfg)?;
    for f in frames {
        ex.push(&ImageView::new(W, H, f).unwrap())?;
    }
    let out = ex.finish(None)?;
    let mut worst = (0.0f64, 0.0f64);
    for (i, s) in out.reference.samples().iter().enumerate() {
        let truth = truth(i);
        worst.0 = worst.0.max((s.xi.xi_xy() - truth.xi_xy()).norm());
        worst.1 = worst
            .1
            .max(100.0 * (s.xi.inv_kappa() / truth.inv_kappa() - 1.0).abs());
    }
    Ok((
        worst.0,
        worst.1,
        out.reference.metadata().focal_px,
        (
            out.lens_k,
            out.lens_estimates,
            out.reference.metadata().lens_k,
        ),
    ))
}

#[test]
fn a_video_through_a_calibrated_lens_extracts_the_ideal_cameras_reference() {
    let cal =
        Calibration::from_yaml(&opencv_yaml(W, H, F_PX, [-0.3, 0.09, 1e-3, -1.5e-3, 0.0])).unwrap();
    let mut renderer = Renderer::new(camera(), Texture::procedural(7), 3);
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

/// Issue 16: without a calibration, the lens's k is estimated with the first
/// `ExtractConfig::lens_frames` registrations that show it and then fixed for the video. Through
/// a plumb-bob lens (k1 = −1), the fixed k is the lens's (the registrar's model
/// `p·(1 + k·|p|²/R²)` is OpenCV's undistortion to first order, k ≈ −k1·(R/f)² = 0.0455 for the
/// 128² window; the fit over the view reads about 0.055), and the reference against the
/// similarity of the mapping through the lens is as accurate as with k estimated in every
/// registration, and more than without the lens term. With a calibration, k is 0 from the
/// start.
#[test]
fn an_uncalibrated_lens_is_fixed_after_the_first_frames_at_the_lenss_k() {
    let dist = [-1.0, 0.0, 0.0, 0.0, 0.0];
    let cal = Calibration::from_yaml(&opencv_yaml(W, H, F_PX, dist)).unwrap();
    let mut renderer = Renderer::new(camera(), Texture::procedural(11), 3);
    // Twice `pose`'s pace: the motion shows the lens from about frame 10 on.
    let pose = |i: usize| pose(2 * i);
    const FRAMES: usize = 32;
    let frames: Vec<Vec<u8>> = (0..FRAMES)
        .map(|i| {
            let mut img = vec![0u8; W * H];
            renderer.render(&wire_pose(&pose(i)), &mut img);
            through_lens(&img, W, H, &cal)
        })
        .collect();
    // The truth of an uncalibrated camera: the similarity of the mapping through the lens.
    let truth: Vec<Feature> = (0..frames.len())
        .map(|i| {
            similarity_through_lens(&cal, W, H, SIZE, &geometry::feature(&KEY, &pose(i), F_PX))
        })
        .collect();
    let run = |lens_frames: usize, radial: bool| {
        let mut cfg = ExtractConfig::new(SIZE);
        cfg.lens_frames = lens_frames;
        cfg.registration.radial_distortion = radial;
        extract_with(&frames, cfg, |i| truth[i]).unwrap()
    };
    let (xy, scale, _, (k, estimates, stored)) = run(8, true);
    let (every_xy, every_scale, _, every_lens) = run(0, true);
    let (plain_xy, plain_scale, _, _) = run(8, false);
    let expected = -dist[0] * (SIZE as f64 / 2.0 / F_PX).powi(2);
    println!(
        "lens fixed at k = {k:?} (median of {estimates}; expected ≈ {expected:.4}): worst \
         {xy:.3} px, {scale:.3} %; k in every registration {every_xy:.3} px, {every_scale:.3} %; \
         no lens term {plain_xy:.3} px, {plain_scale:.3} %"
    );
    let k = k.expect("the lens is fixed after the first frames");
    assert_eq!(
        (estimates, stored),
        (8, Some(k)),
        "fixed and stored for the daemon"
    );
    assert!(
        (k - expected).abs() < 0.25 * expected,
        "fixed k {k:.5}, the lens's ≈ {expected:.5}"
    );
    assert_eq!(every_lens, (None, 0, None));
    assert!(
        xy <= 1.2 * every_xy + 0.01 && scale <= 1.2 * every_scale + 0.01,
        "fixed lens {xy:.3} px, {scale:.3} % against {every_xy:.3} px, {every_scale:.3} %"
    );
    assert!(
        xy + scale < 0.5 * (plain_xy + plain_scale),
        "the lens term should matter: {xy:.3} px, {scale:.3} % against {plain_xy:.3} px, \
         {plain_scale:.3} % without it"
    );

    let mut too_many = ExtractConfig::new(SIZE);
    too_many.lens_frames = MAX_LENS_FRAMES + 1;
    let e = Extractor::new(too_many).unwrap_err();
    assert!(
        matches!(
            e,
            ReferenceError::BadConfig {
                what: "lens_frames",
                ..
            }
        ),
        "{e}"
    );

    let mut calibrated = ExtractConfig::new(SIZE);
    calibrated.calibration = Some(cal);
    let (.., lens) = extract_with(&frames, calibrated, |i| truth[i]).unwrap();
    assert_eq!(
        lens,
        (Some(0.0), 0, None),
        "undistorted frames have no lens left, and the calibration is the lens's record"
    );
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

//! Registration on self-rendered pairs (DESIGN §1 formula over a procedural texture), error
//! handling, and reuse of planned state.

mod util;

use proptest::prelude::*;
use util::{Texture, angle_diff, render};
use vservo_vision::yardstick::sinusoid_view;
use vservo_vision::{Config, ImageView, Registrar, Registration, VisionError};

const N: usize = 128;

fn registrar(n: usize) -> Registrar {
    Registrar::new(Config::new(n, n)).expect("plan")
}

fn register_pair(
    reg: &mut Registrar,
    tex: &Texture,
    xi: (f64, f64),
    inv_kappa: f64,
    theta: f64,
) -> vservo_vision::Registration {
    let n = reg.config().width;
    let key = render(tex, n, n, (0.0, 0.0), 1.0, 0.0, 1.0, 1);
    let cur = render(tex, n, n, xi, inv_kappa, theta, 1.0, 2);
    reg.set_key(&ImageView::new(n, n, &key).expect("view"))
        .expect("key");
    reg.register(&ImageView::new(n, n, &cur).expect("view"))
        .expect("register")
}

#[test]
fn known_translation_is_recovered_to_hundredths_of_a_pixel() {
    let tex = Texture::new(11);
    let mut reg = registrar(N);
    for &xi in &[(0.0, 0.0), (3.25, -7.5), (-19.6, 11.1), (0.4, 24.8)] {
        let r = register_pair(&mut reg, &tex, xi, 1.0, 0.0);
        let e = (r.feature.xi_x() - xi.0).hypot(r.feature.xi_y() - xi.1);
        assert!(e < 0.03, "xi {xi:?}: got {:?}, |e| = {e}", r.feature);
        assert!(r.feature.theta().abs() < 2e-4, "{:?}", r.feature);
        assert!(
            (r.feature.inv_kappa() - 1.0).abs() < 2e-4,
            "{:?}",
            r.feature
        );
        assert!(r.peak > 0.15, "peak {}", r.peak);
    }
}

/// The side of `vservo bench`'s pair.
const BENCH_N: usize = 256;

/// `vservo bench`'s pair (the key, and the view shifted by (4.7 %, −3 %) of N, zoomed by 1.12
/// and turned by 2.4 rad) registered under `cfg`, and its shift.
fn register_bench_pair(cfg: Config) -> (Registration, (f64, f64)) {
    let n = BENCH_N;
    let shift = (0.047 * n as f64, -0.03 * n as f64);
    let key = sinusoid_view(n, (0.0, 0.0), 1.0, 0.0);
    let cur = sinusoid_view(n, shift, 1.12, 2.4);
    let mut reg = Registrar::new(cfg).expect("plan");
    reg.set_key(&ImageView::new(n, n, &key).expect("view"))
        .expect("key");
    let r = reg
        .register(&ImageView::new(n, n, &cur).expect("view"))
        .expect("register");
    (r, shift)
}

/// `vservo bench`'s pair (issue 16), the fine level started from Algorithm 1's estimate (no
/// coarse level): 5 steps to the tolerance. Iteratively reweighted least squares all the way
/// took 6: its steps shrink only linearly near the solution, the fine level's Newton steps
/// (`NEWTON_NEAR_PX`) faster.
#[test]
fn the_bench_pair_converges_in_five_fine_steps_from_step_4() {
    let mut cfg = Config::new(BENCH_N, BENCH_N);
    cfg.refine_coarse_iterations = 0;
    let (r, shift) = register_bench_pair(cfg);
    let e = (r.feature.xi_x() - shift.0).hypot(r.feature.xi_y() - shift.1);
    assert!(e < 0.01, "|e_xy| {e} px: {:?}", r.feature);
    assert!(
        (r.feature.inv_kappa() / 1.12 - 1.0).abs() < 1e-4,
        "{:?}",
        r.feature
    );
    assert!(
        angle_diff(r.feature.theta(), 2.4).abs() < 1e-4,
        "{:?}",
        r.feature
    );
    assert!(
        r.refine_iterations <= 5,
        "{} refinement steps",
        r.refine_iterations
    );
}

/// The coarse level's own tolerance (`Config::refine_coarse_tolerance_px`, issue 16): on
/// `vservo bench`'s pair the coarse level's steps are 0.52, 0.046, 0.010 and 0.003 px of the
/// half level, so the default (0.02 of them) saves its fourth step, and the result is the one
/// the fine level's tolerance on both levels gives, within a thousandth of a pixel.
#[test]
fn the_coarse_level_stops_at_its_own_tolerance_with_the_same_result() {
    let run = |coarse_tolerance: f64| {
        let mut cfg = Config::new(BENCH_N, BENCH_N);
        cfg.refine_coarse_tolerance_px = coarse_tolerance;
        register_bench_pair(cfg)
    };
    let default = Config::new(BENCH_N, BENCH_N).refine_coarse_tolerance_px;
    let ((own, shift), (fine, _)) = (run(default), run(0.0));
    assert!(
        own.refine_iterations < fine.refine_iterations,
        "{} steps with the coarse level's tolerance, {} with the fine level's",
        own.refine_iterations,
        fine.refine_iterations
    );
    let (a, b) = (own.feature, fine.feature);
    assert!(
        (a.xi_x() - b.xi_x()).hypot(a.xi_y() - b.xi_y()) < 1e-3
            && (a.inv_kappa() / b.inv_kappa() - 1.0).abs() < 1e-5
            && angle_diff(a.theta(), b.theta()).abs() < 1e-5,
        "{a:?} against {b:?}"
    );
    assert!(
        (a.xi_x() - shift.0).hypot(a.xi_y() - shift.1) < 0.01,
        "{a:?}"
    );
}

#[test]
fn translation_only_poc_recovers_shift() {
    let tex = Texture::new(12);
    let mut reg = registrar(N);
    let key = render(&tex, N, N, (0.0, 0.0), 1.0, 0.0, 1.0, 1);
    reg.set_key(&ImageView::new(N, N, &key).expect("view"))
        .expect("key");
    for &xi in &[(5.3, -2.7), (-12.0, 8.45)] {
        let cur = render(&tex, N, N, xi, 1.0, 0.0, 1.0, 3);
        let t = reg
            .translate(&ImageView::new(N, N, &cur).expect("view"))
            .expect("poc");
        let e = (t.xi_x - xi.0).hypot(t.xi_y - xi.1);
        assert!(e < 0.1, "{xi:?} -> {t:?}");
        assert!(t.peak > 0.3);
    }
}

#[test]
fn rotation_and_scale_are_recovered_over_the_whole_circle() {
    let tex = Texture::new(13);
    let mut reg = registrar(N);
    for (i, &deg) in [
        -175.0f64, -120.0, -91.0, -45.0, -5.0, 10.0, 60.0, 95.0, 135.0, 179.0,
    ]
    .iter()
    .enumerate()
    {
        let inv_kappa = [0.82, 1.0, 1.2, 0.9, 1.1][i % 5];
        let xi = (8.0 * (i as f64 - 5.0) / 5.0, -6.0 + i as f64);
        let theta = deg.to_radians();
        let r = register_pair(&mut reg, &tex, xi, inv_kappa, theta);
        let et = angle_diff(r.feature.theta(), theta).to_degrees();
        let es = 100.0 * (r.feature.inv_kappa() / inv_kappa - 1.0);
        let exy = (r.feature.xi_x() - xi.0).hypot(r.feature.xi_y() - xi.1);
        assert!(et.abs() < 0.02, "θ {deg}°: e_θ {et}° ({:?})", r.feature);
        assert!(es.abs() < 0.05, "θ {deg}°: e_scale {es}%");
        assert!(exy < 0.05, "θ {deg}°: e_xy {exy} px");
        assert!(
            r.feature.theta() > -std::f64::consts::PI && r.feature.theta() <= std::f64::consts::PI
        );
    }
}

#[test]
fn theta_plus_pi_ambiguity_is_resolved_by_the_translation_peak_even_without_refinement() {
    let tex = Texture::new(14);
    let mut cfg = Config::new(N, N);
    cfg.refine_iterations = 0;
    let mut reg = Registrar::new(cfg).expect("plan");
    // Each θ and its θ+π twin have the same magnitude spectrum; only Step 4 tells them apart.
    for &deg in &[30.0f64, -150.0, 100.0, -80.0] {
        let theta = deg.to_radians();
        let r = register_pair(&mut reg, &tex, (4.0, -3.0), 1.05, theta);
        let et = angle_diff(r.feature.theta(), theta).to_degrees();
        assert!(
            et.abs() < 0.5,
            "θ {deg}°: got {}°",
            r.feature.theta().to_degrees()
        );
    }
}

/// `register_near` from a prior a frame away (θ 2° off, 1/κ 2 % off, 3 px off) lands where
/// `register` lands, with Step 4's peak; from a prior that is wrong (θ 90° off) it falls back
/// to `register` and still gives the right answer.
#[test]
fn register_near_from_a_nearby_prior_matches_register_and_a_wrong_prior_falls_back() {
    let tex = Texture::new(21);
    let mut reg = registrar(N);
    let key = render(&tex, N, N, (0.0, 0.0), 1.0, 0.0, 1.0, 1);
    reg.set_key(&ImageView::new(N, N, &key).expect("view"))
        .expect("key");
    for (i, &(xi, inv_kappa, deg)) in [
        ((3.5, -6.25), 1.08, 12.0f64),
        ((-14.0, 9.0), 0.9, -35.0),
        ((20.0, 17.5), 1.15, 170.0),
    ]
    .iter()
    .enumerate()
    {
        let theta = deg.to_radians();
        let cur = render(&tex, N, N, xi, inv_kappa, theta, 1.0, 10 + i as u64);
        let view = ImageView::new(N, N, &cur).expect("view");
        let full = reg.register(&view).expect("register");
        let prior = vservo_vision::Feature::new(
            xi.0 + 3.0,
            xi.1 - 2.0,
            inv_kappa * 1.02,
            theta + 2f64.to_radians(),
        );
        let near = reg.register_near(&view, &prior).expect("register_near");
        for (name, r) in [("register", &full), ("register_near", &near)] {
            let et = angle_diff(r.feature.theta(), theta).to_degrees();
            let es = 100.0 * (r.feature.inv_kappa() / inv_kappa - 1.0);
            let exy = (r.feature.xi_x() - xi.0).hypot(r.feature.xi_y() - xi.1);
            assert!(
                et.abs() < 0.02 && es.abs() < 0.05 && exy < 0.05,
                "{name} {xi:?} {inv_kappa} {deg}°: e_θ {et}°, e_scale {es} %, e_xy {exy} px"
            );
            assert!(r.confidence >= vservo_vision::CONFIDENCE_THRESHOLD, "{r:?}");
        }
        // The same minimum from either start, to the refinement's tolerance.
        let d = (near.feature.0 - full.feature.0).abs();
        assert!(
            d[0] < 0.01 && d[1] < 0.01 && d[2] < 1e-4 && d[3] < 1e-4,
            "{d:?}"
        );
        assert!(near.peak > 0.15 && near.rotation_peak == 0.0, "{near:?}");
        assert!(near.from_prior && !full.from_prior, "{near:?}");

        let wrong =
            vservo_vision::Feature::new(xi.0, xi.1, inv_kappa, theta + std::f64::consts::FRAC_PI_2);
        let fell_back = reg.register_near(&view, &wrong).expect("register_near");
        assert_eq!(
            fell_back.feature, full.feature,
            "{deg}°: the fallback is register"
        );
        assert!(!fell_back.from_prior);
        let unusable = vservo_vision::Feature::new(f64::NAN, 0.0, 1.0, 0.0);
        assert_eq!(
            reg.register_near(&view, &unusable).expect("nan prior"),
            full
        );
    }
}

#[test]
fn non_square_sizes_register() {
    let tex = Texture::new(15);
    let (w, h) = (72, 48);
    let mut reg = Registrar::new(Config::new(w, h)).expect("plan");
    let key = render(&tex, w, h, (0.0, 0.0), 1.0, 0.0, 0.5, 1);
    let cur = render(&tex, w, h, (2.5, -1.5), 1.03, 0.2, 0.5, 2);
    reg.set_key(&ImageView::new(w, h, &key).expect("view"))
        .expect("key");
    let r = reg
        .register(&ImageView::new(w, h, &cur).expect("view"))
        .expect("register");
    assert!(
        (r.feature.xi_x() - 2.5).abs() < 0.05 && (r.feature.xi_y() + 1.5).abs() < 0.05,
        "{r:?}"
    );
    assert!((r.feature.theta() - 0.2).abs() < 1e-3 && (r.feature.inv_kappa() - 1.03).abs() < 1e-3);
}

#[test]
fn centre_crop_of_a_larger_camera_image_matches_rendering_at_the_crop_size() {
    let tex = Texture::new(16);
    let big = render(&tex, 160, 150, (1.0, 2.0), 1.0, 0.1, 0.0, 1);
    let small = render(&tex, N, N, (1.0, 2.0), 1.0, 0.1, 0.0, 1);
    let view = ImageView::new(160, 150, &big).expect("view");
    // Even size differences keep the centre exact.
    let crop = view.centre_crop(N, N - 10).expect("crop");
    assert_eq!(crop.width(), N);
    let crop = view.centre_crop(N, N).expect("crop");
    for r in 0..N {
        assert_eq!(crop.row(r), &small[r * N..(r + 1) * N], "row {r}");
    }
    assert!(matches!(
        view.centre_crop(161, 10),
        Err(VisionError::CropTooLarge {
            crop_width: 161,
            ..
        })
    ));
}

#[test]
fn bad_inputs_give_typed_errors() {
    assert!(matches!(
        Registrar::new(Config::new(31, 64)),
        Err(VisionError::TooSmall {
            width: 31,
            height: 64,
            min: 32
        })
    ));
    // Above MAX_SIZE, before anything is allocated.
    assert!(matches!(
        Registrar::new(Config::new(64, vservo_vision::MAX_SIZE + 1)),
        Err(VisionError::BadConfig { what: "height", .. })
    ));
    let mut cfg = Config::new(64, 64);
    cfg.l_max = 64.0; // radius 64 bins: beyond the spectrum.
    assert!(matches!(
        Registrar::new(cfg),
        Err(VisionError::BadConfig { what: "l_max", .. })
    ));
    let mut cfg = Config::new(64, 64);
    cfg.translation_sigma_px = f64::NAN;
    assert!(matches!(
        Registrar::new(cfg),
        Err(VisionError::BadConfig { .. })
    ));
    for bad in [f64::NAN, -0.01] {
        let mut cfg = Config::new(64, 64);
        cfg.refine_coarse_tolerance_px = bad;
        assert!(matches!(
            Registrar::new(cfg),
            Err(VisionError::BadConfig {
                what: "refine_coarse_tolerance_px",
                ..
            })
        ));
    }
    // The band-pass's low-pass: NaN, negative, or wider than a tenth of the view.
    for bad in [f64::NAN, -1.0, 7.0] {
        let mut cfg = Config::new(64, 64);
        cfg.refine_lowpass_sigma_px = bad;
        assert!(matches!(
            Registrar::new(cfg),
            Err(VisionError::BadConfig {
                what: "refine_lowpass_sigma_px",
                ..
            })
        ));
    }

    let mut reg = registrar(64);
    let tex = Texture::new(17);
    let img = render(&tex, 64, 64, (0.0, 0.0), 1.0, 0.0, 1.0, 1);
    let view = ImageView::new(64, 64, &img).expect("view");
    assert!(matches!(reg.register(&view), Err(VisionError::NoKey)));
    assert!(matches!(reg.translate(&view), Err(VisionError::NoKey)));

    let flat = vec![77u8; 64 * 64];
    let flat_view = ImageView::new(64, 64, &flat).expect("view");
    assert!(matches!(
        reg.set_key(&flat_view),
        Err(VisionError::NoTexture { .. })
    ));
    assert!(!reg.has_key());
    reg.set_key(&view).expect("key");
    assert!(matches!(
        reg.register(&flat_view),
        Err(VisionError::NoTexture { .. })
    ));
    let black = vec![0u8; 64 * 64];
    assert!(matches!(
        reg.register(&ImageView::new(64, 64, &black).expect("view")),
        Err(VisionError::NoTexture { .. })
    ));

    let other = render(&tex, 64, 48, (0.0, 0.0), 1.0, 0.0, 1.0, 1);
    assert!(matches!(
        reg.register(&ImageView::new(64, 48, &other).expect("view")),
        Err(VisionError::SizeMismatch {
            expected_width: 64,
            expected_height: 64,
            width: 64,
            height: 48
        })
    ));
    assert!(matches!(
        ImageView::new(64, 64, &img[..100]),
        Err(VisionError::BufferTooShort {
            needed: 4096,
            len: 100,
            ..
        })
    ));
    assert!(matches!(
        ImageView::with_stride(64, 2, 10, &img),
        Err(VisionError::BadStride {
            width: 64,
            stride: 10
        })
    ));
    // The registrar still works after all that.
    assert!(reg.register(&view).is_ok());
}

#[test]
fn unrelated_images_give_a_low_peak() {
    let mut reg = registrar(N);
    let a = render(&Texture::new(18), N, N, (0.0, 0.0), 1.0, 0.0, 1.0, 1);
    let b = render(&Texture::new(19), N, N, (0.0, 0.0), 1.0, 0.0, 1.0, 2);
    reg.set_key(&ImageView::new(N, N, &a).expect("view"))
        .expect("key");
    let same = reg
        .register(&ImageView::new(N, N, &a).expect("view"))
        .expect("register");
    let other = reg
        .register(&ImageView::new(N, N, &b).expect("view"))
        .expect("register");
    assert!(same.peak > 0.9, "identical images: peak {}", same.peak);
    assert!(other.peak < 0.1, "unrelated images: peak {}", other.peak);
}

fn v(d: &[u8]) -> ImageView<'_> {
    ImageView::new(N, N, d).expect("view")
}

#[test]
fn dirty_scratch_reuse_gives_bit_identical_results() {
    let tex = Texture::new(20);
    let key = render(&tex, N, N, (0.0, 0.0), 1.0, 0.0, 1.0, 1);
    let c1 = render(&tex, N, N, (5.0, 3.0), 1.1, 2.5, 1.0, 2);
    let c2 = render(&tex, N, N, (-9.0, 1.0), 0.9, -0.4, 1.0, 3);
    let mut fresh = registrar(N);
    fresh.set_key(&v(&key)).expect("key");
    let first = fresh.register(&v(&c1)).expect("register");

    let mut used = registrar(N);
    used.set_key(&v(&c2)).expect("key");
    let _ = used.register(&v(&c1)).expect("register");
    used.set_key(&v(&key)).expect("key");
    let _ = used.register(&v(&c2)).expect("register");
    let _ = used.translate(&v(&c2)).expect("poc");
    let again = used.register(&v(&c1)).expect("register");
    assert_eq!(format!("{first:?}"), format!("{again:?}"));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Any bytes: an Ok result with finite numbers in range, or a typed error; never a panic.
    #[test]
    fn arbitrary_images_never_panic_or_give_nan(
        key in proptest::collection::vec(any::<u8>(), 32 * 40),
        cur in proptest::collection::vec(any::<u8>(), 32 * 40),
        flat_key in any::<bool>(),
    ) {
        let mut reg = Registrar::new(Config::new(32, 40)).expect("plan");
        let key = if flat_key { vec![key[0]; key.len()] } else { key };
        let k = ImageView::new(32, 40, &key).expect("view");
        if reg.set_key(&k).is_ok() {
            let r = reg.register(&ImageView::new(32, 40, &cur).expect("view"));
            if let Ok(r) = r {
                let f = r.feature;
                prop_assert!(f.xi_x().is_finite() && f.xi_y().is_finite());
                prop_assert!(f.inv_kappa().is_finite() && f.inv_kappa() > 0.0);
                prop_assert!(f.theta() > -std::f64::consts::PI && f.theta() <= std::f64::consts::PI);
                prop_assert!((0.0..=1.0).contains(&r.peak));
            } else {
                let no_texture = matches!(r, Err(VisionError::NoTexture { .. }));
                prop_assert!(no_texture, "unexpected error {:?}", r);
            }
        } else {
            prop_assert!(flat_key);
        }
    }
}

//! The mask of pixels to ignore (issue 14): a gripper fixed in the view breaks the registration
//! until it is masked.

mod util;

use util::{Texture, angle_diff, render};
use vservo_vision::{Config, ImageView, Registrar, Registration, VisionError};

const N: usize = 128;

/// A gripper: a dark jaw with bright ridges over the lower-left 45 % x 60 % of the view, the
/// same in every frame (it moves with the camera, not with the scene).
fn gripper(x: usize, y: usize) -> Option<u8> {
    (x < N * 45 / 100 && y > N * 40 / 100).then(|| if (x + y) % 12 < 3 { 250 } else { 10 })
}

fn with_gripper(mut img: Vec<u8>) -> Vec<u8> {
    for y in 0..N {
        for x in 0..N {
            if let Some(v) = gripper(x, y) {
                img[y * N + x] = v;
            }
        }
    }
    img
}

fn mask_image() -> Vec<u8> {
    // The mask covers the gripper and a 2 px margin.
    (0..N * N)
        .map(|i| {
            let (x, y) = (i % N, i / N);
            let near = (x.saturating_sub(2)..=(x + 2).min(N - 1)).any(|a| {
                (y.saturating_sub(2)..=(y + 2).min(N - 1)).any(|b| gripper(a, b).is_some())
            });
            if near { 255 } else { 0 }
        })
        .collect()
}

fn errors(r: &Registration, xi: (f64, f64), inv_kappa: f64, theta: f64) -> (f64, f64, f64) {
    (
        (r.feature.xi_x() - xi.0).hypot(r.feature.xi_y() - xi.1),
        100.0 * (r.feature.inv_kappa() / inv_kappa - 1.0),
        angle_diff(r.feature.theta(), theta).to_degrees(),
    )
}

#[test]
fn a_static_gripper_breaks_registration_unless_masked() {
    let tex = Texture::new(21);
    let (xi, inv_kappa, theta) = ((9.5, -6.25), 1.08, 0.6);
    let key = with_gripper(render(&tex, N, N, (0.0, 0.0), 1.0, 0.0, 1.0, 1));
    let cur = with_gripper(render(&tex, N, N, xi, inv_kappa, theta, 1.0, 2));
    let mut reg = Registrar::new(Config::new(N, N)).expect("plan");
    reg.set_key(&ImageView::new(N, N, &key).expect("view"))
        .expect("key");
    let cur_view = ImageView::new(N, N, &cur).expect("view");
    let unmasked = reg.register(&cur_view).expect("register");
    let (e_xy, e_s, e_t) = errors(&unmasked, xi, inv_kappa, theta);
    println!(
        "unmasked: e_xy {e_xy:.3} px, e_scale {e_s:+.3} %, e_theta {e_t:+.3} deg, confidence {:.3}",
        unmasked.confidence
    );
    assert!(
        e_xy > 1.0 || e_s.abs() > 1.0 || e_t.abs() > 0.5,
        "the gripper no longer breaks the unmasked registration; make it stronger"
    );

    let mask = mask_image();
    reg.set_mask(Some(&ImageView::new(N, N, &mask).expect("view")))
        .expect("mask");
    let masked = reg.register(&cur_view).expect("register");
    let (e_xy, e_s, e_t) = errors(&masked, xi, inv_kappa, theta);
    println!(
        "masked:   e_xy {e_xy:.3} px, e_scale {e_s:+.3} %, e_theta {e_t:+.3} deg, confidence {:.3}",
        masked.confidence
    );
    assert!(
        e_xy < 0.1 && e_s.abs() < 0.1 && e_t.abs() < 0.05,
        "{masked:?}"
    );
    assert!(masked.confidence >= vservo_vision::CONFIDENCE_THRESHOLD);

    // Clearing the mask restores the unmasked behaviour.
    reg.set_mask(None).expect("clear");
    let again = reg.register(&cur_view).expect("register");
    assert!((again.feature.xi_x() - unmasked.feature.xi_x()).abs() < 1e-9);
}

#[test]
fn a_bad_mask_is_refused() {
    let mut reg = Registrar::new(Config::new(N, N)).expect("plan");
    let small = vec![0u8; 64 * 64];
    assert!(matches!(
        reg.set_mask(Some(&ImageView::new(64, 64, &small).expect("view"))),
        Err(VisionError::SizeMismatch { .. })
    ));
    let full = vec![255u8; N * N];
    assert!(matches!(
        reg.set_mask(Some(&ImageView::new(N, N, &full).expect("view"))),
        Err(VisionError::MaskTooLarge { .. })
    ));
}

/// The translation-only POC with a mask: both its passes (the first at half resolution) window
/// the key with the mask's taper, so a gripper fixed in the view does not pull the shift to 0.
#[test]
fn a_masked_gripper_does_not_pull_the_translation_poc() {
    let tex = Texture::new(21);
    let xi = (9.5, -6.25);
    let key = with_gripper(render(&tex, N, N, (0.0, 0.0), 1.0, 0.0, 1.0, 1));
    let cur = with_gripper(render(&tex, N, N, xi, 1.0, 0.0, 1.0, 2));
    let mut reg = Registrar::new(Config::new(N, N)).expect("plan");
    reg.set_key(&ImageView::new(N, N, &key).expect("view"))
        .expect("key");
    let cur_view = ImageView::new(N, N, &cur).expect("view");
    let unmasked = reg.translate(&cur_view).expect("poc");
    let mask = mask_image();
    reg.set_mask(Some(&ImageView::new(N, N, &mask).expect("view")))
        .expect("mask");
    let masked = reg.translate(&cur_view).expect("poc");
    let e = |t: &vservo_vision::Translation| (t.xi_x - xi.0).hypot(t.xi_y - xi.1);
    println!(
        "translate: unmasked e_xy {:.3} px (peak {:.3}), masked {:.3} px (peak {:.3})",
        e(&unmasked),
        unmasked.peak,
        e(&masked),
        masked.peak
    );
    // Unmasked, the gripper pulls the shift toward 0 (11 px off); masked, 0.16 px.
    assert!(
        e(&unmasked) > 2.0,
        "the gripper no longer pulls the POC: {unmasked:?}"
    );
    assert!(e(&masked) < 0.3, "{masked:?}");
}

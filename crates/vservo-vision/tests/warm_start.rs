//! The warm start on the realism bank (issue 16; the confidence rule of issue 14):
//! `register_near` from a prior a frame's motion off the truth (1.5 px, 0.5 %, 0.5°) is as
//! good as `register`, and the mismatched pairs (the key of one photograph against the current
//! image of another, with the key pair's truth as the prior) are neither registered nor
//! trusted: a prior cannot talk the refinement into a confident wrong match. Skips with a
//! message when the bank is missing, except under `CI=true`.
//!
//! Measured (session 10, full bank): `register` 131, `register_near` 130 of 132. The start
//! moves the knife-edge pairs of `mixed` either way: r125 0.938 → 1.098 px (past the 1 px bound,
//! confidence 0.77, a near miss the confidence cannot tell, like r121's), r121 1.936 → 1.740,
//! r123 0.377 → 0.233, and r097 (tilt) 0.529 → 0.339 px; medians equal (0.0222 px). Session
//! 13 (occluded blocks left out): both 132 of 132, no failure of `register_near` trusted.
//! Held to: at most one pair fewer than `register` (the knife edge stays), no failure at or
//! above the threshold (issue 14's target), the median no worse than `register`'s.

mod util;

use util::{Texture, render};
use vservo_testkit::pairs::{self as banks, Pair, Scored};
use vservo_vision::{
    CONFIDENCE_THRESHOLD, Config, Feature, ImageView, NEAR_IDENTITY_PX, Registrar,
};

/// Failures of `register_near` scoring at or above the threshold, at most (issue 14's target).
const TRUSTED_FAILURES_TARGET: usize = 0;
/// Pairs `register_near` may lose against `register` (the knife-edge pairs; see above).
const KNIFE_EDGE_PAIRS: usize = 1;

/// The truth of `p` moved by about one video frame's worth of motion.
fn prior(p: &Pair) -> Feature {
    Feature::new(
        p.xi.0 + 1.5,
        p.xi.1 - 1.0,
        p.inv_kappa * 1.005,
        p.theta + 0.5f64.to_radians(),
    )
}

/// Scores `register` and `register_near` (from [`prior`]) on every pair.
fn both(pairs: &[Pair]) -> Vec<(Scored, Scored)> {
    banks::run_with(pairs, Config::new, |r, p, cur| {
        let full = r.register(cur).expect("register");
        let near = r.register_near(cur, &prior(p)).expect("register_near");
        (banks::score(p, &full), banks::score(p, &near))
    })
}

#[test]
fn register_near_is_as_good_as_register_and_a_prior_never_makes_a_mismatch_trusted() {
    let Some(dir) = banks::realism_bank() else {
        return;
    };
    let mut pairs = banks::load(&dir);
    // Mismatched pairs as in tests/confidence.rs, the prior from the key pair's truth.
    let mismatched = banks::mismatched(&pairs);
    assert!(!mismatched.is_empty(), "no mismatched pairs could be made");
    pairs.extend(mismatched);
    let scored = both(&pairs);
    let mut misses = Vec::new();
    let (mut full_ok, mut near_ok, mut trusted_failures) = (0, 0, 0);
    for (f, w) in &scored {
        if f.group == "mismatched" {
            if w.success || w.confidence >= CONFIDENCE_THRESHOLD {
                misses.push(format!(
                    "mismatched {} registered or trusted from a prior (confidence {:.4})",
                    w.id, w.confidence
                ));
            }
            continue;
        }
        full_ok += usize::from(f.success);
        near_ok += usize::from(w.success);
        trusted_failures += usize::from(!w.success && w.confidence >= CONFIDENCE_THRESHOLD);
        if (f.e_xy - w.e_xy).abs() > 0.05 || f.success != w.success {
            println!(
                "  {} ({}): register e_xy {:.3} px, confidence {:.3}; register_near e_xy {:.3} \
                 px, e_scale {:+.3} %, e_theta {:+.3}°, confidence {:.3}",
                f.id,
                f.group,
                f.e_xy,
                f.confidence,
                w.e_xy,
                w.e_scale_pct,
                w.e_theta_deg,
                w.confidence
            );
        }
    }
    if near_ok + KNIFE_EDGE_PAIRS < full_ok {
        misses.push(format!(
            "register_near: {near_ok} successes against register's {full_ok}"
        ));
    }
    let mut e_full: Vec<f64> = scored
        .iter()
        .filter(|(f, _)| f.group != "mismatched")
        .map(|(f, _)| f.e_xy)
        .collect();
    let mut e_near: Vec<f64> = scored
        .iter()
        .filter(|(f, _)| f.group != "mismatched")
        .map(|(_, w)| w.e_xy)
        .collect();
    let (med_full, med_near) = (banks::median(&mut e_full), banks::median(&mut e_near));
    println!(
        "realism bank: register {full_ok}, register_near {near_ok} of {} pairs succeed; \
         median |e_xy| {med_full:.4} / {med_near:.4} px; failures of register_near trusted: \
         {trusted_failures}",
        e_full.len(),
    );
    if trusted_failures > TRUSTED_FAILURES_TARGET {
        misses.push(format!(
            "{trusted_failures} failures of register_near at or above the threshold"
        ));
    }
    // The FFT's CPU-dependent rounding moves a median by far less than this.
    if med_near > med_full + 0.002 {
        misses.push(format!(
            "register_near's median |e_xy| {med_near:.4} px > register's {med_full:.4} px"
        ));
    }
    assert!(misses.is_empty(), "{}", misses.join("\n"));
}

/// A tracking loop's prior: a fraction of a pixel of rotation and scale at the corners, which
/// Step 4 of `register_near` leaves in the current image (`NEAR_IDENTITY_PX`). The result is
/// the registration from scratch's (which undoes its own log-polar estimate), and so is the
/// translation peak that the daemon's `lost-peak` and the extraction's relay rule read.
#[test]
fn a_prior_of_little_rotation_and_scale_registers_as_from_scratch() {
    const N: usize = 128;
    let tex = Texture::new(31);
    let mut reg = Registrar::new(Config::new(N, N)).expect("plan");
    let key = render(&tex, N, N, (0.0, 0.0), 1.0, 0.0, 1.0, 1);
    reg.set_key(&ImageView::new(N, N, &key).expect("view"))
        .expect("key");
    let half_diagonal = 0.5 * (N as f64).hypot(N as f64);
    // (ξ, 1/κ, θ) of the current image; the prior is 0.8 px and a little rotation off. The
    // first four move the corners by 0.05-0.36 px, the last four by 0.80-0.92 px (a tracking
    // error's rotation and scale settle at either, run by run).
    let cases = [
        ((3.2, -1.7), 1.0, 0.15f64.to_radians()),
        ((-6.4, 2.9), 1.004, 0.0),
        ((0.6, 4.1), 0.998, -0.1f64.to_radians()),
        ((-2.5, -5.3), 1.0, 0.0),
        ((3.2, -1.7), 1.0, 0.55f64.to_radians()),
        ((-6.4, 2.9), 1.009, 0.0),
        ((0.6, 4.1), 0.994, -0.4f64.to_radians()),
        ((-2.5, -5.3), 1.005, 0.45f64.to_radians()),
    ];
    for (k, &(xi, inv_kappa, theta)) in cases.iter().enumerate() {
        let cur = render(&tex, N, N, xi, inv_kappa, theta, 1.0, 2 + k as u64);
        let cur = ImageView::new(N, N, &cur).expect("view");
        let prior = Feature::new(
            xi.0 + 0.8,
            xi.1 - 0.4,
            inv_kappa,
            theta + 0.03f64.to_radians(),
        );
        let corner_px = unit_radius_move(&prior) * half_diagonal;
        assert!(
            corner_px < NEAR_IDENTITY_PX,
            "case {k}: the prior moves the corners by {corner_px:.3} px, not below {NEAR_IDENTITY_PX}"
        );
        let full = reg.register(&cur).expect("register");
        let near = reg.register_near(&cur, &prior).expect("register_near");
        assert!(
            near.from_prior,
            "case {k}: fell back to the full registration"
        );
        let (f, n) = (full.feature, near.feature);
        let d_xy = (f.xi_x() - n.xi_x()).hypot(f.xi_y() - n.xi_y());
        let e_xy = (n.xi_x() - xi.0).hypot(n.xi_y() - xi.1);
        assert!(d_xy < 0.01, "case {k}: ξ {n:?} against {f:?} from scratch");
        assert!(e_xy < 0.03, "case {k}: ξ {n:?} against the truth {xi:?}");
        assert!(
            (f.inv_kappa() - n.inv_kappa()).abs() < 1e-4,
            "case {k}: {n:?} / {f:?}"
        );
        assert!(
            (f.theta() - n.theta()).abs() < 1e-4,
            "case {k}: {n:?} / {f:?}"
        );
        assert!(
            (near.peak - full.peak).abs() < 0.03 * full.peak,
            "case {k}: peak {:.4} against {:.4} from scratch",
            near.peak,
            full.peak
        );
    }
}

/// |(1/κ)·e^{iθ} − 1|: what the prior's rotation and scale move a point at unit radius.
fn unit_radius_move(prior: &Feature) -> f64 {
    let (s, t) = (1.0 / prior.inv_kappa(), prior.theta());
    (s * t.cos() - 1.0).hypot(s * t.sin())
}

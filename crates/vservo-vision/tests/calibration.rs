//! Camera calibration (issue 14): images distorted by a known plumb-bob model register, once
//! undistorted through the calibration's remap table, as accurately as undistorted ones.

mod util;

use rand::{Rng, SeedableRng, rngs::StdRng};
use util::{Texture, angle_diff};
use vservo_vision::{Calibration, Config, ImageView, Lens, Registrar, Undistorter};

const N: usize = 256;

/// The calibration of the test camera, as OpenCV writes it.
const YAML: &str = "%YAML:1.0
---
image_width: 256
image_height: 256
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 300., 0., 127.5, 0., 302., 127.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.22, 0.06, 8.0e-04, -1.2e-03, 0. ]
";

/// Renders the view `img(p) = tex(ξ + inv_kappa·R(−θ)·p)` (DESIGN §1), seen through the lens
/// when `lens` is given: the distorted pixel `p_d` shows the ideal point `p` with
/// `distort(p) = p_d` (found by fixed-point iteration, as OpenCV's undistortPoints does).
fn view(
    tex: &Texture,
    xi: (f64, f64),
    inv_kappa: f64,
    theta: f64,
    lens: Option<&Calibration>,
    seed: u64,
) -> Vec<u8> {
    let mut rng = StdRng::seed_from_u64(seed);
    let (c, s) = (theta.cos(), theta.sin());
    let centre = (N as f64 - 1.0) / 2.0;
    let mut out = vec![0u8; N * N];
    for r in 0..N {
        for col in 0..N {
            let (mut u, mut v) = (col as f64, r as f64);
            if let Some(cal) = lens {
                let (tu, tv) = (u, v);
                for _ in 0..20 {
                    let (du, dv) = cal.distort(u, v);
                    u -= du - tu;
                    v -= dv - tv;
                }
            }
            let (u, v) = (u - centre, v - centre);
            let x = xi.0 + inv_kappa * (c * u + s * v);
            let y = xi.1 + inv_kappa * (-s * u + c * v);
            let (a, b): (f64, f64) = (rng.gen_range(1e-12..1.0), rng.gen_range(0.0..1.0));
            let noise = (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos();
            out[r * N + col] = (tex.at(x, y) + noise).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    0.5 * (v[(v.len() - 1) / 2] + v[v.len() / 2])
}

#[test]
fn distorted_images_register_as_accurately_as_undistorted_ones_once_calibrated() {
    let cal = Calibration::from_yaml(YAML).expect("calibration");
    let und = Undistorter::new(&cal, N, N).expect("remap table");
    let mut reg = Registrar::new(Config::new(N, N)).expect("plan");
    let motions = [
        ((12.5, -7.25), 1.06, 0.4),
        ((-20.0, 9.5), 0.93, -1.2),
        ((4.0, 18.0), 1.12, 2.6),
    ];
    let (mut ideal, mut calibrated, mut raw) = (Vec::new(), Vec::new(), Vec::new());
    let mut undistorted = vec![0u8; N * N];
    for (i, &(xi, inv_kappa, theta)) in motions.iter().enumerate() {
        let tex = Texture::new(40 + i as u64);
        let mut run = |key: &[u8], cur: &[u8]| {
            reg.set_key(&ImageView::new(N, N, key).expect("view"))
                .expect("key");
            let r = reg
                .register(&ImageView::new(N, N, cur).expect("view"))
                .expect("register");
            let e_xy = (r.feature.xi_x() - xi.0).hypot(r.feature.xi_y() - xi.1);
            let e_s = 100.0 * (r.feature.inv_kappa() / inv_kappa - 1.0);
            let e_t = angle_diff(r.feature.theta(), theta).to_degrees();
            (e_xy, e_s, e_t)
        };
        let key = view(&tex, (0.0, 0.0), 1.0, 0.0, None, 1);
        let cur = view(&tex, xi, inv_kappa, theta, None, 2);
        ideal.push(run(&key, &cur));
        let key_d = view(&tex, (0.0, 0.0), 1.0, 0.0, Some(&cal), 1);
        let cur_d = view(&tex, xi, inv_kappa, theta, Some(&cal), 2);
        raw.push(run(&key_d, &cur_d));
        und.undistort(
            &ImageView::new(N, N, &key_d).expect("view"),
            &mut undistorted,
        )
        .expect("undistort");
        let key_u = undistorted.clone();
        und.undistort(
            &ImageView::new(N, N, &cur_d).expect("view"),
            &mut undistorted,
        )
        .expect("undistort");
        calibrated.push(run(&key_u, &undistorted));
    }
    let summary = |name: &str, v: &[(f64, f64, f64)]| {
        let xy = median(v.iter().map(|e| e.0).collect());
        let s = median(v.iter().map(|e| e.1.abs()).collect());
        let t = median(v.iter().map(|e| e.2.abs()).collect());
        let worst = v.iter().map(|e| e.0).fold(0.0, f64::max);
        println!(
            "{name:<28} median |e_xy| {xy:.4} px (worst {worst:.3}), |e_scale| {s:.4} %, |e_theta| {t:.4} deg"
        );
        (xy, s, t, worst)
    };
    let a = summary("undistorted camera", &ideal);
    let b = summary("distorted, calibrated", &calibrated);
    let c = summary("distorted, no calibration", &raw);
    assert!(
        b.0 <= (2.0 * a.0).max(a.0 + 0.02) && b.3 < 0.2,
        "calibrated |e_xy| {:.4} px vs undistorted {:.4} px",
        b.0,
        a.0
    );
    assert!(
        b.1 <= (2.0 * a.1).max(a.1 + 0.02),
        "scale {:.4} % vs {:.4} %",
        b.1,
        a.1
    );
    assert!(
        b.2 <= (2.0 * a.2).max(a.2 + 0.01),
        "theta {:.4} deg vs {:.4} deg",
        b.2,
        a.2
    );
    // The lens matters: without the calibration the same pairs register worse.
    assert!(
        c.0 > b.0,
        "distortion should hurt the uncalibrated registration"
    );
}

/// The realism bank's lens: the ideal point of pixel `p` (centred) is
/// `U(p) = p·(1 + k·|p|²/128²)`.
fn undistort(k: f64, x: f64, y: f64) -> (f64, f64) {
    let s = 1.0 + k * (x * x + y * y) / (128.0 * 128.0);
    (x * s, y * s)
}

/// `U⁻¹`, by Newton's method on the radius to machine precision.
fn distort(k: f64, x: f64, y: f64) -> (f64, f64) {
    let a = k * (x * x + y * y) / (128.0 * 128.0);
    let mut s = 1.0;
    for _ in 0..30 {
        s -= (s + a * s * s * s - 1.0) / (1.0 + 3.0 * a * s * s);
    }
    (x * s, y * s)
}

#[test]
fn an_uncalibrated_radial_lens_is_estimated_with_the_homography() {
    // Both views through the same uncalibrated lens, k = ±0.05-0.07 (a 256² view's corner moves
    // by 6-9 px): key(q) = tex(U(q)), cur(p) = tex(ξ + (1/κ)·R(−θ)·U(p)). The truth is the
    // least-squares similarity of the true mapping p → q = U⁻¹(ξ + (1/κ)·R(−θ)·U(p)) over the
    // pixels both views see, as the realism bank defines it.
    let cases: [(f64, (f64, f64), f64, f64); 4] = [
        (0.06, (10.5, -6.0), 1.08, 0.7),
        (-0.05, (-14.0, 9.0), 0.92, -2.1),
        (0.07, (6.0, 15.5), 1.15, 2.9),
        (-0.07, (-8.0, -12.0), 0.87, 1.4),
    ];
    let centre = (N as f64 - 1.0) / 2.0;
    let mut with_lens = Vec::new();
    let mut without = Vec::new();
    let mut estimated = Registrar::new(Config::new(N, N)).expect("plan");
    let mut homography_only = Config::new(N, N);
    homography_only.radial_distortion = false;
    let mut plain = Registrar::new(homography_only).expect("plan");
    // The same lens known (`Registrar::set_lens`): applied to both views, not estimated.
    let mut known = Registrar::new(Config::new(N, N)).expect("plan");
    let mut with_known = Vec::new();
    let (mut known_steps, mut estimated_steps) = (0, 0);
    for bad in [f64::NAN, 0.5, -0.2] {
        let e = known
            .set_lens(Lens::Known(bad))
            .expect_err("beyond the reach");
        assert!(e.to_string().contains("lens k"), "{e}");
        assert_eq!(known.lens(), Lens::PerRegistration, "the setting is kept");
    }
    for (i, &(k, xi, inv_kappa, theta)) in cases.iter().enumerate() {
        let tex = Texture::new(60 + i as u64);
        let (c, s) = (theta.cos(), theta.sin());
        let map = |u: f64, v: f64| {
            let (uu, vu) = undistort(k, u, v);
            (
                xi.0 + inv_kappa * (c * uu + s * vu),
                xi.1 + inv_kappa * (-s * uu + c * vu),
            )
        };
        let mut rng = StdRng::seed_from_u64(7 + i as u64);
        let mut render = |f: &dyn Fn(f64, f64) -> (f64, f64)| -> Vec<u8> {
            let mut out = vec![0u8; N * N];
            for r in 0..N {
                for col in 0..N {
                    let (x, y) = f(col as f64 - centre, r as f64 - centre);
                    let noise: f64 = rng.gen_range(-1.0..1.0);
                    out[r * N + col] = (tex.at(x, y) + noise).round().clamp(0.0, 255.0) as u8;
                }
            }
            out
        };
        let key = render(&|u, v| undistort(k, u, v));
        let cur = render(&map);
        // The truth: q ≈ ξ' + a·p (complex a = (1/κ)e^{−iθ}) in least squares.
        let (mut n, mut sp, mut sq, mut spp) = (0.0, (0.0, 0.0), (0.0, 0.0), 0.0);
        let mut sqp = (0.0, 0.0);
        for r in (0..N).step_by(2) {
            for col in (0..N).step_by(2) {
                let (pu, pv) = (col as f64 - centre, r as f64 - centre);
                let (mx, my) = map(pu, pv);
                let (qu, qv) = distort(k, mx, my);
                if qu.abs() > centre || qv.abs() > centre {
                    continue;
                }
                n += 1.0;
                sp = (sp.0 + pu, sp.1 + pv);
                sq = (sq.0 + qu, sq.1 + qv);
                spp += pu * pu + pv * pv;
                // q · conj(p)
                sqp = (sqp.0 + qu * pu + qv * pv, sqp.1 + qv * pu - qu * pv);
            }
        }
        let (mp, mq) = ((sp.0 / n, sp.1 / n), (sq.0 / n, sq.1 / n));
        let var = spp / n - (mp.0 * mp.0 + mp.1 * mp.1);
        // a = (E[q p*] − E[q] E[p]*) / var
        let num = (
            sqp.0 / n - (mq.0 * mp.0 + mq.1 * mp.1),
            sqp.1 / n - (mq.1 * mp.0 - mq.0 * mp.1),
        );
        let a = (num.0 / var, num.1 / var);
        let truth_xi = (
            mq.0 - (a.0 * mp.0 - a.1 * mp.1),
            mq.1 - (a.0 * mp.1 + a.1 * mp.0),
        );
        let truth_ik = a.0.hypot(a.1);
        let truth_theta = -a.1.atan2(a.0);
        known.set_lens(Lens::Known(k)).expect("a lens within reach");
        for (reg, out) in [
            (&mut estimated, &mut with_lens),
            (&mut plain, &mut without),
            (&mut known, &mut with_known),
        ] {
            reg.set_key(&ImageView::new(N, N, &key).expect("view"))
                .expect("key");
            let r = reg
                .register(&ImageView::new(N, N, &cur).expect("view"))
                .expect("register");
            if reg.lens() == Lens::Known(k) {
                assert_eq!(r.lens_k, Some(k), "a known lens is applied, not estimated");
                known_steps += r.refine_iterations;
            } else if reg.config().radial_distortion {
                let est = r.lens_k.expect("the lens estimated");
                assert!((est - k).abs() < 0.1 * k.abs(), "k {est} against {k}");
                estimated_steps += r.refine_iterations;
            }
            let e_xy = (r.feature.xi_x() - truth_xi.0).hypot(r.feature.xi_y() - truth_xi.1);
            let e_s = 100.0 * (r.feature.inv_kappa() / truth_ik - 1.0);
            let e_t = angle_diff(r.feature.theta(), truth_theta).to_degrees();
            out.push((e_xy, e_s, e_t));
        }
    }
    let worst = |v: &[(f64, f64, f64)]| {
        v.iter().fold((0.0f64, 0.0f64, 0.0f64), |m, e| {
            (m.0.max(e.0), m.1.max(e.1.abs()), m.2.max(e.2.abs()))
        })
    };
    let (a, b, c) = (worst(&with_lens), worst(&without), worst(&with_known));
    println!(
        "radial lens estimated: worst |e_xy| {:.4} px, |e_scale| {:.4} %, |e_theta| {:.4} deg",
        a.0, a.1, a.2
    );
    println!(
        "radial lens known:     worst |e_xy| {:.4} px, |e_scale| {:.4} %, |e_theta| {:.4} deg; \
         refinement steps {known_steps} against {estimated_steps} estimating it",
        c.0, c.1, c.2
    );
    println!(
        "homography only:       worst |e_xy| {:.4} px, |e_scale| {:.4} %, |e_theta| {:.4} deg",
        b.0, b.1, b.2
    );
    // The clean bank's targets (|e_xy| ≤ 0.10 px at p95, scale ≤ 0.12 %, θ ≤ 0.05°) hold for
    // every pair; without the lens in the model they do not.
    assert!(
        a.0 < 0.1 && a.1 < 0.12 && a.2 < 0.05,
        "with the radial term: {a:?}"
    );
    assert!(
        c.0 < 0.1 && c.1 < 0.12 && c.2 < 0.05,
        "with the lens known: {c:?}"
    );
    assert!(
        b.0 > 2.0 * a.0.max(0.02),
        "the homography alone should be off under the lens: {b:?} vs {a:?}"
    );
}

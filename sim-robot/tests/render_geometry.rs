//! A frame rendered at one pose matches a frame rendered at another through the registration
//! formula of DESIGN.md §1: `g(p) ≈ f(ξxy + (1/κ)·R(-θ)·p)`.

use sim_robot::render::{Camera, Renderer, Texture};
use vservo_proto::Pose;

const N: usize = 128;

fn render(pose: &Pose) -> Vec<f32> {
    let camera = Camera {
        width: N,
        height: N,
        noise_sigma: 0.0,
        ..Camera::default()
    };
    let r = Renderer::new(camera, Texture::procedural(11), 0);
    let mut out = vec![0f32; N * N];
    r.render_exact(pose, &mut out);
    out
}

/// Bilinear sample of a row-major N×N image at centred coordinates (u, v).
fn sample(img: &[f32], u: f64, v: f64) -> Option<f64> {
    let c = u + (N as f64 - 1.0) / 2.0;
    let r = v + (N as f64 - 1.0) / 2.0;
    if c < 0.0 || r < 0.0 || c >= N as f64 - 1.0 || r >= N as f64 - 1.0 {
        return None;
    }
    let (c0, r0) = (c.floor() as usize, r.floor() as usize);
    let (fc, fr) = (c - c0 as f64, r - r0 as f64);
    let at = |rr: usize, cc: usize| f64::from(img[rr * N + cc]);
    Some(
        (at(r0, c0) * (1.0 - fc) + at(r0, c0 + 1) * fc) * (1.0 - fr)
            + (at(r0 + 1, c0) * (1.0 - fc) + at(r0 + 1, c0 + 1) * fc) * fr,
    )
}

/// RMS of g(p) - f(ξ + s·R(-θ)·(p + offset)) over the pixels that map inside f, relative to
/// the standard deviation of g.
fn relative_residual(
    f: &[f32],
    g: &[f32],
    xi: (f64, f64),
    inv_kappa: f64,
    theta: f64,
    offset: f64,
) -> f64 {
    let (s, c) = (-theta).sin_cos();
    let half = (N as f64 - 1.0) / 2.0;
    let (mut sum, mut n) = (0.0, 0usize);
    for r in 0..N {
        for col in 0..N {
            let (u, v) = (col as f64 - half + offset, r as f64 - half + offset);
            let qu = xi.0 + inv_kappa * (c * u - s * v);
            let qv = xi.1 + inv_kappa * (s * u + c * v);
            if let Some(fv) = sample(f, qu, qv) {
                sum += (f64::from(g[r * N + col]) - fv).powi(2);
                n += 1;
            }
        }
    }
    assert!(n > N * N / 3, "too little overlap: {n} pixels");
    let mean = g.iter().map(|&x| f64::from(x)).sum::<f64>() / g.len() as f64;
    let var = g
        .iter()
        .map(|&x| (f64::from(x) - mean).powi(2))
        .sum::<f64>()
        / g.len() as f64;
    (sum / n as f64).sqrt() / var.sqrt()
}

#[test]
fn rendered_views_obey_the_design_registration_formula() {
    let f_px = Camera::default().focal_px;
    let key = Pose {
        x: 0.010,
        y: -0.020,
        z: 0.25,
        theta: 0.3,
    };
    let cur = Pose {
        x: 0.016,
        y: -0.013,
        z: 0.27,
        theta: 0.55,
    };
    let (fk, gk) = (render(&key), render(&cur));
    // DESIGN.md §1.
    let (dx, dy) = (cur.x - key.x, cur.y - key.y);
    let (s0, c0) = (-key.theta).sin_cos();
    let k = f_px / key.z;
    let xi = (k * (c0 * dx - s0 * dy), k * (s0 * dx + c0 * dy));
    let inv_kappa = cur.z / key.z;
    let theta = key.theta - cur.theta;

    let right = relative_residual(&fk, &gk, xi, inv_kappa, theta, 0.0);
    // Controls that must be visibly worse: the paper's misprinted Z0/f, the opposite rotation,
    // and the N/2 pixel-centre mistake (half a pixel off).
    let misprint = relative_residual(
        &fk,
        &gk,
        (
            xi.0 * key.z / f_px * key.z / f_px,
            xi.1 * key.z / f_px * key.z / f_px,
        ),
        inv_kappa,
        theta,
        0.0,
    );
    let wrong_sign = relative_residual(&fk, &gk, xi, inv_kappa, -theta, 0.0);
    let half_pixel = relative_residual(&fk, &gk, xi, inv_kappa, theta, 0.5);
    println!(
        "relative residual: formula {right:.4}, Z0/f {misprint:.3}, -θ {wrong_sign:.3}, N/2 centre {half_pixel:.3}"
    );
    assert!(
        right < 0.05,
        "warp residual {right} of the image's standard deviation"
    );
    for (name, bad) in [("Z0/f", misprint), ("-θ", wrong_sign), ("N/2", half_pixel)] {
        assert!(
            bad > 3.0 * right,
            "{name} control {bad} not clearly worse than {right}"
        );
    }
}

//! Speed of the registration stages on 256x256 images, in one run (issue 3): a bare complex
//! f32 2-D FFT with rustfft (the yardstick), translation-only POC, the full registration
//! against a precomputed key, and the registration from a nearby prior (tracking; also with a
//! tracking loop's little rotation and scale, whose Step 4 needs no warp), each also with the
//! refinement on the strongest half of its sample grid.

#![allow(
    missing_docs,
    reason = "criterion's macros generate undocumented functions"
)]

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use vservo_vision::yardstick::{ComplexFft2, sinusoid_view};
use vservo_vision::{Config, ImageView, Registrar};

const N: usize = 256;

fn stages(c: &mut Criterion) {
    let key = sinusoid_view(N, (0.0, 0.0), 1.0, 0.0);
    let shifted = sinusoid_view(N, (12.3, -7.8), 1.0, 0.0);
    let similar = sinusoid_view(N, (12.3, -7.8), 1.12, 2.4);

    let mut fft = ComplexFft2::new(N, N);
    c.bench_function("fft2_complex_f32_256", |b| {
        b.iter(|| black_box(fft.process()))
    });

    let mut reg = Registrar::new(Config::new(N, N)).expect("plan");
    reg.set_key(&ImageView::new(N, N, &key).expect("view"))
        .expect("key");
    let shifted = ImageView::new(N, N, &shifted).expect("view");
    let similar = ImageView::new(N, N, &similar).expect("view");
    c.bench_function("poc_translation_256", |b| {
        b.iter(|| reg.translate(black_box(&shifted)).expect("poc"))
    });
    c.bench_function("register_full_256", |b| {
        b.iter(|| reg.register(black_box(&similar)).expect("register"))
    });
    // Tracking: the same pair from the previous frame's result (θ 0.5°, 1/κ 0.5 %, 1 px off).
    let prior = {
        let f = reg.register(&similar).expect("register").feature;
        vservo_vision::Feature::new(
            f.xi_x() + 1.0,
            f.xi_y() - 0.5,
            f.inv_kappa() * 1.005,
            f.theta() + 0.5f64.to_radians(),
        )
    };
    c.bench_function("register_near_256", |b| {
        b.iter(|| {
            reg.register_near(black_box(&similar), black_box(&prior))
                .expect("register_near")
        })
    });
    // A tracking loop's pair: 0.1° and 0.1 % of rotation and scale (0.35 px at the corners,
    // below NEAR_IDENTITY_PX: Step 4 without its warp), the prior 1 px off.
    let small = sinusoid_view(N, (3.1, -2.2), 1.001, 0.1f64.to_radians());
    let small = ImageView::new(N, N, &small).expect("view");
    let small_prior = prior_off(&mut reg, &small);
    c.bench_function("register_near_256_small_motion", |b| {
        b.iter(|| {
            reg.register_near(black_box(&small), black_box(&small_prior))
                .expect("register_near")
        })
    });
    // The daemon's other settled tracking error: 0.19° (0.60 px at the corners, still below
    // NEAR_IDENTITY_PX), the prior 1 px off.
    let settled = sinusoid_view(N, (3.1, -2.2), 1.0, 0.19f64.to_radians());
    let settled = ImageView::new(N, N, &settled).expect("view");
    let settled_prior = prior_off(&mut reg, &settled);
    c.bench_function("register_near_256_settled", |b| {
        b.iter(|| {
            reg.register_near(black_box(&settled), black_box(&settled_prior))
                .expect("register_near")
        })
    });
    // The refinement on its whole sample grid (Config::refine_gradient_fraction = 1), against
    // the default strongest half of each block in the same run.
    let mut cfg = Config::new(N, N);
    cfg.refine_gradient_fraction = 1.0;
    let mut whole = Registrar::new(cfg).expect("plan");
    whole
        .set_key(&ImageView::new(N, N, &key).expect("view"))
        .expect("key");
    c.bench_function("register_full_256_whole_grid", |b| {
        b.iter(|| whole.register(black_box(&similar)).expect("register"))
    });
    c.bench_function("register_near_256_whole_grid", |b| {
        b.iter(|| {
            whole
                .register_near(black_box(&similar), black_box(&prior))
                .expect("register_near")
        })
    });
    let mut cfg = Config::new(N, N);
    cfg.refine_iterations = 0;
    let mut poc_only = Registrar::new(cfg).expect("plan");
    poc_only
        .set_key(&ImageView::new(N, N, &key).expect("view"))
        .expect("key");
    c.bench_function("register_poc_only_256", |b| {
        b.iter(|| poc_only.register(black_box(&similar)).expect("register"))
    });
}

/// A tracking loop's prior for `img`: its registration's rotation and scale, the translation
/// 1.1 px off.
fn prior_off(reg: &mut Registrar, img: &ImageView<'_>) -> vservo_vision::Feature {
    let f = reg.register(img).expect("register").feature;
    vservo_vision::Feature::new(f.xi_x() + 1.0, f.xi_y() - 0.5, f.inv_kappa(), f.theta())
}

criterion_group! {
    name = benches;
    config = Criterion::default();
    targets = stages
}
criterion_main!(benches);

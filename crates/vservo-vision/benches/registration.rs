//! Speed of the registration stages on 256x256 images, in one run (issue 3): a bare complex
//! f32 2-D FFT with rustfft (the yardstick), translation-only POC, and the full registration
//! against a precomputed key.

#![allow(
    missing_docs,
    reason = "criterion's macros generate undocumented functions"
)]

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use vservo_vision::yardstick::ComplexFft2;
use vservo_vision::{Config, ImageView, Registrar};

const N: usize = 256;

/// A smooth procedural texture (sum of sinusoids), sampled with the DESIGN §1 formula.
fn render(xi: (f64, f64), inv_kappa: f64, theta: f64) -> Vec<u8> {
    let waves: Vec<(f64, f64, f64, f64)> = (0..60)
        .map(|i| {
            let i = f64::from(i);
            let f = 0.01 + 0.29 * ((i * 0.618_034).fract());
            let a = i * 2.399_963;
            (f * a.cos(), f * a.sin(), i * 1.7, 6.0 * (0.01 / f).sqrt())
        })
        .collect();
    let (c, s) = (theta.cos(), theta.sin());
    let mut out = vec![0u8; N * N];
    for r in 0..N {
        for col in 0..N {
            let u = col as f64 - (N as f64 - 1.0) / 2.0;
            let v = r as f64 - (N as f64 - 1.0) / 2.0;
            let x = xi.0 + inv_kappa * (c * u + s * v);
            let y = xi.1 + inv_kappa * (-s * u + c * v);
            let val: f64 = waves
                .iter()
                .map(|&(fx, fy, ph, a)| a * (std::f64::consts::TAU * (fx * x + fy * y) + ph).sin())
                .sum();
            out[r * N + col] = (128.0 + val).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

fn stages(c: &mut Criterion) {
    let key = render((0.0, 0.0), 1.0, 0.0);
    let shifted = render((12.3, -7.8), 1.0, 0.0);
    let similar = render((12.3, -7.8), 1.12, 2.4);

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

criterion_group! {
    name = benches;
    config = Criterion::default();
    targets = stages
}
criterion_main!(benches);

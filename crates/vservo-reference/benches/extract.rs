//! Extraction throughput at 256x256 on one thread: the registration alone next to the whole
//! extraction per frame (crop, registration, relay bookkeeping), so one run shows that
//! extraction is bounded by registration; the whole extraction with and without the warm
//! start (`ExtractConfig::warm_start`), and with the lens estimated in every registration
//! instead of fixed after the first frames (`ExtractConfig::lens_frames` 0), in the same run.
//! Frames are the bank's spiral (VSERVO_BANK) decoded once up front, so file decoding is not
//! part of any figure.

#![allow(
    missing_docs,
    reason = "criterion's macros generate undocumented functions"
)]

use std::path::{Path, PathBuf};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use vservo_reference::{ExtractConfig, Extractor, FrameSource, GrayFrame};
use vservo_vision::{Config, Registrar};

fn frames() -> Vec<GrayFrame> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let bank =
        std::env::var_os("VSERVO_BANK").map_or_else(|| root.join("testdata/bank"), PathBuf::from);
    let dir = bank.join("videos/spiral");
    let mut src = FrameSource::open(&dir)
        .unwrap_or_else(|e| panic!("bank spiral not found ({e}); set VSERVO_BANK"));
    let mut out = Vec::new();
    let mut f = GrayFrame::default();
    while src.next_frame(&mut f).expect("frame") {
        out.push(f.clone());
    }
    out
}

fn bench(c: &mut Criterion) {
    let frames = frames();
    let n = frames.len() as u64;
    let mut g = c.benchmark_group("extract_256");
    g.sample_size(10);
    g.throughput(Throughput::Elements(n - 1));
    let mut reg = Registrar::new(Config::new(256, 256)).expect("plan");
    reg.set_key(&frames[0].view().expect("view")).expect("key");
    g.bench_function("registration_only", |b| {
        b.iter(|| {
            for f in &frames[1..] {
                std::hint::black_box(reg.register(&f.view().expect("view")).expect("register"));
            }
        });
    });
    g.throughput(Throughput::Elements(n));
    let mut full = ExtractConfig::default();
    full.warm_start = false;
    let mut lens_every = ExtractConfig::default();
    lens_every.lens_frames = 0;
    for (name, cfg) in [
        ("whole_extraction", ExtractConfig::default()),
        ("whole_extraction_without_warm_start", full),
        ("whole_extraction_lens_in_every_registration", lens_every),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut ex = Extractor::new(cfg.clone()).expect("plan");
                for f in &frames {
                    ex.push(&f.view().expect("view")).expect("push");
                }
                std::hint::black_box(ex.finish(None).expect("finish"))
            });
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

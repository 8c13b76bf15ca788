//! Measures the relay rules on the bank: maximum ξ errors of the spiral and long videos for a
//! range of relay thresholds, with and without the overlap and jump rules. This is how the
//! default threshold was chosen.
//!
//! `cargo run --release -p vservo-reference --example sweep [BANK]`

use std::path::{Path, PathBuf};

use vservo_reference::{ExtractConfig, Extractor, FrameSource, GrayFrame};

fn truth(video: &Path) -> Vec<[f64; 4]> {
    let text = std::fs::read_to_string(video.join("truth.csv")).expect("truth.csv");
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().expect("number")).collect();
            [v[6], v[7], v[8], v[9]]
        })
        .collect()
}

fn run(frames: &[GrayFrame], truth: &[[f64; 4]], cfg: ExtractConfig) -> String {
    let mut ex = Extractor::new(cfg).expect("config");
    for f in frames {
        if let Err(e) = ex.push(&f.view().expect("view")) {
            return format!("failed: {e}");
        }
    }
    let relays = ex.config().relay_threshold;
    let out = ex.finish(None).expect("finish");
    let (mut exy, mut es, mut et) = (0.0f64, 0.0f64, 0.0f64);
    for (s, t) in out.reference.samples().iter().zip(truth) {
        let x = &s.xi.0;
        exy = exy.max((x[0] - t[0]).hypot(x[1] - t[1]));
        es = es.max(((x[2] / t[2] - 1.0) * 100.0).abs());
        et = et.max((x[3] - t[3]).to_degrees().abs());
    }
    let _ = relays;
    format!(
        "{exy:7.3} px {es:6.3} % {et:6.3} deg  relays {:3}  min peak {:.3}",
        out.relays.len(),
        out.reference
            .samples()
            .iter()
            .map(|s| s.peak)
            .fold(1.0, f64::min)
    )
}

fn main() {
    let bank = std::env::args()
        .nth(1)
        .map_or_else(|| PathBuf::from("../shared/bank"), PathBuf::from);
    for name in ["spiral", "long"] {
        let dir = bank.join("videos").join(name);
        let truth = truth(&dir);
        let mut src = FrameSource::open(&dir).expect("open");
        let mut frames = Vec::new();
        let mut f = GrayFrame::default();
        while src.next_frame(&mut f).expect("frame") {
            frames.push(f.clone());
        }
        println!("== {name}");
        println!(
            "naive chain          {}",
            run(&frames, &truth, ExtractConfig::default().naive_chain())
        );
        for th in [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7] {
            let mut c = ExtractConfig::default();
            c.relay_threshold = th;
            c.max_jump_px = f64::INFINITY;
            let plain = run(&frames, &truth, c.clone());
            c.max_jump_px = 8.0;
            let jump = run(&frames, &truth, c.clone());
            c.min_overlap = 0.5;
            let both = run(&frames, &truth, c);
            println!("threshold {th:4.2} peak only  {plain}");
            println!("               + jump 8px {jump}");
            println!("          + overlap 0.5   {both}");
        }
    }
}

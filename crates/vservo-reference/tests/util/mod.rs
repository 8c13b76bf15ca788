//! Shared helpers of the reference crate's integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use vservo_reference::{
    ExtractConfig, Extraction, Extractor, FrameSource, GrayFrame, ReferenceError,
};

/// The bank: `$VSERVO_BANK`, default `../shared/bank` relative to the workspace root. Panics
/// with a clear message when it is missing (these tests never skip).
pub fn bank() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let p =
        std::env::var_os("VSERVO_BANK").map_or_else(|| root.join("../shared/bank"), PathBuf::from);
    assert!(
        p.join("videos/spiral/truth.csv").is_file(),
        "test bank not found at {} (set VSERVO_BANK to the folder holding videos/spiral/truth.csv)",
        p.display()
    );
    p
}

/// One truth row: (xi_x, xi_y, inv_kappa, theta_rad).
pub fn truth(video: &Path) -> Vec<[f64; 4]> {
    let text = std::fs::read_to_string(video.join("truth.csv")).expect("truth.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let c = [col("xi_x"), col("xi_y"), col("inv_kappa"), col("theta_rad")];
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            [v[c[0]], v[c[1]], v[c[2]], v[c[3]]]
        })
        .collect()
}

/// Runs an extraction over every frame of `path`.
pub fn extract(path: &Path, cfg: ExtractConfig) -> Result<Extraction, ReferenceError> {
    let mut src = FrameSource::open(path)?;
    let mut ex = Extractor::new(cfg)?;
    let mut frame = GrayFrame::default();
    while src.next_frame(&mut frame)? {
        ex.push(&frame.view().unwrap())?;
    }
    ex.finish(Some(path.display().to_string()))
}

/// Maximum errors against the truth: (|e_xy| px, |e_scale| %, |e_theta| deg), and the frame
/// index of the worst |e_xy|.
#[derive(Debug, Clone, Copy)]
pub struct MaxErr {
    pub xy_px: f64,
    pub scale_pct: f64,
    pub theta_deg: f64,
    pub worst_xy_frame: usize,
}

pub fn max_errors(ex: &Extraction, truth: &[[f64; 4]]) -> MaxErr {
    let s = ex.reference.samples();
    assert_eq!(s.len(), truth.len(), "frame count differs from truth.csv");
    let mut m = MaxErr {
        xy_px: 0.0,
        scale_pct: 0.0,
        theta_deg: 0.0,
        worst_xy_frame: 0,
    };
    for (i, (a, t)) in s.iter().zip(truth).enumerate() {
        let x = &a.xi.0;
        let exy = (x[0] - t[0]).hypot(x[1] - t[1]);
        if exy > m.xy_px {
            m.xy_px = exy;
            m.worst_xy_frame = i;
        }
        m.scale_pct = m.scale_pct.max(((x[2] / t[2] - 1.0) * 100.0).abs());
        // θ is unwrapped on both sides: compare without wrapping, so a 2π slip counts.
        m.theta_deg = m.theta_deg.max((x[3] - t[3]).to_degrees().abs());
    }
    m
}

//! Frames seen through a calibrated lens, for the calibration tests of the daemon and the
//! extraction.

use vservo_vision::Calibration;

/// The `w x h` image `ideal` (the ideal pinhole camera's) as the lens of `cal` shows it:
/// distorted pixel `p_d` shows the ideal image at `p` with `cal.distort(p) = p_d` (found by
/// fixed-point iteration, as OpenCV's undistortPoints does), sampled bilinearly.
pub fn through_lens(ideal: &[u8], w: usize, h: usize, cal: &Calibration) -> Vec<u8> {
    let at = |x: f64, y: f64| {
        let (x, y) = (x.clamp(0.0, (w - 1) as f64), y.clamp(0.0, (h - 1) as f64));
        let (ix, iy) = ((x as usize).min(w - 2), (y as usize).min(h - 2));
        let (tx, ty) = (x - ix as f64, y - iy as f64);
        let v = |c: usize, r: usize| f64::from(ideal[r * w + c]);
        let top = v(ix, iy) + tx * (v(ix + 1, iy) - v(ix, iy));
        let bot = v(ix, iy + 1) + tx * (v(ix + 1, iy + 1) - v(ix, iy + 1));
        top + ty * (bot - top)
    };
    let mut out = vec![0u8; w * h];
    for r in 0..h {
        for c in 0..w {
            let (tu, tv) = (c as f64, r as f64);
            let (mut u, mut v) = (tu, tv);
            for _ in 0..30 {
                let (du, dv) = cal.distort(u, v);
                u -= du - tu;
                v -= dv - tv;
            }
            out[r * w + c] = at(u, v).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// An OpenCV calibration file of a `w x h` camera with focal length `f` px, the principal
/// point at the frame's centre, and the plumb-bob coefficients `dist` (k1, k2, p1, p2, k3).
pub fn opencv_yaml(w: usize, h: usize, f: f64, dist: [f64; 5]) -> String {
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let d = dist.map(|v| format!("{v:e}")).join(", ");
    format!(
        "%YAML:1.0\n---\nimage_width: {w}\nimage_height: {h}\ncamera_matrix: !!opencv-matrix\n   \
         rows: 3\n   cols: 3\n   dt: d\n   data: [ {f}, 0., {cx}, 0., {f}, {cy}, 0., 0., 1. ]\n\
         distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   \
         data: [ {d} ]\n"
    )
}

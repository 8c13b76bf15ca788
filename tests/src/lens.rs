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

/// The truth of an uncalibrated registration through the lens of `cal`: the least-squares
/// similarity (as a feature ξ, DESIGN.md §1) of the true mapping from the current frame's
/// centred `n x n` window into the key's, over the window's pixels (every second one) whose
/// image lies inside the key's window, as the realism bank defines it. `ideal` is the ideal
/// pinhole cameras' feature (current → key, centred pixels); both frames are `w x h` with the
/// principal point at their centre, as [`opencv_yaml`] writes it.
pub fn similarity_through_lens(
    cal: &Calibration,
    w: usize,
    h: usize,
    n: usize,
    ideal: &vservo_vision::Feature,
) -> vservo_vision::Feature {
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let half = (n as f64 - 1.0) / 2.0;
    let (s, c) = (-ideal.theta()).sin_cos();
    let k = ideal.inv_kappa();
    let (tx, ty) = (ideal.xi_x(), ideal.xi_y());
    // Normal equations of q = t + a·p, a = (ar, ai) complex: unknowns (tx, ty, ar, ai).
    let mut ata = [[0.0f64; 4]; 4];
    let mut atb = [0.0f64; 4];
    for r in (0..n).step_by(2) {
        for col in (0..n).step_by(2) {
            let (pu, pv) = (col as f64 - half, r as f64 - half);
            // The ideal point the distorted pixel shows (fixed point, as `through_lens`).
            let (target_u, target_v) = (pu + cx, pv + cy);
            let (mut u, mut v) = (target_u, target_v);
            for _ in 0..30 {
                let (du, dv) = cal.distort(u, v);
                u -= du - target_u;
                v -= dv - target_v;
            }
            let (iu, iv) = (u - cx, v - cy);
            let (qu, qv) = (tx + k * (c * iu - s * iv), ty + k * (s * iu + c * iv));
            let (du, dv) = cal.distort(qu + cx, qv + cy);
            let (qx, qy) = (du - cx, dv - cy);
            if qx.abs() > half || qy.abs() > half {
                continue;
            }
            for (row, b) in [([1.0, 0.0, pu, -pv], qx), ([0.0, 1.0, pv, pu], qy)] {
                for i in 0..4 {
                    atb[i] += row[i] * b;
                    for j in 0..4 {
                        ata[i][j] += row[i] * row[j];
                    }
                }
            }
        }
    }
    let m = nalgebra::Matrix4::from_fn(|i, j| ata[i][j]);
    let x = m
        .lu()
        .solve(&nalgebra::Vector4::from_column_slice(&atb))
        .expect("the window overlaps the key's");
    let a = (x[2].hypot(x[3]), x[3].atan2(x[2]));
    vservo_vision::Feature::new(x[0], x[1], a.0, -a.1)
}

//! Camera calibration: pinhole intrinsics and OpenCV's plumb-bob lens distortion, read from an
//! OpenCV (`cv::FileStorage`) or ROS `camera_info` YAML file, and an undistortion remap table
//! built once so that a frame is undistorted without allocating.
//!
//! The distortion model (OpenCV's, ROS's `plumb_bob`), for the ideal normalised point
//! `(x, y) = ((u − cx)/fx, (v − cy)/fy)` and `r² = x² + y²`:
//! `x_d = x·(1 + k1·r² + k2·r⁴ + k3·r⁶) + 2·p1·x·y + p2·(r² + 2x²)`,
//! `y_d = y·(1 + k1·r² + k2·r⁴ + k3·r⁶) + p1·(r² + 2y²) + 2·p2·x·y`, pixel `(fx·x_d + cx, fy·y_d + cy)`.
//!
//! The YAML reader is deliberately small: it knows the two layouts these tools write
//! (`camera_matrix` / `distortion_coefficients` with a `data: [...]` list, OpenCV's
//! `%YAML:1.0` header and `!!opencv-matrix` tags, or a ROS message dump with `K`/`k` and
//! `D`/`d` lists) and refuses anything it cannot read with the key and line at fault.

use std::collections::HashMap;

use thiserror::Error;

use crate::ImageView;

/// Everything that can be wrong with a calibration file.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum CalibrationError {
    /// A line the reader does not understand.
    #[error("line {line}: {what}")]
    Syntax {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// A required entry is missing.
    #[error("no {0} in the calibration file")]
    Missing(&'static str),
    /// An entry has the wrong number of values.
    #[error("{key} holds {got} numbers, expected {expected}")]
    Length {
        /// The entry.
        key: String,
        /// Values found.
        got: usize,
        /// Values expected.
        expected: &'static str,
    },
    /// A value is out of range (a focal length that is not positive, a non-finite number).
    #[error("{what} = {value} is not valid")]
    Value {
        /// The value's name.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// A distortion model other than plumb-bob.
    #[error("distortion model {0:?} is not supported (only plumb_bob / radtan)")]
    Model(String),
    /// The calibration is for another image size than the frames.
    #[error(
        "calibration is for {cal_width}x{cal_height} images but the frames are {width}x{height}"
    )]
    SizeMismatch {
        /// Calibrated width.
        cal_width: usize,
        /// Calibrated height.
        cal_height: usize,
        /// Frame width.
        width: usize,
        /// Frame height.
        height: usize,
    },
}

/// Pinhole intrinsics and plumb-bob distortion of a camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Calibrated image width in pixels, when the file says.
    pub width: Option<usize>,
    /// Calibrated image height in pixels, when the file says.
    pub height: Option<usize>,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (OpenCV convention: pixel centres at integers).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Radial coefficients k1, k2, k3 and tangential p1, p2, as OpenCV orders them:
    /// `[k1, k2, p1, p2, k3]`.
    pub distortion: [f64; 5],
}

/// One value of the small YAML subset: a number list or a scalar.
enum Value {
    Scalar(String),
    List(Vec<f64>),
}

impl Calibration {
    /// An ideal camera with no distortion.
    pub fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            width: None,
            height: None,
            fx,
            fy,
            cx,
            cy,
            distortion: [0.0; 5],
        }
    }

    /// Parses an OpenCV or ROS camera calibration YAML text.
    ///
    /// # Errors
    /// [`CalibrationError`] naming the line or entry at fault.
    pub fn from_yaml(text: &str) -> Result<Self, CalibrationError> {
        let map = parse(text)?;
        let list = |keys: &[&'static str]| -> Option<(&'static str, &Vec<f64>)> {
            keys.iter().find_map(|&k| match map.get(k) {
                Some(Value::List(v)) => Some((k, v)),
                _ => None,
            })
        };
        let scalar = |keys: &[&str]| -> Option<&str> {
            keys.iter().find_map(|k| match map.get(*k) {
                Some(Value::Scalar(s)) => Some(s.as_str()),
                _ => None,
            })
        };
        let (kname, k) = list(&["camera_matrix.data", "K", "k", "camera_matrix"])
            .ok_or(CalibrationError::Missing("camera_matrix"))?;
        if k.len() != 9 {
            return Err(CalibrationError::Length {
                key: kname.to_owned(),
                got: k.len(),
                expected: "9",
            });
        }
        let mut distortion = [0.0; 5];
        if let Some((dname, d)) = list(&[
            "distortion_coefficients.data",
            "D",
            "d",
            "distortion_coefficients",
        ]) {
            // OpenCV writes 4, 5, 8, 12 or 14; the plumb-bob model uses the first five and the
            // rest must be zero.
            if d.len() < 4 || d[5.min(d.len())..].iter().any(|&v| v != 0.0) {
                return Err(CalibrationError::Length {
                    key: dname.to_owned(),
                    got: d.len(),
                    expected: "4 or 5 (plumb bob; any further ones zero)",
                });
            }
            for (o, &v) in distortion.iter_mut().zip(d) {
                *o = v;
            }
        }
        if let Some(m) = scalar(&["distortion_model"]) {
            let m = m.trim_matches(['"', '\'']);
            if !matches!(m, "plumb_bob" | "radtan") {
                return Err(CalibrationError::Model(m.to_owned()));
            }
        }
        let size = |keys: &[&str], what: &'static str| -> Result<Option<usize>, CalibrationError> {
            match scalar(keys) {
                None => Ok(None),
                Some(s) => s
                    .parse::<usize>()
                    .map(Some)
                    .map_err(|_| CalibrationError::Value {
                        what,
                        value: s.parse().unwrap_or(f64::NAN),
                    }),
            }
        };
        let cal = Self {
            width: size(&["image_width", "width"], "image_width")?,
            height: size(&["image_height", "height"], "image_height")?,
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
            distortion,
        };
        for (what, v) in [("fx", cal.fx), ("fy", cal.fy)] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(CalibrationError::Value { what, value: v });
            }
        }
        for (what, v) in [("cx", cal.cx), ("cy", cal.cy)] {
            if !v.is_finite() {
                return Err(CalibrationError::Value { what, value: v });
            }
        }
        Ok(cal)
    }

    /// Where the ideal (undistorted) pixel `(u, v)` lies in the distorted image.
    pub fn distort(&self, u: f64, v: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let x = (u - self.cx) / self.fx;
        let y = (v - self.cy) / self.fy;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        (self.fx * xd + self.cx, self.fy * yd + self.cy)
    }
}

/// Splits `key: value` lines into dotted keys (`camera_matrix.data`) with numbers lists or
/// scalars; flow lists may span lines.
fn parse(text: &str) -> Result<HashMap<String, Value>, CalibrationError> {
    let mut out = HashMap::new();
    // (indent, key) of the enclosing mappings.
    let mut stack: Vec<(usize, String)> = Vec::new();
    let mut lines = text.lines().enumerate().peekable();
    while let Some((n, raw)) = lines.next() {
        let line_no = n + 1;
        let line = strip_comment(raw);
        let trimmed = line.trim();
        if trimmed.is_empty() || trimmed.starts_with('%') || trimmed == "---" || trimmed == "..." {
            continue;
        }
        let indent = line.len() - line.trim_start().len();
        let Some((key, rest)) = trimmed.split_once(':') else {
            return Err(CalibrationError::Syntax {
                line: line_no,
                what: format!("expected `key: value`, found {trimmed:?}"),
            });
        };
        while stack.last().is_some_and(|(i, _)| *i >= indent) {
            stack.pop();
        }
        let key = key.trim().trim_matches(['"', '\'']);
        let full = stack
            .iter()
            .map(|(_, k)| k.as_str())
            .chain(std::iter::once(key))
            .collect::<Vec<_>>()
            .join(".");
        // A tag such as `!!opencv-matrix` opens a mapping like an empty value does.
        let mut rest = rest.trim().to_owned();
        if rest.starts_with('!') {
            rest = rest
                .split_once(char::is_whitespace)
                .map_or(String::new(), |(_, r)| r.trim().to_owned());
        }
        if rest.is_empty() {
            // A nested mapping or a block list (`- 1.0` lines) follows.
            let mut items = Vec::new();
            while let Some((m, next)) = lines.peek() {
                let t = strip_comment(next).trim();
                let Some(item) = t.strip_prefix('-') else {
                    break;
                };
                items.push(number(item.trim(), m + 1)?);
                lines.next();
            }
            if items.is_empty() {
                stack.push((indent, key.to_owned()));
            } else {
                out.insert(full, Value::List(items));
            }
            continue;
        }
        if rest.starts_with('[') {
            let mut body = rest.clone();
            while !body.contains(']') {
                let Some((_, next)) = lines.next() else {
                    return Err(CalibrationError::Syntax {
                        line: line_no,
                        what: format!("list of {key} is not closed with ]"),
                    });
                };
                body.push(' ');
                body.push_str(strip_comment(next).trim());
            }
            let inner = body
                .trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or_default();
            let values = inner
                .split(',')
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .map(|s| number(s, line_no))
                .collect::<Result<Vec<_>, _>>()?;
            out.insert(full, Value::List(values));
        } else {
            out.insert(full, Value::Scalar(rest));
        }
    }
    Ok(out)
}

fn strip_comment(line: &str) -> &str {
    if line.trim_start().starts_with('#') {
        ""
    } else {
        line.split_once(" #").map_or(line, |(a, _)| a)
    }
}

fn number(s: &str, line: usize) -> Result<f64, CalibrationError> {
    s.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| CalibrationError::Syntax {
            line,
            what: format!("{s:?} is not a finite number"),
        })
}

/// One bilinear tap of the remap table.
#[derive(Debug, Clone, Copy)]
struct RemapTap {
    /// Index of the top-left source pixel; `u32::MAX` when the source lies outside.
    idx: u32,
    tx: f32,
    ty: f32,
}

/// The undistortion remap of one calibration and image size, built once: each output pixel
/// (the ideal pinhole camera with the same intrinsics) samples the distorted frame at
/// [`Calibration::distort`], bilinearly. Output pixels whose source is outside the frame are
/// filled with the nearest border value, so they carry no edge into the POC. The output is the
/// whole frame ([`Undistorter::new`]) or its centred window ([`Undistorter::centre_crop`]: the
/// registration window of a larger camera frame, so that a frame costs only the window).
#[derive(Debug, Clone)]
pub struct Undistorter {
    /// The distorted frames' size.
    width: usize,
    height: usize,
    /// The output's size.
    out_width: usize,
    out_height: usize,
    taps: Vec<RemapTap>,
}

impl Undistorter {
    /// Builds the table for `width x height` frames, the output the whole frame.
    ///
    /// # Errors
    /// [`CalibrationError::SizeMismatch`] when the calibration names another image size.
    pub fn new(cal: &Calibration, width: usize, height: usize) -> Result<Self, CalibrationError> {
        Self::centre_crop(cal, width, height, width, height)
    }

    /// Builds the table for `width x height` frames, the output the centred `out_width x
    /// out_height` window of the undistorted frame (the window `ImageView::centre_crop` takes).
    ///
    /// # Errors
    /// [`CalibrationError::SizeMismatch`] when the calibration names another image size or the
    /// window is larger than the frame.
    pub fn centre_crop(
        cal: &Calibration,
        width: usize,
        height: usize,
        out_width: usize,
        out_height: usize,
    ) -> Result<Self, CalibrationError> {
        if cal.width.is_some_and(|w| w != width)
            || cal.height.is_some_and(|h| h != height)
            || out_width > width
            || out_height > height
        {
            return Err(CalibrationError::SizeMismatch {
                cal_width: cal.width.unwrap_or(width),
                cal_height: cal.height.unwrap_or(height),
                width,
                height,
            });
        }
        let (x0, y0) = ((width - out_width) / 2, (height - out_height) / 2);
        let mut taps = Vec::with_capacity(out_width * out_height);
        for y in y0..y0 + out_height {
            for x in x0..x0 + out_width {
                let (sx, sy) = cal.distort(x as f64, y as f64);
                // Clamp to the frame: outside pixels take the border value.
                let sx = sx.clamp(0.0, (width - 1) as f64);
                let sy = sy.clamp(0.0, (height - 1) as f64);
                let ix = (sx as usize).min(width.saturating_sub(2));
                let iy = (sy as usize).min(height.saturating_sub(2));
                taps.push(RemapTap {
                    idx: (iy * width + ix) as u32,
                    tx: (sx - ix as f64) as f32,
                    ty: (sy - iy as f64) as f32,
                });
            }
        }
        Ok(Self {
            width,
            height,
            out_width,
            out_height,
            taps,
        })
    }

    /// The distorted frames' size this table was built for.
    pub fn frame_size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Undistorts `src` into `dst` (the output's `out_width * out_height` bytes, row-major).
    /// Allocates nothing.
    ///
    /// # Errors
    /// [`CalibrationError::SizeMismatch`] when `src` or `dst` does not have the planned size.
    pub fn undistort(&self, src: &ImageView<'_>, dst: &mut [u8]) -> Result<(), CalibrationError> {
        let (w, h) = (self.width, self.height);
        if src.width() != w
            || src.height() != h
            || dst.len() != self.out_width * self.out_height
            || w < 2
            || h < 2
        {
            return Err(CalibrationError::SizeMismatch {
                cal_width: w,
                cal_height: h,
                width: src.width(),
                height: src.height(),
            });
        }
        for (o, t) in dst.iter_mut().zip(&self.taps) {
            let (ix, iy) = (t.idx as usize % w, t.idx as usize / w);
            let (r0, r1) = (src.row(iy), src.row(iy + 1));
            let a = f32::from(r0[ix]) + t.tx * (f32::from(r0[ix + 1]) - f32::from(r0[ix]));
            let b = f32::from(r1[ix]) + t.tx * (f32::from(r1[ix + 1]) - f32::from(r1[ix]));
            *o = (a + t.ty * (b - a)).round().clamp(0.0, 255.0) as u8;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OPENCV: &str = "%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 5.2e+02, 0., 3.1950000000000000e+02, 0., 5.25e+02,
       2.395e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.25, 0.08, 1.0e-03, -2.0e-03, 0. ]
";

    const ROS: &str = "image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [520.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.25, 0.08, 0.001, -0.002, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
";

    const ROS_MESSAGE: &str = "header:
  frame_id: camera
height: 480
width: 640
distortion_model: \"plumb_bob\"
d: [-0.25, 0.08, 0.001, -0.002, 0.0]
k: [520.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0]
";

    #[test]
    fn opencv_ros_and_message_layouts_give_the_same_calibration() {
        for text in [OPENCV, ROS, ROS_MESSAGE] {
            let c = Calibration::from_yaml(text).expect("parses");
            assert_eq!((c.width, c.height), (Some(640), Some(480)));
            assert!((c.fx - 520.0).abs() < 1e-9 && (c.fy - 525.0).abs() < 1e-9);
            assert!((c.cx - 319.5).abs() < 1e-9 && (c.cy - 239.5).abs() < 1e-9);
            let d = c.distortion;
            assert!(
                (d[0] + 0.25).abs() < 1e-12 && (d[3] + 0.002).abs() < 1e-12,
                "{d:?}"
            );
        }
    }

    #[test]
    fn bad_files_name_what_is_wrong() {
        let e = Calibration::from_yaml("image_width: 640\n").unwrap_err();
        assert!(e.to_string().contains("camera_matrix"), "{e}");
        let e = Calibration::from_yaml("camera_matrix:\n  data: [1, 2, 3]\n").unwrap_err();
        assert!(e.to_string().contains("3 numbers"), "{e}");
        let e = Calibration::from_yaml("k: [1, 0, 2, 0, x, 3, 0, 0, 1]\n").unwrap_err();
        assert!(e.to_string().contains("line 1"), "{e}");
        let e = Calibration::from_yaml("k: [0, 0, 2, 0, 1, 3, 0, 0, 1]\n").unwrap_err();
        assert!(e.to_string().contains("fx"), "{e}");
        let e = Calibration::from_yaml(
            "distortion_model: equidistant\nk: [1, 0, 2, 0, 1, 3, 0, 0, 1]\n",
        )
        .unwrap_err();
        assert!(e.to_string().contains("equidistant"), "{e}");
    }

    #[test]
    fn no_distortion_is_the_identity_remap() {
        let cal = Calibration::pinhole(100.0, 100.0, 15.5, 11.5);
        let (w, h) = (32usize, 24usize);
        let src: Vec<u8> = (0..w * h).map(|i| (i * 7 % 251) as u8).collect();
        let und = Undistorter::new(&cal, w, h).expect("table");
        let mut dst = vec![0u8; w * h];
        und.undistort(&ImageView::new(w, h, &src).expect("view"), &mut dst)
            .expect("undistort");
        assert_eq!(src, dst);
    }

    #[test]
    fn the_centre_crop_table_gives_the_centre_of_the_whole_frames_undistortion() {
        let cal = Calibration::from_yaml(OPENCV).expect("parse");
        let (w, h, n) = (640usize, 480usize, 256usize);
        let src: Vec<u8> = (0..w * h)
            .map(|i| ((i % w) * 3 + (i / w) * 5 + (i * 7919) % 13) as u8)
            .collect();
        let view = ImageView::new(w, h, &src).expect("view");
        let mut whole = vec![0u8; w * h];
        Undistorter::new(&cal, w, h)
            .expect("table")
            .undistort(&view, &mut whole)
            .expect("undistort");
        let crop = Undistorter::centre_crop(&cal, w, h, n, n).expect("table");
        assert_eq!(crop.frame_size(), (w, h));
        let mut out = vec![0u8; n * n];
        crop.undistort(&view, &mut out).expect("undistort");
        let whole = ImageView::new(w, h, &whole).expect("view");
        let centre = whole.centre_crop(n, n).expect("crop");
        for r in 0..n {
            assert_eq!(&out[r * n..(r + 1) * n], centre.row(r), "row {r}");
        }
        // A window larger than the frame, a frame of another size, a wrong output length.
        assert!(Undistorter::centre_crop(&cal, w, h, w + 1, n).is_err());
        assert!(
            crop.undistort(&whole.centre_crop(n, n).expect("crop"), &mut out)
                .is_err()
        );
        assert!(crop.undistort(&view, &mut vec![0u8; n]).is_err());
    }
}

//! The vision inputs the configuration names besides the reference: the camera's calibration
//! (`camera.calibration`) and the mask of pixels to ignore (`vision.mask`), read and checked
//! once at start-up. Every error names the key and the file.

use std::path::Path;

use vservo_vision::{Calibration, ImageView, Undistorter};

use crate::config::Config;
use crate::error::ConfigError;

/// What [`VisionInputs::load`] read.
#[derive(Debug, Clone, Default)]
pub struct VisionInputs {
    /// The registration window's undistortion, for frames of the calibration's size.
    pub undistort: Option<Undistorter>,
    /// The calibration's fx, px: the focal length of the image Jacobian and the depth
    /// estimation in place of `camera.focal-length-px`.
    pub fx: Option<f64>,
    /// The mask in the registration window (`camera.size-px`², row-major; not 0 = ignore).
    pub mask: Option<Vec<u8>>,
}

fn bad(key: &str, path: &Path, message: impl Into<String>) -> ConfigError {
    ConfigError::BadFile {
        key: key.into(),
        path: path.display().to_string(),
        message: message.into(),
    }
}

impl VisionInputs {
    /// Reads `camera.calibration` and `vision.mask` when set.
    ///
    /// # Errors
    /// [`ConfigError::BadFile`] for a file that cannot be read, a calibration that is not one
    /// or names no image size (the remap table is built before the first frame), a frame or
    /// mask smaller than the registration window.
    pub fn load(cfg: &Config) -> Result<Self, ConfigError> {
        let n = cfg.camera.size_px;
        let mut out = Self::default();
        let mut calibration = None;
        if let Some(path) = &cfg.camera.calibration {
            const KEY: &str = "camera.calibration";
            let text = std::fs::read_to_string(path)
                .map_err(|e| bad(KEY, path, format!("cannot read ({e})")))?;
            let cal = Calibration::from_yaml(&text).map_err(|e| bad(KEY, path, e.to_string()))?;
            let (Some(w), Some(h)) = (cal.width, cal.height) else {
                return Err(bad(
                    KEY,
                    path,
                    "names no image size (image_width and image_height, or width and height)",
                ));
            };
            let table = Undistorter::centre_crop(&cal, w, h, n, n).map_err(|_| {
                bad(
                    KEY,
                    path,
                    format!("its {w}x{h} frames are smaller than camera.size-px = {n}"),
                )
            })?;
            out.fx = Some(cal.fx);
            out.undistort = Some(table);
            calibration = Some(cal);
        }
        if let Some(path) = &cfg.vision.mask {
            out.mask = Some(load_mask(path, n, calibration.as_ref())?);
        }
        Ok(out)
    }
}

/// The mask in the registration window: an image of the registration size as it is; one of
/// the calibration's frame size undistorted like the frames; any other at least as large
/// centre-cropped like the frames.
fn load_mask(path: &Path, n: usize, cal: Option<&Calibration>) -> Result<Vec<u8>, ConfigError> {
    const KEY: &str = "vision.mask";
    let img = image::ImageReader::open(path)
        .map_err(|e| bad(KEY, path, format!("cannot open ({e})")))?
        .with_guessed_format()
        .map_err(|e| bad(KEY, path, format!("cannot read ({e})")))?
        .decode()
        .map_err(|e| bad(KEY, path, format!("not a readable image ({e})")))?
        .into_luma8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w < n || h < n {
        return Err(bad(
            KEY,
            path,
            format!("is {w}x{h}, smaller than the registration window {n}x{n}"),
        ));
    }
    let view = ImageView::new(w, h, img.as_raw()).map_err(|e| bad(KEY, path, e.to_string()))?;
    let mut mask = vec![0u8; n * n];
    match cal {
        Some(c) if c.width == Some(w) && c.height == Some(h) && (w, h) != (n, n) => {
            Undistorter::centre_crop(c, w, h, n, n)
                .and_then(|t| t.undistort(&view, &mut mask))
                .map_err(|e| bad(KEY, path, e.to_string()))?;
        }
        _ => {
            let crop = view
                .centre_crop(n, n)
                .map_err(|e| bad(KEY, path, e.to_string()))?;
            for r in 0..n {
                mask[r * n..(r + 1) * n].copy_from_slice(crop.row(r));
            }
        }
    }
    Ok(mask)
}

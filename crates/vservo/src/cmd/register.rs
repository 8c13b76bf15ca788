//! `vservo register KEY CURRENT`: register two image files (paper Algorithm 1) and print ξ.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use vservo_vision::{Config, ImageView, Registrar};

/// Command-line arguments of `vservo register`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Key image f (PNG, JPEG, PGM/PPM, BMP or TIFF; colour is converted to luma).
    pub key: PathBuf,
    /// Current image g, same formats.
    pub current: PathBuf,
    /// Print exactly one JSON object {"xi_x","xi_y","inv_kappa","theta","peak"}.
    #[arg(long)]
    pub json: bool,
    /// Registration size N: both images are centre-cropped to N x N pixels (default 256).
    #[arg(long, default_value_t = 256)]
    pub size: usize,
}

/// An owned 8-bit gray image.
#[derive(Debug, Clone)]
pub struct GrayImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major pixels, `width * height` bytes.
    pub data: Vec<u8>,
}

impl GrayImage {
    /// A borrowed view of the whole image.
    ///
    /// # Errors
    /// Never for an image made by [`load_gray`]; the check guards hand-built values.
    pub fn view(&self) -> Result<ImageView<'_>, vservo_vision::VisionError> {
        ImageView::new(self.width, self.height, &self.data)
    }
}

/// Reads an image file (any format the `image` crate was built with: PNG, JPEG, PGM/PPM, BMP,
/// TIFF) and converts it to 8-bit luma. Errors name the file.
///
/// # Errors
/// The file cannot be opened or is not a decodable image.
pub fn load_gray(path: &Path) -> anyhow::Result<GrayImage> {
    let img = image::ImageReader::open(path)
        .with_context(|| format!("{}: cannot open", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("{}: cannot read", path.display()))?
        .decode()
        .map_err(|e| anyhow::anyhow!("{}: not a readable image ({e})", path.display()))?
        .into_luma8();
    let (w, h) = img.dimensions();
    Ok(GrayImage {
        width: w as usize,
        height: h as usize,
        data: img.into_raw(),
    })
}

/// Loads `path` and centre-crops it to `size x size`, naming the file in every error.
fn load_cropped(path: &Path, size: usize) -> anyhow::Result<GrayImage> {
    let img = load_gray(path)?;
    if img.width < size || img.height < size {
        anyhow::bail!(
            "{}: image is {}x{}, smaller than the registration size {size}x{size}",
            path.display(),
            img.width,
            img.height
        );
    }
    let view = img.view().with_context(|| path.display().to_string())?;
    let crop = view
        .centre_crop(size, size)
        .with_context(|| path.display().to_string())?;
    let mut data = Vec::with_capacity(size * size);
    for r in 0..size {
        data.extend_from_slice(crop.row(r));
    }
    Ok(GrayImage {
        width: size,
        height: size,
        data,
    })
}

/// Runs `vservo register`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut reg = Registrar::new(Config::new(args.size, args.size))
        .with_context(|| format!("--size {}", args.size))?;
    let key = load_cropped(&args.key, args.size)?;
    let cur = load_cropped(&args.current, args.size)?;
    reg.set_key(&key.view()?)
        .with_context(|| format!("{}: cannot be a key image", args.key.display()))?;
    let r = reg
        .register(&cur.view()?)
        .with_context(|| format!("{}: cannot be registered", args.current.display()))?;
    let f = r.feature;
    if args.json {
        let obj = serde_json::json!({
            "xi_x": f.xi_x,
            "xi_y": f.xi_y,
            "inv_kappa": f.inv_kappa,
            "theta": f.theta,
            "peak": r.peak,
        });
        println!("{obj}");
    } else {
        println!("xi_x      {:+.4} px", f.xi_x);
        println!("xi_y      {:+.4} px", f.xi_y);
        println!("inv_kappa {:.6}", f.inv_kappa);
        println!(
            "theta     {:+.6} rad ({:+.4} deg)",
            f.theta,
            f.theta.to_degrees()
        );
        println!("peak      {:.4}", r.peak);
    }
    Ok(())
}

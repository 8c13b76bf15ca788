//! `vservo extract INPUT -o REFERENCE.csv`: the reference trajectory ξ_ref(t) of a teaching
//! video (paper §3.2, §3.3, §6.1; DESIGN.md §3), with optional figures like Figs. 5, 11, 12.

use std::io::IsTerminal as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use vservo_reference::extract::{
    DEFAULT_LENS_FRAMES, DEFAULT_MIN_OVERLAP, DEFAULT_PEAK_FLOOR, DEFAULT_RELAY_THRESHOLD,
    MAX_LENS_FRAMES,
};
use vservo_reference::source::FOLDER_PERIOD_S;
use vservo_reference::{ExtractConfig, Extraction, Filter, FrameSource};

use super::{float_in, int_in, positive_up_to};
use crate::plot::{self, FIRST, Panel, REFERENCE, Series};

/// Command-line arguments of `vservo extract`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A folder of frames (PNG, JPEG, PGM, BMP, TIFF; sorted by file name), a Y4M file, or any
    /// video ffmpeg can decode.
    pub input: PathBuf,
    /// The reference file to write (CSV, written atomically).
    #[arg(short, long, value_name = "FILE")]
    pub output: PathBuf,
    /// Settings file (TOML, e.g. config/extract.toml): every option below except the paths;
    /// a flag given on the command line wins over the file.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Frame period in seconds, (0, 10]: frame k at k·period (default: a video's own frame
    /// times, its pts, so a variable frame rate keeps them; its rate without; 0.125 for a
    /// folder).
    #[arg(long, value_parser = positive_up_to(10.0))]
    pub period: Option<f64>,
    /// Registration size N: frames are centre-cropped to N x N, [32, 4096] (default 256).
    #[arg(long, value_parser = int_in(32usize, 4096))]
    pub size: Option<usize>,
    /// Switch to a relay image when the POC peak falls below this, [0, 1] (paper §3.3;
    /// default 0.15).
    #[arg(long, value_parser = float_in(0.0, 1.0))]
    pub relay_threshold: Option<f64>,
    /// A frame whose peak stays below this even against the previous frame is unregistrable
    /// ([0, 1], default 0.1).
    #[arg(long, value_parser = float_in(0.0, 1.0))]
    pub peak_floor: Option<f64>,
    /// Also switch to a relay when the predicted overlap with the key/relay falls below this
    /// fraction, [0, 1] (default 0 = off).
    #[arg(long, value_parser = float_in(0.0, 1.0))]
    pub min_overlap: Option<f64>,
    /// Re-register against the previous frame when ξ jumps from its prediction by more than
    /// this (px at the image corners, (0, 10000]; default 8).
    #[arg(long, value_parser = positive_up_to(1e4))]
    pub max_jump_px: Option<f64>,
    /// Derivative filter: moving-average:N (the paper's causal one, the default with N = 10),
    /// centred:N, savitzky-golay:N:ORDER, none.
    #[arg(long)]
    pub filter: Option<Filter>,
    /// Camera focal length in pixels, (0, 1e6], stored in the reference's metadata.
    #[arg(long, value_parser = positive_up_to(1e6))]
    pub focal_px: Option<f64>,
    /// Camera calibration (OpenCV or ROS camera_info YAML: fx, fy, cx, cy and plumb-bob
    /// distortion): every frame's registration window is undistorted before registration,
    /// and fx is the focal length stored unless --focal-px is given.
    #[arg(long, value_name = "YAML")]
    pub calibration: Option<PathBuf>,
    /// Warn when the camera's estimated tilt off the plane normal exceeds this, degrees
    /// (default 2; needs a focal length: --focal-px or --calibration). The 4-DOF control
    /// assumes the camera looks straight at the plane.
    #[arg(long, value_parser = positive_up_to(90.0))]
    pub max_tilt_deg: Option<f64>,
    /// Interpolate unregistrable frames (marked in the file) instead of failing.
    #[arg(long)]
    pub skip_bad: bool,
    /// Register every frame from scratch (Algorithm 1 first) instead of from the prediction
    /// of the previous good frames (the warm start: the same reference to a few thousandths
    /// of a pixel, about a fifth faster).
    #[arg(long)]
    pub no_warm_start: bool,
    /// Fix the lens's radial coefficient at the median of the first N registrations whose
    /// motion shows it, then stop estimating it (the fine level's steps halve); 0 estimates
    /// it with every registration, [0, 1000] (default 8; with --calibration the frames are
    /// undistorted and it is 0 from the start).
    #[arg(long, value_parser = int_in(0usize, MAX_LENS_FRAMES))]
    pub lens_frames: Option<usize>,
    /// Write figures (SVG and PNG) into this folder: xi_ref (Fig. 5) and dxi_ref (Figs. 11/12).
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
}

/// Runs `vservo extract`.
///
/// # Errors
/// Unreadable or unregistrable input, an unwritable output; nothing is written then.
pub fn run(args: Args) -> anyhow::Result<()> {
    let file = match &args.config {
        Some(path) => Settings::load(path)?,
        None => Settings::default(),
    };
    let mut source = FrameSource::open(&args.input)?;
    let mut cfg = ExtractConfig::new(args.size.or(file.size).unwrap_or(256));
    cfg.period_s = args
        .period
        .or(file.period_s)
        .or(source.period_s())
        .unwrap_or(FOLDER_PERIOD_S);
    // A period given by hand wins over the video's own frame times (its timestamps may be
    // what is wrong).
    cfg.use_frame_times = args.period.is_none() && file.period_s.is_none();
    let own_times = cfg.use_frame_times && source.has_frame_times();
    cfg.relay_threshold = args
        .relay_threshold
        .or(file.relay_threshold)
        .unwrap_or(DEFAULT_RELAY_THRESHOLD);
    cfg.peak_floor = args
        .peak_floor
        .or(file.peak_floor)
        .unwrap_or(DEFAULT_PEAK_FLOOR);
    cfg.min_overlap = args
        .min_overlap
        .or(file.min_overlap)
        .unwrap_or(DEFAULT_MIN_OVERLAP);
    cfg.max_jump_px = args.max_jump_px.or(file.max_jump_px).unwrap_or(8.0);
    cfg.filter = args.filter.or(file.filter).unwrap_or_else(Filter::paper);
    cfg.focal_px = args.focal_px.or(file.focal_length_px);
    cfg.skip_bad = args.skip_bad || file.skip_bad.unwrap_or(false);
    cfg.calibration = args
        .calibration
        .as_deref()
        .map(super::register::load_calibration)
        .transpose()?;
    cfg.warm_start = !args.no_warm_start && file.warm_start.unwrap_or(true);
    cfg.lens_frames = args
        .lens_frames
        .or(file.lens_frames)
        .unwrap_or(DEFAULT_LENS_FRAMES);
    anyhow::ensure!(
        cfg.lens_frames <= MAX_LENS_FRAMES,
        "lens-frames = {}: must be in [0, {MAX_LENS_FRAMES}]",
        cfg.lens_frames
    );
    let max_tilt = args
        .max_tilt_deg
        .or(file.max_tilt_deg)
        .unwrap_or(DEFAULT_MAX_TILT_DEG);
    anyhow::ensure!(
        max_tilt > 0.0 && max_tilt <= 90.0,
        "max-tilt-deg = {max_tilt}: must be in (0, 90] degrees"
    );

    let bar = if std::io::stderr().is_terminal() {
        let bar = indicatif::ProgressBar::new(source.len_hint().unwrap_or(0) as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames {per_sec} {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    let lens_frames = cfg.lens_frames;
    let result = vservo_reference::extract(&mut source, cfg, |n| bar.set_position(n as u64));
    bar.finish_and_clear();
    let ex = result?;

    let reference = &ex.reference;
    let bad = reference
        .samples()
        .iter()
        .filter(|s| s.interpolated)
        .count();
    if bad > 0 {
        eprintln!(
            "vservo: warning: {bad} unregistrable frame(s) interpolated (marked in the file)"
        );
    }
    if let Some(dir) = &args.plot {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        write_plots(dir, &ex)?;
    }
    reference.save(&args.output)?;
    eprintln!(
        "{}: {} frames, {:.3} s, {} relay(s), filter {}, frame times {}",
        args.output.display(),
        reference.len(),
        reference.duration(),
        ex.relays.len(),
        reference.metadata().filter,
        if own_times {
            "the video's own (pts)"
        } else {
            "index × period"
        }
    );
    match ex.mount_tilt_deg {
        Some(t) if t > max_tilt => eprintln!(
            "vservo: warning: the camera is tilted {t:.1}° off the plane normal (median of {} \
             registrations; bound {max_tilt}°): the 4-DOF model assumes it looks straight at \
             the plane, and the scale varies across the view; square the camera to the plane",
            ex.tilt_estimates
        ),
        Some(t) => eprintln!(
            "camera tilt {t:.1}° off the plane normal (median of {} registrations; bound \
             {max_tilt}°)",
            ex.tilt_estimates
        ),
        None if reference.metadata().focal_px.is_none() => {
            eprintln!("camera tilt not estimated: no focal length (--focal-px or --calibration)")
        }
        None => eprintln!("camera tilt not estimated: no registration showed one"),
    }
    match ex.lens_k {
        Some(k) if ex.lens_estimates == 0 => {
            eprintln!("lens: k = {k} (undistorted by the calibration)")
        }
        Some(k) => eprintln!(
            "lens: k = {k:.5}, the median of {} registrations, fixed from then on",
            ex.lens_estimates
        ),
        None if lens_frames == 0 => {
            eprintln!("lens: k estimated with every registration (lens-frames 0)")
        }
        None => eprintln!(
            "lens: k estimated with every registration (fewer than {lens_frames} showed it)"
        ),
    }
    Ok(())
}

/// `--max-tilt-deg`'s default, degrees (issue 14).
const DEFAULT_MAX_TILT_DEG: f64 = 2.0;

/// The settings file of `vservo extract` (strict TOML, kebab-case keys, all optional).
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct Settings {
    size: Option<usize>,
    period_s: Option<f64>,
    relay_threshold: Option<f64>,
    peak_floor: Option<f64>,
    min_overlap: Option<f64>,
    max_jump_px: Option<f64>,
    #[serde(default, deserialize_with = "filter_from_text")]
    filter: Option<Filter>,
    focal_length_px: Option<f64>,
    skip_bad: Option<bool>,
    warm_start: Option<bool>,
    max_tilt_deg: Option<f64>,
    lens_frames: Option<usize>,
}

fn filter_from_text<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<Filter>, D::Error> {
    let text = <String as serde::Deserialize>::deserialize(d)?;
    text.parse::<Filter>()
        .map(Some)
        .map_err(serde::de::Error::custom)
}

impl Settings {
    fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        // One line: toml's messages span several lines with a caret diagram.
        toml::from_str(&text).map_err(|e| {
            let msg = e.message().to_owned();
            let line = e.span().map(|s| 1 + text[..s.start].matches('\n').count());
            match line {
                Some(l) => anyhow::anyhow!("{}:{l}: {msg}", path.display()),
                None => anyhow::anyhow!("{}: {msg}", path.display()),
            }
        })
    }
}

const NAMES: [(&str, &str, &str); 4] = [
    ("ξx", "ξx [px]", "dξx/dt [px/s]"),
    ("ξy", "ξy [px]", "dξy/dt [px/s]"),
    ("1/κ", "1/κ", "d(1/κ)/dt [1/s]"),
    ("θ", "θ [rad]", "dθ/dt [rad/s]"),
];

/// Fig. 5 (ξ_ref per component) and Figs. 11/12 (raw and smoothed dξ_ref/dt).
fn write_plots(dir: &Path, ex: &Extraction) -> anyhow::Result<()> {
    let s = ex.reference.samples();
    let t: Vec<f64> = s.iter().map(|p| p.t).collect();
    let col = |f: &dyn Fn(usize) -> f64| -> Vec<f64> { (0..s.len()).map(f).collect() };
    let xi: Vec<Vec<f64>> = (0..4).map(|c| col(&|k| s[k].xi.0[c])).collect();
    let raw: Vec<Vec<f64>> = (0..4).map(|c| col(&|k| ex.raw_dxi[k].0[c])).collect();
    let smooth: Vec<Vec<f64>> = (0..4).map(|c| col(&|k| s[k].dxi.0[c])).collect();
    let panels: Vec<Panel<'_>> = (0..4)
        .map(|c| Panel {
            title: format!("{} reference", NAMES[c].0),
            y_label: NAMES[c].1,
            series: vec![Series {
                label: NAMES[c].0,
                values: &xi[c],
                color: REFERENCE,
                dashed: false,
            }],
        })
        .collect();
    plot::write(
        &dir.join("xi_ref"),
        "Feature reference ξ_ref(t) (Fig. 5)",
        &t,
        &panels,
    )?;
    let filter = ex.reference.metadata().filter.to_string();
    let panels: Vec<Panel<'_>> = (0..4)
        .map(|c| Panel {
            title: format!("d{}/dt", NAMES[c].0),
            y_label: NAMES[c].2,
            series: vec![
                Series {
                    label: "raw (Fig. 11)",
                    values: &raw[c],
                    color: REFERENCE,
                    dashed: true,
                },
                Series {
                    label: &filter,
                    values: &smooth[c],
                    color: FIRST,
                    dashed: false,
                },
            ],
        })
        .collect();
    plot::write(
        &dir.join("dxi_ref"),
        "Time derivative of the reference, raw and smoothed (Figs. 11, 12)",
        &t,
        &panels,
    )
}

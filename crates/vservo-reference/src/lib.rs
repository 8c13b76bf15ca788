//! `vservo-reference`: reference extraction, from a teaching video to a smooth feature
//! trajectory ξ_ref(t) that the daemon tracks (paper §3.2, §3.3, §6.1; DESIGN.md §3).
//!
//! What it does:
//! - reads frames ([`FrameSource`]): a folder of images sorted by name, a Y4M file (native:
//!   header, `FRAME` markers, the Y plane of C420/C422/C444/C411/mono) or any video through an
//!   `ffmpeg` subprocess (raw gray frames; size and rate from `ffprobe`);
//! - registers each centre-cropped frame against the key frame (frame 0, §3.2) or the current
//!   relay image and composes the transforms (§3.3, DESIGN.md §1) ([`Extractor`]). Relay rules:
//!   (1) the paper's: the POC peak falls below [`ExtractConfig::relay_threshold`], or the
//!   registration's confidence below [`ExtractConfig::relay_confidence`] (only frames
//!   registered that confidently become relays); (2) ξ jumps
//!   more than [`ExtractConfig::max_jump_px`] from its linear prediction; (3) optional, off by
//!   default: predicted overlap below [`ExtractConfig::min_overlap`]. θ is unwrapped; ξ stays
//!   in the key frame's axes (what each rule buys, measured: `docs/measurements.md`);
//! - differentiates and smooths dξ/dt ([`smooth`], [`Filter`]): the paper's causal 10-point
//!   moving average (lag 0.625 s at 8 fps) or zero-phase centred / Savitzky-Golay filters;
//! - stores and evaluates the result ([`Reference`], file format in [`file`](mod@file)) without
//!   allocating on the daemon's control tick.
//!
//! What it does not: no plotting, progress display or command line (the `vservo extract`
//! command does that), no colour (luma only), no registration algorithm of its own
//! (`vservo-vision` does that), no frame rate conversion.
//!
//! ```
//! use vservo_reference::{ExtractConfig, Extractor, Filter, Reference};
//! use vservo_vision::ImageView;
//!
//! // Ten 64x64 views of a smooth pattern drifting 1 px right per frame.
//! let tex = |x: f64, y: f64| 128.0 + 50.0 * (0.21 * x + 0.05 * y).sin() + 40.0 * (0.13 * y - 0.07 * x).cos();
//! let mut cfg = ExtractConfig::new(64);
//! cfg.filter = Filter::Centred { points: 3 };
//! let mut ex = Extractor::new(cfg)?;
//! for k in 0..10 {
//!     let frame: Vec<u8> = (0..64 * 64)
//!         .map(|i| tex((i % 64) as f64 + k as f64, (i / 64) as f64) as u8)
//!         .collect();
//!     ex.push(&ImageView::new(64, 64, &frame).unwrap())?;
//! }
//! let reference: Reference = ex.finish(None)?.reference;
//! let (xi, dxi) = reference.sample_at(0.5); // between frames 4 and 5
//! assert!((xi.xi_x() - 4.0).abs() < 0.2);
//! assert!((dxi.xi_x() - 8.0).abs() < 0.5); // 1 px per 0.125 s frame
//! # Ok::<(), vservo_reference::ReferenceError>(())
//! ```

mod error;
pub mod extract;
pub mod file;
pub mod smooth;
pub mod source;

pub use error::ReferenceError;
pub use extract::{ExtractConfig, Extraction, Extractor, RelayReason, RelaySwitch, extract};
pub use file::{Coverage, Evaluation, HEADER, LEGACY_HEADER, Metadata, Reference, Sample};
pub use smooth::Filter;
pub use source::{FrameSource, GrayFrame};

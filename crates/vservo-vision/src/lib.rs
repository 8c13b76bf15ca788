//! Image registration for vservo by phase-only correlation (POC), after the paper's §3.1 and
//! Algorithm 1, in the convention of DESIGN §1.
//!
//! Given a key image `f` and a current image `g`, [`Registrar::register`] returns the feature
//! ξ = (ξx, ξy, 1/κ, θ) such that `g(p) ≈ f(ξxy + (1/κ)·R(−θ)·p)` for every centred pixel
//! `p = (c − (W−1)/2, r − (H−1)/2)`, plus the POC peak height as the confidence of the match.
//!
//! How: translation by POC (Eq. (4)) with Hann windowing and a Gaussian spectral weighting whose
//! Gaussian peak a log-parabola fits exactly; rotation and scale by POC between log-polar
//! resampled log-magnitude spectra (Eq. (5)) with the paper's band cut; the θ / θ+π ambiguity
//! resolved by the higher translation peak (Step 4, on the half-resolution images unless the
//! rotation and scale undone magnify by more than √2); then, beyond the paper, a Gauss-Newton
//! refinement of all four parameters on the image intensities. Everything is planned once per
//! size; a per-frame call allocates nothing. In a video or a tracking loop,
//! [`Registrar::register_near`] starts from a nearby frame's result: its θ and 1/κ replace the
//! log-polar estimate, and a result that is not confident is registered from scratch.
//!
//! Speed: the per-frame loops (the refinement's sampling and normal equations, the band-pass,
//! the cross-power spectrum, the windows, the similarity fit of the homography) are compiled
//! for the baseline x86-64, for AVX2 with FMA and for AVX-512 (F, BW, CD, DQ, VL), and the
//! best build the CPU supports is picked at run time (`multiversion`, one atomic load per
//! call). The source is one, and Rust never fuses a multiply and an add on its own; the AVX2
//! build runs the vector loops twice as wide (issue 16: a tracking registration −8 to −10 %),
//! the AVX-512 one −6 % more on this project's AMD EPYC machines (`vservo bench`, twelve runs
//! paired with the AVX2 build's: full registration 0.937 of its FFT-times, translation-only POC
//! 0.968; a CPU that lowers its clock for 512-bit code may not gain). The cross-power products
//! (`poc::normalised_products`, `poc::cross_power_both`) stay at AVX2: their blocks are eight
//! bins, one AVX2 vector, and their AVX-512 build made the translation-only POC 24 % slower.
//! The bicubic's 4x4 sums are written in 4-lane vectors (`wide`'s `f32x4`, SSE or NEON;
//! `warp::bicubic_taps`): one load per row of its support, where LLVM left the same sums on
//! arrays as scalar chains. The gathers (the bilinear warp's taps, one bicubic support after
//! another) stay scalar: LLVM emits vector gathers only for CPUs it tunes as having fast ones,
//! and a warp with its positions vectorised and its gather scalar measured slower than the
//! fixed-point loop (380 against 264 µs at 256²). The samples' vector is reserved for every
//! pixel and pushed to without a growth path (`refine::push_reserved`): a possible call in the
//! loop made the compiler keep the bicubic's sums on the stack (issue 16: −4 % per
//! registration). Step 4 runs on the half level, which the coarse refinement needs anyway: a
//! quarter of the warp, transforms and products of a full-resolution Step 4 (issue 16: a
//! registration from scratch or from a prior −27 to −30 %).
//! The fine level's steps converge faster than iteratively reweighted least squares would
//! once near the solution (Newton's steps for Tukey's loss, `homography::NEWTON_NEAR_PX`), on
//! key gradients that do not read a fine texture short (`refine::derivative`). The normal
//! equations run in blocks of columns (`refine::block_weights`, `refine::add_block`: weights,
//! rows and moments in vector loops), and Steps 1-3 transform only the spectrum's columns the
//! log-polar band reads (`fft2::RealFft2::forward_columns`), their log magnitudes without a libm
//! call per bin (issue 16: −14 % per registration together). The coarse level stops at a
//! tolerance of its own ([`Config::refine_coarse_tolerance_px`]: the fine level's first step
//! moves the start by more anyway), and Step 4's two θ candidates share one pass for their
//! cross-power spectra (`poc::cross_power_both`; issue 16: −3 % per registration together).
//! The fine level's normal equations read the key's values and gradients as columns in grid
//! order (`refine::KeyLevel::push_grid`), not gathered from the level's 1 MiB of gradients.
//! The rows of an even-width transform are complex transforms of half their length, packed
//! two pixels a value, every row in one rustfft call, and split into their half spectra in a
//! vectorised loop (`fft2::split_row`, `fft2::join_row` for the inverse); realfft, row by row,
//! did the same split in scalar code (issue 16: the transforms 22 → 16 % of a registration).
//! The fine level's first step, which only brings the later ones near the solution, samples
//! every other grid pixel, and the steps stop once the last ratio predicts the next below the
//! tolerance (`homography::THIN_FIRST_STEP_MIN_GRID`, `homography::converged`; issue 16: −4 %
//! a registration, the same end points).
//!
//! What it does not do: general affine or projective registration (4 DOF only, as the paper's
//! camera), colour (callers convert to luma), image decoding (see the `vservo` binary), or
//! relay/key-frame management (the reference module does that).
//!
//! ```
//! use vservo_vision::{Config, ImageView, Registrar};
//!
//! // A smooth procedural texture and a copy shifted by (3, -2) px: g(p) = f(p + ξ).
//! let tex = |x: f64, y: f64| 128.0 + 50.0 * (0.21 * x + 0.05 * y).sin() + 40.0 * (0.13 * y - 0.07 * x).cos();
//! let n = 64;
//! let key: Vec<u8> = (0..n * n).map(|i| tex((i % n) as f64, (i / n) as f64) as u8).collect();
//! let cur: Vec<u8> = (0..n * n).map(|i| tex((i % n) as f64 + 3.0, (i / n) as f64 - 2.0) as u8).collect();
//!
//! let mut reg = Registrar::new(Config::new(n, n))?;
//! reg.set_key(&ImageView::new(n, n, &key)?)?;
//! let r = reg.register(&ImageView::new(n, n, &cur)?)?;
//! assert!((r.feature.xi_x() - 3.0).abs() < 0.2 && (r.feature.xi_y() + 2.0).abs() < 0.2);
//! assert!(r.feature.theta().abs() < 0.01 && (r.feature.inv_kappa() - 1.0).abs() < 0.01);
//! # Ok::<(), vservo_vision::VisionError>(())
//! ```

pub mod calibration;
mod error;
mod fft2;
mod filter;
mod homography;
mod image;
mod occlusion;
mod poc;
mod refine;
mod registrar;
mod warp;
pub mod yardstick;

pub use calibration::{Calibration, CalibrationError, Undistorter};
pub use error::VisionError;
pub use image::ImageView;
pub use registrar::{
    CONFIDENCE_THRESHOLD, Config, Lens, MASK_TAPER_PX, MAX_LENS_K, MAX_SIZE,
    MIN_LENS_SENSITIVITY_PX, MIN_SIZE, MIN_STD_DEV, MIN_TILT_SENSITIVITY_PX_PER_DEG,
    NEAR_IDENTITY_PX, Registrar, Registration, Robustness, Translation,
};
/// The feature vector ξ that [`Registrar::register`] returns (DESIGN.md §1), re-exported from
/// `vservo-geometry` so callers name one type.
pub use vservo_geometry::Feature;

//! `vservo bench`: times the registration stages on this machine (like `openssl speed`).

use std::time::{Duration, Instant};

use anyhow::Context as _;
use vservo_vision::yardstick::{ComplexFft2, RealInputFft2, sinusoid_view};
use vservo_vision::{Config, ImageView, Registrar};

/// Command-line arguments of `vservo bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Image size N (N x N pixels, [32, 4096], default 256 as in the paper).
    #[arg(long, default_value_t = 256, value_parser = super::int_in(32usize, 4096))]
    pub size: usize,
    /// Print one JSON object {"size","fft_us","real_fft_us","poc_us","register_us",
    /// "register_near_us","register_near_idle_us","register_track_us"}: `fft_us` is the
    /// yardstick (complex f32 2-D FFT, natural order), `real_fft_us` the real-input transform
    /// registration runs, `register_near_us` the registration of the same pair from a prior a
    /// frame away (tracking, `register_near`), back to back; `register_near_idle_us` the same,
    /// each run after a camera period (125 ms) asleep, as the daemon's vision thread runs it;
    /// `register_track_us` a tracking loop's pair (0.1° and 0.1 % of rotation and scale, the
    /// prior 1 % of N off), whose Step 4 needs no warp (`vservo_vision::NEAR_IDENTITY_PX`).
    /// Every stage but the idle one is timed in interleaved rounds, so that the ratios of
    /// their medians compare them over the same seconds.
    #[arg(long)]
    pub json: bool,
}

/// Rounds of [`interleaved_medians_us`]: each stage runs in every round.
const ROUNDS: usize = 16;

/// About how long one stage runs per round of [`interleaved_medians_us`] (half a second
/// over all rounds).
const BLOCK_S: f64 = 0.5 / ROUNDS as f64;

/// Median wall time in microseconds of each of the `N` stages that `run(i)` runs (`i < N`),
/// in [`ROUNDS`] rounds: each round runs every stage in turn for a block of about [`BLOCK_S`]
/// (at least one run), so every stage's runs spread over the same seconds and a ratio of two
/// medians compares them on the machine as it was. Measured (issue 16, a 2-core VM whose
/// speed drifts over seconds): with each stage's half second in one piece, eight runs of
/// `vservo bench` (two builds) read the yardstick at 102-178 µs and the full registration at
/// 3.8-7.6 FFT-times.
fn interleaved_medians_us<const N: usize>(mut run: impl FnMut(usize)) -> [f64; N] {
    let per_block: [usize; N] = std::array::from_fn(|i| {
        for _ in 0..3 {
            run(i);
        }
        let t0 = Instant::now();
        run(i);
        let once = t0.elapsed().max(Duration::from_nanos(100));
        ((BLOCK_S / once.as_secs_f64()) as usize).clamp(1, 5000)
    });
    let mut times: [Vec<f64>; N] = per_block.map(|k| Vec::with_capacity(k * ROUNDS));
    for _ in 0..ROUNDS {
        for (i, (t, &k)) in times.iter_mut().zip(&per_block).enumerate() {
            for _ in 0..k {
                let t0 = Instant::now();
                run(i);
                t.push(t0.elapsed().as_secs_f64() * 1e6);
            }
        }
    }
    times.map(median)
}

/// The median of `times` (the upper one of an even count), sorted in place.
fn median(mut times: Vec<f64>) -> f64 {
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// The gap before each run of [`median_after_idle_us`]: the daemon's default camera period
/// (`camera.period-s`), the time its vision thread sleeps between two frames.
fn idle() -> Duration {
    Duration::from_secs_f64(vservo_daemon::config::CameraConfig::default().period_s)
}

/// Runs of [`median_after_idle_us`] (2 s at the default 125 ms).
const IDLE_RUNS: usize = 16;

/// Median wall time of `f` in microseconds, each run after [`idle`] asleep. Measured (issue
/// 16, 2-core VM): a tracking registration after 120 ms idle takes 1.5-2x its back-to-back
/// time, and spinning instead of sleeping, or a warm-up registration right before it, gives
/// back only 10-25 %: what the daemon's latency figures see.
fn median_after_idle_us(mut f: impl FnMut()) -> f64 {
    f();
    let gap = idle();
    timed_median_us(IDLE_RUNS, || std::thread::sleep(gap), f)
}

/// Median wall time of `runs` runs of `f` in microseconds, `before` untimed ahead of each.
fn timed_median_us(runs: usize, mut before: impl FnMut(), mut f: impl FnMut()) -> f64 {
    median(
        (0..runs)
            .map(|_| {
                before();
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e6
            })
            .collect(),
    )
}

/// A prior for `register_near` of `img`: its registration moved by 1 % of N in ξx, −0.5 % in
/// ξy, times `kappa_factor` in 1/κ and by `dtheta` (rad) in θ.
fn prior_off(
    reg: &mut Registrar,
    img: &ImageView<'_>,
    kappa_factor: f64,
    dtheta: f64,
) -> anyhow::Result<vservo_vision::Feature> {
    let n = reg.config().width as f64;
    let f = reg
        .register(img)
        .context("registration failed on the benchmark images")?
        .feature;
    Ok(vservo_vision::Feature::new(
        f.xi_x() + 0.01 * n,
        f.xi_y() - 0.005 * n,
        f.inv_kappa() * kappa_factor,
        f.theta() + dtheta,
    ))
}

/// Runs `vservo bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let n = args.size;
    let mut reg = Registrar::new(Config::new(n, n)).with_context(|| format!("--size {n}"))?;
    let key = sinusoid_view(n, (0.0, 0.0), 1.0, 0.0);
    let shifted = sinusoid_view(n, (0.047 * n as f64, -0.03 * n as f64), 1.0, 0.0);
    let similar = sinusoid_view(n, (0.047 * n as f64, -0.03 * n as f64), 1.12, 2.4);
    reg.set_key(&ImageView::new(n, n, &key)?)?;
    let shifted = ImageView::new(n, n, &shifted)?;
    let similar = ImageView::new(n, n, &similar)?;

    let mut fft = ComplexFft2::new(n, n);
    let mut real_fft = RealInputFft2::new(n, n);
    // The previous frame's result a frame away: 1 % of N, 0.5 % in 1/κ, 0.5° in θ.
    let prior = prior_off(&mut reg, &similar, 1.005, 0.5f64.to_radians())?;
    // A tracking loop's pair: the daemon's prior is its last tracking error.
    let tracked = sinusoid_view(
        n,
        (0.012 * n as f64, -0.009 * n as f64),
        1.001,
        0.1f64.to_radians(),
    );
    let tracked = ImageView::new(n, n, &tracked)?;
    let track_prior = prior_off(&mut reg, &tracked, 1.0, 0.0)?;
    let mut failed = None;
    let mut keep = |r: Result<(), vservo_vision::VisionError>| {
        if let Err(e) = r {
            failed = Some(e);
        }
    };
    // fft, real_fft, poc, register, register_near, register_track: interleaved.
    let [
        fft_us,
        real_fft_us,
        poc_us,
        register_us,
        register_near_us,
        register_track_us,
    ] = interleaved_medians_us(|stage| match stage {
        0 => {
            std::hint::black_box(fft.process());
        }
        1 => {
            std::hint::black_box(real_fft.process());
        }
        2 => keep(reg.translate(std::hint::black_box(&shifted)).map(drop)),
        3 => keep(reg.register(std::hint::black_box(&similar)).map(drop)),
        4 => keep(
            reg.register_near(std::hint::black_box(&similar), &prior)
                .map(drop),
        ),
        _ => keep(
            reg.register_near(std::hint::black_box(&tracked), &track_prior)
                .map(drop),
        ),
    });
    let register_near_idle_us = median_after_idle_us(|| {
        keep(
            reg.register_near(std::hint::black_box(&similar), &prior)
                .map(drop),
        );
    });
    if let Some(e) = failed {
        return Err(e).context("registration failed on the benchmark images");
    }
    if args.json {
        let obj = serde_json::json!({
            "size": n,
            "fft_us": fft_us,
            "real_fft_us": real_fft_us,
            "poc_us": poc_us,
            "register_us": register_us,
            "register_near_us": register_near_us,
            "register_near_idle_us": register_near_idle_us,
            "register_track_us": register_track_us,
        });
        println!("{obj}");
    } else {
        println!("size {n}x{n}, medians:");
        println!("  complex f32 2-D FFT (rustfft)   {fft_us:>9.1} us  (the yardstick)");
        println!(
            "  real-input 2-D FFT (rows packed) {real_fft_us:>9.1} us  ({:.2} FFT-times)",
            real_fft_us / fft_us
        );
        println!(
            "  translation-only POC            {poc_us:>9.1} us  ({:.2} FFT-times)",
            poc_us / fft_us
        );
        println!(
            "  full registration               {register_us:>9.1} us  ({:.2} FFT-times)",
            register_us / fft_us
        );
        println!(
            "  registration from a prior       {register_near_us:>9.1} us  ({:.2} FFT-times)",
            register_near_us / fft_us
        );
        println!(
            "  the same, after {:.0} ms idle      {register_near_idle_us:>9.1} us  ({:.2} FFT-times)",
            idle().as_secs_f64() * 1e3,
            register_near_idle_us / fft_us
        );
        println!(
            "  a tracking loop's registration  {register_track_us:>9.1} us  ({:.2} FFT-times)",
            register_track_us / fft_us
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// After each stage's calibration runs, every round runs every stage in turn: the stages
    /// alternate in blocks, [`ROUNDS`] times, and each stage has runs in every round.
    #[test]
    fn the_stages_are_timed_in_interleaved_rounds() {
        let mut log = Vec::new();
        let medians = interleaved_medians_us::<3>(|i| log.push(i));
        let mut blocks = log.clone();
        blocks.dedup();
        let expected: Vec<usize> = (0..=ROUNDS).flat_map(|_| 0..3).collect();
        assert_eq!(blocks, expected, "the order of the stages' blocks");
        for (i, m) in medians.iter().enumerate() {
            assert!(m.is_finite() && *m >= 0.0, "stage {i}: median {m}");
            assert!(
                log.iter().filter(|&&s| s == i).count() >= 4 + ROUNDS,
                "stage {i} ran fewer than its calibration and a run a round"
            );
        }
    }
}

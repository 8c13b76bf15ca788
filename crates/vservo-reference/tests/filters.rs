//! Issue 4: the lag of each derivative filter (paper §6.1) measured on known trajectories.

use vservo_reference::Filter;
use vservo_reference::smooth::derivative;

const T: f64 = 0.125;

fn filters() -> [Filter; 4] {
    [
        Filter::None,
        Filter::paper(),
        Filter::Centred { points: 9 },
        Filter::SavitzkyGolay {
            points: 11,
            order: 2,
        },
    ]
}

/// Lag (s) that best aligns the filtered derivative with the true one, by a 1 ms grid search
/// over the interior samples.
fn best_lag(t: &[f64], est: &[f64], truth: impl Fn(f64) -> f64) -> f64 {
    let inner = 12..t.len() - 12;
    (-1000..=1000)
        .map(|k| k as f64 * 1e-3)
        .map(|lag| {
            let e: f64 = inner
                .clone()
                .map(|i| (est[i] - truth(t[i] - lag)).powi(2))
                .sum();
            (e, lag)
        })
        .fold((f64::INFINITY, 0.0), |a, b| if b.0 < a.0 { b } else { a })
        .1
}

#[test]
fn filter_lags_on_a_known_trajectory() {
    let t: Vec<f64> = (0..161).map(|i| i as f64 * T).collect();
    // Constant acceleration: ξ = a t², dξ/dt = 2 a t, so a lag L shows as 2 a L exactly.
    let a = 3.0;
    let quad: Vec<f64> = t.iter().map(|&t| a * t * t).collect();
    // The spiral's ξx: a sinusoid of period 5 s, 40 px.
    let w = std::f64::consts::TAU / 5.0;
    let sine: Vec<f64> = t.iter().map(|&t| 40.0 * (w * t).sin()).collect();
    for f in filters() {
        let d = derivative(f, &t, &quad);
        let lag_quad = (2.0 * a * t[80] - d[80]) / (2.0 * a);
        let d = derivative(f, &t, &sine);
        let lag_sine = best_lag(&t, &d, |t| 40.0 * w * (w * t).cos());
        println!(
            "filter {f}: lag {lag_quad:.4} s on a ramp, {lag_sine:.3} s on the 5 s sinusoid (nominal {:.4} s)",
            f.nominal_lag_samples() * T
        );
        let nominal = f.nominal_lag_samples() * T;
        assert!(
            (lag_quad - nominal).abs() < 1e-9,
            "{f}: ramp lag {lag_quad} vs {nominal}"
        );
        assert!(
            (lag_sine - nominal).abs() <= 0.005,
            "{f}: sine lag {lag_sine} vs {nominal}"
        );
    }
    // The paper's filter lags 5 samples = 0.625 s; the zero-phase ones do not lag.
    assert!((Filter::paper().nominal_lag_samples() * T - 0.625).abs() < 1e-12);
}

#[test]
fn smoothing_reduces_noise_and_keeps_a_ramp() {
    // White noise on a constant-velocity trajectory: every smoother must cut the derivative's
    // noise and keep its mean.
    let t: Vec<f64> = (0..400).map(|i| i as f64 * T).collect();
    let mut s = 12345u64;
    let mut noise = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.02
    };
    let x: Vec<f64> = t.iter().map(|&t| 10.0 * t + noise()).collect();
    let rms =
        |d: &[f64]| (d[20..380].iter().map(|v| (v - 10.0).powi(2)).sum::<f64>() / 360.0).sqrt();
    let raw = rms(&derivative(Filter::None, &t, &x));
    for f in &filters()[1..] {
        let d = derivative(*f, &t, &x);
        let r = rms(&d);
        println!("filter {f}: derivative noise {r:.4} (raw {raw:.4})");
        assert!(r < 0.5 * raw, "{f}: {r} vs raw {raw}");
    }
}

#[test]
fn filter_text_forms_round_trip_and_reject_bad_values() {
    for f in filters() {
        assert_eq!(f.to_string().parse::<Filter>().unwrap(), f);
    }
    assert!("centred:8".parse::<Filter>().is_err());
    assert!("savitzky-golay:5:5".parse::<Filter>().is_err());
    assert!("median:5".parse::<Filter>().is_err());
    assert_eq!("moving-average".parse::<Filter>().unwrap(), Filter::paper());
}

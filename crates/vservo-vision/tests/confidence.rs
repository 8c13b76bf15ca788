//! A confidence that tells the truth (issue 14): on both banks every failed pair scores below
//! [`CONFIDENCE_THRESHOLD`] and at least 99 % of the successes above it. Mismatched pairs (the
//! key of one pair against the current image of a pair over another photograph) are added to
//! the realism bank as failures that must be flagged. The realism bank is skipped with a message
//! when missing, except under `CI=true`; the clean bank must be present.
//!
//! Every part is held to the target: the clean bank, the realism bank (no failure at or above
//! the threshold since session 13: r121, a near miss at 0.86 that the block correlation could
//! not tell from a success, now registers), the mismatched pairs (every one fails and is
//! flagged) and the 99 % of successes.

use vservo_testkit::pairs::{self as banks, Scored};
use vservo_vision::{CONFIDENCE_THRESHOLD, Config};

/// Realism-bank failures scoring at or above the threshold, at most (issue 14's target).
const TRUSTED_FAILURES_TARGET: usize = 0;

/// Lowest confidence of a success, highest of a failure, and the share of successes at or
/// above the threshold.
fn rule(name: &str, scored: &[Scored]) -> (f64, f64, f64) {
    let ok: Vec<f64> = scored
        .iter()
        .filter(|r| r.success)
        .map(|r| r.confidence)
        .collect();
    let lowest_ok = ok.iter().copied().fold(f64::INFINITY, f64::min);
    let highest_fail = scored
        .iter()
        .filter(|r| !r.success)
        .map(|r| r.confidence)
        .fold(f64::NEG_INFINITY, f64::max);
    let above = 100.0 * ok.iter().filter(|&&c| c >= CONFIDENCE_THRESHOLD).count() as f64
        / ok.len().max(1) as f64;
    println!(
        "{name}: {} pairs, {} failures; lowest confidence of a success {lowest_ok:.4}, highest of \
         a failure {highest_fail:.4}; successes at or above {CONFIDENCE_THRESHOLD}: {above:.1} %",
        scored.len(),
        scored.len() - ok.len(),
    );
    for r in scored
        .iter()
        .filter(|r| r.success != (r.confidence >= CONFIDENCE_THRESHOLD))
    {
        println!(
            "  misjudged {} ({}): e_xy {:.3} px, e_scale {:+.3} %, e_theta {:+.3} deg, confidence {:.4}",
            r.id, r.group, r.e_xy, r.e_scale_pct, r.e_theta_deg, r.confidence
        );
    }
    (lowest_ok, highest_fail, above)
}

#[test]
fn confidence_separates_failures_from_successes() {
    let clean = banks::load(&vservo_testkit::bank());
    let mut failures = Vec::new();
    let scored = banks::run(&clean, Config::new);
    let (_, highest_fail, above) = rule("bank", &scored);
    if highest_fail >= CONFIDENCE_THRESHOLD {
        failures.push(format!("bank: a failure scores {highest_fail:.4}"));
    }
    if above < 99.0 {
        failures.push(format!(
            "bank: only {above:.1} % of successes above the threshold"
        ));
    }

    match banks::realism_bank() {
        Some(dir) => {
            let mut pairs = banks::load(&dir);
            let extra = banks::mismatched(&pairs);
            assert!(!extra.is_empty(), "no mismatched pairs could be made");
            pairs.extend(extra);
            let scored = banks::run(&pairs, Config::new);
            let (_, _, above) = rule("realism bank + mismatched pairs", &scored);
            for r in scored.iter().filter(|r| r.group == "mismatched") {
                if r.success || r.confidence >= CONFIDENCE_THRESHOLD {
                    failures.push(format!(
                        "mismatched pair {} registers or is trusted (confidence {:.4})",
                        r.id, r.confidence
                    ));
                }
            }
            let highest_mismatched = scored
                .iter()
                .filter(|r| r.group == "mismatched")
                .map(|r| r.confidence)
                .fold(f64::NEG_INFINITY, f64::max);
            println!("highest confidence of a mismatched pair {highest_mismatched:.4}");
            let trusted = scored
                .iter()
                .filter(|r| !r.success && r.confidence >= CONFIDENCE_THRESHOLD)
                .count();
            println!(
                "realism: {trusted} failures at or above the threshold (issue 14's target \
                 {TRUSTED_FAILURES_TARGET})"
            );
            if trusted > TRUSTED_FAILURES_TARGET {
                failures.push(format!(
                    "realism: {trusted} failures score at or above the threshold (target \
                     {TRUSTED_FAILURES_TARGET})"
                ));
            }
            if above < 99.0 {
                failures.push(format!(
                    "realism: only {above:.1} % of successes above the threshold"
                ));
            }
        }
        None => println!("(the realism part is skipped)"),
    }
    assert!(
        failures.is_empty(),
        "confidence rule broken: {}",
        failures.join("; ")
    );
}

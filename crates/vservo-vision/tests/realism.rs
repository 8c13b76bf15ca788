//! Accuracy on the realism bank (`VSERVO_REALISM_BANK`, else `testdata/bank-realism`): the
//! similarity task under eleven nuisances of a real camera, scored as its README says, against
//! the targets of issue 14. Skips with a message when the bank is missing, except under
//! `CI=true`, where a missing bank fails.
//!
//! Issue 14's targets: success ≥ 99 % overall and ≥ 95 % in every condition; median |e_xy| ≤
//! 0.15 px in every condition, ≤ 0.3 px for tilt and distortion. Every figure meets them and is
//! held to them (since session 13, `mixed`'s success too: 12 of 12 once the occluded blocks are
//! left out, `Config::occlusion_blocks`). On the in-repository subset (one pair per condition)
//! only success is held, not the medians.

use vservo_testkit::pairs as banks;
use vservo_vision::Config;

/// Issue 14's overall success target, %.
const OVERALL_TARGET: f64 = 99.0;
/// Issue 14's per-condition success target, %.
const CONDITION_TARGET: f64 = 95.0;
/// Fewest pairs of a condition for its median to be held to a bound: the targets are medians
/// over the full bank's 12 pairs per condition, not one pair's error (the in-repository subset
/// holds one per condition, and is held to success only).
const MEDIAN_MIN_PAIRS: usize = 5;

#[test]
fn realism_bank_meets_issue_14s_success_and_accuracy_targets() {
    let Some(dir) = banks::realism_bank() else {
        return;
    };
    let pairs = banks::load(&dir);
    let scored = banks::run(&pairs, Config::new);
    banks::print_verbose(&scored);

    let mut misses = Vec::new();
    println!("condition        n  success%  |e_xy| median px");
    for g in banks::groups(&scored) {
        let rows: Vec<&banks::Scored> = scored.iter().filter(|r| r.group == g).collect();
        let ok = 100.0 * rows.iter().filter(|r| r.success).count() as f64 / rows.len() as f64;
        let med = banks::median(&mut rows.iter().map(|r| r.e_xy).collect::<Vec<_>>());
        println!("{g:<14} {:>3}  {ok:>7.1}   {med:.4}", rows.len());
        // The 4-DOF model itself is off under tilt and distortion (README: model_rms_px).
        let target_px = if g == "tilt" || g == "distortion" {
            0.3
        } else {
            0.15
        };
        if ok < CONDITION_TARGET {
            misses.push(format!("{g} success {ok:.1} % < {CONDITION_TARGET} %"));
        }
        if rows.len() >= MEDIAN_MIN_PAIRS && med > target_px {
            misses.push(format!("{g} median |e_xy| {med:.4} px > {target_px} px"));
        }
    }
    let ok_all = 100.0 * scored.iter().filter(|r| r.success).count() as f64 / scored.len() as f64;
    println!(
        "overall        {:>3}  {ok_all:>7.1}   (issue 14's target {OVERALL_TARGET} %)",
        scored.len()
    );
    for r in scored.iter().filter(|r| !r.success) {
        println!(
            "failure {} ({}): e_xy {:.3} px, e_scale {:+.3}%, e_theta {:+.3}°, peak {:.4}, confidence {:.4}",
            r.id, r.group, r.e_xy, r.e_scale_pct, r.e_theta_deg, r.peak, r.confidence
        );
    }
    if ok_all < OVERALL_TARGET {
        misses.push(format!(
            "overall success {ok_all:.1} % < {OVERALL_TARGET} %"
        ));
    }
    assert!(
        misses.is_empty(),
        "realism bank below issue 14's targets: {}",
        misses.join("; ")
    );
}

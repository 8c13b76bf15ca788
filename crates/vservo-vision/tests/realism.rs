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
    // Refinement steps per pair (coarse and fine levels): what a registration's time follows.
    println!("condition        n  success%  |e_xy| median px  steps");
    for g in banks::groups(&scored) {
        let rows: Vec<&banks::Scored> = scored.iter().filter(|r| r.group == g).collect();
        let ok = 100.0 * rows.iter().filter(|r| r.success).count() as f64 / rows.len() as f64;
        let med = banks::median(&mut rows.iter().map(|r| r.e_xy).collect::<Vec<_>>());
        let steps = rows.iter().map(|r| r.steps).sum::<usize>() as f64 / rows.len() as f64;
        println!(
            "{g:<14} {:>3}  {ok:>7.1}   {med:.4}            {steps:.1}",
            rows.len()
        );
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
    let steps = scored.iter().map(|r| r.steps).sum::<usize>() as f64 / scored.len() as f64;
    println!(
        "overall        {:>3}  {ok_all:>7.1}   (issue 14's target {OVERALL_TARGET} %), {steps:.2} steps",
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

/// The bank's tilt condition mounts the camera 2-5° off the plane normal (README); the other
/// conditions but distortion have none.
const BANK_TILT_DEG: (f64, f64) = (2.0, 5.0);
/// Largest estimate allowed for a pair without tilt: below the operators' default warning
/// bound of 2° (`vservo extract --max-tilt-deg`, `vision.max-tilt-deg`), so that none warns
/// falsely. Measured: defocused pairs (a blurred current image) reach 1.2°, the others 0.3°.
const UNTILTED_MAX_DEG: f64 = 1.5;

#[test]
fn the_mount_tilt_is_estimated_within_the_banks_range_and_near_zero_without_one() {
    let Some(dir) = banks::realism_bank() else {
        return;
    };
    let pairs = banks::load(&dir);
    let f_px = 300.0;
    let tilts = banks::run_with(&pairs, Config::new, |r, p, cur| {
        let m = r.register(cur).expect("register");
        (p.group.clone(), m.mount_tilt_deg(p.w, p.h, f_px))
    });
    let mut misses = Vec::new();
    let mut groups: Vec<&String> = Vec::new();
    for (g, _) in &tilts {
        if !groups.contains(&g) {
            groups.push(g);
        }
    }
    for g in groups {
        let of: Vec<Option<f64>> = tilts
            .iter()
            .filter(|(h, _)| h == g)
            .map(|(_, t)| *t)
            .collect();
        let shown: Vec<String> = of
            .iter()
            .map(|t| t.map_or("-".into(), |t| format!("{t:.2}")))
            .collect();
        println!("{g:<14} mount tilt deg: {}", shown.join(" "));
        if g == "tilt" {
            // A margin of half a degree for the estimate; each pair shows it (2-5° and the
            // bank's motion are well above the sensitivity floor).
            for t in &of {
                if !t.is_some_and(|t| (BANK_TILT_DEG.0 - 0.5..=BANK_TILT_DEG.1 + 0.5).contains(&t))
                {
                    misses.push(format!("tilt pair estimated {t:?}"));
                }
            }
        } else if g != "mixed" && g != "distortion" {
            for t in of.iter().flatten() {
                if *t > UNTILTED_MAX_DEG {
                    misses.push(format!("{g} pair estimated {t:.2}° with no tilt"));
                }
            }
        }
    }
    assert!(misses.is_empty(), "{}", misses.join("; "));
}

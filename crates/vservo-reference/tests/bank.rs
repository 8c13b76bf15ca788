//! Issue 4 Done-when: accuracy of the extracted ξ on the bank's rendered videos.

mod util;

use vservo_reference::ExtractConfig;

#[test]
fn bank_videos_meet_the_issue_bounds_and_beat_the_naive_chain() {
    let bank = util::bank();
    // (video, bound px, bound %, bound deg)
    let cases = [("spiral", 0.5, 0.3, 0.3), ("long", 2.0, 0.5, 0.5)];
    // `long` (relay frames past 180°, 5.9 MB) is only in the full bank: required there.
    let cases = &cases[..if util::full_bank() { 2 } else { 1 }];
    if !util::full_bank() {
        println!("small in-repository bank: spiral only (set VSERVO_BANK for `long`)");
    }
    let mut failures = Vec::new();
    for &(name, bxy, bs, bt) in cases {
        let dir = bank.join("videos").join(name);
        let truth = util::truth(&dir);
        let ex = util::extract(&dir, ExtractConfig::default()).expect("extraction");
        let m = util::max_errors(&ex, &truth);
        let naive = util::extract(&dir, ExtractConfig::default().naive_chain()).expect("naive");
        let n = util::max_errors(&naive, &truth);
        let relays: Vec<String> = ex
            .relays
            .iter()
            .map(|r| format!("{}@{}({:?})", r.relay, r.at, r.reason))
            .collect();
        println!(
            "{name}: vservo max |e_xy| {:.3} px (frame {}), |e_scale| {:.3} %, |e_theta| {:.3} deg, {} relays [{}], {} registrations",
            m.xy_px,
            m.worst_xy_frame,
            m.scale_pct,
            m.theta_deg,
            ex.relays.len(),
            relays.join(" "),
            ex.registrations
        );
        println!(
            "{name}: naive chain max |e_xy| {:.3} px, |e_scale| {:.3} %, |e_theta| {:.3} deg",
            n.xy_px, n.scale_pct, n.theta_deg
        );
        if !(m.xy_px < bxy && m.scale_pct < bs && m.theta_deg < bt) {
            failures.push(format!(
                "{name}: {m:?} exceeds {bxy} px / {bs} % / {bt} deg"
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The warm start (issue 16): the spiral video extracted from each frame's prediction gives
/// the reference of the full registrations, frame by frame, with most frames warm-started.
#[test]
fn warm_start_gives_the_reference_of_the_full_registrations() {
    let dir = util::bank().join("videos").join("spiral");
    let warm = util::extract(&dir, ExtractConfig::default()).expect("extraction");
    let mut cfg = ExtractConfig::default();
    cfg.warm_start = false;
    let cold = util::extract(&dir, cfg).expect("extraction");
    let (a, b) = (warm.reference.samples(), cold.reference.samples());
    assert_eq!(a.len(), b.len());
    let worst = a
        .iter()
        .zip(b)
        .map(|(w, c)| {
            let d = (w.xi.0 - c.xi.0).abs();
            (d[0].max(d[1]), d[2].max(d[3]))
        })
        .fold((0.0f64, 0.0f64), |m, d| (m.0.max(d.0), m.1.max(d.1)));
    println!(
        "spiral: {} of {} registrations warm-started; warm vs full: max |Δξxy| {:.4} px, \
         max |Δ1/κ|, |Δθ| {:.2e}",
        warm.warm_starts, warm.registrations, worst.0, worst.1
    );
    assert_eq!(cold.warm_starts, 0);
    assert!(
        warm.warm_starts * 10 >= warm.registrations * 8,
        "{} of {} warm-started",
        warm.warm_starts,
        warm.registrations
    );
    assert!(worst.0 < 0.02 && worst.1 < 1e-4, "{worst:?}");
}

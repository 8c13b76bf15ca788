//! The registration banks' pairs (`truth.json` and `pairs/` of the clean bank, [`crate::bank`],
//! and of the realism bank, [`realism_bank`]): loaded, registered and scored as their READMEs
//! say (a pair succeeds when |e_xy| < max(1 px, `model_rms_px`), |e_scale| < 1 % and
//! |e_theta| < 0.5 degrees).

use std::path::{Path, PathBuf};

use vservo_vision::{Config, ImageView, Registrar, Registration};

/// One pair of a bank with its truth.
#[derive(Debug, Clone)]
pub struct Pair {
    /// The pair's id (`r000`, ...).
    pub id: String,
    /// `set` in the clean bank, `condition` in the realism bank.
    pub group: String,
    /// Width, px.
    pub w: usize,
    /// Height, px.
    pub h: usize,
    /// The key image, 8-bit gray, row-major.
    pub key: Vec<u8>,
    /// The current image.
    pub cur: Vec<u8>,
    /// True (ξx, ξy), px.
    pub xi: (f64, f64),
    /// True 1/κ.
    pub inv_kappa: f64,
    /// True θ, rad.
    pub theta: f64,
    /// How far the 4-DOF model itself is off (realism bank; 0 elsewhere).
    pub model_rms_px: f64,
    /// The photograph under the pair.
    pub texture: String,
}

/// One pair's errors.
#[derive(Debug, Clone)]
pub struct Scored {
    /// The pair's id.
    pub id: String,
    /// Its set or condition.
    pub group: String,
    /// |e_xy|, px.
    pub e_xy: f64,
    /// e_scale, %.
    pub e_scale_pct: f64,
    /// e_theta, degrees in (−180, 180].
    pub e_theta_deg: f64,
    /// [`Registration::peak`].
    pub peak: f64,
    /// [`Registration::confidence`].
    pub confidence: f64,
    /// [`Registration::zncc`].
    pub zncc: f64,
    /// [`Registration::overlap`].
    pub overlap: f64,
    /// [`Registration::refine_iterations`].
    pub steps: usize,
    /// Whether the pair succeeds by the READMEs' rule.
    pub success: bool,
}

/// The realism bank (README there): `$VSERVO_REALISM_BANK` (the full bank, as `.ci/run` sets
/// it to `../shared/bank-realism`), by default the in-repository subset `testdata/bank-realism`
/// (one pair per condition). `None` when it holds no `truth.json`, which fails under `CI=true`
/// and elsewhere lets a test skip with a message.
pub fn realism_bank() -> Option<PathBuf> {
    let p = std::env::var_os("VSERVO_REALISM_BANK").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../testdata/bank-realism"),
        PathBuf::from,
    );
    if p.join("truth.json").is_file() {
        return Some(p);
    }
    let msg = format!(
        "the realism bank is missing: cannot read {}; set VSERVO_REALISM_BANK to the folder \
         holding truth.json and pairs/",
        p.join("truth.json").display()
    );
    assert!(std::env::var("CI").as_deref() != Ok("true"), "{msg}");
    println!("SKIPPED: {msg}");
    None
}

fn load_gray(path: &Path) -> (usize, usize, Vec<u8>) {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("cannot read bank image {}: {e}", path.display()))
        .into_luma8();
    let (w, h) = img.dimensions();
    (w as usize, h as usize, img.into_raw())
}

/// Reads `truth.json` of `dir` and every image it lists; panics naming what is missing.
pub fn load(dir: &Path) -> Vec<Pair> {
    let path = dir.join("truth.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let truth: serde_json::Value = serde_json::from_str(&text).expect("truth.json is not JSON");
    let pairs = truth["pairs"]
        .as_array()
        .expect("truth.json has no `pairs` array");
    assert!(!pairs.is_empty(), "truth.json lists no pairs");
    pairs
        .iter()
        .map(|p| {
            let s = |k: &str| p[k].as_str().map(str::to_owned);
            let f = |k: &str| p[k].as_f64().unwrap_or_else(|| panic!("pair field {k}"));
            let id = s("id").expect("pair field id");
            let (w, h, key) = load_gray(&dir.join(s("key").expect("pair field key")));
            let (w2, h2, cur) = load_gray(&dir.join(s("cur").expect("pair field cur")));
            assert_eq!((w, h), (w2, h2), "pair {id} sizes differ");
            Pair {
                group: s("condition")
                    .or_else(|| s("set"))
                    .expect("pair field condition or set"),
                id,
                w,
                h,
                key,
                cur,
                xi: (f("xi_x"), f("xi_y")),
                inv_kappa: f("inv_kappa"),
                theta: f("theta_rad"),
                model_rms_px: p["model_rms_px"].as_f64().unwrap_or(0.0),
                texture: s("texture").unwrap_or_default(),
            }
        })
        .collect()
}

/// `d` degrees wrapped to (−180, 180].
pub fn wrap_deg(d: f64) -> f64 {
    let mut d = d.rem_euclid(360.0);
    if d > 180.0 {
        d -= 360.0;
    }
    d
}

/// Scores one registration: success when |e_xy| < max(1 px, model_rms_px), |e_scale| < 1 % and
/// |e_theta| < 0.5 degrees (both READMEs).
pub fn score(p: &Pair, m: &Registration) -> Scored {
    let e_xy = (m.feature.xi_x() - p.xi.0).hypot(m.feature.xi_y() - p.xi.1);
    let e_scale_pct = 100.0 * (m.feature.inv_kappa() / p.inv_kappa - 1.0);
    let e_theta_deg = wrap_deg((m.feature.theta() - p.theta).to_degrees());
    Scored {
        id: p.id.clone(),
        group: p.group.clone(),
        e_xy,
        e_scale_pct,
        e_theta_deg,
        peak: m.peak,
        confidence: m.confidence,
        zncc: m.zncc,
        overlap: m.overlap,
        steps: m.refine_iterations,
        success: e_xy < p.model_rms_px.max(1.0)
            && e_scale_pct.abs() < 1.0
            && e_theta_deg.abs() < 0.5,
    }
}

/// Registers every pair with a registrar made by `config` for the pair's size.
pub fn run(pairs: &[Pair], config: impl Fn(usize, usize) -> Config) -> Vec<Scored> {
    run_with(pairs, config, |r, p, cur| {
        score(p, &r.register(cur).expect("register"))
    })
}

/// For every pair: a registrar made by `config` for the pair's size (planned again only when
/// the size changes), keyed with the pair's key, and `f` given it, the pair and its current
/// image.
pub fn run_with<T>(
    pairs: &[Pair],
    config: impl Fn(usize, usize) -> Config,
    mut f: impl FnMut(&mut Registrar, &Pair, &ImageView<'_>) -> T,
) -> Vec<T> {
    let mut reg: Option<Registrar> = None;
    pairs
        .iter()
        .map(|p| {
            if reg
                .as_ref()
                .is_none_or(|r| r.config().width != p.w || r.config().height != p.h)
            {
                reg = Some(Registrar::new(config(p.w, p.h)).expect("plan"));
            }
            let r = reg.as_mut().expect("planned above");
            r.set_key(&ImageView::new(p.w, p.h, &p.key).expect("view"))
                .expect("key");
            f(r, p, &ImageView::new(p.w, p.h, &p.cur).expect("view"))
        })
        .collect()
}

/// Keys and currents of pairs over different photographs, truth kept from the key's pair
/// (group `mismatched`): every fourth key with the current image of a pair over another
/// photograph. Every one must fail and be flagged.
#[must_use]
pub fn mismatched(pairs: &[Pair]) -> Vec<Pair> {
    let n = pairs.len();
    (0..n)
        .step_by(4)
        .filter_map(|i| {
            let a = &pairs[i];
            let b = (1..n)
                .map(|k| &pairs[(i + k * 7) % n])
                .find(|b| b.texture != a.texture)?;
            Some(Pair {
                id: format!("{}x{}", a.id, b.id),
                group: "mismatched".to_owned(),
                cur: b.cur.clone(),
                key: a.key.clone(),
                texture: a.texture.clone(),
                ..*a
            })
        })
        .collect()
}

/// The median of `v` (sorts it).
pub fn median(v: &mut [f64]) -> f64 {
    percentile(v, 0.5)
}

/// The `q` quantile of `v` (sorts it), interpolated between closest ranks as numpy does.
pub fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    // Linear interpolation between closest ranks (numpy's default).
    let pos = q * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// The groups in first-seen order.
pub fn groups(scored: &[Scored]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for s in scored {
        if !out.contains(&s.group) {
            out.push(s.group.clone());
        }
    }
    out
}

/// Prints every pair when `VSERVO_BANK_VERBOSE` is set.
pub fn print_verbose(scored: &[Scored]) {
    if std::env::var_os("VSERVO_BANK_VERBOSE").is_none() {
        return;
    }
    for r in scored {
        println!(
            "{} {:>12} e_xy {:.4} e_s {:+.4}% e_t {:+.4}° peak {:.3} conf {:.3} {:.3} {:.3} {}",
            r.id,
            r.group,
            r.e_xy,
            r.e_scale_pct,
            r.e_theta_deg,
            r.peak,
            r.confidence,
            r.zncc,
            r.overlap,
            if r.success { "ok" } else { "FAIL" }
        );
    }
}

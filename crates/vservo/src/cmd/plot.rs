//! `vservo plot TELEMETRY --out DIR`: figures like the paper's Figs. 13/14 from a daemon run's
//! telemetry CSV — per feature component the reference (dashed) and the measured feature (solid)
//! over time, plus the commanded velocity — so a run can be judged at a glance.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};

use crate::plot::{self, FIRST, Panel, REFERENCE, SECOND, Series, THIRD};

/// Command-line arguments of `vservo plot`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Telemetry CSV written by `vservo run` (one row per control tick).
    pub telemetry: PathBuf,
    /// Folder for the figures (created if needed).
    #[arg(long)]
    pub out: PathBuf,
    /// Plot only the ticks while the daemon was Running (default: all ticks with a measurement).
    #[arg(long)]
    pub running_only: bool,
}

/// The telemetry columns this command reads.
const COLUMNS: [&str; 14] = [
    "t_us",
    "state",
    "xi_ref_x",
    "xi_ref_y",
    "xi_ref_inv_kappa",
    "xi_ref_theta",
    "xi_c_x",
    "xi_c_y",
    "xi_c_inv_kappa",
    "xi_c_theta",
    "capture_us",
    "v_x",
    "v_y",
    "v_z",
];

/// Columns of the telemetry, by name, for the rows kept.
#[derive(Debug, Default)]
struct Telemetry {
    columns: HashMap<&'static str, Vec<f64>>,
    w_z: Vec<f64>,
}

fn read(path: &Path, running_only: bool) -> anyhow::Result<Telemetry> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.starts_with('#') && !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        bail!(
            "{}: empty file, expected a telemetry CSV header",
            path.display()
        );
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let index = |name: &str| {
        names
            .iter()
            .position(|n| *n == name)
            .with_context(|| format!("{}: no column {name:?} in the header", path.display()))
    };
    let idx: Vec<usize> = COLUMNS.iter().map(|c| index(c)).collect::<Result<_, _>>()?;
    let wz = index("w_z")?;
    let state_at = index("state")?;
    let mut t = Telemetry::default();
    for (lineno, line) in lines {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != names.len() {
            bail!(
                "{}:{}: {} fields, the header has {}",
                path.display(),
                lineno + 1,
                fields.len(),
                names.len()
            );
        }
        if running_only && fields[state_at] != "Running" {
            continue;
        }
        let num = |i: usize| -> anyhow::Result<f64> {
            fields[i].trim().parse::<f64>().with_context(|| {
                format!(
                    "{}:{}: {:?} is not a number in column {}",
                    path.display(),
                    lineno + 1,
                    fields[i],
                    names[i]
                )
            })
        };
        // Ticks before the first measurement carry capture_us = 0: nothing to plot yet.
        if num(idx[10])? == 0.0 {
            continue;
        }
        for (c, &i) in COLUMNS.iter().zip(&idx) {
            if *c == "state" {
                continue;
            }
            t.columns.entry(c).or_default().push(num(i)?);
        }
        t.w_z.push(num(wz)?);
    }
    if t.w_z.is_empty() {
        bail!(
            "{}: no tick with a measurement{}",
            path.display(),
            if running_only { " while Running" } else { "" }
        );
    }
    Ok(t)
}

/// Runs `vservo plot`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let t = read(&args.telemetry, args.running_only)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    let col = |c: &str| t.columns[c].as_slice();
    let t0 = col("t_us")[0];
    let time: Vec<f64> = col("t_us").iter().map(|us| (us - t0) / 1e6).collect();
    let component = |title: &str, unit: &'static str, r: &'static str, c: &'static str| Panel {
        title: title.to_owned(),
        y_label: unit,
        series: vec![
            Series {
                label: "reference",
                values: col(r),
                color: REFERENCE,
                dashed: true,
            },
            Series {
                label: "actual",
                values: col(c),
                color: FIRST,
                dashed: false,
            },
        ],
    };
    let features = [
        component("ξx", "px", "xi_ref_x", "xi_c_x"),
        component("ξy", "px", "xi_ref_y", "xi_c_y"),
        component("1/κ", "ratio", "xi_ref_inv_kappa", "xi_c_inv_kappa"),
        component("θ", "rad", "xi_ref_theta", "xi_c_theta"),
    ];
    let base = args.out.join("tracking");
    plot::write(
        &base,
        "Image feature: reference (dashed) and actual (solid)",
        &time,
        &features,
    )?;
    let velocity = [
        Panel {
            title: "linear velocity".into(),
            y_label: "m/s",
            series: vec![
                Series {
                    label: "vx",
                    values: col("v_x"),
                    color: FIRST,
                    dashed: false,
                },
                Series {
                    label: "vy",
                    values: col("v_y"),
                    color: SECOND,
                    dashed: false,
                },
                Series {
                    label: "vz",
                    values: col("v_z"),
                    color: THIRD,
                    dashed: false,
                },
            ],
        },
        Panel {
            title: "angular velocity".into(),
            y_label: "rad/s",
            series: vec![Series {
                label: "wz",
                values: &t.w_z,
                color: FIRST,
                dashed: false,
            }],
        },
    ];
    plot::write(
        &args.out.join("velocity"),
        "Commanded velocity",
        &time,
        &velocity,
    )?;
    println!(
        "{} ticks plotted: {}/tracking.{{svg,png}}, {}/velocity.{{svg,png}}",
        time.len(),
        args.out.display(),
        args.out.display()
    );
    Ok(())
}

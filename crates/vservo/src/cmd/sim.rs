//! `vservo sim`: the paper's simulations, reproduced with plots.
//!
//! - `paper-4.3`: Table 1 / Figs. 7-8, the proposed feedforward law (Eq. (7), `J_const`) against
//!   the conventional point-feature law (Eqs. (6) and (13)) on the spiral reference, λ = 0.
//! - `paper-5.3`: Fig. 9, depth estimation from registered rendered views: RLS from scale
//!   (Eq. (14)), RLS from translation (Eq. (15)) and the Kalman filter fusing both.
//!
//! Each writes plots (SVG and PNG), the CSV behind them and `summary.json` into `--out`.
//! Parameters come from `config/<scenario>.toml`, compiled in as the default.

mod output;
mod paper43;
mod paper53;

use std::path::PathBuf;

use anyhow::Context as _;

/// The scenarios `vservo sim` can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Scenario {
    /// §4.3: proposed vs conventional feedforward on the spiral of Table 1 (Figs. 7, 8).
    #[value(name = "paper-4.3")]
    Paper43,
    /// §5.3: depth estimation from registered rendered views (Fig. 9).
    #[value(name = "paper-5.3")]
    Paper53,
}

impl Scenario {
    fn name(self) -> &'static str {
        match self {
            Self::Paper43 => "paper-4.3",
            Self::Paper53 => "paper-5.3",
        }
    }
}

/// Command-line arguments of `vservo sim`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The scenario to run.
    #[arg(value_enum)]
    pub scenario: Scenario,
    /// Output directory for plots, CSV and summary.json (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Scenario parameters (TOML); default: the shipped config/SCENARIO.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Runs `vservo sim`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let text = match &args.config {
        Some(path) => Some(
            std::fs::read_to_string(path)
                .with_context(|| format!("reading config {}", path.display()))?,
        ),
        None => None,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating output directory {}", args.out.display()))?;
    let origin = args.config.as_ref().map_or_else(
        || format!("built-in config/{}.toml", args.scenario.name()),
        |p| p.display().to_string(),
    );
    match args.scenario {
        Scenario::Paper43 => {
            let cfg = paper43::Config::parse(text.as_deref().unwrap_or(paper43::DEFAULT_CONFIG))
                .with_context(|| format!("in {origin}"))?;
            paper43::run(&cfg, &args.out)
        }
        Scenario::Paper53 => {
            let cfg = paper53::Config::parse(text.as_deref().unwrap_or(paper53::DEFAULT_CONFIG))
                .with_context(|| format!("in {origin}"))?;
            paper53::run(&cfg, &args.out)
        }
    }
}

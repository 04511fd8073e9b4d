//! `chargran reproduce [--out report] [--seed S] [--quick] [--jobs J]`: the paper, through
//! `report::reproduce` (the bundled study `paper` run in `OUT/study/`, then the figures, tables
//! and report.md from its units).

use super::progress::Terminal;
use crate::report::reproduce::{reproduce, ReproduceOptions};
use crate::{Error, Result};
use std::path::PathBuf;

/// Reproduce the paper: packing, all protocols, events, Tables 1–2, Maxwell relation, figures 1–11, report.md.
#[derive(Debug, Clone, clap::Args)]
pub struct ReproduceArgs {
    /// Output directory: figures/, tables/, report.md and the study directory study/ that holds
    /// the runs (re-running continues where it stopped).
    #[arg(long, default_value = "report")]
    pub out: PathBuf,
    /// Seed of the packing.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Shortened ranges: the same pipeline in a few minutes.
    #[arg(long)]
    pub quick: bool,
    /// Protocol chains (the study's units) run at the same time, the threads shared out among
    /// them (default: all three where there are at least 2 threads: the chains are independent,
    /// and with more chains than cores none is left idle while the last one finishes).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

/// Run `reproduce`; returns what it prints.
pub fn run(cmd: &ReproduceArgs) -> Result<String> {
    let jobs = match cmd.jobs {
        Some(0) => return Err(Error::InvalidArgument("--jobs must be at least 1".into())),
        Some(j) => j,
        None if rayon::current_num_threads() >= 2 => 3,
        None => 1,
    };
    let options = ReproduceOptions { out: cmd.out.clone(), seed: cmd.seed, quick: cmd.quick, jobs };
    reproduce(&options, &Terminal::steps(cmd.quiet))
}

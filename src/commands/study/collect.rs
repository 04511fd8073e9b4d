//! `chargran study collect DIR`: the units' results gathered into `DIR/summary`.

use crate::study;
use crate::Result;
use std::path::PathBuf;

/// Gather the units' results into DIR/summary (units.csv, events.csv, summary.md).
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct CollectArgs {
    /// The study directory.
    pub dir: PathBuf,
}

/// Run `study collect`; returns what it prints.
pub(crate) fn run(cmd: &CollectArgs) -> Result<String> {
    let dir = &cmd.dir;
    let resolved = study::read_resolved(dir)?;
    let collected = study::collect::collect(dir, &resolved)?;
    let figures = crate::report::summary_figures::summary_figures(&dir.join("summary"), &resolved.name, &collected)?;
    let mut out: String = collected.written.iter().map(|p| format!("wrote {}\n", p.display())).collect();
    out += &format!("wrote {} figures (PNG and SVG) in {}\n", figures.len(), dir.join("summary").display());
    Ok(out)
}

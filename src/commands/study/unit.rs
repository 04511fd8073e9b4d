//! `chargran study unit DIR --index I`: one unit of a study directory, started or resumed.

use super::{failure, Stoppable};
use crate::commands::progress::Terminal;
use crate::study;
use crate::study::run::Ending;
use crate::{Error, Result};
use std::path::PathBuf;

/// Start or resume one unit of a study directory (what a Slurm array task runs).
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct UnitArgs {
    /// The study directory.
    pub dir: PathBuf,
    /// The unit's index (study.resolved.toml).
    #[arg(long)]
    pub index: usize,
    /// No log lines.
    #[arg(long)]
    pub quiet: bool,
}

/// Run `study unit`; returns what it prints.
pub(crate) fn run(cmd: &UnitArgs) -> Result<String> {
    let (dir, index, quiet) = (cmd.dir.as_path(), cmd.index, cmd.quiet);
    let resolved = study::read_resolved(dir)?;
    let unit = resolved.unit.get(index).ok_or_else(|| {
        Error::InvalidArgument(format!(
            "--index {index}: the study has units 0..={}",
            resolved.unit.len().saturating_sub(1)
        ))
    })?;
    let terminal = Terminal::steps(quiet);
    let observer = Stoppable::with_signals(&terminal)?;
    let o = study::run_unit(dir, &resolved, unit, &study::Packings::default(), &observer)?;
    let missing = study::run::missing_results(dir, &resolved, unit, &o);
    if o.is_done() && !missing.is_empty() {
        return Err(Error::in_file(
            study::run::unit_dir(dir, unit),
            format!(
                "{} by its outcome.json, but {} missing: remove the unit's directory to run it again",
                o.outcome,
                missing.join(", ")
            ),
        ));
    }
    match o.outcome {
        Ending::Failed => Err(failure(
            o.exit_code.unwrap_or(crate::error::EXIT_INPUT),
            o.reason.clone().unwrap_or_default(),
            &study::run::unit_dir(dir, unit),
        )),
        Ending::Stopped => Ok(format!(
            "unit {index} {}: stopped in protocol {}: no stable state at {} = {}\n",
            unit.name,
            o.protocol.unwrap_or(0),
            o.control.map_or("?", |c| c.name()),
            o.value.unwrap_or(f64::NAN)
        )),
        Ending::Finished => Ok(format!("unit {index} {}: finished\n", unit.name)),
    }
}

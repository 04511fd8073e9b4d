//! `chargran plot RUN_DIR [--out FIGDIR] [--event K]`: the figures of one run directory of `shear` or
//! `field` (a study unit's `units/NAME/K-PROTOCOL/` included), as PNG and SVG, with the
//! plotting code of `reproduce` (`report::run_figures`, which lists the files). FIGDIR defaults
//! to `RUN_DIR/figures`; nothing else in the run directory is written, and its lock is not
//! taken, so a running, interrupted or read-only run can be plotted.

use crate::report::run_figures::{plot_run, PlotReport, RunStatus};
use crate::Result;
use std::path::PathBuf;

/// Figures of one run directory (stress, energy, polarization and λ_min against the control,
/// the λ_min approach and u, Ψ_min of an event) as PNG and SVG.
#[derive(Debug, Clone, clap::Args)]
pub struct PlotArgs {
    /// The run directory (of `shear` or `field`, a study unit's included).
    pub dir: PathBuf,
    /// Folder for the figures [default: DIR/figures].
    #[arg(long, value_name = "FIGDIR")]
    pub out: Option<PathBuf>,
    /// The event of the λ_min and arrow figures, by its index K in events.json [default: the
    /// largest stress drop at the onset among the events with a λ_min series].
    #[arg(long, value_name = "K")]
    pub event: Option<usize>,
}

/// What `plot` prints: the run, notes, then every file written, one per line.
fn format_report(r: &PlotReport) -> String {
    let status = match &r.status {
        RunStatus::Finished => "finished".to_string(),
        RunStatus::Unfinished { planned_steps: Some(n) } => format!("unfinished ({n} steps planned)"),
        RunStatus::Unfinished { planned_steps: None } => "unfinished".to_string(),
        RunStatus::Stopped(s) => format!("stopped at step {}: {}", s.step, s.reason),
    };
    let mut out = format!(
        "{}: {}, steps {}–{} ({} rows), {} event steps, {} analysed events; {status}\n",
        r.dir.display(),
        r.protocol,
        r.steps.0,
        r.steps.1,
        r.rows,
        r.event_rows,
        r.analysed_events
    );
    if let Some(line) = r.torn_line {
        out.push_str(&format!(
            "note: {}:{line}: the last line has no newline (a row being written, or torn by a kill): left out\n",
            r.dir.join(crate::rundir::STEPS_FILE).display()
        ));
    }
    match r.chosen_event {
        Some((i, step)) => out.push_str(&format!("event figures: event {i} (step {step})\n")),
        None => out.push_str("event figures: none (no event with a λ_min series)\n"),
    }
    for p in &r.removed {
        out.push_str(&format!("removed {} (an earlier plot's, not drawn for this run)\n", p.display()));
    }
    out.push_str(&format!("wrote {} files to {}:\n", r.files.len(), r.out.display()));
    for f in &r.files {
        out.push_str(&format!("{}\n", f.display()));
    }
    out
}

/// Run `plot`; returns what it prints.
pub fn run(cmd: &PlotArgs) -> Result<String> {
    Ok(format_report(&plot_run(&cmd.dir, cmd.out.as_deref(), cmd.event)?))
}

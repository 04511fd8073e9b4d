//! `chargran study status DIR`: the state of every unit of a study directory.

use crate::commands::Outcome;
use crate::study::{self, slurm, UnitState};
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Per unit: done, stopped, running, failed (with the error) or pending; the Slurm state where squeue answers.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct StatusArgs {
    /// The study directory.
    pub dir: PathBuf,
}

/// Run `study status`: one line per unit, and the counts; bad input (exit 3) where a done unit
/// has lost results (a `damaged` unit, its missing files listed), so that a script sees an
/// incomplete study.
pub(crate) fn run(cmd: &StatusArgs) -> Outcome {
    let dir = &cmd.dir;
    match status_lines(dir) {
        Ok((text, damaged)) if damaged > 0 => (
            text,
            Err(Error::in_file(
                dir,
                format!("{damaged} done unit(s) lack results their outcome.json promises (`damaged` above)"),
            )),
        ),
        Ok((text, _)) => (text, Ok(())),
        Err(e) => (String::new(), Err(e)),
    }
}

fn status_lines(dir: &Path) -> Result<(String, usize)> {
    let resolved = study::read_resolved(dir)?;
    let slurm = slurm::squeue_states(dir);
    let mut out = String::new();
    let mut counts = std::collections::BTreeMap::<&str, usize>::new();
    for u in &resolved.unit {
        let state = study::unit_state(dir, &resolved, u)?;
        *counts.entry(state.word()).or_default() += 1;
        let detail = match &state {
            UnitState::Done(o) if o.is_stopped() => format!(
                "  protocol {}: no stable state at {} = {}",
                o.protocol.unwrap_or(0),
                o.control.map_or("?", |c| c.name()),
                o.value.unwrap_or(f64::NAN)
            ),
            UnitState::Failed(o) => format!("  {}", o.reason.as_deref().unwrap_or("")),
            UnitState::Damaged { outcome, missing } => {
                format!("  {} by its outcome.json, but missing: {}", outcome.outcome, missing.join(", "))
            }
            _ => String::new(),
        };
        let queue = match &slurm {
            Some(states) => format!("  slurm {}", states.get(&u.index).map(String::as_str).unwrap_or("-")),
            None => String::new(),
        };
        out += &format!("{:>5}  {:<8} {}{queue}{detail}\n", u.index, state.word(), u.name);
    }
    let summary: Vec<String> = counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
    out += &format!("study {}: {} units: {}\n", resolved.name, resolved.unit.len(), summary.join(", "));
    Ok((out, counts.get("damaged").copied().unwrap_or(0)))
}

//! `chargran study run STUDY.toml --out DIR [--jobs J] [--allow-changed]`: every unit of a study
//! on this machine.

use super::{failure, Stoppable};
use crate::commands::progress::Terminal;
use crate::commands::Outcome;
use crate::study;
use crate::{Error, Result};
use std::path::PathBuf;

/// Run every unit of a study here, J at a time (a killed run resumes with the same command).
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct RunArgs {
    /// The study file (TOML).
    pub study: PathBuf,
    /// The study directory.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Units run at the same time; each runs on --threads threads, by default the cores shared out
    /// among the jobs.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Accept an edited study file: add its new units, keep the finished ones.
    #[arg(long)]
    pub allow_changed: bool,
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

/// `study run`, each unit on `threads` threads (None: the cores shared out among the jobs):
/// what it prints, and its exit status: that of its failed unit of the lowest index (as
/// `study unit` gives it) where a unit failed, else bad input where a unit done before has lost
/// results (docs/studies.md, "Commands").
pub(crate) fn run(cmd: &RunArgs, threads: Option<usize>) -> Outcome {
    match run_units(cmd, threads) {
        Ok((text, result)) => (text, result),
        Err(e) => (String::new(), Err(e)),
    }
}

fn run_units(cmd: &RunArgs, threads: Option<usize>) -> Result<Outcome> {
    if cmd.jobs == 0 {
        return Err(Error::InvalidArgument("--jobs must be at least 1".into()));
    }
    let file = study::read_study(&cmd.study)?;
    let resolved = study::open_study(&file, &cmd.out, cmd.allow_changed)?;
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let threads = threads.unwrap_or((cores / cmd.jobs).max(1));
    let terminal = Terminal::units(cmd.quiet);
    let observer = Stoppable::with_signals(&terminal)?;
    let t = study::run_study(&cmd.out, &resolved, cmd.jobs, threads, &observer)?;
    let mut text = format!(
        "study {} in {}: {} units: {} finished, {} stopped, {} failed, {} done before",
        resolved.name,
        cmd.out.display(),
        resolved.unit.len(),
        t.finished,
        t.stopped,
        t.failed,
        t.skipped
    );
    if !t.damaged.is_empty() {
        text += &format!(", {} damaged (done, results missing)", t.damaged.len());
    }
    if t.elsewhere > 0 {
        text += &format!(", {} running elsewhere (another process holds them)", t.elsewhere);
    }
    text.push('\n');
    let result = match (&t.first_failure, t.damaged.first()) {
        (Some((index, code, reason)), _) => Err(failure(
            *code,
            format!("{} of {} units failed; the first, unit {index}: {reason}", t.failed, resolved.unit.len()),
            &study::run::unit_dir(&cmd.out, &resolved.unit[*index]),
        )),
        (None, Some(&index)) => Err(Error::in_file(
            study::run::unit_dir(&cmd.out, &resolved.unit[index]),
            format!(
                "{} done unit(s) lack results their outcome.json promises (`chargran study status {}` lists them)",
                t.damaged.len(),
                cmd.out.display()
            ),
        )),
        (None, None) => Ok(()),
    };
    Ok((text, result))
}

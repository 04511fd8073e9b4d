//! Runs the plan's chains of dependent runs: each chain in order (a run that starts from
//! another's final state waits for it), `jobs` chains at a time, each on its share of the
//! cores. Every run resumes from its checkpoint where it stopped, and a finished one is skipped.

use super::plan::{RunPlan, Start, Study, TableKind};
use super::tables::{table_steps, TABLE1_FIELDS, TABLE2_STRAINS};
use super::ReproduceOptions;
use crate::io::read_extxyz;
use crate::observe::{LogOnly, Observer};
use crate::protocols::ramp::{default_settings, resume, start, RampSettings};
use crate::rundir::{is_run_directory, stopped_reason};
use crate::{Error, Result};
use std::path::Path;
use std::time::Instant;

/// What a finished run reports to the scheduler.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// The run's name.
    pub name: String,
    /// Wall time of this invocation \[s\].
    pub wall_s: f64,
    /// The (table value, step) pairs of its table snapshots.
    pub table_steps: Vec<(f64, usize)>,
}

fn run_stage(dir: &Path, settings: &RampSettings, observer: &dyn Observer) -> Result<()> {
    if dir.join("final.xyz").exists() || stopped_reason(dir).is_some() {
        return Ok(());
    }
    if is_run_directory(dir) {
        resume(dir, observer, Some(&settings.protocol))?;
    } else {
        start(settings, dir, true, observer)?;
    }
    Ok(())
}

/// Run one run of the plan (resuming it where it stopped).
fn run_plan(
    study: &Study,
    plan: &RunPlan,
    runs: &Path,
    packing: &Path,
    opts: &ReproduceOptions,
    observer: &dyn Observer,
) -> Result<RunOutcome> {
    let t = Instant::now();
    let dir = runs.join(&plan.name);
    let input = match &plan.from {
        Start::Packing => packing.to_path_buf(),
        Start::FinalStateOf(parent) => runs.join(parent).join("final.xyz"),
    };
    let start_state = read_extxyz(&input)?;
    let c0 = plan.control.value(&start_state);
    let steps = ((plan.to - c0) / plan.step).round() as usize;
    let mut settings = default_settings(input, plan.control, c0, plan.step, steps);
    // One analysed event per protocol fills the figures (quick); later events are still flagged.
    settings.analyse_first = plan.analyse_first;
    let table = match plan.table {
        Some(TableKind::Polarizability) => table_steps(&TABLE1_FIELDS, c0, plan.step, steps),
        Some(TableKind::Piezoelectric) => table_steps(&TABLE2_STRAINS, c0, plan.step, steps),
        None => Vec::new(),
    };
    settings.snapshots_at = table.iter().map(|x| x.1).collect();
    observer.log(&format!("  {}: {} steps of {} to {}", plan.name, steps, plan.step, plan.to));
    // Concurrent runs would garble each other's progress bars: report per run instead.
    let log_only = LogOnly(observer);
    match run_stage(&dir, &settings, if opts.jobs > 1 { &log_only } else { observer }) {
        // A run that found no stable state past some point is kept as far as it got (the
        // report says where and why); a run that another starts from cannot end early.
        Err(e) if stopped_reason(&dir).is_some() && !study.is_needed(plan) => {
            observer.log(&format!("  {} stopped early: {e}", plan.name));
        }
        other => other?,
    }
    let elapsed = t.elapsed().as_secs_f64();
    observer.log(&format!("  {} done in {elapsed:.0} s", plan.name));
    Ok(RunOutcome { name: plan.name.clone(), wall_s: elapsed, table_steps: table })
}

/// Run every chain of `study` ([`Study::chains`]), `opts.jobs` at a time, into `runs/NAME`.
/// A chain that fails stops (its later runs need its output); the others go on, so a re-run
/// only has the failed part to redo. Returns the outcomes in plan order, or the first error.
pub fn run_chains(
    study: &Study,
    runs: &Path,
    packing: &Path,
    opts: &ReproduceOptions,
    observer: &dyn Observer,
) -> Result<Vec<RunOutcome>> {
    let chains = study.chains();
    let jobs = opts.jobs.clamp(1, chains.len().max(1));
    let threads_per_job = (rayon::current_num_threads() / jobs).max(1);
    observer.log(&format!(
        "[2–5/7] protocols: {} chains, {jobs} at a time, {threads_per_job} thread(s) each",
        chains.len()
    ));
    let queue = std::sync::Mutex::new(std::collections::VecDeque::from(chains));
    let results: std::sync::Mutex<Vec<RunOutcome>> = std::sync::Mutex::new(Vec::new());
    let first_error: std::sync::Mutex<Option<Error>> = std::sync::Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads_per_job).build() {
                    Ok(pool) => pool,
                    Err(e) => {
                        *first_error.lock().expect("lock") = Some(Error::InvalidArgument(format!("thread pool: {e}")));
                        return;
                    }
                };
                loop {
                    let Some(chain) = queue.lock().expect("lock").pop_front() else { break };
                    for plan in chain {
                        match pool.install(|| run_plan(study, plan, runs, packing, opts, observer)) {
                            Ok(r) => results.lock().expect("lock").push(r),
                            Err(e) => {
                                observer.log(&format!("  {} failed: {e}", plan.name));
                                first_error.lock().expect("lock").get_or_insert(e);
                                break;
                            }
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().expect("lock") {
        return Err(e);
    }
    let mut results = results.into_inner().expect("lock");
    results.sort_by_key(|r| study.runs.iter().position(|q| q.name == r.name));
    Ok(results)
}

//! `chargran study run|unit|status|collect|slurm` (README, "Studies"): the study commands over
//! [`crate::study`], and the signal handling that lets a unit stop at a checkpoint: SIGUSR1
//! (Slurm's warning before the time limit), SIGTERM and SIGINT set a flag that the observer's
//! `stop_requested` reads; a second SIGINT or SIGTERM ends the program at once.

use super::progress::Terminal;
use crate::observe::Observer;
use crate::study::{self, slurm, UnitState};
use crate::{Error, Result};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Forwards everything to an inner observer, and asks the computation to stop once a signal
/// has set the flag.
pub struct Stoppable<'a> {
    inner: &'a dyn Observer,
    flag: Arc<AtomicBool>,
}

impl<'a> Stoppable<'a> {
    /// Install the handlers of SIGUSR1, SIGTERM and SIGINT for the life of the program and
    /// observe through `inner`.
    pub fn with_signals(inner: &'a dyn Observer) -> Result<Self> {
        let flag = Arc::new(AtomicBool::new(false));
        let fail = |e: std::io::Error| Error::io("signal handler", e);
        for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
            // The second of these ends the program (exit 1) without waiting for a checkpoint.
            signal_hook::flag::register_conditional_shutdown(sig, 1, flag.clone()).map_err(fail)?;
            signal_hook::flag::register(sig, flag.clone()).map_err(fail)?;
        }
        signal_hook::flag::register(signal_hook::consts::SIGUSR1, flag.clone()).map_err(fail)?;
        Ok(Self { inner, flag })
    }
}

impl Observer for Stoppable<'_> {
    fn started(&self, total: u64, done: u64) {
        self.inner.started(total, done);
    }
    fn advanced(&self, done: u64, status: &str) {
        self.inner.advanced(done, status);
    }
    fn finished(&self) {
        self.inner.finished();
    }
    fn log(&self, line: &str) {
        self.inner.log(line);
    }
    fn stop_requested(&self) -> Option<String> {
        if self.flag.load(Ordering::SeqCst) {
            Some("a signal (SIGUSR1, SIGTERM or SIGINT) asked to stop".into())
        } else {
            self.inner.stop_requested()
        }
    }
}

/// Options of `study run`.
#[derive(Debug, Clone)]
pub struct RunCommand {
    /// The study file.
    pub study: PathBuf,
    /// The study directory.
    pub out: PathBuf,
    /// Units at a time.
    pub jobs: usize,
    /// Threads per unit (None: the cores shared out among the jobs).
    pub threads: Option<usize>,
    /// Accept an edited study file.
    pub allow_changed: bool,
    /// No progress output.
    pub quiet: bool,
}

/// `study run`: what it prints, and its exit status: that of its failed unit of the lowest
/// index (as `study unit` gives it) where a unit failed, else bad input where a unit done
/// before has lost results (README, "Commands").
pub fn run(cmd: &RunCommand) -> (String, Result<()>) {
    match run_units(cmd) {
        Ok((text, result)) => (text, result),
        Err(e) => (String::new(), Err(e)),
    }
}

fn run_units(cmd: &RunCommand) -> Result<(String, Result<()>)> {
    if cmd.jobs == 0 {
        return Err(Error::InvalidArgument("--jobs must be at least 1".into()));
    }
    let file = study::read_study(&cmd.study)?;
    let resolved = study::open_study(&file, &cmd.out, cmd.allow_changed)?;
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let threads = cmd.threads.unwrap_or((cores / cmd.jobs).max(1));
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

/// The error a failed unit's command exits with, of the exit status its outcome records
/// (`udir` is the unit's directory, for an I/O failure).
fn failure(exit_code: u8, reason: String, udir: &Path) -> Error {
    match exit_code {
        crate::error::EXIT_NO_STABLE_STATE => Error::NotConverged(reason),
        crate::error::EXIT_NUMERICAL => Error::Numerical(reason),
        crate::error::EXIT_USAGE => Error::InvalidArgument(reason),
        crate::error::EXIT_IO => Error::io(udir, std::io::Error::other(reason)),
        crate::error::EXIT_BUSY => Error::Busy(reason),
        _ => Error::InvalidState(reason),
    }
}

/// `study unit DIR --index I`: start or resume one unit (what a Slurm array task runs).
pub fn unit(dir: &Path, index: usize, quiet: bool) -> Result<String> {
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
    match o.outcome.as_str() {
        "failed" => Err(failure(
            o.exit_code.unwrap_or(crate::error::EXIT_INPUT),
            o.reason.clone().unwrap_or_default(),
            &study::run::unit_dir(dir, unit),
        )),
        "stopped" => Ok(format!(
            "unit {index} {}: stopped in protocol {}: no stable state at {} = {}\n",
            unit.name,
            o.protocol.unwrap_or(0),
            o.control.as_deref().unwrap_or("?"),
            o.value.unwrap_or(f64::NAN)
        )),
        _ => Ok(format!("unit {index} {}: finished\n", unit.name)),
    }
}

/// `study status DIR`: one line per unit, and the counts; bad input (exit 3) where a done unit
/// has lost results (a `damaged` unit, its missing files listed), so that a script sees an
/// incomplete study.
pub fn status(dir: &Path) -> (String, Result<()>) {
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
            UnitState::Done(o) if o.outcome == "stopped" => format!(
                "  protocol {}: no stable state at {} = {}",
                o.protocol.unwrap_or(0),
                o.control.as_deref().unwrap_or("?"),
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

/// `study collect DIR`.
pub fn collect(dir: &Path) -> Result<String> {
    let resolved = study::read_resolved(dir)?;
    let collected = study::collect::collect(dir, &resolved)?;
    let figures = crate::report::summary_figures::summary_figures(&dir.join("summary"), &resolved.name, &collected)?;
    let mut out: String = collected.written.iter().map(|p| format!("wrote {}\n", p.display())).collect();
    out += &format!("wrote {} figures (PNG and SVG) in {}\n", figures.len(), dir.join("summary").display());
    Ok(out)
}

/// `study example [NAME]`: the bundled study file's text, or the list of bundled studies.
pub fn example(name: Option<&str>) -> Result<String> {
    use crate::study::examples::{example, read_example, EXAMPLES};
    match name {
        None => Ok(EXAMPLES.iter().map(|e| format!("{:<16}{}\n", e.name, e.about)).collect()),
        // Read first: the refusal of an unknown name lists the bundled ones.
        Some(name) => read_example(name).map(|_| example(name).expect("read").text.to_string()),
    }
}

/// Options of `study slurm`.
#[derive(Debug, Clone)]
pub struct SlurmCommand {
    /// The study file.
    pub study: PathBuf,
    /// The study directory.
    pub out: PathBuf,
    /// Call sbatch.
    pub submit: bool,
    /// Accept an edited study file.
    pub allow_changed: bool,
    /// The array's options (`program` is filled in here).
    pub options: slurm::SlurmOptions,
}

/// `study slurm`.
pub fn slurm(cmd: &SlurmCommand) -> Result<String> {
    let file = study::read_study(&cmd.study)?;
    let resolved = study::open_study(&file, &cmd.out, cmd.allow_changed)?;
    let dir = std::fs::canonicalize(&cmd.out).map_err(|e| Error::io(&cmd.out, e))?;
    let mut options = cmd.options.clone();
    options.program = std::env::current_exe().map_err(|e| Error::io("the program's path", e))?;
    let script = slurm::write_array_script(&dir, &resolved, &options)?;
    let mut out = format!("wrote {} ({} array tasks)\n", script.display(), resolved.unit.len());
    if cmd.submit {
        let id = slurm::submit(&dir)?;
        out += &format!("submitted job {id} (recorded in {})\n", slurm::job_id_path(&dir).display());
    } else {
        out += &format!("submit it with: sbatch {}\n", script.display());
    }
    Ok(out)
}

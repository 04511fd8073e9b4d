//! `chargran study run|unit|status|collect|example|slurm` (docs/studies.md, "Studies"): the study
//! commands over [`crate::study`], one file each, and the signal handling that lets a unit stop
//! at a checkpoint: SIGUSR1 (Slurm's warning before the time limit), SIGTERM and SIGINT set a
//! flag that the observer's `stop_requested` reads; a second SIGINT or SIGTERM ends the program
//! at once.

pub(crate) mod collect;
pub(crate) mod example;
pub(crate) mod run;
pub(crate) mod slurm;
pub(crate) mod status;
pub(crate) mod unit;

use super::{printed, GlobalArgs, Outcome};
use crate::observe::Observer;
use crate::{Error, Result};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Forwards everything to an inner observer, and asks the computation to stop once a signal
/// has set the flag.
pub(crate) struct Stoppable<'a> {
    inner: &'a dyn Observer,
    flag: Arc<AtomicBool>,
}

impl<'a> Stoppable<'a> {
    /// Install the handlers of SIGUSR1, SIGTERM and SIGINT for the life of the program and
    /// observe through `inner`.
    pub(crate) fn with_signals(inner: &'a dyn Observer) -> Result<Self> {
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
    fn stage(&self, status: &str) {
        self.inner.stage(status);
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

/// Studies: sweeps and ensembles of packings and protocols from a study file (docs/studies.md, "Studies").
#[derive(Debug, Clone, clap::Args)]
pub struct StudyArgs {
    #[command(subcommand)]
    what: StudyCommand,
}

// Each subcommand's help comes from its arguments' doc comment, in its own file; a doc comment
// here would replace it.
// `slurm`'s options make its variant the largest: the command line is parsed once, so its
// size costs nothing worth a box.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, clap::Subcommand)]
enum StudyCommand {
    Run(run::RunArgs),
    Unit(unit::UnitArgs),
    Status(status::StatusArgs),
    Collect(collect::CollectArgs),
    Example(example::ExampleArgs),
    Slurm(slurm::SlurmArgs),
}

/// Run a study command: what it prints, and whether it succeeded.
pub fn run(cmd: &StudyArgs, global: &GlobalArgs) -> Outcome {
    match &cmd.what {
        StudyCommand::Run(c) => run::run(c, global.threads),
        StudyCommand::Unit(c) => printed(unit::run(c)),
        StudyCommand::Status(c) => status::run(c),
        StudyCommand::Collect(c) => printed(collect::run(c)),
        StudyCommand::Example(c) => printed(example::run(c)),
        StudyCommand::Slurm(c) => printed(slurm::run(c)),
    }
}

/// The error a failed unit's command exits with, of the exit status its outcome records
/// (`udir` is the unit's directory, for an I/O failure).
pub(super) fn failure(exit_code: u8, reason: String, udir: &Path) -> Error {
    match exit_code {
        crate::error::EXIT_NO_STABLE_STATE => Error::NotConverged(reason),
        crate::error::EXIT_NUMERICAL => Error::Numerical(reason),
        crate::error::EXIT_USAGE => Error::InvalidArgument(reason),
        crate::error::EXIT_IO => Error::io(udir, std::io::Error::other(reason)),
        crate::error::EXIT_BUSY => Error::Busy(reason),
        _ => Error::InvalidState(reason),
    }
}

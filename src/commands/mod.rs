//! The command-line program's commands, as library functions. Each file holds one command: its
//! options, declared once as a `clap::Args` struct whose doc comments are the help texts, and
//! the `run` that works on that struct, so every command is usable (and testable) from Rust.
//! `main.rs` only parses the arguments, calls the command's `run` and turns its result into
//! stdout and the exit status. Options that several commands take are declared here.
//!
//! The doc comments here are help texts first: a unit in brackets (`[d]`) is written as the
//! program prints it, not escaped for rustdoc, which would read it as a link.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::private_intra_doc_links)]

pub mod bench;
pub mod export;
pub mod field;
pub mod import_lammps;
pub mod inspect;
pub mod plot;
pub mod prepare;
pub(crate) mod progress;
pub(crate) mod ramp;
pub mod relax;
pub mod reproduce;
pub mod shear;
pub mod study;
pub mod trajectory;
pub mod verify;

use crate::sparse::LinearAlgebra;
use crate::spectrum::Solver;
use crate::{Error, Result};

/// Most worker threads a command may ask for.
pub(crate) const MAX_THREADS: usize = 1024;

/// The options of the program itself, which every command accepts (global: before or after the
/// command's name).
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct GlobalArgs {
    /// Worker threads (default: one per core; results are bit-identical for any count).
    #[arg(long, global = true, value_name = "T")]
    pub threads: Option<usize>,
}

/// `--linear-algebra`, of every command that factorizes the restricted Hessian.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct LinearAlgebraArg {
    /// How the restricted Hessian is factorized: dense, sparse, preconditioned (no factor of
    /// H: conjugate gradients and Davidson preconditioned by the contact network), or auto (the
    /// faster route for the system's size) [default: auto].
    #[arg(long = "linear-algebra", value_name = "auto|dense|sparse|preconditioned")]
    pub linear_algebra: Option<LinearAlgebra>,
}

impl LinearAlgebraArg {
    /// The route asked for, `auto` where the option was not given.
    pub(crate) fn route(self) -> LinearAlgebra {
        self.linear_algebra.unwrap_or_default()
    }

    /// A solver on the route asked for.
    pub(crate) fn solver(self) -> Solver {
        Solver::new(self.route())
    }
}

/// What a command prints on stdout, and whether it succeeded: a command can print a report and
/// still fail (`relax` that did not converge, `verify-events` that found a false onset).
pub type Outcome = (String, Result<()>);

/// The outcome of a command that prints only when it succeeds.
pub fn printed(result: Result<String>) -> Outcome {
    match result {
        Ok(text) => (text, Ok(())),
        Err(e) => (String::new(), Err(e)),
    }
}

/// Run `f` on a rayon pool of `threads` threads (None: rayon's default, the core count).
pub fn with_threads<T: Send>(threads: Option<usize>, f: impl FnOnce() -> T + Send) -> Result<T> {
    match threads {
        None => Ok(f()),
        Some(0) => Err(Error::InvalidArgument("--threads must be at least 1".into())),
        Some(t) if t > MAX_THREADS => Err(Error::InvalidArgument(format!(
            "--threads {t}: at most {MAX_THREADS} (the work splits into at most 16 blocks per evaluation; more threads only \
             cost their stacks)"
        ))),
        Some(t) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .map_err(|e| Error::InvalidArgument(format!("--threads {t}: {e}")))?;
            Ok(pool.install(f))
        }
    }
}

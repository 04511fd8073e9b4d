//! One error type for the library. Every variant says what to fix and where: the file and
//! line for bad input, the option for a bad argument. Each kind of failure has its own variant
//! and its own exit status of the `chargran` binary ([`Error::exit_code`], docs/commands.md, "Exit codes"),
//! so that a script can tell a packing that has no stable state (physics) from a numerical
//! failure, bad input, bad usage and a failed read or write.

use std::fmt;
use std::path::PathBuf;

/// Errors that `chargran` reports instead of panicking.
#[derive(Debug)]
pub enum Error {
    /// A configuration or run file is malformed, physically invalid, or outside the range where
    /// f64 results are meaningful.
    Input {
        /// The file that holds the fault.
        path: PathBuf,
        /// 1-based line number, where the fault is on one line.
        line: Option<usize>,
        /// What is wrong, in words a user can act on.
        message: String,
    },
    /// The operating system refused a read or write.
    Io {
        /// The file being read or written.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A command-line option or a library argument is out of range, or options conflict.
    InvalidArgument(String),
    /// A physically invalid state (e.g. the cutoff does not fit the box).
    InvalidState(String),
    /// No mechanically stable state was found: a minimizer did not reach max|F| ≤ tol with
    /// λ_min > 0 within its budget (physics: e.g. a packing that flows under a strong field).
    NotConverged(String),
    /// A numerical method failed for reasons of arithmetic, not physics: a non-finite energy,
    /// force, stress or Hessian entry, or an eigensolver that did not converge.
    Numerical(String),
    /// Another process holds the run directory's lock.
    Busy(String),
    /// A check ran to its end and found what it checks for: `verify-events` found a false onset
    /// (its report is printed in full before the exit status says so).
    CheckFailed(String),
    /// The caller asked the computation to stop ([`crate::observe::Observer::stop_requested`]);
    /// what was done is on disk and resumable.
    Interrupted(String),
}

/// Exit status of a successful run.
pub const EXIT_OK: u8 = 0;
/// Exit status for bad usage: an option out of range, conflicting options (clap uses it too).
pub const EXIT_USAGE: u8 = 2;
/// Exit status for bad input: a configuration, `run.toml` or checkpoint that is malformed,
/// inconsistent, or outside the range where f64 results are meaningful.
pub const EXIT_INPUT: u8 = 3;
/// Exit status when no mechanically stable state was found (physics).
pub const EXIT_NO_STABLE_STATE: u8 = 4;
/// Exit status for a numerical failure (non-finite numbers, an eigensolver that did not converge).
pub(crate) const EXIT_NUMERICAL: u8 = 5;
/// Exit status for a failed read or write (a missing file, a full disk, a closed pipe).
pub const EXIT_IO: u8 = 6;
/// Exit status when another process holds the run directory.
pub const EXIT_BUSY: u8 = 7;
/// Exit status when a run stopped on request between steps, resumable.
pub(crate) const EXIT_INTERRUPTED: u8 = 8;
/// Exit status of a check that found a fault (a false onset under `verify-events`).
pub(crate) const EXIT_CHECK_FAILED: u8 = 9;
/// Exit status when the batch system refused a submission (`sbatch` failed, or could not be run).
pub const EXIT_SUBMISSION_REFUSED: u8 = 10;

/// The batch system refused a submission: what it said (`sbatch`'s stderr). It travels as the
/// source of an [`Error::Io`] on the batch system's command, the outside process that refused,
/// and gives that error its own exit status ([`EXIT_SUBMISSION_REFUSED`]), apart from a file
/// that could not be read or written.
#[derive(Debug)]
pub struct SubmissionRefused(pub String);

impl fmt::Display for SubmissionRefused {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for SubmissionRefused {}

impl Error {
    /// An input error located on a line of a file.
    pub(crate) fn at_line(path: impl Into<PathBuf>, line: usize, message: impl Into<String>) -> Self {
        Error::Input { path: path.into(), line: Some(line), message: message.into() }
    }
    /// An input error about a file as a whole.
    pub(crate) fn in_file(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Input { path: path.into(), line: None, message: message.into() }
    }
    /// The batch system's command `command` refused a submission, saying `message`.
    pub(crate) fn submission_refused(command: &str, message: String) -> Self {
        Error::Io { path: command.into(), source: std::io::Error::other(SubmissionRefused(message)) }
    }
    /// An I/O error on a path.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }

    /// The exit status of the `chargran` binary for this error (docs/commands.md, "Exit codes").
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::InvalidArgument(_) => EXIT_USAGE,
            // A state that cannot be computed came from an input file or run directory.
            Error::Input { .. } | Error::InvalidState(_) => EXIT_INPUT,
            Error::NotConverged(_) => EXIT_NO_STABLE_STATE,
            Error::Numerical(_) => EXIT_NUMERICAL,
            Error::Io { source, .. } if source.get_ref().is_some_and(|e| e.is::<SubmissionRefused>()) => {
                EXIT_SUBMISSION_REFUSED
            }
            Error::Io { .. } => EXIT_IO,
            Error::Busy(_) => EXIT_BUSY,
            Error::Interrupted(_) => EXIT_INTERRUPTED,
            Error::CheckFailed(_) => EXIT_CHECK_FAILED,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Input { path, line: Some(l), message } => {
                write!(f, "{}:{}: {}", path.display(), l, message)
            }
            Error::Input { path, line: None, message } => write!(f, "{}: {}", path.display(), message),
            Error::Io { path, source } => {
                // A bare "not found" from the OS; a message of our own (get_ref) is shown as it is.
                if source.kind() == std::io::ErrorKind::NotFound && source.get_ref().is_none() {
                    write!(f, "{}: no such file", path.display())
                } else {
                    write!(f, "{}: {}", path.display(), source)
                }
            }
            Error::InvalidArgument(m) => write!(f, "invalid argument: {m}"),
            Error::InvalidState(m) => write!(f, "invalid state: {m}"),
            Error::NotConverged(m) => write!(f, "no stable state found: {m}"),
            Error::Numerical(m) => write!(f, "numerical failure: {m}"),
            Error::Busy(m) => write!(f, "{m}"),
            Error::Interrupted(m) => write!(f, "stopped on request: {m}"),
            Error::CheckFailed(m) => write!(f, "check failed: {m}"),
        }
    }
}

impl std::error::Error for Error {}

/// Result with the crate's error.
pub type Result<T> = std::result::Result<T, Error>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_of_failure_has_its_own_exit_code() {
        let errors = [
            Error::InvalidArgument("x".into()),
            Error::in_file("f", "x"),
            Error::NotConverged("x".into()),
            Error::Numerical("x".into()),
            Error::io("f", std::io::Error::other("x")),
            Error::Busy("x".into()),
            Error::Interrupted("x".into()),
            Error::CheckFailed("x".into()),
            Error::submission_refused("sbatch", "x".into()),
        ];
        let mut codes: Vec<u8> = errors.iter().map(Error::exit_code).collect();
        assert!(codes.iter().all(|&c| c != EXIT_OK && c != 1 && c != 101));
        codes.sort_unstable();
        codes.dedup();
        assert_eq!(codes.len(), errors.len(), "exit codes are not distinct");
    }
}

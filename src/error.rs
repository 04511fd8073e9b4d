//! One error type for the library. Every variant says what to fix and where: the file and
//! line for bad input, the option for a bad argument. The binary prints it and exits 2.

use std::fmt;
use std::path::PathBuf;

/// Errors that `chargran` reports instead of panicking.
#[derive(Debug)]
pub enum Error {
    /// A configuration file is malformed or physically invalid.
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
    /// A command-line option or a library argument is out of range.
    InvalidArgument(String),
    /// A physically invalid state (e.g. the cutoff does not fit the box).
    InvalidState(String),
    /// An iterative method did not converge; the message carries its report.
    NotConverged(String),
}

impl Error {
    /// An input error located on a line of a file.
    pub fn at_line(path: impl Into<PathBuf>, line: usize, message: impl Into<String>) -> Self {
        Error::Input { path: path.into(), line: Some(line), message: message.into() }
    }
    /// An input error about a file as a whole.
    pub fn in_file(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Input { path: path.into(), line: None, message: message.into() }
    }
    /// An I/O error on a path.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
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
                if source.kind() == std::io::ErrorKind::NotFound {
                    write!(f, "{}: no such file", path.display())
                } else {
                    write!(f, "{}: {}", path.display(), source)
                }
            }
            Error::InvalidArgument(m) => write!(f, "invalid argument: {m}"),
            Error::InvalidState(m) => write!(f, "invalid state: {m}"),
            Error::NotConverged(m) => write!(f, "not converged: {m}"),
        }
    }
}

impl std::error::Error for Error {}

/// Result with the crate's error.
pub type Result<T> = std::result::Result<T, Error>;

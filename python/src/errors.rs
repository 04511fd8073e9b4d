//! The library's errors as Python exceptions, in one table: one class per kind of
//! [`chargran::Error`] (src/error.rs, the kinds the program's exit codes tell apart), each a
//! subclass of `chargran.ChargranError` and of the built-in exception that kind was raised as
//! before these classes existed (ValueError, RuntimeError, OSError), so that an `except
//! ValueError` written then still catches bad input. A stop that a Python signal handler asked
//! for raises that handler's exception (KeyboardInterrupt for Ctrl-C) instead
//! (`protocols::finish`).

use chargran::Error;
use pyo3::exceptions::{PyException, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use pyo3::types::{PyDict, PyTuple, PyType};
use pyo3::PyTypeInfo;

/// The built-in exception a class derives from besides `ChargranError`.
#[derive(Clone, Copy)]
enum Builtin {
    Exception,
    ValueError,
    RuntimeError,
    OSError,
}

impl Builtin {
    fn type_object(self, py: Python<'_>) -> Bound<'_, PyType> {
        match self {
            Builtin::Exception => PyException::type_object(py),
            Builtin::ValueError => PyValueError::type_object(py),
            Builtin::RuntimeError => PyRuntimeError::type_object(py),
            Builtin::OSError => PyOSError::type_object(py),
        }
    }
}

/// The classes, in the order of [`Kind`]: name, built-in base, docstring.
const CLASSES: [(&str, Builtin, &str); 10] = [
    ("ChargranError", Builtin::Exception, "Base class of every error chargran raises."),
    (
        "InputError",
        Builtin::ValueError,
        "A configuration or run file is malformed, physically invalid or outside the range where f64 results are \
         meaningful; the message names the file and, where one line is at fault, the line.",
    ),
    (
        "InvalidArgumentError",
        Builtin::ValueError,
        "An argument is out of range, or arguments conflict; the message names the argument.",
    ),
    (
        "InvalidStateError",
        Builtin::ValueError,
        "A state that is not one of the model's (a State from arrays names the array element at fault), or one \
         a computation cannot take (not mechanically stable where moduli need it).",
    ),
    (
        "NotConvergedError",
        Builtin::RuntimeError,
        "No mechanically stable state was found (physics: e.g. a packing that flows under a strong field); a run \
         directory keeps the steps before it and says why in stopped.json.",
    ),
    (
        "NumericalError",
        Builtin::RuntimeError,
        "A numerical method failed for reasons of arithmetic, not physics: a non-finite energy, force, stress or \
         Hessian entry, or an eigensolver that did not converge.",
    ),
    (
        "IoError",
        Builtin::OSError,
        "The operating system refused a read or write (a missing file, a full disk); errno is set where the \
         system gave one.",
    ),
    (
        "RunLockedError",
        Builtin::RuntimeError,
        "Another process holds the run directory's lock (run.lock, with its PID): wait for it to finish.",
    ),
    ("CheckFailedError", Builtin::RuntimeError, "A check ran to its end and found what it checks for."),
    (
        "StopRequestedError",
        Builtin::RuntimeError,
        "The computation stopped on request without a Python signal handler's exception to raise instead; what \
         was done is on disk and resumable.",
    ),
];

/// A class of [`CLASSES`], by its index there.
#[derive(Clone, Copy)]
enum Kind {
    Input = 1,
    InvalidArgument,
    InvalidState,
    NotConverged,
    Numerical,
    Io,
    RunLocked,
    CheckFailed,
    StopRequested,
}

impl Kind {
    fn of(e: &Error) -> Kind {
        match e {
            Error::Input { .. } => Kind::Input,
            Error::InvalidArgument(_) => Kind::InvalidArgument,
            Error::InvalidState(_) => Kind::InvalidState,
            Error::NotConverged(_) => Kind::NotConverged,
            Error::Numerical(_) => Kind::Numerical,
            Error::Io { .. } => Kind::Io,
            Error::Busy(_) => Kind::RunLocked,
            Error::CheckFailed(_) => Kind::CheckFailed,
            Error::Interrupted(_) => Kind::StopRequested,
        }
    }
}

/// The classes, made once per interpreter: `type(name, bases, namespace)` because each has two
/// bases, which PyO3's exception macros do not make.
static TYPES: GILOnceCell<Vec<Py<PyType>>> = GILOnceCell::new();

fn types(py: Python<'_>) -> PyResult<&'static [Py<PyType>]> {
    let made = TYPES.get_or_try_init(py, || -> PyResult<Vec<Py<PyType>>> {
        let metaclass = PyType::type_object(py);
        let mut made: Vec<Py<PyType>> = Vec::with_capacity(CLASSES.len());
        for (name, builtin, doc) in CLASSES {
            let builtin = builtin.type_object(py);
            let bases = match made.first() {
                None => PyTuple::new(py, [builtin])?,
                Some(base) => PyTuple::new(py, [base.bind(py).clone(), builtin])?,
            };
            let namespace = PyDict::new(py);
            namespace.set_item("__doc__", doc)?;
            namespace.set_item("__module__", "chargran")?;
            made.push(metaclass.call1((name, bases, namespace))?.downcast_into::<PyType>()?.unbind());
        }
        Ok(made)
    })?;
    Ok(made)
}

/// The library's error as its Python exception, with the library's message phrased for a
/// Python caller ([`for_python`]: the options it names as keyword arguments).
pub(crate) fn to_py(py: Python<'_>, e: Error) -> PyErr {
    let e = for_python(e);
    let class = match types(py) {
        Ok(types) => types[Kind::of(&e) as usize].bind(py).clone(),
        Err(failed) => return failed,
    };
    let err = PyErr::from_type(class, e.to_string());
    // errno alone: OSError's str() would put a filename set beside it in place of the message.
    if let Error::Io { source, .. } = &e {
        if let Some(errno) = source.raw_os_error() {
            let _ = err.value(py).setattr("errno", errno);
        }
    }
    err
}

/// An argument fault found in the bindings themselves, raised as the library's are.
pub(crate) fn invalid_argument(py: Python<'_>, message: impl Into<String>) -> PyErr {
    to_py(py, Error::InvalidArgument(message.into()))
}

/// `?` on a library result inside a function that holds the GIL.
pub(crate) trait OrRaise<T> {
    fn or_raise(self, py: Python<'_>) -> PyResult<T>;
}

impl<T> OrRaise<T> for chargran::Result<T> {
    fn or_raise(self, py: Python<'_>) -> PyResult<T> {
        self.map_err(|e| to_py(py, e))
    }
}

/// Add the classes to the module (the package re-exports them).
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    for ((name, _, _), class) in CLASSES.iter().zip(types(m.py())?) {
        m.add(*name, class.bind(m.py()))?;
    }
    Ok(())
}

/// The keyword of the Python functions for the command-line option `--flag` (without its
/// dashes): the options of `prepare`, `shear` and `field`, spelled as their keyword arguments.
fn keyword(flag: &str) -> String {
    match flag {
        "de" => "dfield".into(),
        other => other.replace('-', "_"),
    }
}

/// A message of the library phrased for a Python caller: every command-line option in it
/// (`--n 200 at --phi 0.9`, `--kn/--alpha/--rc`, `--resume DIR`, `--force`) becomes the
/// keyword argument that sets it (`n=200 at phi=0.9`, `kn/alpha/rc`, `resume=True`,
/// `force=True`). A command line quoted in backticks is left as it is.
pub(crate) fn phrased_for_python(message: &str) -> String {
    let mut out = String::with_capacity(message.len());
    let mut rest = message;
    let mut quoted = false;
    while let Some(c) = rest.chars().next() {
        if c == '`' {
            quoted = !quoted;
        }
        let flag_len = rest
            .strip_prefix("--")
            .filter(|_| !quoted && !out.ends_with(|p: char| p.is_alphanumeric() || p == '-'))
            .map(|r| r.find(|ch: char| !(ch.is_ascii_lowercase() || ch == '-')).unwrap_or(r.len()))
            .filter(|&n| n > 0);
        let Some(n) = flag_len else {
            out.push(c);
            rest = &rest[c.len_utf8()..];
            continue;
        };
        let flag = &rest[2..2 + n];
        rest = &rest[2 + n..];
        // The option's value, where one follows: a number, a path, a quoted string.
        let value_len = rest
            .strip_prefix(' ')
            .filter(|r| r.starts_with(|ch: char| ch.is_ascii_digit() || "-./~\"'".contains(ch)) && !r.starts_with("--"))
            .map(|r| r.find([' ', ',', ';', ')']).unwrap_or(r.len()));
        match (flag, value_len) {
            ("force", _) => out.push_str("force=True"),
            ("resume", Some(v)) => {
                out.push_str("resume=True");
                rest = &rest[1 + v..];
            }
            ("resume", None) => out.push_str("resume=True"),
            (_, Some(v)) => {
                let value = rest[1..1 + v].trim_end_matches(':');
                out.push_str(&format!("{}={value}", keyword(flag)));
                rest = &rest[1 + value.len()..];
            }
            (_, None) => out.push_str(&keyword(flag)),
        }
    }
    out
}

/// The library's error with its message phrased for a Python caller ([`phrased_for_python`]).
pub(crate) fn for_python(e: Error) -> Error {
    let p = |m: String| phrased_for_python(&m);
    match e {
        Error::Input { path, line, message } => Error::Input { path, line, message: p(message) },
        Error::InvalidArgument(m) => Error::InvalidArgument(p(m)),
        Error::InvalidState(m) => Error::InvalidState(p(m)),
        Error::NotConverged(m) => Error::NotConverged(p(m)),
        Error::Numerical(m) => Error::Numerical(p(m)),
        Error::Busy(m) => Error::Busy(p(m)),
        Error::CheckFailed(m) => Error::CheckFailed(p(m)),
        Error::Interrupted(m) => Error::Interrupted(p(m)),
        e @ Error::Io { .. } => e,
    }
}

#[cfg(test)]
mod tests {
    use super::phrased_for_python as p;

    #[test]
    fn options_become_keywords() {
        assert_eq!(p("--n 200 at --phi 0.9 gives L = 14.2, too small"), "n=200 at phi=0.9 gives L = 14.2, too small");
        assert_eq!(p("--kn/--alpha/--rc: kn must be positive"), "kn/alpha/rc: kn must be positive");
        assert_eq!(p("--l-in 3: the initial packing fraction"), "l_in=3: the initial packing fraction");
        assert_eq!(p("--de -0.5: the step"), "dfield=-0.5: the step");
        assert_eq!(
            p("/tmp/r already holds a shear run: use --resume /tmp/r to continue it, or --force to replace it"),
            "/tmp/r already holds a shear run: use resume=True to continue it, or force=True to replace it"
        );
        assert_eq!(p("--out /tmp/x: exists"), "out=/tmp/x: exists");
        assert_eq!(p("with `chargran shear --resume r`"), "with `chargran shear --resume r`");
        assert_eq!(p("max|F| -- not a flag, a-b--c"), "max|F| -- not a flag, a-b--c");
    }
}

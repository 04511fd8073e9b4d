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

/// The library's error as its Python exception, with the library's message.
pub(crate) fn to_py(py: Python<'_>, e: Error) -> PyErr {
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

//! What a long call from Python shows and obeys while it has released the GIL: the library's
//! [`Observer`] (src/observe.rs) on the Python side. Progress goes to a Python callable
//! (`progress=`: tqdm, a notebook widget, or the package's default text line on stderr,
//! python/chargran/_progress.py), called with the GIL held; Python's signal handlers run at
//! every check (Ctrl-C raises KeyboardInterrupt); an exception raised by either is kept and
//! asks the computation to stop, and is raised once it has (`finish`). The worker threads of
//! the call: `threads=` or `chargran.set_num_threads` ([`on_threads`]).

use crate::errors::{invalid_argument, to_py};
use chargran::observe::Observer;
use chargran::Error;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How often a computation that has released the GIL takes it back to run Python's signal
/// handlers (`Python::check_signals`) where it asks at every iteration monitor.
const SIGNAL_CHECK_INTERVAL: Duration = Duration::from_millis(50);

/// Where a computation stands, as the progress callable receives it.
struct Standing {
    total: u64,
    done: u64,
}

/// The observer of one call from Python: progress to `progress`, stops on a Python exception.
pub(crate) struct Watch {
    /// "shear", "field", "prepare" or "relax": the call, first word of every stage.
    call: &'static str,
    progress: Option<Py<PyAny>>,
    standing: Mutex<Standing>,
    raised: Mutex<Option<PyErr>>,
    last_check: Mutex<Option<Instant>>,
    start: Instant,
}

impl Watch {
    pub(crate) fn new(call: &'static str, progress: Option<Py<PyAny>>) -> Self {
        Watch {
            call,
            progress,
            standing: Mutex::new(Standing { total: 0, done: 0 }),
            raised: Mutex::new(None),
            last_check: Mutex::new(None),
            start: Instant::now(),
        }
    }

    /// Keep the first exception raised (a later one is a consequence of the stop).
    fn keep(&self, e: PyErr) {
        self.raised.lock().expect("not poisoned").get_or_insert(e);
    }

    /// Call the progress callable with the dict of the module's doc (python/chargran/_progress.py:
    /// stage, step, total, fraction, status, events, log, elapsed_s).
    pub(crate) fn report(&self, stage: &str, status: &str, log: Option<&str>) {
        let Some(callable) = &self.progress else { return };
        if self.raised.lock().expect("not poisoned").is_some() {
            return;
        }
        let (done, total) = {
            let s = self.standing.lock().expect("not poisoned");
            (s.done, s.total)
        };
        // The ramps' status ends "events N" (src/protocols/ramp.rs): the count, for a bar's postfix.
        let events = status.split("events ").nth(1).and_then(|t| t.split_whitespace().next()?.parse::<u64>().ok());
        let called = Python::with_gil(|py| -> PyResult<()> {
            let d = PyDict::new(py);
            d.set_item(
                "stage",
                if stage.is_empty() { self.call.to_string() } else { format!("{}: {stage}", self.call) },
            )?;
            d.set_item("step", done)?;
            d.set_item("total", total)?;
            d.set_item("fraction", if total > 0 { done as f64 / total as f64 } else { 0.0 })?;
            d.set_item("status", status)?;
            d.set_item("events", events)?;
            d.set_item("log", log)?;
            d.set_item("elapsed_s", self.start.elapsed().as_secs_f64())?;
            callable.call1(py, (d,))?;
            Ok(())
        });
        if let Err(e) = called {
            self.keep(e);
        }
    }

    /// Where a prepare stage stands: `fraction` of it done, as step/total in thousandths.
    pub(crate) fn prepare_progress(&self, stage: &str, fraction: f64) {
        {
            let mut s = self.standing.lock().expect("not poisoned");
            s.total = 1000;
            s.done = (fraction.clamp(0.0, 1.0) * 1000.0).round() as u64;
        }
        self.report(stage, "", None);
    }

    /// Whether Python asks to stop: an exception kept (a callable's or a signal handler's), or
    /// one a signal handler raises now; the GIL is taken for that at most every `every`.
    pub(crate) fn pending(&self, every: Duration) -> bool {
        if self.raised.lock().expect("not poisoned").is_some() {
            return true;
        }
        {
            let mut last = self.last_check.lock().expect("not poisoned");
            if last.is_some_and(|t| t.elapsed() < every) {
                return false;
            }
            *last = Some(Instant::now());
        }
        if let Err(e) = Python::with_gil(|py| py.check_signals()) {
            self.keep(e);
            return true;
        }
        false
    }

    /// The reason a stop was asked for, for the library's `Interrupted` error.
    pub(crate) fn stop_reason(&self) -> Option<String> {
        self.pending(SIGNAL_CHECK_INTERVAL).then(|| format!("{} interrupted from Python", self.call))
    }

    fn take(&self) -> Option<PyErr> {
        self.raised.lock().expect("not poisoned").take()
    }

    /// A result of the computation watched: the Python exception that stopped it where one
    /// did, else the library's error as its Python exception.
    pub(crate) fn finish<T>(&self, py: Python<'_>, result: chargran::Result<T>) -> PyResult<T> {
        match result {
            Ok(v) => match self.take() {
                // A callable that raised after the last check: raised all the same.
                Some(e) => Err(e),
                None => Ok(v),
            },
            Err(e @ Error::Interrupted(_)) => Err(self.take().unwrap_or_else(|| to_py(py, e))),
            Err(e) => Err(to_py(py, e)),
        }
    }
}

impl Observer for Watch {
    fn started(&self, total: u64, done: u64) {
        *self.standing.lock().expect("not poisoned") = Standing { total, done };
        self.report("", "started", None);
    }
    fn advanced(&self, done: u64, status: &str) {
        self.standing.lock().expect("not poisoned").done = done;
        self.report("", status, None);
    }
    fn log(&self, line: &str) {
        self.report("", "", Some(line));
    }
    fn stop_requested(&self) -> Option<String> {
        self.stop_reason()
    }
}

/// The thread count of `chargran.set_num_threads` (0: not set, the core count). One setting
/// per process, as numpy's and OpenMP's thread settings are: the calls read it when they start.
static DEFAULT_THREADS: AtomicUsize = AtomicUsize::new(0);

/// Most worker threads a call may ask for (the program's `--threads` bound).
const MAX_THREADS: usize = 1024;

/// `n` checked as a thread count, the error naming `what` (`threads=`, `set_num_threads`).
fn check_threads(py: Python<'_>, n: usize, what: &str) -> PyResult<usize> {
    match n {
        0 => Err(invalid_argument(py, format!("{what}0: the number of worker threads must be at least 1"))),
        n if n > MAX_THREADS => Err(invalid_argument(
            py,
            format!(
                "{what}{n}: at most {MAX_THREADS} worker threads (the work splits into at most 16 blocks per evaluation; \
                 more threads only cost their stacks)"
            ),
        )),
        n => Ok(n),
    }
}

/// set_num_threads(n): the worker threads of every later long call of this process that is
/// given no `threads=` (relax, prepare, shear, field, hessian, lowest_modes, moduli);
/// `None` goes back to the default, one per core. Results are bit-identical for any count.
#[pyfunction]
#[pyo3(signature = (n))]
pub(crate) fn set_num_threads(py: Python<'_>, n: Option<usize>) -> PyResult<()> {
    let n = match n {
        Some(n) => check_threads(py, n, "set_num_threads(")?,
        None => 0,
    };
    DEFAULT_THREADS.store(n, Ordering::Relaxed);
    Ok(())
}

/// get_num_threads() -> int: the worker threads a long call given no `threads=` runs on.
#[pyfunction]
pub(crate) fn get_num_threads() -> usize {
    match DEFAULT_THREADS.load(Ordering::Relaxed) {
        0 => rayon::current_num_threads(),
        n => n,
    }
}

/// Run `f` without the GIL on a pool of `threads` worker threads (None: `set_num_threads`'s,
/// else rayon's global pool, one per core); `rayon::current_num_threads()` inside is the
/// count used, which `run.toml` records.
pub(crate) fn on_threads<T: Send>(py: Python<'_>, threads: Option<usize>, f: impl FnOnce() -> T + Send) -> PyResult<T> {
    let n = match threads {
        Some(n) => check_threads(py, n, "threads=")?,
        None => DEFAULT_THREADS.load(Ordering::Relaxed),
    };
    if n == 0 {
        return Ok(py.allow_threads(f));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .map_err(|e| invalid_argument(py, format!("threads={n}: {e}")))?;
    Ok(py.allow_threads(|| pool.install(f)))
}

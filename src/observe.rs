//! Progress and log lines of long computations go to an [`Observer`] that the caller supplies:
//! the library itself prints nothing and draws nothing, so a test, a Python module or a batch
//! job decides what becomes of them. The command-line program's observer draws the progress
//! bars and writes the log lines on stderr.

/// Receives what a long computation reports as it goes. Every method does nothing by default.
/// Observers are shared by the runs that proceed at the same time, hence `Sync`.
pub trait Observer: Sync {
    /// A computation of `total` units starts, `done` of them already done (a resumed run).
    fn started(&self, _total: u64, _done: u64) {}
    /// `done` units are done; `status` says where the computation stands.
    fn advanced(&self, _done: u64, _status: &str) {}
    /// The unit under way (not yet done) is in a sub-stage that `status` names: the analysis of
    /// an event, trial by trial ("event 2 (step 127): analysis, trial 14"). An observer that
    /// paces its units should leave the time spent in sub-stages out of the pace of the units
    /// (an event analysis takes many steps' time, and only some steps have one).
    fn stage(&self, _status: &str) {}
    /// The computation ended (completed or not).
    fn finished(&self) {}
    /// A line of the log (a stage begins or ends, a run stopped early).
    fn log(&self, _line: &str) {}
    /// Asked between steps, after each step's checkpoint is on disk: `Some(reason)` asks the
    /// computation to stop there and return [`crate::Error::Interrupted`] with the reason (an
    /// interrupt from a Python session, a batch system's warning before its time limit). The
    /// directory it leaves is resumable like one killed at that moment, with nothing to redo.
    fn stop_requested(&self) -> Option<String> {
        None
    }
}

/// The observer that ignores everything.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Observer for Silent {}

/// Forwards the log lines of `0` and drops its progress: runs that proceed side by side would
/// garble each other's progress bars.
pub(crate) struct LogOnly<'a>(pub &'a dyn Observer);

impl Observer for LogOnly<'_> {
    fn log(&self, line: &str) {
        self.0.log(line);
    }
    fn stop_requested(&self) -> Option<String> {
        self.0.stop_requested()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[derive(Default)]
    struct Recorder(Mutex<Vec<String>>);

    impl Observer for Recorder {
        fn started(&self, total: u64, done: u64) {
            self.0.lock().unwrap().push(format!("started {total} {done}"));
        }
        fn advanced(&self, done: u64, status: &str) {
            self.0.lock().unwrap().push(format!("advanced {done} {status}"));
        }
        fn log(&self, line: &str) {
            self.0.lock().unwrap().push(format!("log {line}"));
        }
    }

    #[test]
    fn log_only_forwards_log_lines_and_drops_progress() {
        let inner = Recorder::default();
        let outer = LogOnly(&inner);
        outer.started(10, 2);
        outer.advanced(3, "γ = 0.1");
        outer.finished();
        outer.log("shear done");
        assert_eq!(*inner.0.lock().unwrap(), vec!["log shear done".to_string()]);
    }

    struct Stopping;

    impl Observer for Stopping {
        fn stop_requested(&self) -> Option<String> {
            Some("interrupted".into())
        }
    }

    #[test]
    fn log_only_forwards_stop_requests() {
        assert_eq!(LogOnly(&Stopping).stop_requested().as_deref(), Some("interrupted"));
        assert_eq!(LogOnly(&Silent).stop_requested(), None);
    }
}

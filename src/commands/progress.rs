//! The command-line program's [`Observer`]: a progress bar on stderr when stderr is a terminal,
//! log lines on stderr, nothing at all under `--quiet`.

use crate::observe::Observer;
use std::io::IsTerminal;
use std::sync::Mutex;

/// Progress bars and log lines on stderr.
pub(crate) struct Terminal {
    quiet: bool,
    template: &'static str,
    bar: Mutex<Option<indicatif::ProgressBar>>,
}

impl Terminal {
    /// An observer for protocol runs (a bar over the steps); silent when `quiet`.
    pub(crate) fn steps(quiet: bool) -> Self {
        Self { quiet, template: "{bar:40} {pos}/{len} steps  {msg}  {per_sec}  ETA {eta}", bar: Mutex::new(None) }
    }

    /// An observer for a study (a bar over its units, with done/failed/running and an ETA).
    pub(crate) fn units(quiet: bool) -> Self {
        Self { quiet, template: "{bar:40} {pos}/{len} units  {msg}  ETA {eta}", bar: Mutex::new(None) }
    }
}

impl Observer for Terminal {
    fn started(&self, total: u64, done: u64) {
        if self.quiet || !std::io::stderr().is_terminal() {
            return;
        }
        let b = indicatif::ProgressBar::new(total);
        b.set_style(indicatif::ProgressStyle::with_template(self.template).expect("template"));
        b.set_position(done);
        if let Some(old) = self.bar.lock().expect("progress bar").replace(b) {
            old.finish_and_clear();
        }
    }

    fn advanced(&self, done: u64, status: &str) {
        if let Some(b) = self.bar.lock().expect("progress bar").as_ref() {
            b.set_position(done);
            b.set_message(status.to_string());
        }
    }

    fn finished(&self) {
        if let Some(b) = self.bar.lock().expect("progress bar").take() {
            b.finish_and_clear();
        }
    }

    fn log(&self, line: &str) {
        if self.quiet {
            return;
        }
        // A line under a live bar is printed above it.
        match self.bar.lock().expect("progress bar").as_ref() {
            Some(b) => b.suspend(|| eprintln!("{line}")),
            None => eprintln!("{line}"),
        }
    }
}

impl Drop for Terminal {
    fn drop(&mut self) {
        // A run that ended in an error leaves no half-drawn bar behind.
        self.finished();
    }
}

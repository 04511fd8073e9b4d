//! The command-line program's [`Observer`]: a progress bar on stderr when stderr is a terminal,
//! log lines on stderr, nothing at all under `--quiet`.
//!
//! The bar's pace and ETA are its own ([`Pace`]), not indicatif's: the time of sub-stages (an
//! event's analysis, which takes many steps' time) is left out of the pace of the units and
//! reported apart, so that the ETA of the steps does not jump at each event.

use crate::observe::Observer;
use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Progress bars and log lines on stderr.
pub(crate) struct Terminal {
    quiet: bool,
    /// What the bar counts ("steps", "units").
    units: &'static str,
    bar: Mutex<Option<(indicatif::ProgressBar, Pace)>>,
}

impl Terminal {
    /// An observer for protocol runs (a bar over the steps); silent when `quiet`.
    pub(crate) fn steps(quiet: bool) -> Self {
        Self { quiet, units: "steps", bar: Mutex::new(None) }
    }

    /// An observer for a study (a bar over its units, with done/failed/running and an ETA).
    pub(crate) fn units(quiet: bool) -> Self {
        Self { quiet, units: "units", bar: Mutex::new(None) }
    }
}

/// The pace of a computation's units, sub-stages left out: the time per unit without the time
/// spent in sub-stages, and the mean time of a sub-stage (an event's analysis) apart.
#[derive(Debug, Clone)]
pub(crate) struct Pace {
    /// When this invocation started, and the units done then (a resumed run).
    began: Instant,
    done_at_start: u64,
    total: u64,
    /// The status of the last unit done, and the units done then.
    status: String,
    done: u64,
    /// Where a sub-stage is under way: since when.
    stage_since: Option<Instant>,
    /// Time in sub-stages so far, and how many there were.
    in_stages: Duration,
    stages: u32,
}

impl Pace {
    pub(crate) fn new(total: u64, done: u64, now: Instant) -> Self {
        Self {
            began: now,
            done_at_start: done,
            total,
            status: String::new(),
            done,
            stage_since: None,
            in_stages: Duration::ZERO,
            stages: 0,
        }
    }

    /// A sub-stage is under way at `now` (the first report of a sub-stage starts it).
    pub(crate) fn stage(&mut self, now: Instant) {
        if self.stage_since.is_none() {
            self.stage_since = Some(now);
            self.stages += 1;
        }
    }

    /// A unit is done at `now`: a sub-stage under way ends with it.
    pub(crate) fn advanced(&mut self, now: Instant) {
        if let Some(since) = self.stage_since.take() {
            self.in_stages += now.saturating_duration_since(since);
        }
    }

    /// Seconds per unit (sub-stages left out) and the units left, after `done` units at `now`;
    /// `None` before the first unit of this invocation.
    pub(crate) fn per_unit_s(&self, done: u64, now: Instant) -> Option<f64> {
        let ran = done.checked_sub(self.done_at_start).filter(|&r| r > 0)?;
        let stage_now = self.stage_since.map_or(Duration::ZERO, |s| now.saturating_duration_since(s));
        let working = now.saturating_duration_since(self.began).saturating_sub(self.in_stages + stage_now);
        Some(working.as_secs_f64() / ran as f64)
    }

    /// The pace in words: time per unit, the ETA of the units left at that pace, and the mean
    /// time of a sub-stage where there were any (not in the ETA: how many are to come is not
    /// known).
    pub(crate) fn describe(&self, units: &str, done: u64, now: Instant) -> String {
        let Some(per) = self.per_unit_s(done, now) else { return String::new() };
        let left = self.total.saturating_sub(done) as f64 * per;
        let unit = units.trim_end_matches('s');
        let mut s = format!("{per:.3} s/{unit}  ETA {}", indicatif::HumanDuration(Duration::from_secs_f64(left)));
        let finished = self.stages - u32::from(self.stage_since.is_some());
        if finished > 0 {
            let mean = self.in_stages.as_secs_f64() / f64::from(finished);
            s += &format!(" + event analyses ({mean:.1} s each so far)");
        }
        s
    }
}

impl Observer for Terminal {
    fn started(&self, total: u64, done: u64) {
        if self.quiet || !std::io::stderr().is_terminal() {
            return;
        }
        let b = indicatif::ProgressBar::new(total);
        let template = format!("{{bar:40}} {{pos}}/{{len}} {}  {{msg}}", self.units);
        b.set_style(indicatif::ProgressStyle::with_template(&template).expect("template"));
        b.set_position(done);
        let pace = Pace::new(total, done, Instant::now());
        if let Some((old, _)) = self.bar.lock().expect("progress bar").replace((b, pace)) {
            old.finish_and_clear();
        }
    }

    fn advanced(&self, done: u64, status: &str) {
        if let Some((b, pace)) = self.bar.lock().expect("progress bar").as_mut() {
            let now = Instant::now();
            pace.advanced(now);
            pace.status = status.to_string();
            pace.done = done;
            b.set_position(done);
            b.set_message(format!("{status}  {}", pace.describe(self.units, done, now)));
        }
    }

    fn stage(&self, status: &str) {
        if let Some((b, pace)) = self.bar.lock().expect("progress bar").as_mut() {
            let now = Instant::now();
            pace.stage(now);
            // The pace stands still during the sub-stage, and so does the ETA shown with it.
            b.set_message(format!("{}  [{status}]  {}", pace.status, pace.describe(self.units, pace.done, now)));
        }
    }

    fn finished(&self) {
        if let Some((b, _)) = self.bar.lock().expect("progress bar").take() {
            b.finish_and_clear();
        }
    }

    fn log(&self, line: &str) {
        if self.quiet {
            return;
        }
        // A line under a live bar is printed above it.
        match self.bar.lock().expect("progress bar").as_ref() {
            Some((b, _)) => b.suspend(|| eprintln!("{line}")),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Steps of 1 s, then a step whose event analysis takes 10 s: the pace of the steps stays
    /// 1 s, so the ETA of the steps left does not jump; the analysis is reported apart.
    #[test]
    fn the_time_of_an_event_analysis_stays_out_of_the_pace_of_the_steps() {
        let t0 = Instant::now();
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        let mut pace = Pace::new(100, 0, t0);
        for k in 1..=5 {
            pace.advanced(at(k as f64));
        }
        assert_eq!(pace.per_unit_s(5, at(5.0)), Some(1.0));
        // Step 6: relaxed in 1 s, then analysed for 10 s (trials reported as sub-stages).
        pace.stage(at(6.0));
        pace.stage(at(11.0));
        // While the analysis runs, its time is not the steps': the pace stands still.
        assert_eq!(pace.per_unit_s(5, at(14.0)), pace.per_unit_s(5, at(6.0)));
        pace.advanced(at(16.0));
        assert_eq!(pace.per_unit_s(6, at(16.0)), Some(1.0));
        let d = pace.describe("steps", 6, at(16.0));
        assert!(d.starts_with("1.000 s/step  ETA") && d.contains("+ event analyses (10.0 s each so far)"), "{d}");
        // Without sub-stages the pace is the plain mean.
        let mut plain = Pace::new(10, 4, t0);
        plain.advanced(at(3.0));
        assert_eq!(plain.per_unit_s(7, at(3.0)), Some(1.0));
        assert_eq!(plain.per_unit_s(4, at(3.0)), None, "no unit ran in this invocation yet");
        assert!(!plain.describe("units", 7, at(3.0)).contains("analyses"));
    }
}

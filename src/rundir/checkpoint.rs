//! `checkpoint.json` (docs/run-directories.md, "Run directories"): everything a resumed run needs, replaced
//! atomically after every step, and a description of the `steps.csv` it covers (lines, bytes
//! and FNV-1a 64 of the file at checkpoint time) so that a resume can restore that file exactly
//! or refuse. Written compact; the event records inside it are written as in `events.json`
//! (keys in lexicographic order).

use super::directory::{is_run_file, run_file_number};
use super::events::{event_file_names, read_vector_field, write_events, EventRecord};
use super::json;
use super::settings::{Provenance, RampSettings, RUN_FORMAT};
use super::steps::StepsDescription;
use crate::branch::Point;
use crate::io::format_extxyz;
use crate::state::State;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The checkpoint file.
pub(crate) const CHECKPOINT_FILE: &str = "checkpoint.json";

/// `checkpoint.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Checkpoint {
    /// Layout version ([`RUN_FORMAT`]; 0 where absent).
    #[serde(default)]
    pub format: u32,
    /// FNV-1a 64 of the run's settings ([`RampSettings::fingerprint`]): a resume refuses a
    /// `run.toml` edited since the run started. Absent (empty) in checkpoints of earlier versions.
    #[serde(default)]
    pub settings_fnv1a64: String,
    /// The last step done.
    pub step: usize,
    /// Whether that is the run's last step.
    pub finished: bool,
    /// The state after `step` (extended XYZ at full precision).
    pub current: String,
    /// Its Ψ_min (2N).
    pub current_psi: Vec<f64>,
    /// Its λ_min.
    pub current_lambda: f64,
    /// Iterations of its relaxation.
    pub current_iterations: usize,
    /// The state after `step` − 1 (none at step 0).
    pub previous: Option<String>,
    /// Its Ψ_min.
    pub previous_psi: Option<Vec<f64>>,
    /// Its λ_min.
    pub previous_lambda: Option<f64>,
    /// The state the neighbour list was last built from (restored exactly on resume).
    pub list_reference: String,
    /// The state the list had been built from when the previous point was computed, where it
    /// is not `list_reference` (the last step rebuilt the list): a resume recomputes the previous
    /// point's factorization and evaluation with that list, as the uninterrupted run had them.
    /// Absent in checkpoints of earlier versions, which resume with `list_reference`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub previous_list_reference: Option<String>,
    /// Where the current point's next step uses a lagged factorization (MODEL.md, "Lagged
    /// factorization"): the factorized state, the reference state of the list its Hessian was
    /// assembled over, and its age in steps. A resume factorizes it again from them. Absent
    /// where the current point uses its own (the dense route, or a freshly factorized point).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chord_base: Option<String>,
    /// The list reference state of `chord_base`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chord_base_list_reference: Option<String>,
    /// The age of `chord_base` in steps (1 ..= the lagging limit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chord_base_age: Option<usize>,
    /// The events so far.
    #[serde(serialize_with = "json::keys_sorted")]
    pub events: Vec<EventRecord>,
    /// Lines of `steps.csv` (header included) at checkpoint time.
    #[serde(default)]
    pub steps_csv_lines: usize,
    /// Its length in bytes.
    #[serde(default)]
    pub steps_csv_bytes: u64,
    /// Its FNV-1a 64 ([`super::fingerprint`]).
    #[serde(default)]
    pub steps_csv_fnv1a64: String,
    /// FNV-1a 64 of each state, Ψ_min and λ_min above, by key ([`Checkpoint::state_fingerprints`]):
    /// a resume refuses a checkpoint whose states were edited (a shifted position would go on
    /// as a stable state of the branch). Absent (empty) in checkpoints of earlier versions.
    #[serde(default)]
    pub states_fnv1a64: BTreeMap<String, String>,
}

/// The states a checkpoint holds, parsed and checked.
pub(crate) struct CheckpointStates {
    /// The state after the checkpoint's step.
    pub current: State,
    /// The state before it (none at step 0).
    pub previous: Option<State>,
    /// The neighbour list's reference state.
    pub reference: State,
    /// The list's reference state when the previous point was computed, where it differs.
    pub previous_reference: Option<State>,
    /// The lagged factorization of the current point: its state, list reference and age.
    pub chord_base: Option<(State, State, usize)>,
}

/// The state of the checkpoint's key `key` (extended XYZ `text`), which must be of the run's
/// particles: those of its `input` (number, diameters, charges, parameters).
fn parse_run_state(path: &Path, input: &State, key: &str, text: &str) -> Result<State> {
    let bad = |key: &str, m: String| Error::in_file(path, format!("key '{key}': {m}"));
    let s = crate::io::parse_extxyz(text, &path.join(key)).map_err(|e| bad(key, e.to_string()))?;
    if s.n() != input.n() || s.diameters != input.diameters || s.charges != input.charges || s.params != input.params {
        return Err(bad(key, "the state is not of the run's particles (input.xyz)".into()));
    }
    Ok(s)
}

/// A stable state's Ψ_min (key `key`) and λ_min: 2N finite entries, and λ_min > 0.
fn check_mode(path: &Path, input: &State, key: &str, psi: &[f64], lambda: f64) -> Result<()> {
    let bad = |key: &str, m: String| Error::in_file(path, format!("key '{key}': {m}"));
    let dim = 2 * input.n();
    if psi.len() != dim {
        return Err(bad(key, format!("{} entries, but Ψ_min of {} particles has {dim}", psi.len(), input.n())));
    }
    if !psi.iter().all(|v| v.is_finite()) {
        return Err(bad(key, "a non-finite entry".into()));
    }
    if !(lambda.is_finite() && lambda > 0.0) {
        return Err(bad(key, format!("λ_min = {lambda:?} must be a positive number (a stable state)")));
    }
    Ok(())
}

/// The control value of step `k` of the run: start + k·step.
fn step_value(settings: &RampSettings, k: usize) -> f64 {
    settings.start + k as f64 * settings.step
}

/// Whether the control value `v` of a checkpointed state is that of step `k` (to 10⁻⁹ of the
/// step, or of 10⁻⁶ of the value where that is larger).
fn at_step(settings: &RampSettings, v: f64, k: usize) -> bool {
    (v - step_value(settings, k)).abs() <= 1e-9 * settings.step.abs().max(step_value(settings, k).abs() * 1e-6)
}

impl Checkpoint {
    /// The checkpoint of step 0 of the run of `settings`: the relaxed input `p0`, the
    /// neighbour list's reference state, no events, and what `steps.csv` holds.
    pub(crate) fn first(
        settings: &RampSettings,
        p0: &Point,
        list_reference: &State,
        steps_csv: StepsDescription,
    ) -> Checkpoint {
        let mut cp = Checkpoint {
            format: RUN_FORMAT,
            settings_fnv1a64: settings.fingerprint(),
            step: 0,
            finished: false,
            current: format_extxyz(&p0.state),
            current_psi: p0.psi_min.clone(),
            current_lambda: p0.lambda_min,
            current_iterations: p0.iterations,
            previous: None,
            previous_psi: None,
            previous_lambda: None,
            list_reference: format_extxyz(list_reference),
            previous_list_reference: None,
            chord_base: None,
            chord_base_list_reference: None,
            chord_base_age: None,
            events: Vec::new(),
            steps_csv_lines: 0,
            steps_csv_bytes: 0,
            steps_csv_fnv1a64: String::new(),
            states_fnv1a64: BTreeMap::new(),
        };
        cp.describe_steps_csv(steps_csv);
        cp.states_fnv1a64 = cp.state_fingerprints();
        cp
    }

    /// FNV-1a 64 of each state (its text), Ψ_min and λ_min (their f64 bits, little-endian) the
    /// checkpoint holds, by key.
    pub(crate) fn state_fingerprints(&self) -> BTreeMap<String, String> {
        let bits = |v: &[f64]| -> Vec<u8> { v.iter().flat_map(|x| x.to_bits().to_le_bytes()).collect() };
        let texts = [
            ("current", Some(&self.current)),
            ("previous", self.previous.as_ref()),
            ("list_reference", Some(&self.list_reference)),
            ("previous_list_reference", self.previous_list_reference.as_ref()),
            ("chord_base", self.chord_base.as_ref()),
            ("chord_base_list_reference", self.chord_base_list_reference.as_ref()),
        ];
        let numbers = [
            ("current_psi", Some(bits(&self.current_psi))),
            ("current_lambda", Some(bits(&[self.current_lambda]))),
            ("previous_psi", self.previous_psi.as_deref().map(bits)),
            ("previous_lambda", self.previous_lambda.map(|l| bits(&[l]))),
        ];
        let texts = texts.into_iter().filter_map(|(k, t)| t.map(|t| (k, super::fingerprint_bytes(t.as_bytes()))));
        let numbers = numbers.into_iter().filter_map(|(k, b)| b.map(|b| (k, super::fingerprint_bytes(&b))));
        texts.chain(numbers).map(|(k, h)| (k.to_string(), h)).collect()
    }

    /// Move the checkpoint to step `k` (the run's last if `finished`): the point after it,
    /// the one before, the neighbour list's reference state and what `steps.csv` holds.
    pub(crate) fn advance(
        &mut self,
        k: usize,
        finished: bool,
        current: &Point,
        previous: &Point,
        list_reference: &State,
        steps_csv: StepsDescription,
    ) {
        self.step = k;
        self.previous = Some(format_extxyz(&previous.state));
        self.previous_psi = Some(previous.psi_min.clone());
        self.previous_lambda = Some(previous.lambda_min);
        self.current = format_extxyz(&current.state);
        self.current_psi = current.psi_min.clone();
        self.current_lambda = current.lambda_min;
        self.current_iterations = current.iterations;
        self.finished = finished;
        // The previous point is the one the last checkpoint called current: it was computed with
        // the list that checkpoint recorded.
        let before = std::mem::replace(&mut self.list_reference, format_extxyz(list_reference));
        self.previous_list_reference = (before != self.list_reference).then_some(before);
        let lagged = current.chord.as_ref().filter(|c| c.age > 0).and_then(|c| c.origin.as_ref());
        self.chord_base = lagged.map(|(s, _)| format_extxyz(s));
        self.chord_base_list_reference = lagged.map(|(_, r)| format_extxyz(r));
        self.chord_base_age = lagged.map(|_| current.chord_age());
        self.describe_steps_csv(steps_csv);
        self.states_fnv1a64 = self.state_fingerprints();
    }

    /// What the checkpoint says `steps.csv` holds.
    pub(crate) fn steps_csv(&self) -> StepsDescription {
        StepsDescription {
            lines: self.steps_csv_lines,
            bytes: self.steps_csv_bytes,
            fnv1a64: self.steps_csv_fnv1a64.clone(),
        }
    }

    /// Record what `steps.csv` holds now.
    pub(crate) fn describe_steps_csv(&mut self, d: StepsDescription) {
        self.steps_csv_lines = d.lines;
        self.steps_csv_bytes = d.bytes;
        self.steps_csv_fnv1a64 = d.fnv1a64;
    }

    /// Replace `checkpoint.json` in `dir` (atomically).
    pub(crate) fn write(&self, dir: &Path) -> Result<()> {
        crate::io::write_text(&dir.join(CHECKPOINT_FILE), &json::to_compact_text(self))
    }

    /// Read `checkpoint.json` of `dir`, if there is one. The error names the file and the key.
    pub(crate) fn read(dir: &Path) -> Result<Option<Checkpoint>> {
        let path = dir.join(CHECKPOINT_FILE);
        if !path.exists() {
            return Ok(None);
        }
        json::read(&path, "a checkpoint").map(Some)
    }

    /// Bring the files the checkpoint covers back to it: rewrite `events.json` from its events;
    /// remove event files, snapshots, `final.xyz` and temporaries written after it (an
    /// uninterrupted run has none of them at this point).
    pub(crate) fn restore_files(&self, dir: &Path, provenance: &Provenance) -> Result<()> {
        write_events(dir, provenance, &self.events)?;
        for (sub, keep) in [("events", self.events.len()), ("snapshots", self.step)] {
            let d = dir.join(sub);
            let Ok(entries) = std::fs::read_dir(&d) else { continue };
            for entry in entries.flatten() {
                let name = entry.file_name().to_string_lossy().into_owned();
                let rel = Path::new(sub).join(&name);
                if !is_run_file(&rel) {
                    continue;
                }
                let stale = match run_file_number(&name) {
                    Some(k) if sub == "events" => k >= keep,
                    Some(k) => k > keep,
                    None => true,
                } || name.starts_with('.');
                if stale {
                    std::fs::remove_file(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
                }
            }
        }
        if !self.finished {
            let f = dir.join("final.xyz");
            if f.exists() {
                std::fs::remove_file(&f).map_err(|e| Error::io(&f, e))?;
            }
        }
        Ok(())
    }

    /// Check every value of the checkpoint read from `path` against the run's settings and
    /// input; returns the current state, the previous one and the neighbour list's reference
    /// state. The error names the file and the key.
    pub(crate) fn check(&self, path: &Path, settings: &RampSettings, input: &State) -> Result<CheckpointStates> {
        let cp = self;
        let bad = |key: &str, m: String| Error::in_file(path, format!("key '{key}': {m}"));
        cp.check_progress(path, settings)?;
        let parse = |key: &str, text: &str| parse_run_state(path, input, key, text);
        let current = parse("current", &cp.current)?;
        let reference = parse("list_reference", &cp.list_reference)?;
        let control = settings.control;
        if !at_step(settings, control.value(&current), cp.step) {
            return Err(bad(
                "current",
                format!(
                    "{} = {:?}, but step {} is at {:?}",
                    control.name(),
                    control.value(&current),
                    cp.step,
                    step_value(settings, cp.step)
                ),
            ));
        }
        check_mode(path, input, "current_psi", &cp.current_psi, cp.current_lambda)?;
        let previous = cp.check_previous(path, settings, input)?;
        let previous_reference = match &cp.previous_list_reference {
            Some(text) if previous.is_some() => Some(parse("previous_list_reference", text)?),
            Some(_) => return Err(bad("previous_list_reference", "given without a previous state".into())),
            None => None,
        };
        let chord_base = cp.check_chord_base(path, input)?;
        cp.check_state_hashes(path)?;
        cp.check_events(path, settings)?;
        Ok(CheckpointStates { current, previous, reference, previous_reference, chord_base })
    }

    /// The previous state (the one before the checkpoint's step), its Ψ_min and λ_min: all
    /// given, at step − 1, after step 0; none at step 0.
    fn check_previous(&self, path: &Path, settings: &RampSettings, input: &State) -> Result<Option<State>> {
        let cp = self;
        let bad = |key: &str, m: String| Error::in_file(path, format!("key '{key}': {m}"));
        let control = settings.control;
        match (&cp.previous, &cp.previous_psi, cp.previous_lambda) {
            (Some(s), Some(psi), Some(l)) => {
                check_mode(path, input, "previous_psi", psi, l)?;
                let p = parse_run_state(path, input, "previous", s)?;
                if cp.step == 0 || !at_step(settings, control.value(&p), cp.step - 1) {
                    return Err(bad(
                        "previous",
                        format!("{} = {:?} is not step {} − 1", control.name(), control.value(&p), cp.step),
                    ));
                }
                Ok(Some(p))
            }
            (None, None, None) if cp.step == 0 => Ok(None),
            _ => Err(bad("previous", "the previous state, its Ψ_min and λ_min must all be given after step 0".into())),
        }
    }

    /// The lagged factorization's base (MODEL.md, "Lagged factorization"): its state, its list's
    /// reference state and its age of 1 to [`crate::branch::LAGGED_MAX_AGE`] steps, all given or
    /// none.
    fn check_chord_base(&self, path: &Path, input: &State) -> Result<Option<(State, State, usize)>> {
        let cp = self;
        let bad = |key: &str, m: String| Error::in_file(path, format!("key '{key}': {m}"));
        let parse = |key: &str, text: &str| parse_run_state(path, input, key, text);
        match (&cp.chord_base, &cp.chord_base_list_reference, cp.chord_base_age) {
            (None, None, None) => Ok(None),
            (Some(b), Some(r), Some(age)) if (1..=crate::branch::LAGGED_MAX_AGE).contains(&age) => {
                Ok(Some((parse("chord_base", b)?, parse("chord_base_list_reference", r)?, age)))
            }
            (Some(_), Some(_), Some(age)) => Err(bad(
                "chord_base_age",
                format!("{age}: a lagged factorization is 1 to {} steps old", crate::branch::LAGGED_MAX_AGE),
            )),
            _ => Err(bad(
                "chord_base",
                "chord_base, chord_base_list_reference and chord_base_age must be given together".into(),
            )),
        }
    }

    /// Every state the checkpoint holds hashes to what `states_fnv1a64` records for it, and
    /// that records no other.
    fn check_state_hashes(&self, path: &Path) -> Result<()> {
        let bad = |key: &str, m: String| Error::in_file(path, format!("key '{key}': {m}"));
        let recorded = &self.states_fnv1a64;
        let expected = self.state_fingerprints();
        if let Some(key) = recorded.keys().find(|k| !expected.contains_key(*k)) {
            return Err(bad("states_fnv1a64", format!("an entry for '{key}', which the checkpoint does not hold")));
        }
        for (key, hash) in &expected {
            if recorded.get(key) != Some(hash) {
                return Err(bad(
                    key,
                    format!(
                        "edited: it hashes to {hash}, but states_fnv1a64 records {}",
                        recorded.get(key).map_or("none", String::as_str)
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The format, the step and what the checkpoint says of `steps.csv`, against the settings.
    fn check_progress(&self, path: &Path, settings: &RampSettings) -> Result<()> {
        let cp = self;
        let bad = |key: &str, m: String| Error::in_file(path, format!("key '{key}': {m}"));
        if cp.format != RUN_FORMAT {
            return Err(bad(
                "format",
                format!("{}: this chargran resumes format {RUN_FORMAT} (start the run afresh with --force)", cp.format),
            ));
        }
        if cp.settings_fnv1a64.is_empty() || cp.states_fnv1a64.is_empty() {
            return Err(bad("settings_fnv1a64", EARLIER_VERSION.into()));
        }
        if cp.settings_fnv1a64 != settings.fingerprint() {
            // Every value may still be valid: the run would go on with other settings than it
            // started with, and run.toml would misdescribe the steps done.
            return Err(Error::in_file(
                path.with_file_name(super::SETTINGS_FILE),
                format!(
                    "edited since the run started: its settings hash to {}, but {} records {} (key \
                     'settings_fnv1a64'); a run goes on with the settings it started with: restore run.toml, or start \
                     a new run with the new settings",
                    settings.fingerprint(),
                    path.display(),
                    cp.settings_fnv1a64
                ),
            ));
        }
        if cp.step > settings.steps {
            return Err(bad("step", format!("{} is past the run's {} steps (run.toml)", cp.step, settings.steps)));
        }
        if cp.finished != (cp.step == settings.steps) {
            return Err(bad("finished", format!("{} at step {} of {}", cp.finished, cp.step, settings.steps)));
        }
        if cp.steps_csv_lines != cp.step + 2 {
            return Err(bad(
                "steps_csv_lines",
                format!(
                    "{} lines of steps.csv for step {} (expected the header and {} rows)",
                    cp.steps_csv_lines,
                    cp.step,
                    cp.step + 1
                ),
            ));
        }
        Ok(())
    }

    /// The events: increasing steps up to the checkpoint's, each naming its own files and
    /// keeping the invariants of its analysis ([`EventRecord::check`]).
    fn check_events(&self, path: &Path, settings: &RampSettings) -> Result<()> {
        let cp = self;
        let bad = |key: &str, m: String| Error::in_file(path, format!("key '{key}': {m}"));
        let mut last = 0;
        for (i, e) in cp.events.iter().enumerate() {
            if !(e.analysis.step > last && e.analysis.step <= cp.step) {
                return Err(bad(
                    "events",
                    format!("event {i} has step {}: expected increasing steps up to {}", e.analysis.step, cp.step),
                ));
            }
            last = e.analysis.step;
            let [u, psi, state] = event_file_names(i);
            if e.files.u != u || e.files.psi != psi || e.files.state != state {
                return Err(bad(
                    "events",
                    format!("event {i} names files {}, {} and {}", e.files.u, e.files.psi, e.files.state),
                ));
            }
            if e.analysis.control != settings.control {
                return Err(bad(
                    &format!("events[{i}].control"),
                    format!("{:?}: not the run's control", e.analysis.control.name()),
                ));
            }
            e.check(settings.step.signum()).map_err(|(key, m)| bad(&format!("events[{i}].{key}"), m))?;
        }
        Ok(())
    }

    /// The events against the files they describe, in the run directory `dir` of `settings`
    /// whose `steps.csv` has been restored to the checkpoint ([`super::StepsFile::restore`]), for
    /// a run of `n` particles: the analysed events are those `steps.csv` flags, in order, as
    /// far as the run analyses them (all, the first `analyse_first`, or none), and each one's
    /// u and Ψ_min (N × 2 `.npy`) and state (extended XYZ) are there and read. A resume checks
    /// this before it rewrites `events.json` and removes event files past the checkpoint.
    pub(crate) fn check_event_files(&self, dir: &Path, settings: &RampSettings, n: usize) -> Result<()> {
        let path = dir.join(CHECKPOINT_FILE);
        let bad = |key: &str, m: String| Error::in_file(&path, format!("key '{key}': {m}"));
        let steps = super::read_steps(&dir.join(super::STEPS_FILE))?;
        let flagged: Vec<usize> =
            steps.rows().iter().filter(|r| r.event && r.step <= self.step).map(|r| r.step).collect();
        let analysed = match (settings.analyse_events, settings.analyse_first) {
            (false, _) => 0,
            (true, 0) => flagged.len(),
            (true, first) => flagged.len().min(first),
        };
        let recorded: Vec<usize> = self.events.iter().map(|e| e.analysis.step).collect();
        if recorded != flagged[..analysed] {
            return Err(bad(
                "events",
                format!(
                    "analysed events at steps {recorded:?}, but steps.csv flags events at steps {flagged:?}, of which \
                     the run analyses {}",
                    match (settings.analyse_events, settings.analyse_first) {
                        (false, _) => "none (analyse_events = false)".to_string(),
                        (true, 0) => "every one".to_string(),
                        (true, first) => format!("the first {first}"),
                    }
                ),
            ));
        }
        // A file that is missing or does not read as the run wrote it is bad input; another
        // failure to read it stays an I/O error.
        let unreadable = |key: String, err: Error| match err {
            Error::Io { ref source, .. } if source.kind() != std::io::ErrorKind::NotFound => err,
            _ => bad(&key, err.to_string()),
        };
        for (i, e) in self.events.iter().enumerate() {
            for (key, file) in [("u", &e.files.u), ("psi", &e.files.psi)] {
                read_vector_field(&dir.join(file), n).map_err(|err| unreadable(format!("events[{i}].{key}"), err))?;
            }
            let state = crate::io::read_extxyz(&dir.join(&e.files.state))
                .map_err(|err| unreadable(format!("events[{i}].state"), err))?;
            if state.n() != n {
                return Err(bad(
                    &format!("events[{i}].state"),
                    format!("{} holds {} particles, the run {n}", dir.join(&e.files.state).display(), state.n()),
                ));
            }
        }
        Ok(())
    }
}

/// Why a resume refuses a checkpoint without the hashes.
const EARLIER_VERSION: &str = "missing: the checkpoint was written by an earlier version of chargran, which did not \
                               record the hashes of the run's settings and states that a resume checks; start the run \
                               afresh with --force";

//! `events.json` and `stopped.json` (docs/run-directories.md, "Run directories").
//!
//! `events.json` is `{"format": 2, "provenance": {…}, "events": [EventRecord, …]}`: one
//! [`EventRecord`] per analysed event, written by the ramps and read back by resume (from the
//! checkpoint, which holds the same records), by the figures and by `reproduce`. Files are
//! read by the rules of [`super::json`]: unknown keys are ignored, every key of a record but
//! `step`, `control` and `onset` may be missing (numbers then read as NaN, lists as empty,
//! file names as ""), and `null` where a number belongs reads as NaN.

use super::json;
use super::settings::{Provenance, RUN_FORMAT};
use crate::control::Control;
use crate::events::{EventAnalysis, SaddleNodeFit};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The events file.
pub(crate) const EVENTS_FILE: &str = "events.json";
/// Written in a run directory when the run ended early because no stable state was found.
pub(crate) const STOPPED_FILE: &str = "stopped.json";

/// One plastic event as recorded in `events.json` (docs/run-directories.md, "`events.json`", has the meaning of
/// every key): the event analysis of [`crate::events::analyse_event`] and the files written
/// beside it, their keys side by side in one object. Keys missing in a file read as NaN, empty
/// or `None` (by the rules of each part of [`EventAnalysis`]), all but `step`, `control` and
/// `onset`.
#[derive(Debug, Clone, Serialize)]
pub struct EventRecord {
    /// The analysis.
    #[serde(flatten)]
    pub analysis: EventAnalysis,
    /// The files of u, Ψ_min and the last stable state.
    #[serde(flatten)]
    pub files: EventFiles,
}

/// The files of an event, relative to the run directory (`""` where a file records none).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct EventFiles {
    /// The N × 2 `.npy` of u.
    #[serde(default)]
    pub u: String,
    /// The N × 2 `.npy` of Ψ_min at the last stable state.
    #[serde(default)]
    pub psi: String,
    /// The extended XYZ of the last stable state.
    #[serde(default)]
    pub state: String,
}

/// A record is read part by part, each from the record's whole object by the rules of
/// `super::json` (unknown keys ignored, `null` for NaN, errors naming the key): serde's own
/// `flatten` hands a part its keys through a buffer that knows none of those rules.
impl<'de> Deserialize<'de> for EventRecord {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> std::result::Result<Self, D::Error> {
        use serde::de::Error as _;
        let tree = serde_json::Value::deserialize(deserializer)?;
        if !tree.is_object() {
            return Err(D::Error::custom(format!("invalid type: {tree}, expected an event record (an object)")));
        }
        let part = |key: Option<&'static str>| {
            let value = match key {
                None => &tree,
                Some(k) => tree.get(k).unwrap_or(&serde_json::Value::Null),
            };
            (key, value)
        };
        fn read<T: serde::de::DeserializeOwned, E: serde::de::Error>(
            (key, value): (Option<&'static str>, &serde_json::Value),
        ) -> std::result::Result<T, E> {
            json::from_tree(value, key).map_err(E::custom)
        }
        let required = |key: &'static str| match tree.get(key) {
            Some(_) => Ok(part(Some(key))),
            None => Err(D::Error::missing_field(key)),
        };
        // Every field by name: a field added to the analysis does not compile here until it is
        // read.
        let analysis = EventAnalysis {
            step: read(required("step")?)?,
            control: read(required("control")?)?,
            bracketing: read(part(None))?,
            lambda_series: read(part(Some("lambda_series")))?,
            fit: SaddleNodeFit::recorded(read(part(None))?),
            verdict: read(part(None))?,
            rearrangement: read(part(None))?,
            trials: read(part(Some("trials")))?,
            u: Vec::new(),
            psi: Vec::new(),
            state: None,
        };
        Ok(EventRecord { analysis, files: read(part(None))? })
    }
}

/// The files of event `index` of a run directory, relative to it: u, Ψ_min and the state.
pub(crate) fn event_file_names(index: usize) -> [String; 3] {
    [
        format!("events/event_{index:03}_u.npy"),
        format!("events/event_{index:03}_psi.npy"),
        format!("events/event_{index:03}_state.xyz"),
    ]
}

impl EventRecord {
    /// The record of event `index` of a run: its analysis and the names of its files
    /// ([`event_file_names`]).
    pub(crate) fn new(analysis: &EventAnalysis, index: usize) -> EventRecord {
        let [u, psi, state] = event_file_names(index);
        let analysis = EventAnalysis { u: Vec::new(), psi: Vec::new(), state: None, ..analysis.clone() };
        EventRecord { analysis, files: EventFiles { u, psi, state } }
    }

    /// Check the invariants of the record of an event analysed on a ramp in `direction` (+1
    /// where it raises the control, −1 where it lowers it): the bracket is finite and ordered
    /// in that direction ([last stable, first unstable]); the onset is its midpoint; where a fit
    /// was made (`fit_points` > 0) its values are finite, its c_P lies in the bracket, and its
    /// model ln λ = ln A + β ln D + c′ D^{1/2}, D = |c_P − c|, reproduces the recorded rms
    /// residual on the points of `lambda_series` within `fit_range` (docs/run-directories.md, "`events.json`"),
    /// so that an exponent, prefactor or onset not of the fit is found; without a fit they are
    /// not numbers. The error is the key and what is wrong.
    pub(crate) fn check(&self, direction: f64) -> std::result::Result<(), (&'static str, String)> {
        let b = &self.analysis.bracketing;
        let [lo, hi] = b.bracket;
        if !(lo.is_finite() && hi.is_finite() && (hi - lo) * direction > 0.0) {
            return Err((
                "bracket",
                format!(
                    "{:?}: not [last stable, first unstable] values in the ramp's direction ({})",
                    b.bracket,
                    if direction > 0.0 { "ascending" } else { "descending" }
                ),
            ));
        }
        // The onset is computed as the midpoint; a hundredth of the width allows for rounding
        // in any later way of writing it.
        let mid = 0.5 * (lo + hi);
        if !((b.onset - mid).abs() <= 0.01 * (hi - lo).abs()) {
            return Err(("onset", format!("{:?} is not the midpoint of its bracket {:?}", b.onset, b.bracket)));
        }
        let Some(fit) = &self.analysis.fit else { return Ok(()) };
        let fitted = [fit.exponent, fit.prefactor, fit.onset, fit.rms_residual, fit.range[0], fit.range[1]];
        if fit.points == 0 {
            if fitted.iter().any(|v| !v.is_nan()) {
                return Err(("exponent", "a fit's values without fit_points: none was made".into()));
            }
            return Ok(());
        }
        if !fitted.iter().all(|v| v.is_finite()) || !(fit.prefactor > 0.0) {
            return Err((
                "exponent",
                format!("the fit of {} points has a value that is not a number (or A ≤ 0)", fit.points),
            ));
        }
        if !((fit.onset - lo) * direction >= 0.0 && (hi - fit.onset) * direction >= 0.0) {
            return Err(("onset_fit", format!("{:?} lies outside the bracket {:?}", fit.onset, b.bracket)));
        }
        let correction = if fit.correction.is_finite() { fit.correction } else { 0.0 };
        let [closest, farthest] = fit.range;
        let residuals: Vec<f64> = self
            .analysis
            .lambda_series
            .iter()
            .map(|&[c, lambda]| ((fit.onset - c).abs(), lambda))
            .filter(|&(d, lambda)| lambda > 0.0 && d >= closest && d <= farthest)
            .map(|(d, lambda)| lambda.ln() - (fit.prefactor.ln() + fit.exponent * d.ln() + correction * d.sqrt()))
            .collect();
        let rms = (residuals.iter().map(|r| r * r).sum::<f64>() / residuals.len() as f64).sqrt();
        // The residuals are recomputed from the recorded values: they agree with fit_rms to
        // rounding (~1e-15); 1e-9 + 10⁻³ of it leaves room for that and nothing else.
        if residuals.len() != fit.points || !((rms - fit.rms_residual).abs() <= 1e-9 + 1e-3 * fit.rms_residual) {
            return Err((
                "exponent",
                format!(
                    "β = {:?} with A = {:?}, c′ = {:?} and c_P = {:?} gives an rms residual of ln λ_min of {rms:e} on \
                     the {} points of lambda_series within fit_range, but the fit recorded {:e} on {}: not the fit \
                     of this series",
                    fit.exponent,
                    fit.prefactor,
                    fit.correction,
                    fit.onset,
                    residuals.len(),
                    fit.rms_residual,
                    fit.points
                ),
            ));
        }
        Ok(())
    }

    /// The verdict code as written in the file (`contact_opening`, …).
    pub(crate) fn verdict_code_name(&self) -> Option<String> {
        self.analysis.verdict.code_name()
    }
}

/// Write the files of event `record` of a run of `n` particles in `dir`: u and Ψ_min (N × 2
/// `.npy`) and the last stable state of the approach (extended XYZ), from its analysis.
pub(crate) fn write_event_files(dir: &Path, record: &EventRecord, analysis: &EventAnalysis, n: usize) -> Result<()> {
    let files = &record.files;
    crate::io::npy::write_npy_f64(&dir.join(&files.u), &[n, 2], &analysis.u)?;
    crate::testhook::pause_point("event_files", record.analysis.step);
    crate::io::npy::write_npy_f64(&dir.join(&files.psi), &[n, 2], &analysis.psi)?;
    if let Some(s) = &analysis.state {
        crate::io::write_extxyz(&dir.join(&files.state), s)?;
    }
    Ok(())
}

/// `events.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct EventsFile {
    /// Layout version ([`RUN_FORMAT`]; 0 where absent).
    #[serde(default)]
    pub format: u32,
    /// Who wrote the run (as in `run.toml`; absent in files of earlier versions).
    #[serde(default)]
    pub provenance: Option<Provenance>,
    /// The events, in the order they happened.
    pub events: Vec<EventRecord>,
}

/// Write `events.json` in `dir`: the format version, the run's provenance and `events`.
pub(crate) fn write_events(dir: &Path, provenance: &Provenance, events: &[EventRecord]) -> Result<()> {
    #[derive(Serialize)]
    struct Out<'a> {
        format: u32,
        provenance: &'a Provenance,
        events: &'a [EventRecord],
    }
    let text = json::to_pretty_text(&Out { format: RUN_FORMAT, provenance, events });
    crate::io::write_text(&dir.join(EVENTS_FILE), &text)
}

/// Read `events.json` (any format: see the module's rules).
///
/// Errors: [`crate::Error::Io`] if the file cannot be read; [`crate::Error::Input`] with the
/// file (the line of a syntax error, the key of a value of the wrong type).
pub fn read_events(path: &Path) -> Result<Vec<EventRecord>> {
    let file: EventsFile = json::read(path, "an events file ({\"events\": [...]})")?;
    Ok(file.events)
}

/// `stopped.json`: where and why a run found no stable state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stopped {
    /// The step that found none.
    pub step: usize,
    /// The control parameter.
    pub control: Control,
    /// Its value at that step.
    pub value: f64,
    /// What happened, in words.
    pub reason: String,
}

/// Write `stopped.json` in `dir`.
pub fn write_stopped(dir: &Path, stopped: &Stopped) -> Result<()> {
    crate::io::write_text(&dir.join(STOPPED_FILE), &json::to_pretty_text(stopped))
}

/// The reason a run in `dir` stopped early, if it did (a `stopped.json` that cannot be read
/// counts as none).
pub fn stopped_reason(dir: &Path) -> Option<String> {
    json::read::<Stopped>(&dir.join(STOPPED_FILE), "a stopped-run record").ok().map(|s| s.reason)
}

/// Read an N × 2 `.npy` field (u or Ψ_min) as one [x, y] pair per particle; `expected_rows`
/// is N of the matching configuration.
///
/// Errors: those of [`crate::io::npy::read_npy_f64`]; [`Error::InvalidState`] naming the file
/// if the shape is not `expected_rows` × 2.
pub(crate) fn read_vector_field(path: &Path, expected_rows: usize) -> Result<Vec<[f64; 2]>> {
    let (shape, data) = crate::io::npy::read_npy_f64(path)?;
    if shape != [expected_rows, 2] {
        return Err(Error::InvalidState(format!(
            "{}: shape {shape:?}, expected [{expected_rows}, 2] (one row per particle of the configuration)",
            path.display()
        )));
    }
    Ok(data.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A record as an older file might hold it: only some keys, `null` for NaN, an unknown key.
    const SPARSE: &str = r#"{"events": [{"step": 3, "control": "field_x", "onset": 0.25, "bracket": [0.2, null],
        "lambda_series": [[0.1, 0.02], [0.2, 0.01]], "saddle_node": false, "verdict_code": "contact_opening",
        "contact_changes": [{"pair": [4, 9], "gap_at_lower_end": -1e-8, "gap_rate": 2.0, "crossing_distance": 5e-9,
        "soft_mode_participation": 0.7, "gap_after_event": 1e-3}], "later_key": {"x": 1}}]}"#;

    #[test]
    fn an_events_file_written_and_read_back_is_the_same_file() {
        let dir = std::env::temp_dir().join(format!("chargran_rundir_events_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(EVENTS_FILE);
        std::fs::write(&path, SPARSE).unwrap();
        let events = read_events(&path).unwrap();
        let e = &events[0];
        let a = &e.analysis;
        assert_eq!((a.step, a.control, a.bracketing.onset), (3, Control::FieldX, 0.25));
        assert!(a.bracketing.bracket[1].is_nan() && a.fit.is_none() && a.trials.is_empty() && e.files.u.is_empty());
        assert!(a.rearrangement.stress_drop.is_nan() && a.verdict.saddle_node == Some(false));
        assert_eq!(e.verdict_code_name().as_deref(), Some("contact_opening"));
        assert_eq!(a.verdict.contact_changes[0].pair, [4, 9]);
        // Written by the writer and read back: the same records, the same text.
        let provenance = Provenance { program: "chargran".into(), threads: 2, ..Default::default() };
        write_events(&dir, &provenance, &events).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let back = read_events(&path).unwrap();
        write_events(&dir, &provenance, &back).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
        let keys: Vec<usize> = ["\"bracket\"", "\"control\"", "\"onset\"", "\"step\"", "\"u\""]
            .iter()
            .map(|k| text.find(k).unwrap_or_else(|| panic!("{k} in {text}")))
            .collect();
        assert!(keys.windows(2).all(|w| w[0] < w[1]), "keys not sorted: {text}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The keys of a record, in the order written: the analysis's parts are written flat, and a
    /// record without a fit has the same keys (null) as one with a fit.
    #[test]
    fn a_record_writes_the_keys_of_events_json_with_or_without_a_fit() {
        const KEYS: &str = "bracket bracket_resolution bracketing_trials contact_changes control \
            corrected_upper_ends displacement_across_event energy_drop exponent exponent_error exponent_plain \
            exponent_truncation_error fit_correction fit_points fit_range fit_rms floor_resolution \
            lambda_at_lower_end lambda_series lambda_slope_at_lower_end mode_overlap onset onset_consistency \
            onset_fit onset_fit_interval overlap overlap_across_event overlap_regular_step polarization_jump post_event_control \
            prefactor psi reexaminations saddle_node state step stress_drop trials u verdict_code verdict_reason";
        let file: EventsFile = json::from_text(SPARSE, Path::new("e.json"), "an events file").unwrap();
        let mut record = file.events[0].clone();
        let keys = |r: &EventRecord| {
            let tree = serde_json::to_value(r).unwrap();
            tree.as_object().unwrap().keys().cloned().collect::<Vec<_>>().join(" ")
        };
        assert_eq!(keys(&record), KEYS.split_whitespace().collect::<Vec<_>>().join(" "));
        let absent = serde_json::to_value(&record).unwrap();
        assert!(absent["exponent"].is_null() && absent["onset_fit_interval"] == serde_json::json!([null, null]));
        assert_eq!(absent["fit_points"], serde_json::json!(0));
        let fit = SaddleNodeFit { exponent: 0.5, points: 7, onset: 0.21, ..SaddleNodeFit::ABSENT };
        record.analysis.fit = Some(fit);
        assert_eq!(keys(&record), KEYS.split_whitespace().collect::<Vec<_>>().join(" "));
        let text = json::to_pretty_text(&record);
        let back: EventRecord = json::from_text(&text, Path::new("e.json"), "a record").unwrap();
        assert_eq!(back.analysis.fit.map(|f| (f.exponent, f.points, f.onset)), Some((0.5, 7, 0.21)));
        assert_eq!(json::to_pretty_text(&back), text);
    }

    #[test]
    fn a_bad_value_is_refused_naming_the_file_and_the_key() {
        let bad = SPARSE.replace("\"pair\": [4, 9]", "\"pair\": [4, \"nine\"]");
        let e = json::from_text::<EventsFile>(&bad, Path::new("run/events.json"), "an events file").unwrap_err();
        let e = e.to_string();
        assert!(e.contains("run/events.json") && e.contains("key 'events[0].contact_changes[0].pair[1]'"), "{e}");
        let missing = SPARSE.replace("\"onset\": 0.25,", "");
        let e = json::from_text::<EventsFile>(&missing, Path::new("e.json"), "an events file").unwrap_err();
        assert!(e.to_string().contains("onset"), "{e}");
    }
}

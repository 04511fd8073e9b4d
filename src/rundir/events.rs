//! `events.json` and `stopped.json` (README, "Run directories").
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
use crate::events::{ContactChange, EventAnalysis, TrialRecord, VerdictCode};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The events file.
pub const EVENTS_FILE: &str = "events.json";
/// Written in a run directory when the run ended early because no stable state was found.
pub const STOPPED_FILE: &str = "stopped.json";

fn nan() -> f64 {
    f64::NAN
}

fn nan_pair() -> [f64; 2] {
    [f64::NAN; 2]
}

/// One plastic event as recorded in `events.json` (README, "`events.json`", has the meaning of
/// every field): the event analysis of [`crate::events::analyse_event`] and the files written
/// beside it. Fields missing in a file read as NaN, empty or `None`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EventRecord {
    /// Index of the step that ends at the event (the `step` column of `steps.csv`).
    pub step: usize,
    /// The control parameter.
    pub control: Control,
    /// c_P (γ_P or E_P): where the last stable branch ends, the midpoint of the final bracket.
    pub onset: f64,
    /// The bracket [lo, hi] of the onset: lo stable, hi past the event (lo > hi on a ramp that
    /// lowers the control).
    #[serde(default = "nan_pair")]
    pub bracket: [f64; 2],
    /// The width the bracket was narrowed to.
    #[serde(default = "nan")]
    pub bracket_resolution: f64,
    /// How closely the force floor resolves the onset: the largest |Ψ_min · F| / |Ψ_min · ∂F/∂c|
    /// over the stable points within 1e-9 of the lower end.
    #[serde(default = "nan")]
    pub floor_resolution: f64,
    /// Fitted exponent β of λ_min = A (c_P − c)^β (saddle node: 1/2).
    #[serde(default = "nan")]
    pub exponent: f64,
    /// Fitted prefactor A.
    #[serde(default = "nan")]
    pub prefactor: f64,
    /// Error of β.
    #[serde(default = "nan")]
    pub exponent_error: f64,
    /// β of the plain power law on the same points.
    #[serde(default = "nan")]
    pub exponent_plain: f64,
    /// The c_P of the fit.
    #[serde(default = "nan")]
    pub onset_fit: f64,
    /// The profile interval of c_P.
    #[serde(default = "nan_pair")]
    pub onset_fit_interval: [f64; 2],
    /// The range [min, max] of |c_P − c| used by the fit.
    #[serde(default = "nan_pair")]
    pub fit_range: [f64; 2],
    /// Points fitted.
    #[serde(default)]
    pub fit_points: usize,
    /// Rms residual of ln λ_min of the fit.
    #[serde(default = "nan")]
    pub fit_rms: f64,
    /// The coefficient of the (c_P − c)^{1/2} correction.
    #[serde(default = "nan")]
    pub fit_correction: f64,
    /// The truncation part of `exponent_error`.
    #[serde(default = "nan")]
    pub exponent_truncation_error: f64,
    /// (control, λ_min) along the approach to the onset, in its order (ascending in the control
    /// on a raising ramp, descending on a lowering one).
    #[serde(default)]
    pub lambda_series: Vec<[f64; 2]>,
    /// λ_min at the lower end of the bracket.
    #[serde(default = "nan")]
    pub lambda_at_lower_end: f64,
    /// dλ_min/dc at the lower end.
    #[serde(default = "nan")]
    pub lambda_slope_at_lower_end: f64,
    /// λ/(2|λ′|) at the lower end over the bracket width.
    #[serde(default = "nan")]
    pub onset_consistency: f64,
    /// Continuations run to re-examine an inconsistent bracket.
    #[serde(default)]
    pub reexaminations: usize,
    /// Re-examinations that moved the upper end.
    #[serde(default)]
    pub corrected_upper_ends: usize,
    /// The verdict: a saddle-node on the resolved scale (`None` in files written before
    /// verdicts existed).
    #[serde(default)]
    pub saddle_node: Option<bool>,
    /// Why not a saddle-node, as a code.
    #[serde(default)]
    pub verdict_code: Option<VerdictCode>,
    /// Why not a saddle-node, in words.
    #[serde(default)]
    pub verdict_reason: Option<String>,
    /// Hertz contacts that close or open across the onset.
    #[serde(default)]
    pub contact_changes: Vec<ContactChange>,
    /// Least |Ψ_min · Ψ_min(lower end)| over the fitted points.
    #[serde(default = "nan")]
    pub mode_overlap: f64,
    /// |u · Ψ_min| at the last stable step (paper: 0.994, 0.998, 0.999).
    #[serde(default = "nan")]
    pub overlap: f64,
    /// The same overlap for the last regular protocol step.
    #[serde(default = "nan")]
    pub overlap_regular_step: f64,
    /// The overlap of Ψ_min with the displacement across the event.
    #[serde(default = "nan")]
    pub overlap_across_event: f64,
    /// Drop of σ^xy at the event in the sense of the ramp (its sign flipped on a ramp that
    /// lowers the control) [q²/d³].
    #[serde(default = "nan")]
    pub stress_drop: f64,
    /// Drop of U_elas + U_elec at the event [q²/d].
    #[serde(default = "nan")]
    pub energy_drop: f64,
    /// Jump (ΔP^x, ΔP^y) of the polarization at the event [q/d].
    #[serde(default = "nan_pair")]
    pub polarization_jump: [f64; 2],
    /// Control values tried to bracket the onset.
    #[serde(default)]
    pub bracketing_trials: usize,
    /// Every trial of the analysis, in order, with its outcome.
    #[serde(default)]
    pub trials: Vec<TrialRecord>,
    /// max_i |u_i| of the non-affine displacement across the event \[d\].
    #[serde(default = "nan")]
    pub displacement_across_event: f64,
    /// The N × 2 `.npy` of u, relative to the run directory.
    #[serde(default)]
    pub u: String,
    /// The N × 2 `.npy` of Ψ_min at the last stable state, relative to the run directory.
    #[serde(default)]
    pub psi: String,
    /// The extended XYZ of the last stable state, relative to the run directory.
    #[serde(default)]
    pub state: String,
}

/// The files of event `index` of a run directory, relative to it: u, Ψ_min and the state.
pub fn event_file_names(index: usize) -> [String; 3] {
    [
        format!("events/event_{index:03}_u.npy"),
        format!("events/event_{index:03}_psi.npy"),
        format!("events/event_{index:03}_state.xyz"),
    ]
}

impl EventRecord {
    /// The record of event `index` of a run: its analysis and the names of its files
    /// ([`event_file_names`]).
    pub fn new(analysis: &EventAnalysis, index: usize) -> EventRecord {
        // Every field of the analysis, by name: a field added there does not compile here until
        // the record has it.
        let EventAnalysis {
            step,
            control,
            onset,
            bracket,
            bracket_resolution,
            floor_resolution,
            exponent,
            prefactor,
            exponent_error,
            exponent_plain,
            onset_fit,
            onset_fit_interval,
            fit_range,
            fit_points,
            fit_rms,
            fit_correction,
            exponent_truncation_error,
            lambda_series,
            lambda_at_lower_end,
            lambda_slope_at_lower_end,
            onset_consistency,
            reexaminations,
            corrected_upper_ends,
            saddle_node,
            verdict_code,
            verdict_reason,
            contact_changes,
            mode_overlap,
            overlap,
            overlap_regular_step,
            overlap_across_event,
            stress_drop,
            energy_drop,
            polarization_jump,
            bracketing_trials,
            trials,
            displacement_across_event,
            u: _,
            psi: _,
            state: _,
        } = analysis.clone();
        let [u, psi, state] = event_file_names(index);
        EventRecord {
            step,
            control,
            onset,
            bracket,
            bracket_resolution,
            floor_resolution,
            exponent,
            prefactor,
            exponent_error,
            exponent_plain,
            onset_fit,
            onset_fit_interval,
            fit_range,
            fit_points,
            fit_rms,
            fit_correction,
            exponent_truncation_error,
            lambda_series,
            lambda_at_lower_end,
            lambda_slope_at_lower_end,
            onset_consistency,
            reexaminations,
            corrected_upper_ends,
            saddle_node: Some(saddle_node),
            verdict_code,
            verdict_reason,
            contact_changes,
            mode_overlap,
            overlap,
            overlap_regular_step,
            overlap_across_event,
            stress_drop,
            energy_drop,
            polarization_jump,
            bracketing_trials,
            trials,
            displacement_across_event,
            u,
            psi,
            state,
        }
    }

    /// Check the invariants of the record of an event analysed on a ramp in `direction` (+1
    /// where it raises the control, −1 where it lowers it): the bracket is finite and ordered
    /// in that direction ([last stable, first unstable]); the onset is its midpoint; where a fit
    /// was made (`fit_points` > 0) its values are finite, its c_P lies in the bracket, and its
    /// model ln λ = ln A + β ln D + c′ D^{1/2}, D = |c_P − c|, reproduces the recorded rms
    /// residual on the points of `lambda_series` within `fit_range` (README, "`events.json`"),
    /// so that an exponent, prefactor or onset not of the fit is found; without a fit they are
    /// not numbers. The error is the key and what is wrong.
    pub fn check(&self, direction: f64) -> std::result::Result<(), (&'static str, String)> {
        let [lo, hi] = self.bracket;
        if !(lo.is_finite() && hi.is_finite() && (hi - lo) * direction > 0.0) {
            return Err((
                "bracket",
                format!(
                    "{:?}: not [last stable, first unstable] values in the ramp's direction ({})",
                    self.bracket,
                    if direction > 0.0 { "ascending" } else { "descending" }
                ),
            ));
        }
        // The onset is computed as the midpoint; a hundredth of the width allows for rounding
        // in any later way of writing it.
        let mid = 0.5 * (lo + hi);
        if !((self.onset - mid).abs() <= 0.01 * (hi - lo).abs()) {
            return Err(("onset", format!("{:?} is not the midpoint of its bracket {:?}", self.onset, self.bracket)));
        }
        let fitted =
            [self.exponent, self.prefactor, self.onset_fit, self.fit_rms, self.fit_range[0], self.fit_range[1]];
        if self.fit_points == 0 {
            if fitted.iter().any(|v| !v.is_nan()) {
                return Err(("exponent", "a fit's values without fit_points: none was made".into()));
            }
            return Ok(());
        }
        if !fitted.iter().all(|v| v.is_finite()) || !(self.prefactor > 0.0) {
            return Err((
                "exponent",
                format!("the fit of {} points has a value that is not a number (or A ≤ 0)", self.fit_points),
            ));
        }
        if !((self.onset_fit - lo) * direction >= 0.0 && (hi - self.onset_fit) * direction >= 0.0) {
            return Err(("onset_fit", format!("{:?} lies outside the bracket {:?}", self.onset_fit, self.bracket)));
        }
        let correction = if self.fit_correction.is_finite() { self.fit_correction } else { 0.0 };
        let [closest, farthest] = self.fit_range;
        let residuals: Vec<f64> = self
            .lambda_series
            .iter()
            .map(|&[c, lambda]| ((self.onset_fit - c).abs(), lambda))
            .filter(|&(d, lambda)| lambda > 0.0 && d >= closest && d <= farthest)
            .map(|(d, lambda)| lambda.ln() - (self.prefactor.ln() + self.exponent * d.ln() + correction * d.sqrt()))
            .collect();
        let rms = (residuals.iter().map(|r| r * r).sum::<f64>() / residuals.len() as f64).sqrt();
        // The residuals are recomputed from the recorded values: they agree with fit_rms to
        // rounding (~1e-15); 1e-9 + 10⁻³ of it leaves room for that and nothing else.
        if residuals.len() != self.fit_points || !((rms - self.fit_rms).abs() <= 1e-9 + 1e-3 * self.fit_rms) {
            return Err((
                "exponent",
                format!(
                    "β = {:?} with A = {:?}, c′ = {:?} and c_P = {:?} gives an rms residual of ln λ_min of {rms:e} on \
                     the {} points of lambda_series within fit_range, but the fit recorded {:e} on {}: not the fit \
                     of this series",
                    self.exponent,
                    self.prefactor,
                    self.fit_correction,
                    self.onset_fit,
                    residuals.len(),
                    self.fit_rms,
                    self.fit_points
                ),
            ));
        }
        Ok(())
    }

    /// The verdict code as written in the file (`contact_opening`, …).
    pub fn verdict_code_name(&self) -> Option<String> {
        self.verdict_code
            .map(|c| serde_json::to_value(c).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default())
    }
}

/// Write the files of event `record` of a run of `n` particles in `dir`: u and Ψ_min (N × 2
/// `.npy`) and the last stable state of the approach (extended XYZ), from its analysis.
pub fn write_event_files(dir: &Path, record: &EventRecord, analysis: &EventAnalysis, n: usize) -> Result<()> {
    crate::io::npy::write_npy_f64(&dir.join(&record.u), &[n, 2], &analysis.u)?;
    crate::testhook::pause_point("event_files", record.step);
    crate::io::npy::write_npy_f64(&dir.join(&record.psi), &[n, 2], &analysis.psi)?;
    if let Some(s) = &analysis.state {
        crate::io::write_extxyz(&dir.join(&record.state), s)?;
    }
    Ok(())
}

/// `events.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EventsFile {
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
pub fn write_events(dir: &Path, provenance: &Provenance, events: &[EventRecord]) -> Result<()> {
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
pub fn read_vector_field(path: &Path, expected_rows: usize) -> Result<Vec<[f64; 2]>> {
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
        assert_eq!((e.step, e.control, e.onset), (3, Control::FieldX, 0.25));
        assert!(e.bracket[1].is_nan() && e.exponent.is_nan() && e.trials.is_empty() && e.u.is_empty());
        assert_eq!(e.verdict_code_name().as_deref(), Some("contact_opening"));
        assert_eq!(e.contact_changes[0].pair, [4, 9]);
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

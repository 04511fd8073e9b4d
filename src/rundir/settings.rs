//! `run.toml` (docs/run-directories.md, "Run directories"): the resolved settings of a ramp, written first when
//! a run starts and read back (every key checked) when it resumes, and the provenance that
//! `events.json` repeats.

use crate::control::{Control, Protocol};
use crate::events::EventSettings;
use crate::sparse::LinearAlgebra;
use crate::state::State;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The settings file.
pub(crate) const SETTINGS_FILE: &str = "run.toml";

/// Version of the layout of `run.toml`, `checkpoint.json` and `events.json` (docs/run-directories.md); a resume refuses a directory written in another format.
pub(crate) const RUN_FORMAT: u32 = 2;

/// Who wrote a run directory: recorded in `run.toml` and copied into `events.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// "chargran".
    pub program: String,
    /// The program's version (Cargo package version).
    pub version: String,
    /// The command line that started the run.
    pub command_line: Vec<String>,
    /// Worker threads of the run's rayon pool (results are bit-identical for any count).
    pub threads: usize,
}

impl Provenance {
    /// This process: its version, command line and current thread count.
    pub(crate) fn of_this_process() -> Self {
        Self {
            program: env!("CARGO_PKG_NAME").into(),
            version: env!("CARGO_PKG_VERSION").into(),
            command_line: std::env::args().collect(),
            threads: rayon::current_num_threads(),
        }
    }
}

/// The resolved settings of a ramp (written to `run.toml`; a key it does not know is refused).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RampSettings {
    /// Layout version of the run directory (`RUN_FORMAT`; 0 where absent: an older version).
    #[serde(default)]
    pub format: u32,
    /// The protocol: that of `control` ([`Control::protocol`]; a run.toml whose two keys
    /// disagree is refused when it is read).
    pub protocol: Protocol,
    /// The configuration the run started from: an absolute path where `shear` or `field`
    /// started the run (a resume killed before `input.xyz` reads it from there, whatever its
    /// working directory), relative to the study directory in a study's unit.
    pub input: PathBuf,
    /// FNV-1a 64 of `input.xyz`: the input state as chargran writes it (extended XYZ at full
    /// precision). A resume refuses an `input.xyz`, or where that was not yet written the file
    /// at `input`, that holds another state. Absent in the run.toml of earlier versions.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub input_fnv1a64: String,
    /// The control parameter.
    pub control: Control,
    /// Control value of the input state.
    pub start: f64,
    /// Control increment per step (Δγ or ΔE), signed: positive where the ramp raises the
    /// control, negative where it lowers it (shear reversal, a falling field); step k is at
    /// start + k·step exactly. (Before lowering ramps existed every step was positive, so an
    /// older run.toml reads and resumes as it did.)
    pub step: f64,
    /// Number of steps.
    pub steps: usize,
    /// Force tolerance max_i |F_i| of every minimization.
    pub tol: f64,
    /// Snapshot interval in steps (0: none).
    pub save_every: usize,
    /// Further steps to snapshot (e.g. the states of the paper's tables).
    #[serde(default)]
    pub snapshots_at: Vec<usize>,
    /// Analyse events (bracket, λ series, overlaps).
    pub analyse_events: bool,
    /// Analyse only the first this many events (0: all); later ones are detected and flagged.
    #[serde(default)]
    pub analyse_first: usize,
    /// Event criterion: largest per-particle non-affine displacement of a stable step \[d\].
    pub event_displacement: f64,
    /// Onset bracket width.
    pub bracket_tolerance: f64,
    /// Points of the λ_min series on the approach.
    pub series_points: usize,
    /// Closest distance to the onset of the series.
    pub series_closest: f64,
    /// How the restricted Hessian is factorized (`auto`, `dense`, `sparse`). Absent from the
    /// run.toml of runs started before the choice existed: those factorized densely, and resume
    /// that way.
    #[serde(default = "dense_before_the_choice")]
    pub linear_algebra: LinearAlgebra,
    /// Who started the run (filled in by [`crate::protocols::ramp::start`]).
    #[serde(default)]
    pub provenance: Provenance,
}

/// The linear algebra of runs whose run.toml has no `linear_algebra` key.
fn dense_before_the_choice() -> LinearAlgebra {
    LinearAlgebra::Dense
}

impl RampSettings {
    /// FNV-1a 64 of the settings as `run.toml` writes them (every key, the provenance
    /// included): recorded in the checkpoint, so that a resume refuses a `run.toml` edited since
    /// the run started (docs/run-directories.md, "Run directories").
    pub(crate) fn fingerprint(&self) -> String {
        // Settings that cannot be written cannot have been recorded either: no run has them.
        super::fingerprint_bytes(settings_text(self).unwrap_or_default().as_bytes())
    }

    /// Check that `input`, read from `path`, is the state the run started from
    /// ([`RampSettings::input_fnv1a64`]); `settings_path` is the run.toml that records it.
    pub(crate) fn check_input(&self, input: &State, path: &Path, settings_path: &Path) -> Result<()> {
        let found = input_fingerprint(input);
        if found == self.input_fnv1a64 {
            return Ok(());
        }
        let message = format!(
            "holds another state than the run started from: its FNV-1a 64 is {found}, {} records {}              (key 'input_fnv1a64')",
            settings_path.display(),
            self.input_fnv1a64
        );
        Err(if path.file_name() == Some(std::ffi::OsStr::new(INPUT_FILE)) {
            Error::in_file(path, format!("edited: it {message}"))
        } else {
            // The run's own copy was never written: the original, named in run.toml.
            Error::in_file(
                settings_path,
                format!("key 'input': the run's input {} {message}; restore that file to resume", path.display()),
            )
        })
    }

    /// The control value of step k: start + k·step exactly (no drift from adding increments).
    pub(crate) fn value_at(&self, k: usize) -> f64 {
        self.start + k as f64 * self.step
    }

    /// The event detection and analysis settings of the run.
    pub(crate) fn events(&self) -> EventSettings {
        EventSettings {
            event_displacement: self.event_displacement,
            bracket_tolerance: self.bracket_tolerance,
            series_points: self.series_points,
            series_closest: self.series_closest,
        }
    }
}

/// The run's copy of its input state.
pub const INPUT_FILE: &str = "input.xyz";

/// [`RampSettings::input_fnv1a64`] of an input state: FNV-1a 64 of `input.xyz` as chargran
/// writes it.
pub(crate) fn input_fingerprint(input: &State) -> String {
    super::fingerprint_bytes(crate::io::format_extxyz(input).as_bytes())
}

/// The text of `run.toml` (TOML's integers are i64: a count beyond them cannot be written,
/// and is refused rather than a panic).
fn settings_text(settings: &RampSettings) -> std::result::Result<String, toml::ser::Error> {
    toml::to_string(settings)
}

/// Write `run.toml` in `dir`.
pub fn write_settings(dir: &Path, settings: &RampSettings) -> Result<()> {
    let text = settings_text(settings).map_err(|e| {
        Error::InvalidArgument(format!("{}: the run's settings cannot be recorded: {e}", dir.display()))
    })?;
    crate::io::write_text(&dir.join(SETTINGS_FILE), &text)
}

/// Read the run.toml at `path` as a [`RampSettings`] of any format (a key it does not know or
/// a value of the wrong type is refused, naming the file and the key).
pub(crate) fn parse_settings(path: &Path) -> Result<RampSettings> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    toml::from_str(&text).map_err(|e| {
        // The key whose value is at fault, where the error points into a `key = value` line (a
        // protocol or control that is no name of one).
        let key = e.span().and_then(|span| {
            let line_start = text[..span.start.min(text.len())].rfind('\n').map_or(0, |i| i + 1);
            let (key, _) = text[line_start..].split_once('=')?;
            let key = key.trim();
            (!key.is_empty() && key.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'))
                .then(|| format!("key '{key}': "))
        });
        Error::in_file(path, format!("not a run settings file: {}{e}", key.unwrap_or_default()))
    })
}

/// Read `run.toml` of `dir` as written by this version (`RUN_FORMAT`): a key it does not
/// know, a value of the wrong type or another format is refused, naming the file and the key.
/// The values themselves are checked by the protocol ([`crate::protocols::ramp::read_settings`]).
pub fn read_settings(dir: &Path) -> Result<RampSettings> {
    let path = dir.join(SETTINGS_FILE);
    if !path.exists() {
        return Err(Error::in_file(
            dir,
            if dir.is_dir() { "not a chargran run directory (it has no run.toml)" } else { "no such run directory" },
        ));
    }
    let settings = parse_settings(&path)?;
    if settings.format != RUN_FORMAT {
        return Err(Error::in_file(
            &path,
            format!(
                "key 'format' = {}: this chargran writes and resumes format {RUN_FORMAT}; the run was written by another \
                 version (start it afresh with --force)",
                settings.format
            ),
        ));
    }
    Ok(settings)
}

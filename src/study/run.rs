//! Running a study's units (docs/studies.md, "Studies"). A study directory holds:
//!
//! - `study.toml`: the text of the study file it was started with (a resume with an edited
//!   file is refused unless `--allow-changed`);
//! - `study.resolved.toml`: every default filled in and every unit's parameters, with the
//!   program and version that wrote it;
//! - `packings/NAME.xyz`: the prepared packings (units with equal packing parameters share one);
//! - `units/NAME/`: a unit: `unit.toml` (its parameters), one ramp run directory per protocol
//!   (`1-field/`, `2-shear/`, …, each starting from the previous one's `final.xyz`), beside
//!   each protocol whose steps land on `moduli_at` its moduli file (`2-shear.moduli.json`:
//!   the H⁺ moduli and the relaxed slopes at those snapshots, `measure_moduli`), and
//!   `outcome.json` once it is done.
//!
//! A unit is a plain sequence of ramps that resume from their checkpoints, so a unit that is
//! killed (a `study run` killed, a Slurm task at its time limit) continues where it stopped,
//! with the same bytes as an uninterrupted run. Its outcome is `finished`, `stopped` (a ramp
//! found no stable state, e.g. a packing that flows under the field: the chain ends there and
//! the control value is recorded) or `failed` (an error, retried by the next run). Each
//! protocol's moduli are measured right after its ramp finishes or stops, before the next
//! protocol starts and before the outcome is written: a unit killed in between measures them
//! when it resumes (the file is written atomically, so it is whole or absent).

use super::expand::{ProtocolParams, ResolvedStudy, Unit};
use super::file::StudyFile;
use crate::control::Control;
use crate::io::{read_extxyz, write_extxyz, write_text};
use crate::moduli::Moduli;
use crate::numerical::NumericReport;
use crate::observables::ForceField;
use crate::observe::{LogOnly, Observer};
use crate::protocols::ramp::{self, Provenance, RampSettings};
use crate::protocols::request::{OptionNames, RampRequest};
use crate::response::LinearResponse;
use crate::rundir::{self, is_run_directory, read_steps, stopped_reason, RunLock, Stopped, STEPS_FILE, STOPPED_FILE};
use crate::spectrum::Solver;
use crate::testhook;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

/// The copy of the study file in a study directory.
pub(crate) const STUDY_COPY: &str = "study.toml";
/// The resolved study.
pub(crate) const RESOLVED_FILE: &str = "study.resolved.toml";
/// A unit's parameters, in its directory.
pub(crate) const UNIT_FILE: &str = "unit.toml";
/// A unit's outcome, in its directory, once it is done (or failed).
pub(crate) const OUTCOME_FILE: &str = "outcome.json";

/// How a unit ended, written by name in its outcome file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Ending {
    /// Every protocol of the chain ran to its end.
    Finished,
    /// A ramp found no stable state (a packing that flows under the field): the chain ended
    /// there.
    Stopped,
    /// An error; the next run retries the unit.
    Failed,
}

impl Ending {
    /// The name used in files and messages: "finished", "stopped", "failed".
    pub(crate) fn name(self) -> &'static str {
        match self {
            Ending::Finished => "finished",
            Ending::Stopped => "stopped",
            Ending::Failed => "failed",
        }
    }
}

impl std::fmt::Display for Ending {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How a unit ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Outcome {
    /// Finished, stopped (no stable state: the chain ended there) or failed (an error).
    pub outcome: Ending,
    /// The protocol (1-based) that stopped or failed; 0 for the packing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protocol: Option<usize>,
    /// Its control (`strain_xy`, `field_x`, `field_y`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control: Option<Control>,
    /// The control value at which no stable state was found (the breakdown field of a field
    /// ramp).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value: Option<f64>,
    /// The last control value with a stable state (one step before `value`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_stable: Option<f64>,
    /// Why it stopped or failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The exit status of `chargran study unit` for a failure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exit_code: Option<u8>,
}

impl Outcome {
    fn finished() -> Outcome {
        Outcome {
            outcome: Ending::Finished,
            protocol: None,
            control: None,
            value: None,
            last_stable: None,
            reason: None,
            exit_code: None,
        }
    }

    /// The outcome of a unit whose chain ended in the error `e`.
    fn failed(e: &Error) -> Outcome {
        Outcome {
            reason: Some(e.to_string()),
            exit_code: Some(e.exit_code()),
            outcome: Ending::Failed,
            ..Outcome::finished()
        }
    }

    /// Finished or stopped: nothing is left to run.
    pub(crate) fn is_done(&self) -> bool {
        self.outcome != Ending::Failed
    }

    /// Whether a ramp found no stable state and the chain ended there.
    pub(crate) fn is_stopped(&self) -> bool {
        self.outcome == Ending::Stopped
    }
}

/// The directory of a unit.
pub(crate) fn unit_dir(dir: &Path, unit: &Unit) -> PathBuf {
    dir.join("units").join(&unit.name)
}

/// The run directory of protocol `k` (0-based) of a unit, relative to the unit's directory.
pub fn protocol_dir_name(k: usize, p: &ProtocolParams) -> String {
    let base = p.name.as_deref().unwrap_or(p.kind.name());
    match p.cycle {
        // A leg of a cycle: `2-shear-cycle1-up`, `3-shear-cycle1-back`.
        Some(c) => format!("{}-{base}-cycle{c}-{}", k + 1, if p.to < p.start { "back" } else { "up" }),
        None => format!("{}-{base}", k + 1),
    }
}

/// The moduli file of protocol `k` (0-based) of a unit, relative to the unit's directory:
/// `2-shear.moduli.json` beside the run directory `2-shear/`.
pub(crate) fn moduli_file_name(k: usize, p: &ProtocolParams) -> String {
    format!("{}.moduli.json", protocol_dir_name(k, p))
}

/// The format of a moduli file (its `format` key).
pub(crate) const MODULI_FORMAT: u32 = 1;

/// A protocol's moduli file (docs/studies.md, "The study directory"), written with its keys sorted (by
/// [`measure_moduli`]) and read by the module's JSON rules (by `collect`: a `null` number reads
/// as NaN, an error names the file and the key).
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct ModuliFile {
    /// [`MODULI_FORMAT`].
    pub format: u32,
    /// The protocol (1-based).
    pub protocol: usize,
    /// Its run directory, relative to the unit's directory.
    pub run: String,
    /// Its control.
    pub control: Control,
    /// One per `moduli_at` value the ramp reached, in the order of `moduli_at`.
    pub points: Vec<ModuliPoint>,
}

/// The moduli at one `moduli_at` value of a protocol.
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct ModuliPoint {
    /// The `moduli_at` value.
    pub at: f64,
    /// The ramp's step that lands on it.
    pub step: usize,
    /// The control value of that step (start + step · Δ).
    pub value: f64,
    /// The snapshot measured, relative to the unit's directory.
    pub snapshot: String,
    /// The moduli from H⁺ (`inspect --moduli`'s `moduli`; λ_min from the ramp's steps.csv);
    /// null where the measurement failed.
    pub hplus: Option<Moduli>,
    /// The relaxed central-difference slopes, their errors, their relative differences from
    /// `hplus` and the Maxwell relation (`inspect --numeric`'s `numeric`); null where the
    /// measurement failed.
    pub relaxed: Option<NumericReport>,
    /// The largest of `relaxed.rel_diff` (NaN, written null, where one is NaN or none was
    /// measured).
    pub worst_rel_diff: f64,
    /// Why a measurement failed (no stable relaxed state at a perturbed control value, a
    /// numerical failure); absent where both were measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failed: Option<String>,
}

/// Read the moduli file at `path` (of [`MODULI_FORMAT`]).
pub(crate) fn read_moduli_file(path: &Path) -> Result<ModuliFile> {
    const WHAT: &str = "a moduli file";
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    // The format first: a file of another format is refused as such, not by its keys.
    let tree: serde_json::Value = rundir::json::from_text(&text, path, WHAT)?;
    if tree.get("format").and_then(serde_json::Value::as_u64) != Some(u64::from(MODULI_FORMAT)) {
        return Err(Error::in_file(path, format!("not {WHAT}: key 'format': expected {MODULI_FORMAT}")));
    }
    rundir::json::from_text(&text, path, WHAT)
}

/// Measure the moduli of protocol `k` (0-based) of a unit at the snapshots its ramp wrote at
/// its `moduli_at` values (the protocol's own, or the study's), and write them to the unit's `k-KIND.moduli.json` (nothing
/// where no `moduli_at` value lands on the ramp's steps). At each value: the H⁺ moduli (with
/// λ_min from steps.csv) and [`NumericReport`] (the relaxed central-difference slopes of
/// `inspect --numeric`, about 64 relaxations). A file that exists is kept: it is written whole
/// and only once, so a unit killed before it resumes here and one killed after skips it. A
/// ramp that stopped (`last_step` its last stable step) has the values it reached. A stop
/// request is honoured between values (nothing is written; the protocol's values are measured
/// again on resume).
pub(crate) fn measure_moduli(
    udir: &Path,
    study: &ResolvedStudy,
    unit: &Unit,
    k: usize,
    last_step: Option<usize>,
    observer: &dyn Observer,
) -> Result<()> {
    let p = &unit.protocol[k];
    let path = udir.join(moduli_file_name(k, p));
    if path.exists() {
        return Ok(());
    }
    let name = protocol_dir_name(k, p);
    let pdir = udir.join(&name);
    let settings = rundir::read_settings(&pdir)?;
    let last = last_step.unwrap_or(settings.steps);
    let mut wanted: Vec<(f64, usize)> = Vec::new();
    for &at in p.moduli_at(&study.analysis) {
        if let Some(&step) = moduli_steps(&[at], settings.start, settings.step, settings.steps).first() {
            if !wanted.iter().any(|w| w.1 == step) {
                wanted.push((at, step));
            }
        }
    }
    if wanted.is_empty() {
        return Ok(());
    }
    testhook::pause_point("study_moduli", k + 1);
    let reached: Vec<(f64, usize)> = wanted.into_iter().filter(|w| w.1 <= last).collect();
    observer.log(&format!("  {}: {name}: moduli (H⁺ and relaxed slopes) at {} snapshot(s)", unit.name, reached.len()));
    let steps = read_steps(&pdir.join(STEPS_FILE))?;
    let mut points = Vec::new();
    for (at, step) in reached {
        if let Some(reason) = observer.stop_requested() {
            return Err(Error::Interrupted(format!(
                "{reason}; {}: stopped before the moduli at {} = {at}",
                pdir.display(),
                settings.control.name()
            )));
        }
        let snapshot = format!("snapshots/step_{step:06}.xyz");
        let row = steps.rows().iter().find(|r| r.step == step).copied().ok_or_else(|| {
            Error::in_file(pdir.join(STEPS_FILE), format!("no row for step {step}, where {snapshot} is measured"))
        })?;
        let state = read_extxyz(&pdir.join(&snapshot))?;
        let mut ff = ForceField::new(&state)?;
        let solver = Solver::new(settings.linear_algebra);
        let mut hplus = None;
        let mut relaxed = None;
        let measured = (|| -> Result<()> {
            let lr = LinearResponse::new(&state, &mut ff, &solver)?;
            let m = lr.moduli(&state, row.lambda_min);
            hplus = Some(m);
            relaxed = Some(NumericReport::new(&state, &mut ff, &solver, &lr, &m)?);
            Ok(())
        })();
        let failed = match measured {
            Ok(()) => None,
            // Physics or arithmetic of this state: recorded, the unit goes on.
            Err(e @ (Error::NotConverged(_) | Error::Numerical(_))) => Some(e.to_string()),
            Err(e) => return Err(e),
        };
        points.push(ModuliPoint {
            at,
            step,
            value: settings.value_at(step),
            snapshot: format!("{name}/{snapshot}"),
            hplus,
            worst_rel_diff: relaxed.as_ref().map(NumericReport::worst_rel_diff).unwrap_or(f64::NAN),
            relaxed,
            failed,
        });
    }
    let file = ModuliFile { format: MODULI_FORMAT, protocol: k + 1, run: name, control: settings.control, points };
    write_text(&path, &rundir::json::to_pretty_text(&file))
}

/// Start or reopen the study directory `dir` for `study`: on first use, write `study.toml` (the
/// file's text) and `study.resolved.toml`; afterwards the file must be unchanged, unless
/// `allow_changed`, which resolves it afresh (new units are added, units whose parameters are
/// unchanged keep their directories and results).
pub fn open_study(study: &StudyFile, dir: &Path, allow_changed: bool) -> Result<ResolvedStudy> {
    let resolved = ResolvedStudy::of(study)?;
    // Everything that can fail is done before the directory is touched, so that a refused study
    // leaves no half-written directory behind.
    let resolved_text = resolved_text(study, &resolved)?;
    let copy = dir.join(STUDY_COPY);
    if dir.exists() && !dir.is_dir() {
        return Err(Error::InvalidArgument(format!("--out {}: exists and is not a directory", dir.display())));
    }
    if copy.exists() {
        let before = std::fs::read_to_string(&copy).map_err(|e| Error::io(&copy, e))?;
        if before != study.text && !allow_changed {
            return Err(Error::InvalidArgument(format!(
                "{}: differs from the study {} was started with ({}): pass --allow-changed to add the new units \
                 (finished units whose parameters are unchanged are kept), or give a new --out",
                study.path.display(),
                dir.display(),
                copy.display()
            )));
        }
        if before != study.text {
            // The earlier file is kept beside the new one, numbered.
            let mut k = 1;
            while dir.join(format!("study.{k}.toml")).exists() {
                k += 1;
            }
            write_text(&dir.join(format!("study.{k}.toml")), &before)?;
        }
    } else if dir.is_dir() && std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?.next().is_some() {
        return Err(Error::InvalidArgument(format!(
            "--out {}: the directory exists and is not a study directory (no {STUDY_COPY}): give a new or empty \
             directory",
            dir.display()
        )));
    }
    std::fs::create_dir_all(dir.join("units")).map_err(|e| Error::io(dir, e))?;
    std::fs::create_dir_all(dir.join("packings")).map_err(|e| Error::io(dir, e))?;
    write_text(&copy, &study.text)?;
    write_text(&dir.join(RESOLVED_FILE), &resolved_text)?;
    Ok(resolved)
}

fn resolved_text(study: &StudyFile, resolved: &ResolvedStudy) -> Result<String> {
    // The file's checks keep every value within what TOML holds (integers within i64).
    let units = toml::to_string(resolved)
        .map_err(|e| Error::in_file(&study.path, format!("the resolved study cannot be written as TOML: {e}")))?;
    Ok(format!(
        "# The resolved study: every default filled in and every unit's parameters (written by {} {}).\n{units}",
        resolved.program, resolved.program_version,
    ))
}

/// Read `DIR/study.resolved.toml`.
pub fn read_resolved(dir: &Path) -> Result<ResolvedStudy> {
    let path = dir.join(RESOLVED_FILE);
    if !path.exists() {
        return Err(Error::InvalidArgument(format!(
            "{}: not a study directory (no {RESOLVED_FILE}; `chargran study run` or `study slurm` writes it)",
            dir.display()
        )));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    toml::from_str(&text).map_err(|e| {
        let line = e.span().map(|s| super::file::line_of(&text, s.start)).unwrap_or(1);
        Error::at_line(&path, line, e.message().trim().to_string())
    })
}

/// Read a unit's outcome, where it has one.
pub(crate) fn read_outcome(dir: &Path, unit: &Unit) -> Result<Option<Outcome>> {
    let path = unit_dir(dir, unit).join(OUTCOME_FILE);
    if !path.exists() {
        return Ok(None);
    }
    rundir::json::read(&path, "a unit outcome").map(Some)
}

fn write_outcome(unit_dir: &Path, outcome: &Outcome) -> Result<()> {
    write_text(&unit_dir.join(OUTCOME_FILE), &rundir::json::to_pretty_text(outcome))
}

/// Packings being prepared by this process: units that share one wait for it instead of
/// preparing it twice (separate processes, e.g. Slurm tasks, may both prepare it: the bytes are
/// the same, and the file is written atomically).
#[derive(Default)]
pub(crate) struct Packings {
    busy: Mutex<std::collections::HashMap<String, std::sync::Arc<Mutex<()>>>>,
}

impl Packings {
    fn ensure(&self, dir: &Path, unit: &Unit, observer: &dyn Observer) -> Result<PathBuf> {
        let name = unit.packing.file_name();
        let path = dir.join("packings").join(&name);
        let gate = self.busy.lock().expect("lock").entry(name.clone()).or_default().clone();
        let _held = gate.lock().expect("lock");
        if path.exists() {
            return Ok(path);
        }
        observer.log(&format!("  {}: preparing packing {name}", unit.name));
        let (state, _) = crate::protocols::prepare::prepare(&unit.packing.prepare_options(), |_, _| {})?;
        write_extxyz(&path, &state)?;
        Ok(path)
    }
}

/// A unit's ramps record this as their provenance: the same in every study directory and for
/// any way of running the unit (the thread count is recorded; results do not depend on it).
fn unit_provenance(study: &ResolvedStudy, unit: &Unit, protocol: &str) -> Provenance {
    Provenance {
        program: env!("CARGO_PKG_NAME").into(),
        version: env!("CARGO_PKG_VERSION").into(),
        command_line: vec![
            "chargran".into(),
            "study".into(),
            "unit".into(),
            study.name.clone(),
            unit.name.clone(),
            protocol.into(),
        ],
        threads: rayon::current_num_threads(),
    }
}

/// The steps of a ramp from `start` by `step` that land on the `moduli_at` values.
pub(crate) fn moduli_steps(moduli_at: &[f64], start: f64, step: f64, steps: usize) -> Vec<usize> {
    let mut at: Vec<usize> = moduli_at
        .iter()
        .filter_map(|&m| {
            let k = ((m - start) / step).round();
            let hit = (start + k * step - m).abs() <= 1e-9 * m.abs().max(step.abs());
            (hit && k >= 1.0 && k <= steps as f64).then_some(k as usize)
        })
        .collect();
    at.sort_unstable();
    at.dedup();
    at
}

/// Run (or resume) unit `unit` of the study in `dir`. Returns its outcome, which is also
/// written to its `outcome.json`; an error is returned only where the unit cannot go on now
/// and is not done: [`Error::Interrupted`] (stopped on request, resumable), [`Error::Busy`]
/// (another process runs it), or an error writing its outcome.
pub(crate) fn run_unit(
    dir: &Path,
    study: &ResolvedStudy,
    unit: &Unit,
    packings: &Packings,
    observer: &dyn Observer,
) -> Result<Outcome> {
    let udir = unit_dir(dir, unit);
    std::fs::create_dir_all(&udir).map_err(|e| Error::io(&udir, e))?;
    // `study status` takes the lock for an instant to see whether the unit runs: try again.
    let mut attempts = 0;
    let _lock = loop {
        match RunLock::acquire(&udir) {
            Err(Error::Busy(_)) if attempts < 5 => {
                attempts += 1;
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
            other => break other?,
        }
    };
    // Debris of a process killed while writing unit.toml or outcome.json (the ramps clean
    // their own directories when they resume).
    crate::io::remove_stale_temporaries(&udir)?;
    match read_outcome(dir, unit)? {
        Some(done) if done.is_done() => return Ok(done),
        // A failure is retried: until it ends again, the unit is not "failed".
        Some(_) => std::fs::remove_file(udir.join(OUTCOME_FILE)).map_err(|e| Error::io(udir.join(OUTCOME_FILE), e))?,
        None => {}
    }
    let unit_file = udir.join(UNIT_FILE);
    if !unit_file.exists() {
        write_text(&unit_file, &toml::to_string(unit).expect("a unit serializes"))?;
    }
    let outcome = match run_chain(dir, study, unit, &udir, packings, observer) {
        Ok(o) => o,
        Err(Error::Interrupted(m)) => {
            return Err(Error::Interrupted(format!(
                "{m}; the unit continues from there with the same `chargran study run` or `study unit` command"
            )))
        }
        Err(e @ Error::Busy(_)) => return Err(e),
        Err(e) => Outcome::failed(&e),
    };
    write_outcome(&udir, &outcome)?;
    Ok(outcome)
}

/// Run the unit's chain in `udir`: each protocol's ramp from the state the previous one ended
/// at (a started ramp resumed from its checkpoint), then its moduli. The outcome is finished,
/// or stopped at the protocol whose ramp found no stable state.
fn run_chain(
    dir: &Path,
    study: &ResolvedStudy,
    unit: &Unit,
    udir: &Path,
    packings: &Packings,
    observer: &dyn Observer,
) -> Result<Outcome> {
    let packing = packings.ensure(dir, unit, observer)?;
    // Paths as recorded in run.toml: relative to the study directory.
    let mut recorded = PathBuf::from("packings").join(unit.packing.file_name());
    let mut input = packing;
    let rel_unit = PathBuf::from("units").join(&unit.name);
    for (k, p) in unit.protocol.iter().enumerate() {
        let name = protocol_dir_name(k, p);
        let pdir = udir.join(&name);
        if let Some(f) = p.field {
            input = input_at_set_field(udir, &name, &input, p, f)?;
            recorded = rel_unit.join(format!("{name}.input.xyz"));
        }
        if !pdir.join("final.xyz").exists() {
            if let Some(reason) = stopped_reason(&pdir) {
                return stopped_chain(udir, study, unit, k, reason, observer);
            }
            let fresh = !is_run_directory(&pdir)
                || (!pdir.join(rundir::CHECKPOINT_FILE).exists() && !pdir.join("input.xyz").exists());
            let result = if fresh {
                let settings = protocol_settings(study, unit, k, &name, &recorded, &input)?;
                let (step, steps) = (settings.step, settings.steps);
                observer.log(&format!("  {}: {name}, {steps} steps of {step} to {}", unit.name, p.to));
                ramp::start_recorded(
                    &settings,
                    &input,
                    unit_provenance(study, unit, &name),
                    &pdir,
                    true,
                    &LogOnly(observer),
                )
            } else {
                ramp::resume(&pdir, &LogOnly(observer), Some(&p.kind))
            };
            match result {
                Ok(_) => {}
                Err(Error::NotConverged(msg)) => {
                    return match stopped_reason(&pdir) {
                        Some(reason) => stopped_chain(udir, study, unit, k, reason, observer),
                        // No stable input state: a failure of the chain, not a breakdown.
                        None => Err(Error::NotConverged(msg)),
                    };
                }
                Err(e) => return Err(e),
            }
        }
        measure_moduli(udir, study, unit, k, None, observer)?;
        recorded = rel_unit.join(&name).join("final.xyz");
        input = pdir.join("final.xyz");
    }
    Ok(Outcome::finished())
}

/// The input of a shear at a set field `f` (protocol `name`'s `field`): the previous state
/// `input` with the field component of the protocol's direction replaced, written once beside
/// the protocol's directory (the ramp's first relaxation relaxes it there).
fn input_at_set_field(udir: &Path, name: &str, input: &Path, p: &ProtocolParams, f: f64) -> Result<PathBuf> {
    let set = udir.join(format!("{name}.input.xyz"));
    if !set.exists() {
        let mut state = read_extxyz(input)?;
        state.field[p.direction.component()] = f;
        write_extxyz(&set, &state)?;
    }
    Ok(set)
}

/// The settings of protocol `k` (directory `name`) of a unit, started fresh: the ramp towards
/// `to` from where the previous one ended, `input` (recorded in run.toml as `recorded`), with a
/// signed step (shear reversal and a lowered field go down) and snapshots at the steps that
/// land on its `moduli_at`.
fn protocol_settings(
    study: &ResolvedStudy,
    unit: &Unit,
    k: usize,
    name: &str,
    recorded: &Path,
    input: &Path,
) -> Result<RampSettings> {
    let p = &unit.protocol[k];
    let request = RampRequest {
        step: Some(p.step),
        to: Some(p.to),
        tol: Some(p.tol),
        analyse_events: study.analysis.events,
        analyse_first: study.analysis.analyse_first,
        names: OptionNames { step: "step", steps: "steps", to: "to", placeholders: ("", "") },
        ..RampRequest::new(p.control(), recorded.to_path_buf())
    };
    let mut settings = request
        .resolve(&read_extxyz(input)?)
        .map_err(|e| Error::InvalidArgument(format!("unit {} protocol {} ({name}): {e}", unit.name, k + 1)))?;
    settings.snapshots_at = moduli_steps(p.moduli_at(&study.analysis), settings.start, settings.step, settings.steps);
    Ok(settings)
}

/// The chain ends at protocol `k` (0-based), whose ramp stopped: its moduli at the values it
/// reached, then the outcome.
fn stopped_chain(
    udir: &Path,
    study: &ResolvedStudy,
    unit: &Unit,
    k: usize,
    reason: String,
    observer: &dyn Observer,
) -> Result<Outcome> {
    let pdir = udir.join(protocol_dir_name(k, &unit.protocol[k]));
    let stopped: Stopped = rundir::json::read(&pdir.join(STOPPED_FILE), "stopped.json")?;
    measure_moduli(udir, study, unit, k, Some(stopped.step.saturating_sub(1)), observer)?;
    stopped_outcome(&pdir, k, reason)
}

fn stopped_outcome(pdir: &Path, k: usize, reason: String) -> Result<Outcome> {
    let stopped: Stopped = rundir::json::read(&pdir.join(STOPPED_FILE), "stopped.json")?;
    let settings = rundir::read_settings(pdir)?;
    Ok(Outcome {
        outcome: Ending::Stopped,
        protocol: Some(k + 1),
        control: Some(stopped.control),
        value: Some(stopped.value),
        last_stable: Some(settings.value_at(stopped.step - 1)),
        reason: Some(reason),
        exit_code: None,
    })
}

/// The files of a done unit that its outcome promises but that are missing, relative to the
/// unit's directory: for every protocol the chain ran, its run directory's `run.toml`,
/// `steps.csv` and `events.json`, and `final.xyz` (or `stopped.json` where the chain stopped
/// there), and its moduli file where `moduli_at` lands on its steps. Empty for a whole unit.
pub(crate) fn missing_results(dir: &Path, study: &ResolvedStudy, unit: &Unit, outcome: &Outcome) -> Vec<String> {
    let udir = unit_dir(dir, unit);
    // A stopped chain ends at its protocol `protocol` (1-based); a finished one runs them all.
    let ran = match (outcome.outcome, outcome.protocol) {
        (Ending::Stopped, Some(k)) => k.min(unit.protocol.len()),
        _ => unit.protocol.len(),
    };
    let mut missing = Vec::new();
    for (k, p) in unit.protocol.iter().enumerate().take(ran) {
        let name = protocol_dir_name(k, p);
        let last = if outcome.is_stopped() && k + 1 == ran { STOPPED_FILE } else { "final.xyz" };
        for file in [rundir::SETTINGS_FILE, STEPS_FILE, rundir::EVENTS_FILE, last] {
            if !udir.join(&name).join(file).is_file() {
                missing.push(format!("{name}/{file}"));
            }
        }
        if !moduli_steps(p.moduli_at(&study.analysis), p.start, p.signed_step(), p.steps).is_empty()
            && !udir.join(moduli_file_name(k, p)).is_file()
        {
            missing.push(moduli_file_name(k, p));
        }
    }
    missing
}

/// Where a unit stands.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum UnitState {
    /// Finished or stopped (its outcome).
    Done(Outcome),
    /// Finished or stopped by its outcome, but results it promises are missing (files deleted
    /// since): its results are incomplete, and it is not run again by itself.
    Damaged {
        /// Its outcome.
        outcome: Outcome,
        /// The missing files, relative to the unit's directory.
        missing: Vec<String>,
    },
    /// Failed (the outcome holds the error); the next run retries it.
    Failed(Outcome),
    /// A process holds its lock.
    Running,
    /// Not done; `started` where some of it is on disk (it resumes from there).
    Pending {
        /// Some of its protocols have run directories.
        started: bool,
    },
}

impl UnitState {
    /// One word: done, stopped, failed, running, pending, started.
    pub(crate) fn word(&self) -> &'static str {
        match self {
            UnitState::Done(o) if o.is_stopped() => "stopped",
            UnitState::Done(_) => "done",
            UnitState::Damaged { .. } => "damaged",
            UnitState::Failed(_) => "failed",
            UnitState::Running => "running",
            UnitState::Pending { started: true } => "started",
            UnitState::Pending { started: false } => "pending",
        }
    }
}

/// Where unit `unit` of the study in `dir` stands (a done unit checked against its outcome:
/// [`missing_results`]).
pub(crate) fn unit_state(dir: &Path, study: &ResolvedStudy, unit: &Unit) -> Result<UnitState> {
    let udir = unit_dir(dir, unit);
    if let Some(o) = read_outcome(dir, unit)? {
        if !o.is_done() {
            return Ok(UnitState::Failed(o));
        }
        let missing = missing_results(dir, study, unit, &o);
        return Ok(if missing.is_empty() { UnitState::Done(o) } else { UnitState::Damaged { outcome: o, missing } });
    }
    let lock = udir.join(rundir::LOCK_FILE);
    if lock.exists() {
        if let Ok(f) = std::fs::OpenOptions::new().read(true).write(true).open(&lock) {
            if let Err(std::fs::TryLockError::WouldBlock) = f.try_lock_shared() {
                return Ok(UnitState::Running);
            }
        }
    }
    let started = unit.protocol.iter().enumerate().any(|(k, p)| udir.join(protocol_dir_name(k, p)).exists());
    Ok(UnitState::Pending { started })
}

/// A duration for a progress line: 42 s, 3 min 20 s, 2 h 05 min.
fn human_time(s: f64) -> String {
    if !s.is_finite() {
        return "?".into();
    }
    let s = s.round() as u64;
    match s {
        0..=59 => format!("{s} s"),
        60..=3599 => format!("{} min {:02} s", s / 60, s % 60),
        _ => format!("{} h {:02} min", s / 3600, (s % 3600) / 60),
    }
}

/// How a `study run` ended.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tally {
    /// Units finished.
    pub finished: usize,
    /// Units stopped (no stable state; the chain ended there).
    pub stopped: usize,
    /// Units failed.
    pub failed: usize,
    /// Units done before this run.
    pub skipped: usize,
    /// Units another process held (a `study run` or Slurm task beside this one): left to it.
    pub elsewhere: usize,
    /// Units done before this run whose results are incomplete (`missing_results`): their
    /// indices.
    pub damaged: Vec<usize>,
    /// The failed unit of the lowest index: (index, the exit status `study unit` gives it, the
    /// error).
    pub first_failure: Option<(usize, u8, String)>,
}

impl Tally {
    fn failed_unit(&mut self, index: usize, exit_code: u8, reason: &str) {
        self.failed += 1;
        if self.first_failure.as_ref().is_none_or(|f| index < f.0) {
            self.first_failure = Some((index, exit_code, reason.to_string()));
        }
    }
}

/// Run every unit of the study in `dir` that is not done, `jobs` at a time, each on a rayon
/// pool of `threads` threads (the results do not depend on either). Failed units are retried.
/// Progress goes to `observer` in units (started, advanced with done/failed/running); the
/// units' ramps report only their log lines. A stop request ends the running units at their
/// next checkpoint and returns [`Error::Interrupted`].
pub fn run_study(
    dir: &Path,
    study: &ResolvedStudy,
    jobs: usize,
    threads: usize,
    observer: &dyn Observer,
) -> Result<Tally> {
    let (tally, queue) = units_to_run(dir, study, observer)?;
    let total = study.unit.len();
    let jobs = jobs.clamp(1, queue.len().max(1));
    observer.log(&format!(
        "study {}: {total} units, {} done before, {} to run, {jobs} at a time, {threads} thread(s) each",
        study.name,
        tally.skipped,
        queue.len()
    ));
    let done_before = tally.skipped + tally.damaged.len();
    observer.started(total as u64, done_before as u64);
    let packings = Packings::default();
    let began = Instant::now();
    let shared = UnitQueue {
        dir,
        study,
        packings: &packings,
        observer,
        total,
        done_before,
        began,
        queue: Mutex::new(queue),
        tally: Mutex::new(tally),
        running: Mutex::new(0usize),
        stop: Mutex::new(None),
    };
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| shared.work(threads));
        }
    });
    observer.finished();
    if let Some(e) = shared.stop.into_inner().expect("lock") {
        return Err(e);
    }
    Ok(shared.tally.into_inner().expect("lock"))
}

/// The units of the study that are not done, in order, and the tally of those that are: done
/// (skipped), or done by their outcome but with results missing (damaged: logged, not run
/// again, as removing them is the user's call).
fn units_to_run<'a>(
    dir: &Path,
    study: &'a ResolvedStudy,
    observer: &dyn Observer,
) -> Result<(Tally, std::collections::VecDeque<&'a Unit>)> {
    let mut tally = Tally::default();
    let mut queue = std::collections::VecDeque::new();
    for unit in &study.unit {
        match read_outcome(dir, unit)? {
            Some(o) if o.is_done() => {
                let missing = missing_results(dir, study, unit, &o);
                if missing.is_empty() {
                    tally.skipped += 1;
                } else {
                    // Done by its outcome, so not run again here: removing it is the user's call.
                    observer.log(&format!(
                        "  unit {} {}: {}, but {} missing (remove {} to run it again)",
                        unit.index,
                        unit.name,
                        o.outcome,
                        missing.join(", "),
                        unit_dir(dir, unit).display()
                    ));
                    tally.damaged.push(unit.index);
                }
            }
            _ => queue.push_back(unit),
        }
    }
    Ok((tally, queue))
}

/// What the jobs of a [`run_study`] share: the units left to run, the tally, the number of
/// units running, and the error that stops every job (a stop request, a failed thread pool).
struct UnitQueue<'a> {
    dir: &'a Path,
    study: &'a ResolvedStudy,
    packings: &'a Packings,
    observer: &'a dyn Observer,
    /// The study's units.
    total: usize,
    /// Units done (or damaged) before this run.
    done_before: usize,
    /// When the jobs started: the pace of the ETA.
    began: Instant,
    queue: Mutex<std::collections::VecDeque<&'a Unit>>,
    tally: Mutex<Tally>,
    running: Mutex<usize>,
    stop: Mutex<Option<Error>>,
}

impl UnitQueue<'_> {
    /// One job: units taken from the queue one at a time and run on a rayon pool of `threads`
    /// threads, until the queue is empty or a stop is requested or recorded.
    fn work(&self, threads: usize) {
        let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
            Ok(pool) => pool,
            Err(e) => {
                self.stop.lock().expect("lock").get_or_insert(Error::InvalidArgument(format!("--threads: {e}")));
                return;
            }
        };
        loop {
            if self.stop.lock().expect("lock").is_some() {
                break;
            }
            if let Some(reason) = self.observer.stop_requested() {
                self.stop.lock().expect("lock").get_or_insert(Error::Interrupted(reason));
                break;
            }
            let Some(unit) = self.queue.lock().expect("lock").pop_front() else { break };
            self.unit_started();
            let t = Instant::now();
            let result = pool.install(|| run_unit(self.dir, self.study, unit, self.packings, self.observer));
            let mut r = self.running.lock().expect("lock");
            *r -= 1;
            let mut tl = self.tally.lock().expect("lock");
            match result {
                Ok(o) => count_outcome(&mut tl, unit, &o, t, self.observer),
                Err(e) => self.count_error(&mut tl, unit, e),
            }
            self.log_progress(&tl, *r);
        }
    }

    /// A unit starts: counted as running, and the observer's progress says so at once (its
    /// status would otherwise name the units running only when one ends).
    fn unit_started(&self) {
        let mut r = self.running.lock().expect("lock");
        *r += 1;
        let tl = self.tally.lock().expect("lock");
        self.observer.advanced(self.done(&tl) as u64, &tally_status(&tl, *r));
    }

    /// Units done: before this run or by it, whatever their ending.
    fn done(&self, tl: &Tally) -> usize {
        tl.finished + tl.stopped + tl.failed + tl.skipped + tl.damaged.len() + tl.elsewhere
    }

    /// A unit that ended in an error, logged: an interruption stops every job, a unit held by
    /// another process is left to it, any other error is the unit's failure.
    fn count_error(&self, tl: &mut Tally, unit: &Unit, e: Error) {
        match e {
            Error::Interrupted(_) => {
                self.observer.log(&format!("  unit {} {}: {e}", unit.index, unit.name));
                self.stop.lock().expect("lock").get_or_insert(e);
            }
            // Another `study run` or a Slurm task runs it: not a failure of
            // this run, and no outcome of it is written here.
            Error::Busy(_) => {
                self.observer.log(&format!("  unit {} {}: running elsewhere ({e})", unit.index, unit.name));
                tl.elsewhere += 1;
            }
            e => {
                self.observer.log(&format!("  unit {} {}: {e}", unit.index, unit.name));
                tl.failed_unit(unit.index, e.exit_code(), &e.to_string());
            }
        }
    }

    /// The progress after a unit, with `running` units still running: a log line with the
    /// counts and the ETA, and the observer's progress.
    fn log_progress(&self, tl: &Tally, running: usize) {
        let total = self.total;
        let done = self.done(tl);
        let ran = done - self.done_before;
        // Units still to run, at this run's pace (jobs side by side).
        let eta = self.began.elapsed().as_secs_f64() / ran as f64 * (total - done) as f64;
        let line = format!("{}  ETA {}", tally_status(tl, running), human_time(eta));
        self.observer.log(&format!("[{done}/{total}] {line}"));
        self.observer.advanced(done as u64, &tally_status(tl, running));
    }
}

/// A unit that ran to its outcome `o` (started at `t`): counted by its ending, and logged with
/// how it ended and the time it took.
fn count_outcome(tl: &mut Tally, unit: &Unit, o: &Outcome, t: Instant, observer: &dyn Observer) {
    match o.outcome {
        Ending::Finished => tl.finished += 1,
        Ending::Stopped => tl.stopped += 1,
        Ending::Failed => tl.failed_unit(
            unit.index,
            o.exit_code.unwrap_or(crate::error::EXIT_INPUT),
            o.reason.as_deref().unwrap_or(""),
        ),
    }
    let how = match (o.outcome, &o.control, o.value) {
        (Ending::Stopped, Some(c), Some(v)) => {
            format!("stopped in protocol {}: no stable state at {} = {v}", o.protocol.unwrap_or(0), c.name())
        }
        (Ending::Failed, _, _) => format!("failed: {}", o.reason.as_deref().unwrap_or("")),
        _ => "finished".into(),
    };
    observer.log(&format!("  unit {} {}: {how} ({:.1} s)", unit.index, unit.name, t.elapsed().as_secs_f64()));
}

/// The tally in a line, with `running` units running: done (before this run included),
/// stopped, failed, running here and elsewhere.
fn tally_status(t: &Tally, running: usize) -> String {
    let elsewhere = if t.elsewhere > 0 { format!("  running elsewhere {}", t.elsewhere) } else { String::new() };
    format!("done {}  stopped {}  failed {}  running {running}{elsewhere}", t.finished + t.skipped, t.stopped, t.failed)
}

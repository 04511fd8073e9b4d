//! The AQS ramps of the paper (MODEL.md "Protocols"): `shear` (affine steps Δγ of tracked
//! positions and box, then minimization) and `field` (E^x or E^y raised by ΔE, then
//! minimization), one row per step, every plastic event analysed (see [`crate::events`]).
//!
//! A run directory holds:
//! - `run.toml`: the resolved settings (all defaults written out);
//! - `input.xyz`: the starting state (the run never needs the original file again);
//! - `steps.csv`: one row per step, flushed as it goes; step 0 is the input state;
//! - `events.json` and `events/event_NNN_{u,psi}.npy`, `events/event_NNN_state.xyz`;
//! - `snapshots/step_NNNNNN.xyz` every `save_every` steps (extended XYZ for OVITO);
//! - `checkpoint.json`: written atomically after every step (the current and previous
//!   states at full precision, their Ψ_min, the events so far); `--resume DIR` continues from
//!   it and produces byte-identical files to an uninterrupted run;
//! - `final.xyz` when the run is finished.

use crate::branch::{regular_step, Point};
use crate::control::Control;
use crate::events::{analyse_event, EventAnalysis, EventSettings};
use crate::io::npy::write_npy_f64;
use crate::io::{format_extxyz, read_extxyz, write_extxyz, write_text};
use crate::minimize::{relax, RelaxOptions};
use crate::observables::{polarization, ForceField};
use crate::observe::Observer;
use crate::protocols::rundir;
use crate::testhook;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::hash::Hasher;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Version of the layout of `run.toml`, `checkpoint.json` and `events.json` (README, "Run
/// directories"); a resume refuses a directory written in another format.
pub const RUN_FORMAT: u32 = 2;

/// Most steps a run may ask for (bounded work: 10⁸ steps of Δγ = 10⁻⁴ reach γ = 10⁴).
pub const MAX_STEPS: usize = 100_000_000;

/// Most points of an event's λ_min series (each is a relaxation).
pub const MAX_SERIES_POINTS: usize = 1000;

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
    pub fn of_this_process() -> Self {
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
    /// Layout version of the run directory ([`RUN_FORMAT`]; 0 where absent: an older version).
    #[serde(default)]
    pub format: u32,
    /// "shear" or "field".
    pub protocol: String,
    /// The configuration the run started from.
    pub input: PathBuf,
    /// The control parameter.
    pub control: Control,
    /// Control value of the input state.
    pub start: f64,
    /// Control increment per step (Δγ or ΔE); step k is at start + k·step exactly.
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
    /// Event criterion: largest per-particle non-affine displacement of a stable step [d].
    pub event_displacement: f64,
    /// Onset bracket width.
    pub bracket_tolerance: f64,
    /// Points of the λ_min series on the approach.
    pub series_points: usize,
    /// Closest distance to the onset of the series.
    pub series_closest: f64,
    /// Who started the run (filled in by [`start`]).
    #[serde(default)]
    pub provenance: Provenance,
}

impl RampSettings {
    /// The event detection and analysis settings of the run.
    pub fn events(&self) -> EventSettings {
        EventSettings {
            event_displacement: self.event_displacement,
            bracket_tolerance: self.bracket_tolerance,
            series_points: self.series_points,
            series_closest: self.series_closest,
        }
    }
}

/// Iteration cap of a protocol step's relaxation.
pub const PROTOCOL_MAX_ITERATIONS: usize = 50_000;

/// Written in a run directory when the run ended early because no stable state was found.
pub const STOPPED_FILE: &str = "stopped.json";

/// The reason a run in `dir` stopped early, if it did.
pub fn stopped_reason(dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(dir.join(STOPPED_FILE)).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v["reason"].as_str().map(str::to_string)
}

/// The header of `steps.csv`.
pub const STEPS_HEADER: &str = "step,strain_xy,field_x,field_y,energy_total,energy_elastic,energy_electrostatic,energy_field,stress_xx,stress_xy,stress_yy,pressure,polarization_x,polarization_y,max_force,lambda_min,iterations,event";

/// One CSV row of a point (floats with round-trip precision).
pub fn csv_row(step: usize, p: &Point, event: bool) -> String {
    let ev = &p.evaluation;
    let s = ev.stress();
    let pol = polarization(&p.state);
    let f = [
        p.state.cell.strain_xy,
        p.state.field[0],
        p.state.field[1],
        ev.energy_total(),
        ev.energy_elastic,
        ev.energy_electrostatic,
        ev.energy_field,
        s[0],
        s[1],
        s[2],
        ev.pressure(),
        pol[0],
        pol[1],
        ev.max_force(),
        p.lambda_min,
    ];
    let mut row = step.to_string();
    for v in f {
        row.push(',');
        row.push_str(&format!("{v:?}"));
    }
    row.push_str(&format!(",{},{}\n", p.iterations, u8::from(event)));
    row
}

/// An event as written to `events.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EventRecord {
    /// The analysis (all scalar fields).
    #[serde(flatten)]
    pub analysis: serde_json::Value,
    /// u file, relative to the run directory.
    pub u: String,
    /// Ψ_min file.
    pub psi: String,
    /// Last stable state of the approach.
    pub state: String,
}

/// `checkpoint.json`: everything a resumed run needs, and a description of the `steps.csv` it
/// covers (rows, bytes and FNV-1a 64 of the file at checkpoint time) so that a resume can
/// restore that file exactly or refuse.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Checkpoint {
    #[serde(default)]
    format: u32,
    step: usize,
    finished: bool,
    current: String,
    current_psi: Vec<f64>,
    current_lambda: f64,
    current_iterations: usize,
    previous: Option<String>,
    previous_psi: Option<Vec<f64>>,
    previous_lambda: Option<f64>,
    /// The state the neighbour list was last built from (restored exactly on resume).
    list_reference: String,
    events: Vec<EventRecord>,
    /// Lines of `steps.csv` (header included) at checkpoint time.
    #[serde(default)]
    steps_csv_lines: usize,
    /// Its length in bytes.
    #[serde(default)]
    steps_csv_bytes: u64,
    /// Its FNV-1a 64 ([`rundir::fingerprint`]).
    #[serde(default)]
    steps_csv_fnv1a64: String,
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::io(path, e)
}

/// Rebuild a stable point from a state and its Ψ_min (the factorization is recomputed; it is a
/// deterministic function of the state, so a resumed run repeats the uninterrupted one).
fn point_from(
    state: crate::state::State,
    psi: Vec<f64>,
    lambda: f64,
    iterations: usize,
    ff: &mut ForceField,
) -> Result<Point> {
    let response = crate::response::LinearResponse::new(&state, ff)?;
    let evaluation = ff.evaluate(&state)?;
    Ok(Point { state, evaluation, response, lambda_min: lambda, psi_min: psi, iterations })
}

/// What a finished (or stopped) run reports.
#[derive(Debug, Clone, Serialize)]
pub struct RampSummary {
    /// Steps done.
    pub steps: usize,
    /// Events found.
    pub events: usize,
    /// Final control value.
    pub final_control: f64,
    /// Wall time of this invocation [s].
    pub wall_time_s: f64,
    /// Median wall time of a regular step [s].
    pub median_step_s: f64,
    /// Mean wall time of an event analysis [s].
    pub mean_event_analysis_s: f64,
}

/// The protocol name of a control.
pub fn protocol_of(control: Control) -> &'static str {
    if control == Control::StrainXy {
        "shear"
    } else {
        "field"
    }
}

/// Start a new run in `dir` (README, "Run directories"). The settings and the input are
/// validated first; then `dir` is created or, with `force`, a run directory there is replaced
/// ([`rundir::prepare_new_run`]: only chargran's files are removed), and locked.
pub fn start(settings: &RampSettings, dir: &Path, force: bool, observer: &dyn Observer) -> Result<RampSummary> {
    validate(settings)?;
    let input = read_extxyz(&settings.input)?;
    // The input must be computable (the box holds the interaction range) before anything is
    // written.
    ForceField::new(&input)?;
    let _lock = rundir::prepare_new_run(dir, force, &settings.input)?;
    let mut settings = settings.clone();
    settings.format = RUN_FORMAT;
    settings.provenance = Provenance::of_this_process();
    // run.toml first: from here on the directory is a run directory that --resume can take up.
    write_text(&dir.join("run.toml"), &toml::to_string(&settings).expect("settings serialize"))?;
    write_extxyz(&dir.join("input.xyz"), &input)?;
    begin(&settings, dir, input, observer)
}

/// The work of a new run from its input state: relax it, write the first rows and the first
/// checkpoint, run the steps. `run.toml` and `input.xyz` are already in `dir`.
fn begin(settings: &RampSettings, dir: &Path, input: crate::state::State, observer: &dyn Observer) -> Result<RampSummary> {
    std::fs::create_dir_all(dir.join("events")).map_err(io_err(dir))?;
    let mut ff = ForceField::new(&input)?;
    let mut state = input;
    testhook::pause_point("initial_relaxation", 0);
    let relaxed = relax(&mut state, &mut ff, &RelaxOptions { tol: settings.tol, ..Default::default() }, None)?;
    relaxed.report.ensure_converged()?;
    let iterations = relaxed.report.iterations;
    let mut p0 = Point::from_relaxed(state, relaxed, &mut ff)?
        .ok_or_else(|| Error::NotConverged("relaxing the input state".into()))?;
    p0.iterations = iterations;
    let csv = format!("{STEPS_HEADER}\n{}", csv_row(0, &p0, false));
    write_text(&dir.join("steps.csv"), &csv)?;
    write_events(dir, settings, &[])?;
    let mut cp = Checkpoint {
        format: RUN_FORMAT,
        step: 0,
        finished: false,
        current: format_extxyz(&p0.state),
        current_psi: p0.psi_min.clone(),
        current_lambda: p0.lambda_min,
        current_iterations: p0.iterations,
        previous: None,
        previous_psi: None,
        previous_lambda: None,
        list_reference: format_extxyz(&ff.list.reference_state(&p0.state)),
        events: Vec::new(),
        steps_csv_lines: 0,
        steps_csv_bytes: 0,
        steps_csv_fnv1a64: String::new(),
    };
    let mut csv_hash = fnv::FnvHasher::default();
    csv_hash.write(csv.as_bytes());
    describe_csv(&mut cp, &csv_hash, csv.len() as u64, 2);
    write_text(&dir.join("checkpoint.json"), &serde_json::to_string(&cp).expect("serializes"))?;
    run_from(
        settings,
        dir,
        &mut cp,
        p0,
        None,
        ff,
        CsvState { hash: csv_hash, bytes: csv.len() as u64, lines: 2 },
        observer,
    )
}

/// What a checkpoint records of `steps.csv`, kept up to date as rows are appended.
struct CsvState {
    hash: fnv::FnvHasher,
    bytes: u64,
    lines: usize,
}

fn describe_csv(cp: &mut Checkpoint, hash: &fnv::FnvHasher, bytes: u64, lines: usize) {
    cp.steps_csv_lines = lines;
    cp.steps_csv_bytes = bytes;
    cp.steps_csv_fnv1a64 = rundir::fingerprint(hash);
}

/// A fault in a run's settings: the `run.toml` key and the command-line option it comes from.
struct SettingsFault {
    key: &'static str,
    option: &'static str,
    message: String,
}

/// Check every setting (README, "Run directories"); the fault names the key and the option.
fn check_settings(s: &RampSettings) -> std::result::Result<(), SettingsFault> {
    let field = s.control != Control::StrainXy;
    let (step_opt, to_opt) = if field { ("--de", "--to-field") } else { ("--dgamma", "--to-strain") };
    let fault = |key, option, message: String| Err(SettingsFault { key, option, message });
    if s.protocol != "shear" && s.protocol != "field" {
        return fault("protocol", "shear|field", format!("\"{}\": expected \"shear\" or \"field\"", s.protocol));
    }
    if s.protocol != protocol_of(s.control) {
        return fault(
            "control",
            "--direction",
            format!(
                "\"{}\" does not belong to a {} run (shear: strain_xy; field: field_x or field_y)",
                s.control.name(),
                s.protocol
            ),
        );
    }
    let check_value = |v: f64| if field { crate::state::check_field(v) } else { crate::state::check_strain(v) };
    if let Err(m) = check_value(s.start) {
        return fault("start", "input", m);
    }
    if !(s.step.is_finite() && s.step > 0.0) {
        return fault(
            "step",
            step_opt,
            format!("{:?} must be a positive number (the ramp raises the control)", s.step),
        );
    }
    if s.steps == 0 || s.steps > MAX_STEPS {
        return fault(
            "steps",
            "--steps",
            format!("{} must lie in 1..={MAX_STEPS} (or give {to_opt} beyond the start)", s.steps),
        );
    }
    let end = s.start + s.steps as f64 * s.step;
    if let Err(m) = check_value(end) {
        return fault(
            "steps",
            "--steps",
            format!("{} of {step_opt} {:?} from {:?} would end the run at {end:?}: {m}", s.steps, s.step, s.start),
        );
    }
    if !(s.tol.is_finite() && s.tol > 0.0) {
        return fault("tol", "--tol", format!("{:?} must be a positive number", s.tol));
    }
    if let Some(&k) = s.snapshots_at.iter().find(|&&k| k == 0 || k > s.steps) {
        return fault("snapshots_at", "snapshots_at", format!("step {k} is outside 1..={}", s.steps));
    }
    let positive: [(&'static str, f64); 3] = [
        ("event_displacement", s.event_displacement),
        ("bracket_tolerance", s.bracket_tolerance),
        ("series_closest", s.series_closest),
    ];
    for (name, v) in positive {
        if !(v > 0.0 && v.is_finite()) {
            return fault(name, name, format!("{v:?} must be a positive number"));
        }
    }
    if !(5..=MAX_SERIES_POINTS).contains(&s.series_points) {
        return fault(
            "series_points",
            "series_points",
            format!("{} must lie in 5..={MAX_SERIES_POINTS}", s.series_points),
        );
    }
    Ok(())
}

/// Check the settings of a new run, naming the option at fault.
pub fn validate(s: &RampSettings) -> Result<()> {
    check_settings(s).map_err(|f| Error::InvalidArgument(format!("{} {}", f.option, f.message)))
}

/// Read and check `run.toml` of `dir` (every key; the error names the file and the key).
pub fn read_settings(dir: &Path) -> Result<RampSettings> {
    let path = dir.join("run.toml");
    if !path.exists() {
        return Err(Error::in_file(
            dir,
            if dir.is_dir() { "not a chargran run directory (it has no run.toml)" } else { "no such run directory" },
        ));
    }
    let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
    let settings: RampSettings =
        toml::from_str(&text).map_err(|e| Error::in_file(&path, format!("not a run settings file: {e}")))?;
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
    check_settings(&settings).map_err(|f| Error::in_file(&path, format!("key '{}' = {}", f.key, f.message)))?;
    Ok(settings)
}

/// Continue the run in `dir` from its checkpoint (README, "Run directories"). `protocol`, where
/// given, is the command that asks (`shear` or `field`): a run of the other protocol is refused.
///
/// Every value of `run.toml` and `checkpoint.json` is checked; `steps.csv` is brought back to
/// exactly the bytes the checkpoint describes (rows written after it are dropped) or the resume
/// is refused, naming what is inconsistent; event files and snapshots beyond the checkpoint are
/// removed. A run killed before its first checkpoint starts afresh from its `input.xyz`.
pub fn resume(dir: &Path, observer: &dyn Observer, protocol: Option<&str>) -> Result<RampSummary> {
    let settings = read_settings(dir)?;
    if let Some(p) = protocol {
        if p != settings.protocol {
            return Err(Error::InvalidArgument(format!(
                "{} holds a {} run: continue it with `chargran {} --resume {}`",
                dir.display(),
                settings.protocol,
                settings.protocol,
                dir.display()
            )));
        }
    }
    let _lock = rundir::RunLock::acquire(dir)?;
    if let Some(reason) = stopped_reason(dir) {
        return Err(Error::NotConverged(format!(
            "{reason}; the run stopped there ({})",
            dir.join(STOPPED_FILE).display()
        )));
    }
    let cp_path = dir.join("checkpoint.json");
    if !cp_path.exists() {
        // Killed before the first checkpoint (during the initial relaxation): start afresh from
        // the run's own copy of the input.
        let input_path = dir.join("input.xyz");
        let input = if input_path.exists() {
            read_extxyz(&input_path)?
        } else {
            // Killed between run.toml and input.xyz: the original input, as the start read it.
            let input = read_extxyz(&settings.input)?;
            write_extxyz(&input_path, &input)?;
            input
        };
        rundir::remove_run_files(dir, &["run.toml", "input.xyz"])?;
        return begin(&settings, dir, input, observer);
    }
    let text = std::fs::read_to_string(&cp_path).map_err(io_err(&cp_path))?;
    let mut cp: Checkpoint =
        serde_json::from_str(&text).map_err(|e| Error::in_file(&cp_path, format!("unreadable checkpoint: {e}")))?;
    let input = read_extxyz(&dir.join("input.xyz"))?;
    let (current, previous, reference) = check_checkpoint(&cp, &cp_path, &settings, &input)?;
    let csv = restore_steps_csv(dir, &cp)?;
    restore_event_files(dir, &cp, &settings)?;
    if cp.finished {
        if !dir.join("final.xyz").exists() {
            // Killed between the last checkpoint and final.xyz.
            write_extxyz(&dir.join("final.xyz"), &current)?;
        }
        return Ok(RampSummary {
            steps: cp.step,
            events: cp.events.len(),
            final_control: settings.control.value(&current),
            wall_time_s: 0.0,
            median_step_s: f64::NAN,
            mean_event_analysis_s: f64::NAN,
        });
    }
    // The list as the uninterrupted run had it, built from the same reference state.
    let mut ff = ForceField::new(&reference)?;
    let cur = point_from(current, cp.current_psi.clone(), cp.current_lambda, cp.current_iterations, &mut ff)?;
    let prev = match (previous, &cp.previous_psi, cp.previous_lambda) {
        (Some(s), Some(psi), Some(l)) => Some(point_from(s, psi.clone(), l, 0, &mut ff)?),
        _ => None,
    };
    run_from(&settings, dir, &mut cp, cur, prev, ff, csv, observer)
}

/// Check every value of a checkpoint against the run's settings and input; returns the current
/// state, the previous one and the neighbour list's reference state.
fn check_checkpoint(
    cp: &Checkpoint,
    path: &Path,
    settings: &RampSettings,
    input: &crate::state::State,
) -> Result<(crate::state::State, Option<crate::state::State>, crate::state::State)> {
    let bad = |key: &str, m: String| Error::in_file(path, format!("key '{key}': {m}"));
    if cp.format != RUN_FORMAT {
        return Err(bad(
            "format",
            format!("{}: this chargran resumes format {RUN_FORMAT} (start the run afresh with --force)", cp.format),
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
    let parse = |key: &str, text: &str| -> Result<crate::state::State> {
        let s = crate::io::parse_extxyz(text, &path.join(key)).map_err(|e| bad(key, e.to_string()))?;
        if s.n() != input.n()
            || s.diameters != input.diameters
            || s.charges != input.charges
            || s.params != input.params
        {
            return Err(bad(key, "the state is not of the run's particles (input.xyz)".into()));
        }
        Ok(s)
    };
    let current = parse("current", &cp.current)?;
    let reference = parse("list_reference", &cp.list_reference)?;
    let control = settings.control;
    let expected = |k: usize| settings.start + k as f64 * settings.step;
    let near = |v: f64, k: usize| (v - expected(k)).abs() <= 1e-9 * settings.step.abs().max(expected(k).abs() * 1e-6);
    if !near(control.value(&current), cp.step) {
        return Err(bad(
            "current",
            format!(
                "{} = {:?}, but step {} is at {:?}",
                control.name(),
                control.value(&current),
                cp.step,
                expected(cp.step)
            ),
        ));
    }
    let dim = 2 * input.n();
    let check_mode = |key: &str, psi: &[f64], lambda: f64| -> Result<()> {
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
    };
    check_mode("current_psi", &cp.current_psi, cp.current_lambda)?;
    let previous = match (&cp.previous, &cp.previous_psi, cp.previous_lambda) {
        (Some(s), Some(psi), Some(l)) => {
            check_mode("previous_psi", psi, l)?;
            let p = parse("previous", s)?;
            if cp.step == 0 || !near(control.value(&p), cp.step - 1) {
                return Err(bad(
                    "previous",
                    format!("{} = {:?} is not step {} − 1", control.name(), control.value(&p), cp.step),
                ));
            }
            Some(p)
        }
        (None, None, None) if cp.step == 0 => None,
        _ => {
            return Err(bad(
                "previous",
                "the previous state, its Ψ_min and λ_min must all be given after step 0".into(),
            ))
        }
    };
    let mut last = 0;
    for (i, e) in cp.events.iter().enumerate() {
        let step = e.analysis.get("step").and_then(|v| v.as_u64()).map(|v| v as usize);
        match step {
            Some(k) if k > last && k <= cp.step => last = k,
            _ => {
                return Err(bad(
                    "events",
                    format!("event {i} has step {step:?}: expected increasing steps up to {}", cp.step),
                ))
            }
        }
        let names = [(&e.u, format!("events/event_{i:03}_u.npy")), (&e.psi, format!("events/event_{i:03}_psi.npy"))];
        if names.iter().any(|(a, b)| **a != *b) {
            return Err(bad("events", format!("event {i} names files {} and {}", e.u, e.psi)));
        }
    }
    Ok((current, previous, reference))
}

/// Bring `steps.csv` back to exactly the bytes the checkpoint describes (rows appended after it
/// are dropped), or refuse, saying what is inconsistent. Returns the running description.
fn restore_steps_csv(dir: &Path, cp: &Checkpoint) -> Result<CsvState> {
    let path = dir.join("steps.csv");
    let bytes = std::fs::read(&path).map_err(io_err(&path))?;
    let covered = cp.steps_csv_bytes as usize;
    if bytes.len() < covered {
        return Err(Error::in_file(
            &path,
            format!(
                "{} bytes, but the checkpoint (step {}) covers {covered} bytes in {} lines: rows were lost; the run \
                 cannot be resumed (start it afresh with --force)",
                bytes.len(),
                cp.step,
                cp.steps_csv_lines
            ),
        ));
    }
    let mut hash = fnv::FnvHasher::default();
    hash.write(&bytes[..covered]);
    let lines = bytes[..covered].iter().filter(|&&b| b == b'\n').count();
    if rundir::fingerprint(&hash) != cp.steps_csv_fnv1a64
        || lines != cp.steps_csv_lines
        || !bytes[..covered].ends_with(b"\n")
    {
        return Err(Error::in_file(
            &path,
            format!(
                "its first {covered} bytes ({lines} lines) differ from what the checkpoint recorded at step {} \
                 ({} lines, FNV-1a {}): the file was changed; the run cannot be resumed (start it afresh with --force)",
                cp.step, cp.steps_csv_lines, cp.steps_csv_fnv1a64
            ),
        ));
    }
    if bytes.len() > covered {
        crate::io::write_atomically(&path, &bytes[..covered])?;
    }
    Ok(CsvState { hash, bytes: covered as u64, lines })
}

/// Rewrite `events.json` from the checkpoint; remove event files, snapshots, `final.xyz` and
/// temporaries written after it (an uninterrupted run has none of them at this point).
fn restore_event_files(dir: &Path, cp: &Checkpoint, settings: &RampSettings) -> Result<()> {
    write_events(dir, settings, &cp.events)?;
    for (sub, keep) in [("events", cp.events.len()), ("snapshots", cp.step)] {
        let d = dir.join(sub);
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let rel = Path::new(sub).join(&name);
            if !rundir::is_run_file(&rel) {
                continue;
            }
            // event_NNN_… / step_NNNNNN.xyz: the number after the first '_'.
            let number: Option<usize> = name
                .trim_start_matches('.')
                .split('_')
                .nth(1)
                .and_then(|d| d.split('.').next())
                .and_then(|d| d.parse().ok());
            let stale = match number {
                Some(k) if sub == "events" => k >= keep,
                Some(k) => k > keep,
                None => true,
            } || name.starts_with('.');
            if stale {
                std::fs::remove_file(entry.path()).map_err(io_err(&entry.path()))?;
            }
        }
    }
    if !cp.finished {
        let f = dir.join("final.xyz");
        if f.exists() {
            std::fs::remove_file(&f).map_err(io_err(&f))?;
        }
    }
    Ok(())
}

/// `events.json`: the format version, the run's provenance, and the events.
fn write_events(dir: &Path, settings: &RampSettings, events: &[EventRecord]) -> Result<()> {
    let v = serde_json::json!({ "format": RUN_FORMAT, "provenance": settings.provenance, "events": events });
    write_text(&dir.join("events.json"), &(serde_json::to_string_pretty(&v).expect("serializes") + "\n"))
}

#[allow(clippy::too_many_arguments)]
fn run_from(
    settings: &RampSettings,
    dir: &Path,
    cp: &mut Checkpoint,
    mut cur: Point,
    mut prev: Option<Point>,
    mut ff: ForceField,
    mut csv_state: CsvState,
    observer: &dyn Observer,
) -> Result<RampSummary> {
    let start = std::time::Instant::now();
    // FIRE relaxes an AQS step of N = 1000 in ~10⁴ iterations; a state with no minimum within
    // 5·10⁴ (a packing that flows) ends the run instead of iterating on.
    let opts = RelaxOptions { tol: settings.tol, max_iter: PROTOCOL_MAX_ITERATIONS, ..Default::default() };
    let control = settings.control;
    let event_settings = settings.events();
    let csv_path = dir.join("steps.csv");
    let mut csv = std::fs::OpenOptions::new().append(true).open(&csv_path).map_err(io_err(&csv_path))?;
    observer.started(settings.steps as u64, cp.step as u64);
    if dir.join("snapshots").exists() || settings.save_every > 0 || !settings.snapshots_at.is_empty() {
        std::fs::create_dir_all(dir.join("snapshots")).map_err(io_err(dir))?;
    }
    let mut step_times = Vec::new();
    let mut event_times = Vec::new();
    while cp.step < settings.steps {
        let k = cp.step + 1;
        let t = std::time::Instant::now();
        // Step to start + k·step exactly (no drift from adding increments).
        let delta = settings.start + k as f64 * settings.step - control.value(&cur.state);
        let step = match regular_step(&cur, &mut ff, control, delta, &opts, event_settings.event_displacement) {
            Ok(step) => step,
            Err(Error::NotConverged(msg)) => {
                // No mechanically stable state at this control value (e.g. a packing that flows
                // under a strong field): the run ends here, its rows and events so far kept.
                let value = settings.start + k as f64 * settings.step;
                let reason =
                    format!("no mechanically stable state at {} = {value:?} (step {k}): {msg}", control.name());
                let record =
                    serde_json::json!({ "step": k, "control": control.name(), "value": value, "reason": reason });
                write_text(
                    &dir.join(STOPPED_FILE),
                    &(serde_json::to_string_pretty(&record).expect("serializes") + "\n"),
                )?;
                observer.finished();
                return Err(Error::NotConverged(format!(
                    "{reason}; the run stopped there ({})",
                    dir.join(STOPPED_FILE).display()
                )));
            }
            Err(e) => return Err(e),
        };
        step_times.push(t.elapsed().as_secs_f64());
        let budget_left = settings.analyse_first == 0 || cp.events.len() < settings.analyse_first;
        if step.event && settings.analyse_events && budget_left {
            testhook::pause_point("event_analysis", k);
            let t = std::time::Instant::now();
            let analysis: EventAnalysis = match &prev {
                Some(pv) => {
                    analyse_event(k, pv, &cur, &step.point, &mut ff, control, delta, settings.tol, &event_settings)?
                }
                None => {
                    analyse_event(k, &cur, &cur, &step.point, &mut ff, control, delta, settings.tol, &event_settings)?
                }
            };
            event_times.push(t.elapsed().as_secs_f64());
            let idx = cp.events.len();
            let (u_name, psi_name, state_name) = (
                format!("events/event_{idx:03}_u.npy"),
                format!("events/event_{idx:03}_psi.npy"),
                format!("events/event_{idx:03}_state.xyz"),
            );
            let n = cur.state.n();
            write_npy_f64(&dir.join(&u_name), &[n, 2], &analysis.u)?;
            testhook::pause_point("event_files", k);
            write_npy_f64(&dir.join(&psi_name), &[n, 2], &analysis.psi)?;
            if let Some(s) = &analysis.state {
                write_extxyz(&dir.join(&state_name), s)?;
            }
            cp.events.push(EventRecord {
                analysis: serde_json::to_value(&analysis).expect("serializes"),
                u: u_name,
                psi: psi_name,
                state: state_name,
            });
            write_events(dir, settings, &cp.events)?;
        }
        let row = csv_row(k, &step.point, step.event);
        csv.write_all(row.as_bytes()).map_err(io_err(&csv_path))?;
        csv.flush().map_err(io_err(&csv_path))?;
        csv_state.hash.write(row.as_bytes());
        csv_state.bytes += row.len() as u64;
        csv_state.lines += 1;
        testhook::pause_point("after_csv_append", k);
        if (settings.save_every > 0 && k % settings.save_every == 0) || settings.snapshots_at.contains(&k) {
            write_extxyz(&dir.join(format!("snapshots/step_{k:06}.xyz")), &step.point.state)?;
        }
        prev = Some(std::mem::replace(&mut cur, step.point));
        cp.step = k;
        let pv = prev.as_ref().expect("just set");
        cp.previous = Some(format_extxyz(&pv.state));
        cp.previous_psi = Some(pv.psi_min.clone());
        cp.previous_lambda = Some(pv.lambda_min);
        cp.current = format_extxyz(&cur.state);
        cp.current_psi = cur.psi_min.clone();
        cp.current_lambda = cur.lambda_min;
        cp.current_iterations = cur.iterations;
        cp.finished = k == settings.steps;
        cp.list_reference = format_extxyz(&ff.list.reference_state(&cur.state));
        describe_csv(cp, &csv_state.hash, csv_state.bytes, csv_state.lines);
        write_text(&dir.join("checkpoint.json"), &serde_json::to_string(&*cp).expect("serializes"))?;
        testhook::pause_point("checkpoint", k);
        observer.advanced(
            k as u64,
            &format!("{} = {:.6}  events {}", control.name(), control.value(&cur.state), cp.events.len()),
        );
    }
    observer.finished();
    write_extxyz(&dir.join("final.xyz"), &cur.state)?;
    let mut st = step_times.clone();
    st.sort_by(f64::total_cmp);
    Ok(RampSummary {
        steps: cp.step,
        events: cp.events.len(),
        final_control: control.value(&cur.state),
        wall_time_s: start.elapsed().as_secs_f64(),
        median_step_s: st.get(st.len() / 2).copied().unwrap_or(f64::NAN),
        mean_event_analysis_s: if event_times.is_empty() {
            f64::NAN
        } else {
            event_times.iter().sum::<f64>() / event_times.len() as f64
        },
    })
}

/// Settings with the paper's defaults for a control.
pub fn default_settings(input: PathBuf, control: Control, start: f64, step: f64, steps: usize) -> RampSettings {
    RampSettings {
        start,
        format: RUN_FORMAT,
        protocol: protocol_of(control).into(),
        input,
        control,
        step,
        steps,
        tol: 1e-10,
        save_every: 0,
        snapshots_at: Vec::new(),
        analyse_events: true,
        analyse_first: 0,
        event_displacement: crate::events::EVENT_DISPLACEMENT,
        bracket_tolerance: crate::events::BRACKET_TOLERANCE,
        series_points: crate::events::SERIES_POINTS,
        series_closest: crate::events::SERIES_CLOSEST,
        provenance: Provenance::default(),
    }
}

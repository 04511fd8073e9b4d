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

use crate::events::{analyse_event, regular_step, EventAnalysis, EventSettings, Point};
use crate::io::npy::write_npy_f64;
use crate::io::{format_extxyz, parse_extxyz, read_extxyz, write_extxyz};
use crate::minimize::{relax, RelaxOptions};
use crate::moduli::Control;
use crate::observables::{polarization, ForceField};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};

/// The resolved settings of a ramp (written to `run.toml`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RampSettings {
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
    /// Points of the λ_min approach series.
    pub series_points: usize,
    /// Closest distance to the onset of the series.
    pub series_closest: f64,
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

#[derive(Serialize, Deserialize)]
struct Checkpoint {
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
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::io(path, e)
}

fn write_atomic(path: &Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut f = std::fs::File::create(&tmp).map_err(io_err(&tmp))?;
        f.write_all(text.as_bytes()).map_err(io_err(&tmp))?;
        f.sync_all().map_err(io_err(&tmp))?;
    }
    std::fs::rename(&tmp, path).map_err(io_err(path))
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
    let response = crate::moduli::LinearResponse::new(&state, ff)?;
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

/// Start a new run in `dir` (refusing an existing run directory unless `force`).
pub fn start(settings: &RampSettings, dir: &Path, force: bool, quiet: bool) -> Result<RampSummary> {
    validate(settings)?;
    if dir.join("run.toml").exists() || dir.join("checkpoint.json").exists() {
        if !force {
            let finished = dir.join("final.xyz").exists();
            return Err(Error::InvalidArgument(format!(
                "{} already holds a {} run: use --resume {} to continue it, or --force to overwrite it",
                dir.display(),
                if finished { "finished" } else { "unfinished" },
                dir.display()
            )));
        }
        std::fs::remove_dir_all(dir).map_err(io_err(dir))?;
    }
    std::fs::create_dir_all(dir.join("events")).map_err(io_err(dir))?;
    let input = read_extxyz(&settings.input)?;
    write_extxyz(&dir.join("input.xyz"), &input)?;
    write_atomic(&dir.join("run.toml"), &toml::to_string(settings).expect("settings serialize"))?;
    let mut ff = ForceField::new(&input)?;
    let mut state = input;
    let relaxed = relax(&mut state, &mut ff, &RelaxOptions { tol: settings.tol, ..Default::default() }, None)?;
    relaxed.report.ensure_converged()?;
    let iterations = relaxed.report.iterations;
    let mut p0 = Point::from_relaxed(state, relaxed, &mut ff)?
        .ok_or_else(|| Error::NotConverged("relaxing the input state".into()))?;
    p0.iterations = iterations;
    let csv = format!("{STEPS_HEADER}\n{}", csv_row(0, &p0, false));
    write_atomic(&dir.join("steps.csv"), &csv)?;
    write_atomic(&dir.join("events.json"), "{\"events\": []}\n")?;
    let mut cp = Checkpoint {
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
    };
    write_atomic(&dir.join("checkpoint.json"), &serde_json::to_string(&cp).expect("serializes"))?;
    run_from(settings, dir, &mut cp, p0, None, ff, quiet)
}

/// Continue the run in `dir` from its checkpoint.
pub fn resume(dir: &Path, quiet: bool) -> Result<RampSummary> {
    let settings_path = dir.join("run.toml");
    let text = std::fs::read_to_string(&settings_path).map_err(io_err(&settings_path))?;
    let settings: RampSettings =
        toml::from_str(&text).map_err(|e| Error::in_file(&settings_path, format!("not a run settings file: {e}")))?;
    validate(&settings).map_err(|e| Error::in_file(&settings_path, e.to_string()))?;
    let cp_path = dir.join("checkpoint.json");
    let text = std::fs::read_to_string(&cp_path).map_err(io_err(&cp_path))?;
    let mut cp: Checkpoint =
        serde_json::from_str(&text).map_err(|e| Error::in_file(&cp_path, format!("unreadable checkpoint: {e}")))?;
    if let Some(reason) = stopped_reason(dir) {
        return Err(Error::NotConverged(format!(
            "{reason}; the run stopped there ({})",
            dir.join(STOPPED_FILE).display()
        )));
    }
    if cp.finished {
        return Ok(RampSummary {
            steps: cp.step,
            events: cp.events.len(),
            final_control: f64::NAN,
            wall_time_s: 0.0,
            median_step_s: f64::NAN,
            mean_event_analysis_s: f64::NAN,
        });
    }
    let current = parse_extxyz(&cp.current, &cp_path)?;
    // The list as the uninterrupted run had it, built from the same reference state.
    let mut ff = ForceField::new(&parse_extxyz(&cp.list_reference, &cp_path)?)?;
    let cur = point_from(current, cp.current_psi.clone(), cp.current_lambda, cp.current_iterations, &mut ff)?;
    let prev = match (&cp.previous, &cp.previous_psi, cp.previous_lambda) {
        (Some(s), Some(psi), Some(l)) => Some(point_from(parse_extxyz(s, &cp_path)?, psi.clone(), l, 0, &mut ff)?),
        _ => None,
    };
    // Drop rows written after the checkpoint; rewrite events.json from it.
    let csv_path = dir.join("steps.csv");
    let csv = std::fs::read_to_string(&csv_path).map_err(io_err(&csv_path))?;
    let kept: String = csv.split_inclusive('\n').take(cp.step + 2).collect();
    write_atomic(&csv_path, &kept)?;
    write_events(dir, &cp.events)?;
    run_from(&settings, dir, &mut cp, cur, prev, ff, quiet)
}

fn write_events(dir: &Path, events: &[EventRecord]) -> Result<()> {
    let v = serde_json::json!({ "events": events });
    write_atomic(&dir.join("events.json"), &(serde_json::to_string_pretty(&v).expect("serializes") + "\n"))
}

/// Check the settings, naming the option at fault.
pub fn validate(s: &RampSettings) -> Result<()> {
    let opt = if s.control == Control::StrainXy { "--dgamma" } else { "--de" };
    if !(s.step.is_finite() && s.step != 0.0) {
        return Err(Error::InvalidArgument(format!("{opt} {} must be a non-zero number", s.step)));
    }
    if s.steps == 0 {
        return Err(Error::InvalidArgument(
            "--steps must be at least 1 (or give --to-strain / --to-field beyond the start)".into(),
        ));
    }
    if !(s.tol > 0.0) {
        return Err(Error::InvalidArgument(format!("--tol {} must be positive", s.tol)));
    }
    let positive = [
        ("event_displacement", s.event_displacement),
        ("bracket_tolerance", s.bracket_tolerance),
        ("series_closest", s.series_closest),
    ];
    for (name, v) in positive {
        if !(v > 0.0 && v.is_finite()) {
            return Err(Error::InvalidArgument(format!("{name} = {v} must be a positive number")));
        }
    }
    if s.series_points < 5 {
        return Err(Error::InvalidArgument(format!("series_points = {} must be at least 5", s.series_points)));
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn run_from(
    settings: &RampSettings,
    dir: &Path,
    cp: &mut Checkpoint,
    mut cur: Point,
    mut prev: Option<Point>,
    mut ff: ForceField,
    quiet: bool,
) -> Result<RampSummary> {
    let start = std::time::Instant::now();
    // FIRE relaxes an AQS step of N = 1000 in ~10⁴ iterations; a state with no minimum within
    // 5·10⁴ (a packing that flows) ends the run instead of iterating on.
    let opts = RelaxOptions { tol: settings.tol, max_iter: PROTOCOL_MAX_ITERATIONS, ..Default::default() };
    let control = settings.control;
    let event_settings = settings.events();
    let csv_path = dir.join("steps.csv");
    let mut csv = std::fs::OpenOptions::new().append(true).open(&csv_path).map_err(io_err(&csv_path))?;
    let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
        let b = indicatif::ProgressBar::new(settings.steps as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} steps  {msg}  {per_sec}  ETA {eta}")
                .expect("template"),
        );
        b.set_position(cp.step as u64);
        b
    });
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
        let step = match regular_step(&cur, &mut ff, control, delta, &opts, &event_settings) {
            Ok(step) => step,
            Err(Error::NotConverged(msg)) => {
                // No mechanically stable state at this control value (e.g. a packing that flows
                // under a strong field): the run ends here, its rows and events so far kept.
                let value = settings.start + k as f64 * settings.step;
                let reason =
                    format!("no mechanically stable state at {} = {value:?} (step {k}): {msg}", control.name());
                let record =
                    serde_json::json!({ "step": k, "control": control.name(), "value": value, "reason": reason });
                write_atomic(
                    &dir.join(STOPPED_FILE),
                    &(serde_json::to_string_pretty(&record).expect("serializes") + "\n"),
                )?;
                if let Some(b) = &bar {
                    b.finish_and_clear();
                }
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
            write_events(dir, &cp.events)?;
        }
        csv.write_all(csv_row(k, &step.point, step.event).as_bytes()).map_err(io_err(&csv_path))?;
        csv.flush().map_err(io_err(&csv_path))?;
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
        write_atomic(&dir.join("checkpoint.json"), &serde_json::to_string(&*cp).expect("serializes"))?;
        if let Some(b) = &bar {
            b.set_position(k as u64);
            b.set_message(format!("{} = {:.6}  events {}", control.name(), control.value(&cur.state), cp.events.len()));
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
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
        protocol: if control == Control::StrainXy { "shear".into() } else { "field".into() },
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
    }
}

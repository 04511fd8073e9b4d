//! The AQS ramps of the paper (MODEL.md "Protocols"): `shear` (affine steps Δγ of tracked
//! positions and box, then minimization) and `field` (E^x or E^y changed by ΔE, then
//! minimization), one row per step, every plastic event analysed (see [`crate::events`]).
//!
//! A ramp raises its control or lowers it: the step of [`RampSettings`] is signed, step k is at
//! start + k·step. A negative step shears back (reversal; cycles are ramps chained from each
//! one's `final.xyz`) or lowers the field; its events are found and analysed as on a raising
//! ramp, in the ramp's direction (see [`crate::events::EventAnalysis`]). `steps_to` turns a
//! target and a step's magnitude into the signed step and the number of steps.
//!
//! A run directory holds (the files are defined in [`crate::rundir`]):
//! - `run.toml`: the resolved settings (all defaults written out);
//! - `input.xyz`: the starting state (the run never needs the original file again);
//! - `steps.csv`: one row per step, flushed as it goes; step 0 is the input state;
//! - `events.json` and `events/event_NNN_{u,psi}.npy`, `events/event_NNN_state.xyz`;
//! - `snapshots/step_NNNNNN.xyz` every `save_every` steps (extended XYZ for OVITO);
//! - `checkpoint.json`: written atomically after every step (the current and previous
//!   states at full precision, their Ψ_min, the events so far); `--resume DIR` continues from
//!   it and produces byte-identical files to an uninterrupted run;
//! - `final.xyz` when the run is finished.

use crate::branch::{regular_step, ChordBase, Point};
use crate::control::{Control, Protocol};
use crate::events::{analyse_event_reported, EventAnalysis, TrialProgress};
use crate::io::{read_extxyz, write_extxyz};
use crate::minimize::{relax, RelaxOptions};
use crate::observables::ForceField;
use crate::observe::Observer;
use crate::rundir::{self, Checkpoint, EventRecord, StepRow, StepsFile, Stopped, STOPPED_FILE};
use crate::spectrum::Solver;
use crate::testhook;
use crate::{Error, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};

pub(crate) use crate::rundir::RUN_FORMAT;
pub use crate::rundir::{Provenance, RampSettings};

/// Most steps a run may ask for (bounded work: 10⁸ steps of Δγ = 10⁻⁴ reach γ = 10⁴).
pub(crate) const MAX_STEPS: usize = 100_000_000;

/// Most points of an event's λ_min series (each is a relaxation).
pub(crate) const MAX_SERIES_POINTS: usize = 1000;

/// Units in the last place (ulp) of the control that a step must span at least, at the largest
/// |c| the ramp reaches (docs/commands.md, "Ramps both ways"). Step k is at start + k·step rounded to
/// f64: with |step| ≥ 64 ulp every step moves the control, by its nominal step to within 1/64
/// of it (the rounding of both ends, ≤ ½ ulp each). An event's onset is bracketed inside the
/// step that found it, to 10⁻¹³ or, where the step is narrower, to the step itself (docs/events.md): a step of 64 ulp or more keeps the bracket's ends and
/// its midpoint, the onset, distinct f64 values; and 10⁻¹³ spans 7 ulp or more anywhere in
/// |γ| ≤ 100, so the narrowing's trials, at least half that tolerance above the lower end, are
/// distinct values too.
pub(crate) const MIN_STEP_ULPS: f64 = 64.0;

/// Iteration cap of a protocol step's relaxation.
pub(crate) const PROTOCOL_MAX_ITERATIONS: usize = 50_000;

/// The flow criterion of a protocol step's relaxation [d]: the step has no mechanically stable
/// state when its relaxation moves the particles by more than one diameter on average: by then
/// every particle has changed its neighbours. An AQS step of a solid, plastic events included,
/// moves them much less: 0.024 d on average at the paper packing's first shear event, and
/// 0.37 d at the largest field event seen, just below breakdown (seed 2 at E^x = 22.3, where a
/// minimum was found after 1.7·10⁴ iterations). A packing that flows keeps drifting: for seed 1
/// at E^x = 21, FIRE passes 1 d on average after ~2·10⁴ iterations, where the iteration cap
/// alone would run on to 5·10⁴.
pub(crate) const FLOW_DISPLACEMENT: f64 = 1.0;

/// Rebuild a stable point from a state and its Ψ_min (the factorization is recomputed; it is a
/// deterministic function of the state, so a resumed run repeats the uninterrupted one). With
/// `chord`, the lagged factorization its next step uses (MODEL.md, "Lagged factorization"),
/// its own factorization is deferred, as the uninterrupted run had it.
fn point_from(
    state: crate::state::State,
    psi: Vec<f64>,
    lambda: f64,
    iterations: usize,
    chord: Option<ChordBase>,
    ff: &mut ForceField,
    solver: &Solver,
) -> Result<Point> {
    use crate::response::LinearResponse;
    let Some(chord) = chord else {
        let response = LinearResponse::new(&state, ff, solver)?;
        let evaluation = ff.evaluate(&state)?;
        return Ok(Point::new(state, evaluation, response, lambda, psi, iterations));
    };
    let response = LinearResponse::deferred(&state, ff, solver)?;
    let evaluation = ff.evaluate(&state)?;
    Ok(Point::new(state, evaluation, response, lambda, psi, iterations).lagging(chord))
}

/// What a finished (or stopped) run reports.
#[derive(Debug, Clone, Serialize)]
pub struct RampSummary {
    /// Steps done.
    pub steps: usize,
    /// Events detected (the steps flagged in steps.csv), over the whole run.
    pub events: usize,
    /// Of them, the events analysed (in events.json).
    pub analysed_events: usize,
    /// Final control value.
    pub final_control: f64,
    /// Wall time of this invocation \[s\].
    pub wall_time_s: f64,
    /// Median wall time of a regular step \[s\].
    pub median_step_s: f64,
    /// Mean wall time of an event analysis \[s\].
    pub mean_event_analysis_s: f64,
}

/// Start a new run in `dir` (docs/run-directories.md, "Run directories"). The settings and the input are
/// validated first; then `dir` is created or, with `force`, a run directory there is replaced
/// (`rundir::prepare_new_run`: only chargran's files are removed), and locked.
pub fn start(settings: &RampSettings, dir: &Path, force: bool, observer: &dyn Observer) -> Result<RampSummary> {
    // run.toml records the input by its absolute path: a resume that must read it again (killed
    // before input.xyz was written) finds the same file from any working directory.
    let mut settings = settings.clone();
    settings.input = std::path::absolute(&settings.input).map_err(|e| Error::io(&settings.input, e))?;
    start_recorded(&settings, &settings.input, Provenance::of_this_process(), dir, force, observer)
}

/// [`start`] for a caller that records the run itself (a study): the input is read from
/// `input`, while `run.toml` keeps `settings.input` as given (a study writes it relative to the
/// study directory, so that the same unit gives the same bytes in any directory), and
/// `provenance` is written as given instead of this process's. A resume never reads
/// `settings.input` once `input.xyz` is in the directory.
pub(crate) fn start_recorded(
    settings: &RampSettings,
    input: &Path,
    provenance: Provenance,
    dir: &Path,
    force: bool,
    observer: &dyn Observer,
) -> Result<RampSummary> {
    validate(settings)?;
    let input_path = input;
    let input = read_extxyz(input_path)?;
    // The input must be computable (the box holds the interaction range) before anything is
    // written.
    ForceField::new(&input)?;
    let _lock = rundir::prepare_new_run(dir, force, input_path)?;
    let mut settings = settings.clone();
    settings.format = RUN_FORMAT;
    settings.provenance = provenance;
    settings.linear_algebra = settings.linear_algebra.resolved(input.n());
    settings.input_fnv1a64 = rundir::input_fingerprint(&input);
    // run.toml first: from here on the directory is a run directory that --resume can take up.
    rundir::write_settings(dir, &settings)?;
    write_extxyz(&dir.join(rundir::INPUT_FILE), &input)?;
    begin(&settings, dir, input, observer)
}

/// The work of a new run from its input state: relax it, write the first rows and the first
/// checkpoint, run the steps. `run.toml` and `input.xyz` are already in `dir`.
fn begin(
    settings: &RampSettings,
    dir: &Path,
    input: crate::state::State,
    observer: &dyn Observer,
) -> Result<RampSummary> {
    std::fs::create_dir_all(dir.join("events")).map_err(|e| Error::io(dir, e))?;
    let mut ff = ForceField::new(&input)?;
    let solver = Solver::new(settings.linear_algebra);
    let mut state = input;
    testhook::pause_point("initial_relaxation", 0);
    let relaxed = relax(&mut state, &mut ff, &solver, &RelaxOptions { tol: settings.tol, ..Default::default() }, None)?;
    relaxed.report.ensure_converged()?;
    let iterations = relaxed.report.iterations;
    let mut p0 = Point::from_relaxed(state, relaxed, &mut ff)?
        .ok_or_else(|| Error::NotConverged("relaxing the input state".into()))?;
    p0.iterations = iterations;
    let steps_csv = StepsFile::create(dir, &StepRow::new(0, &p0, false))?;
    rundir::write_events(dir, &settings.provenance, &[])?;
    let mut cp = Checkpoint::first(settings, &p0, &ff.list.reference_state(&p0.state), steps_csv.description());
    cp.write(dir)?;
    run_from(settings, dir, &mut cp, p0, None, ff, &solver, steps_csv, observer)
}

/// A fault in a run's settings: the `run.toml` key and the command-line option it comes from.
struct SettingsFault {
    key: &'static str,
    option: &'static str,
    message: String,
}

/// Check every setting (docs/run-directories.md, "Run directories"); the fault names the key and the option.
fn check_settings(s: &RampSettings) -> std::result::Result<(), SettingsFault> {
    check_ramp_settings(s)?;
    check_relaxation_and_analysis_settings(s)
}

/// The ramp itself: its protocol matches its control, and its start, its step and its number of
/// steps make a ramp whose every value lies in the control's range and whose step the f64
/// values of the control resolve ([`step_resolution`]).
fn check_ramp_settings(s: &RampSettings) -> std::result::Result<(), SettingsFault> {
    let field = s.control != Control::StrainXy;
    let (step_opt, to_opt) = if field { ("--de", "--to-field") } else { ("--dgamma", "--to-strain") };
    let fault = |key, option, message: String| Err(SettingsFault { key, option, message });
    // Settings built here take their protocol from the control; a run.toml holds both keys.
    if s.protocol != s.control.protocol() {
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
    if !(s.step.is_finite() && s.step != 0.0) {
        return fault(
            "step",
            step_opt,
            format!(
                "{:?} must be a non-zero number (positive: the ramp raises the control; negative: it lowers it)",
                s.step
            ),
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
    if let Err(m) = step_resolution(s.control, s.start, s.step, s.steps) {
        return fault("step", step_opt, format!("{:?}: {m}", s.step.abs()));
    }
    Ok(())
}

/// What the run does at each step: the relaxation's tolerance, the snapshots it writes, and the
/// event criterion and analysis parameters (positive; a λ_min series of 5 to
/// [`MAX_SERIES_POINTS`] points).
fn check_relaxation_and_analysis_settings(s: &RampSettings) -> std::result::Result<(), SettingsFault> {
    let fault = |key, option, message: String| Err(SettingsFault { key, option, message });
    if let Err(m) = crate::minimize::check_tolerance(s.tol) {
        return fault("tol", "--tol", m);
    }
    // A snapshot interval beyond the longest run writes no snapshot; one larger than TOML's
    // integers (i64) could not even be recorded in run.toml.
    if s.save_every > MAX_STEPS {
        return fault(
            "save_every",
            "--save-every",
            format!("{} must lie in 0..={MAX_STEPS} (0: no snapshots)", s.save_every),
        );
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

/// Whether `steps` steps of `step` from `start` are resolved by the f64 values of the control
/// ([`MIN_STEP_ULPS`] at the largest |c| the ramp reaches); else the reason, without naming an
/// option (for the caller to name its own).
pub(crate) fn step_resolution(
    control: Control,
    start: f64,
    step: f64,
    steps: usize,
) -> std::result::Result<(), String> {
    let reach = start.abs().max((start + steps as f64 * step).abs());
    let ulp = reach.next_up() - reach;
    if step.abs() >= MIN_STEP_ULPS * ulp {
        return Ok(());
    }
    Err(format!(
        "the step is below the resolution of {} over the ramp: f64 spaces its values near |{}| = {reach:?} by \
         {ulp:.2e}, and a step must span at least {MIN_STEP_ULPS} of those spacings ({:.2e}) so that every step \
         moves the control and lands on start + k·step",
        control.name(),
        control.name(),
        MIN_STEP_ULPS * ulp
    ))
}

/// Check the settings of a new run, naming the option at fault.
pub fn validate(s: &RampSettings) -> Result<()> {
    check_settings(s).map_err(|f| Error::InvalidArgument(format!("{} {}", f.option, f.message)))
}

/// Read and check `run.toml` of `dir` (every key; the error names the file and the key).
pub fn read_settings(dir: &Path) -> Result<RampSettings> {
    let settings = rundir::read_settings(dir)?;
    check_settings(&settings)
        .map_err(|f| Error::in_file(dir.join(rundir::SETTINGS_FILE), format!("key '{}' = {}", f.key, f.message)))?;
    Ok(settings)
}

/// Continue the run in `dir` from its checkpoint (docs/run-directories.md, "Run directories"). `protocol`, where
/// given, is the command that asks (`shear` or `field`): a run of the other protocol is refused.
///
/// Every value of `run.toml` and `checkpoint.json` is checked; `steps.csv` is brought back to
/// exactly the bytes the checkpoint describes (rows written after it are dropped) or the resume
/// is refused, naming what is inconsistent; event files and snapshots beyond the checkpoint are
/// removed. A run killed before its first checkpoint starts afresh from its `input.xyz`.
pub fn resume(dir: &Path, observer: &dyn Observer, protocol: Option<&Protocol>) -> Result<RampSummary> {
    let settings = read_settings(dir)?;
    let settings_path = dir.join(rundir::SETTINGS_FILE);
    check_resumable(dir, &settings, &settings_path, protocol)?;
    let _lock = rundir::RunLock::acquire(dir)?;
    // A process killed mid-write leaves its temporary beside the file it was replacing; the
    // file itself is intact (the rename is the write), so the temporary is only debris.
    for sub in [dir.to_path_buf(), dir.join("events"), dir.join("snapshots")] {
        crate::io::remove_stale_temporaries(&sub)?;
    }
    if let Some(reason) = rundir::stopped_reason(dir) {
        return Err(Error::NotConverged(format!(
            "{reason}; the run stopped there ({})",
            dir.join(STOPPED_FILE).display()
        )));
    }
    let Some(mut cp) = Checkpoint::read(dir)? else {
        return restart_from_input(&settings, &settings_path, dir, observer);
    };
    let input_path = dir.join(rundir::INPUT_FILE);
    let input = read_extxyz(&input_path)?;
    settings.check_input(&input, &input_path, &settings_path)?;
    let rundir::CheckpointStates { current, previous, reference, previous_reference, chord_base } =
        cp.check(&dir.join(rundir::CHECKPOINT_FILE), &settings, &input)?;
    let steps_csv = StepsFile::restore(dir, &cp.steps_csv(), cp.step)?;
    // The events against steps.csv and their files, before events.json is rewritten from them
    // and event files past them are removed.
    cp.check_event_files(dir, &settings, input.n())?;
    cp.restore_files(dir, &settings.provenance)?;
    if cp.finished {
        return finished_run_summary(dir, &settings, &cp, &current);
    }
    // The list as the uninterrupted run had it, built from the same reference state.
    let mut ff = ForceField::new(&reference)?;
    let solver = Solver::new(settings.linear_algebra);
    let chord = match chord_base {
        Some((state, list_reference, age)) => Some(ChordBase::rebuild(state, list_reference, age, &solver)?),
        None => None,
    };
    let cur =
        point_from(current, cp.current_psi.clone(), cp.current_lambda, cp.current_iterations, chord, &mut ff, &solver)?;
    let prev = previous_point(previous, &cp, previous_reference.as_ref(), &ff, &solver)?;
    run_from(&settings, dir, &mut cp, cur, prev, ff, &solver, steps_csv, observer)
}

/// Whether the run of `settings` may be resumed by the command that asks (`protocol`, where
/// given): it was written with the hashes a resume checks, and by that protocol.
fn check_resumable(
    dir: &Path,
    settings: &RampSettings,
    settings_path: &Path,
    protocol: Option<&Protocol>,
) -> Result<()> {
    if settings.input_fnv1a64.is_empty() {
        // Without the input's hash (nor, in its checkpoint, those of the settings and states)
        // nothing shows that the files are still those the run wrote.
        return Err(Error::in_file(
            settings_path,
            "key 'input_fnv1a64' is missing: the run was written by an earlier version of chargran, which did not \
             record the hashes of its input, settings and states that a resume checks; start it afresh with --force",
        ));
    }
    if let Some(&p) = protocol {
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
    Ok(())
}

/// A run killed before its first checkpoint (during the initial relaxation) starts afresh from
/// its own copy of the input, or, killed before that copy was written, from the original input
/// if it still holds the state the run started from.
fn restart_from_input(
    settings: &RampSettings,
    settings_path: &Path,
    dir: &Path,
    observer: &dyn Observer,
) -> Result<RampSummary> {
    let input_path = dir.join(rundir::INPUT_FILE);
    let input = if input_path.exists() {
        let input = read_extxyz(&input_path)?;
        settings.check_input(&input, &input_path, settings_path)?;
        input
    } else {
        // Killed between run.toml and input.xyz: the original input, as the start read it,
        // if it still holds the state the run started from.
        let input = read_extxyz(&settings.input)?;
        settings.check_input(&input, &settings.input, settings_path)?;
        write_extxyz(&input_path, &input)?;
        input
    };
    rundir::remove_run_files(dir, &[rundir::SETTINGS_FILE, rundir::INPUT_FILE])?;
    begin(settings, dir, input, observer)
}

/// The summary of a run whose checkpoint is its last step, ending at `current`: `final.xyz`
/// written where the run was killed before it, no step run by this invocation.
fn finished_run_summary(
    dir: &Path,
    settings: &RampSettings,
    cp: &Checkpoint,
    current: &crate::state::State,
) -> Result<RampSummary> {
    if !dir.join("final.xyz").exists() {
        // Killed between the last checkpoint and final.xyz.
        write_extxyz(&dir.join("final.xyz"), current)?;
    }
    let detected = rundir::detected_events(&dir.join(rundir::STEPS_FILE))?;
    Ok(RampSummary {
        steps: cp.step,
        events: detected,
        analysed_events: cp.events.len(),
        final_control: settings.control.value(current),
        wall_time_s: 0.0,
        median_step_s: f64::NAN,
        mean_event_analysis_s: f64::NAN,
    })
}

/// The checkpoint's previous stable point (none at step 0), on a force field of its own with
/// the list it was computed with (`previous_reference`, else a copy of the ramp's `ff`): its
/// evaluation with the ramp's list would rebuild that list at the previous state wherever the
/// last step moved particles past half the skin (a large event, a field's steady drift), and the
/// next steps would then sum their pairs in another order than the uninterrupted run.
fn previous_point(
    previous: Option<crate::state::State>,
    cp: &Checkpoint,
    previous_reference: Option<&crate::state::State>,
    ff: &ForceField,
    solver: &Solver,
) -> Result<Option<Point>> {
    match (previous, &cp.previous_psi, cp.previous_lambda) {
        (Some(s), Some(psi), Some(l)) => {
            let mut prev_ff = match previous_reference {
                Some(r) => ForceField::new(r)?,
                None => ff.clone(),
            };
            Ok(Some(point_from(s, psi.clone(), l, 0, None, &mut prev_ff, solver)?))
        }
        _ => Ok(None),
    }
}

/// Run the steps of the ramp after the checkpoint `cp` (its stable point `cur`, the one before
/// it `prev`): each step relaxed, its event analysed, its row appended, then the checkpoint
/// written; a step without a stable state stops the run, a stop request interrupts it after a
/// checkpoint. At the last step `final.xyz` is written.
#[allow(clippy::too_many_arguments)]
fn run_from(
    settings: &RampSettings,
    dir: &Path,
    cp: &mut Checkpoint,
    mut cur: Point,
    mut prev: Option<Point>,
    mut ff: ForceField,
    solver: &Solver,
    mut steps_csv: StepsFile,
    observer: &dyn Observer,
) -> Result<RampSummary> {
    let start = std::time::Instant::now();
    let opts = protocol_relax_options(settings.tol);
    let control = settings.control;
    let event_settings = settings.events();
    observer.started(settings.steps as u64, cp.step as u64);
    if dir.join("snapshots").exists() || settings.save_every > 0 || !settings.snapshots_at.is_empty() {
        std::fs::create_dir_all(dir.join("snapshots")).map_err(|e| Error::io(dir, e))?;
    }
    let mut step_times = Vec::new();
    let mut event_times = Vec::new();
    // Events detected so far (the rows steps.csv flags): with analysis off, or past
    // `analyse_first`, more than the analysed ones in the checkpoint.
    let mut detected = rundir::detected_events(&dir.join(rundir::STEPS_FILE))?;
    while cp.step < settings.steps {
        let k = cp.step + 1;
        let t = std::time::Instant::now();
        // Step to start + k·step exactly (no drift from adding increments).
        let delta = settings.value_at(k) - control.value(&cur.state);
        let step = match regular_step(&cur, &mut ff, solver, control, delta, &opts, event_settings.event_displacement) {
            Ok(step) => step,
            Err(Error::NotConverged(msg)) => return stop_without_stable_state(settings, dir, k, &msg, observer),
            Err(e) => return Err(e),
        };
        step_times.push(t.elapsed().as_secs_f64());
        let budget_left = settings.analyse_first == 0 || cp.events.len() < settings.analyse_first;
        // Whether the step is an event: the detection of `regular_step`, unless its analysis
        // finds no rearrangement across the bracket (events::REARRANGEMENT_FRACTION). Without
        // an analysis the detection stands as the criterion found it.
        let mut event = step.event;
        if step.event && settings.analyse_events && budget_left {
            let (before, after) = (prev.as_ref(), &step.point);
            event = analyse_step_event(
                settings,
                dir,
                cp,
                k,
                delta,
                before,
                &cur,
                after,
                &ff,
                solver,
                &mut event_times,
                observer,
            )?;
        }
        write_step(settings, dir, &mut steps_csv, k, &step.point, event)?;
        detected += usize::from(event);
        prev = Some(std::mem::replace(&mut cur, step.point));
        let pv = prev.as_ref().expect("just set");
        cp.advance(k, k == settings.steps, &cur, pv, &ff.list.reference_state(&cur.state), steps_csv.description());
        cp.write(dir)?;
        testhook::pause_point("checkpoint", k);
        let events = format!("events {detected}{}", rundir::analysed_note(detected, cp.events.len()));
        observer.advanced(k as u64, &format!("{} = {:.6}  {events}", control.name(), control.value(&cur.state)));
        if cp.step < settings.steps {
            if let Some(interrupted) = interruption_after(dir, k, observer) {
                return Err(interrupted);
            }
        }
    }
    observer.finished();
    write_extxyz(&dir.join("final.xyz"), &cur.state)?;
    Ok(run_summary(cp, detected, control.value(&cur.state), start, &step_times, &event_times))
}

/// Step `k`'s row of `steps.csv` (`event`: whether it ended at an event) and, where one is due
/// (every `save_every` steps, at `snapshots_at`), its snapshot.
fn write_step(
    settings: &RampSettings,
    dir: &Path,
    steps_csv: &mut StepsFile,
    k: usize,
    point: &Point,
    event: bool,
) -> Result<()> {
    steps_csv.append(&StepRow::new(k, point, event))?;
    testhook::pause_point("after_csv_append", k);
    if (settings.save_every > 0 && k % settings.save_every == 0) || settings.snapshots_at.contains(&k) {
        write_extxyz(&dir.join(format!("snapshots/step_{k:06}.xyz")), &point.state)?;
    }
    Ok(())
}

/// The interruption of the run after step `k`, where a stop was requested: step k is
/// checkpointed, so a resume continues with step k + 1.
fn interruption_after(dir: &Path, k: usize, observer: &dyn Observer) -> Option<Error> {
    let reason = observer.stop_requested()?;
    // Step k is checkpointed: a resume continues with step k + 1.
    observer.finished();
    Some(Error::Interrupted(format!("{reason}; {} stopped after step {k}, resume it with --resume", dir.display())))
}

/// The relaxation of a protocol step: FIRE relaxes an AQS step of N = 1000 in ~10⁴ iterations;
/// a state with no minimum within [`PROTOCOL_MAX_ITERATIONS`], or whose particles drift by more
/// than the flow criterion (a packing that flows), ends the run instead of iterating on.
fn protocol_relax_options(tol: f64) -> RelaxOptions {
    RelaxOptions {
        tol,
        max_iter: PROTOCOL_MAX_ITERATIONS,
        flow_displacement: Some(FLOW_DISPLACEMENT),
        ..Default::default()
    }
}

/// Step `k` has no mechanically stable state at its control value (e.g. a packing that flows
/// under a strong field): the run ends here, its rows and events so far kept, with
/// `stopped.json` saying where and why; the error says so too.
fn stop_without_stable_state(
    settings: &RampSettings,
    dir: &Path,
    k: usize,
    msg: &str,
    observer: &dyn Observer,
) -> Result<RampSummary> {
    let control = settings.control;
    let value = settings.value_at(k);
    let reason = format!("no mechanically stable state at {} = {value:?} (step {k}): {msg}", control.name());
    rundir::write_stopped(dir, &Stopped { step: k, control, value, reason: reason.clone() })?;
    observer.finished();
    Err(Error::NotConverged(format!("{reason}; the run stopped there ({})", dir.join(STOPPED_FILE).display())))
}

/// The analysis of the event that step `k` (its control change `delta`) from `cur` to `after`
/// was flagged with, the bracket from `before`, the previous stable point (from `cur` at the
/// first step); its time is added to `event_times`. Whether the step is an event: where the
/// analysis finds a rearrangement, its record and files are written and it joins the
/// checkpoint's events; where it finds none, the step is logged as not an event.
#[allow(clippy::too_many_arguments)]
fn analyse_step_event(
    settings: &RampSettings,
    dir: &Path,
    cp: &mut Checkpoint,
    k: usize,
    delta: f64,
    before: Option<&Point>,
    cur: &Point,
    after: &Point,
    ff: &ForceField,
    solver: &Solver,
    event_times: &mut Vec<f64>,
    observer: &dyn Observer,
) -> Result<bool> {
    let event_settings = settings.events();
    testhook::pause_point("event_analysis", k);
    let t = std::time::Instant::now();
    // The analysis relaxes on a copy of the force field: its relaxations rebuild the
    // neighbour list at their own states, and a list rebuilt elsewhere orders the pair
    // sums differently. With the ramp's own list the next steps would differ in the last
    // bits, and after a large event possibly land in another minimum, so the trajectory
    // would depend on whether (and how many) events were analysed.
    let mut analysis_ff = ff.clone();
    // Without a previous stable point (the first step), the bracket starts at `cur`.
    let before = before.unwrap_or(cur);
    // The analysis takes many steps' time: its trials are the sub-stages of step k's progress.
    let progress = TrialProgress::new(observer, format!("event {} (step {k})", cp.events.len() + 1));
    let analysis: EventAnalysis = analyse_event_reported(
        k,
        before,
        cur,
        after,
        &mut analysis_ff,
        solver,
        settings.control,
        delta,
        settings.tol,
        &event_settings,
        progress,
    )?;
    event_times.push(t.elapsed().as_secs_f64());
    if analysis.rearranged(&event_settings) {
        let record = EventRecord::new(&analysis, cp.events.len());
        rundir::write_event_files(dir, &record, &analysis, cur.state.n())?;
        cp.events.push(record);
        rundir::write_events(dir, &settings.provenance, &cp.events)?;
        Ok(true)
    } else {
        observer.log(&format!(
            "step {k}: not an event: the branch continues through the step (bracket [{:?}, {:?}], max|u| \
             across it {:.2e} d, energy drop {:.2e})",
            analysis.bracketing.bracket[0],
            analysis.bracketing.bracket[1],
            analysis.rearrangement.displacement_across_event,
            analysis.rearrangement.energy_drop
        ));
        Ok(false)
    }
}

/// What a run that ran to its end reports: its steps and events, its final control value, and
/// the wall times of this invocation (since `start`), of its median step and mean event analysis.
fn run_summary(
    cp: &Checkpoint,
    detected: usize,
    final_control: f64,
    start: std::time::Instant,
    step_times: &[f64],
    event_times: &[f64],
) -> RampSummary {
    let mut st = step_times.to_vec();
    st.sort_by(f64::total_cmp);
    RampSummary {
        steps: cp.step,
        events: detected,
        analysed_events: cp.events.len(),
        final_control,
        wall_time_s: start.elapsed().as_secs_f64(),
        median_step_s: st.get(st.len() / 2).copied().unwrap_or(f64::NAN),
        mean_event_analysis_s: if event_times.is_empty() {
            f64::NAN
        } else {
            event_times.iter().sum::<f64>() / event_times.len() as f64
        },
    }
}

/// Why there is no ramp from a start to a target by steps of a magnitude ([`steps_to`]). Its
/// text names no option, for the caller to name its own.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum NoRamp {
    /// The magnitude is not a positive number.
    Magnitude(f64),
    /// An end is not finite.
    Ends(f64, f64),
    /// The target lies within half a step of the start (start, target, magnitude).
    NoStep(f64, f64, f64),
    /// More than [`MAX_STEPS`] steps (their number, start, target, magnitude).
    TooMany(f64, f64, f64, f64),
}

impl std::fmt::Display for NoRamp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            NoRamp::Magnitude(magnitude) => write!(
                f,
                "the step {magnitude:?} must be a positive number: it is the step's magnitude, and the ramp lowers the \
                 control where the target lies below the start"
            ),
            NoRamp::Ends(start, to) => write!(f, "the ramp from {start:?} to {to:?} needs finite ends"),
            NoRamp::NoStep(start, to, magnitude) => write!(
                f,
                "the target {to:?} lies within half a step ({:?}, half the step {magnitude:?}) of the start \
                 {start:?}: the ramp would have no step (give a target at least one step away)",
                0.5 * magnitude
            ),
            NoRamp::TooMany(n, start, to, magnitude) => write!(
                f,
                "{n:e} steps of {magnitude:?} from {start:?} to {to:?} exceed the {MAX_STEPS} steps a run may take"
            ),
        }
    }
}

/// The signed step of a ramp from `start` towards `to` by steps of `magnitude`: −`magnitude`
/// where `to` lies below `start` (the ramp lowers the control).
pub(crate) fn signed_step(start: f64, to: f64, magnitude: f64) -> f64 {
    if to < start {
        -magnitude
    } else {
        magnitude
    }
}

/// The steps of a ramp from `start` to `to` by steps of magnitude `magnitude` (> 0): the signed
/// step ([`signed_step`]) and the number of steps, round(|to − start| / magnitude); the ramp
/// ends at start + steps·step. Every ramp given by its target is counted here (`shear
/// --to-strain`, Python's `to_strain`, a study's `to`). The error says why there is no such
/// ramp (a magnitude that is not a positive number, a target within half a step of the start,
/// more than [`MAX_STEPS`] steps).
pub(crate) fn steps_to(start: f64, to: f64, magnitude: f64) -> std::result::Result<(f64, usize), NoRamp> {
    if !(magnitude.is_finite() && magnitude > 0.0) {
        return Err(NoRamp::Magnitude(magnitude));
    }
    if !(start.is_finite() && to.is_finite()) {
        return Err(NoRamp::Ends(start, to));
    }
    let n = ((to - start).abs() / magnitude).round();
    if !(n >= 1.0) {
        return Err(NoRamp::NoStep(start, to, magnitude));
    }
    if n > MAX_STEPS as f64 {
        return Err(NoRamp::TooMany(n, start, to, magnitude));
    }
    Ok((signed_step(start, to, magnitude), n as usize))
}

/// Settings with the paper's defaults for a control; `step` is signed (negative: the ramp
/// lowers the control, see `steps_to`).
pub fn default_settings(input: PathBuf, control: Control, start: f64, step: f64, steps: usize) -> RampSettings {
    RampSettings {
        start,
        format: RUN_FORMAT,
        protocol: control.protocol(),
        input,
        control,
        step,
        steps,
        tol: super::request::DEFAULT_TOL,
        save_every: 0,
        snapshots_at: Vec::new(),
        analyse_events: true,
        analyse_first: 0,
        event_displacement: crate::events::EVENT_DISPLACEMENT,
        bracket_tolerance: crate::events::BRACKET_TOLERANCE,
        series_points: crate::events::SERIES_POINTS,
        series_closest: crate::events::SERIES_CLOSEST,
        linear_algebra: crate::sparse::LinearAlgebra::Auto,
        provenance: Provenance::default(),
        input_fnv1a64: String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::steps_to;

    #[test]
    fn a_target_below_the_start_is_a_lowering_ramp_of_the_same_steps() {
        assert_eq!(steps_to(0.0, 0.0135, 1e-4), Ok((1e-4, 135)));
        assert_eq!(steps_to(0.0135, 0.0, 1e-4), Ok((-1e-4, 135)));
        assert_eq!(steps_to(0.5, -0.5, 0.01), Ok((-0.01, 100)));
        // Within half a step of the start: no step.
        assert!(steps_to(0.0, 0.00004, 1e-4).unwrap_err().to_string().contains("no step"));
        assert!(steps_to(0.0, -0.00004, 1e-4).unwrap_err().to_string().contains("no step"));
        for bad in [0.0, -1e-4, f64::NAN, f64::INFINITY] {
            assert!(steps_to(0.0, 0.01, bad).unwrap_err().to_string().contains("positive number"), "{bad}");
        }
        assert!(steps_to(0.0, f64::NAN, 1e-4).is_err());
        assert!(steps_to(0.0, 1e4, 1e-6).unwrap_err().to_string().contains("exceed"));
    }
}

//! The paper's figure list: which of Figs. 2–11 is drawn from which run directory, column and
//! event, with which panels and titles. The drawing itself is in [`super::plot`]; the run files
//! are read with [`crate::rundir`].
//!
//! A run directory `DIR` written by `chargran shear` or `chargran field` holds
//!
//! - `DIR/steps.csv`: one row per step with the columns of [`crate::rundir::STEP_COLUMNS`]
//!   (read with `RunData::read`, which leaves out a torn last line, then
//!   `crate::rundir::parse_steps`);
//! - `DIR/events.json`: the plastic events (read with [`crate::rundir::read_events`]), each with
//!   the λ_min series approaching the onset, the saddle-node fit λ = A (γ_P − γ)^β, and the
//!   non-affine displacement u, the softest mode Ψ_min (`.npy`, N × 2) and the last stable
//!   configuration (extended XYZ) relative to `DIR`.
//!
//! | figure | function | content |
//! |---|---|---|
//! | 2 | [`fig02`] | σ^xy, U_elas + U_elec, and \|P\|, P^x, P^y vs γ^xy (shear at E = 0) |
//! | 3 | [`fig03`] | U_elas and U_elec vs γ^xy |
//! | 4 | [`fig04`] | σ^xx, U_elas + U_elec, P^x vs E^x (field ramp at γ = 0) |
//! | 5 | [`fig05`] | σ^xy, U_elas + U_elec, P^x vs γ^xy under a fixed field E^x |
//! | 6, 8, 10 | [`fig06`], [`fig08`], [`fig10`] | λ_min approaching an event, linear and log–log with the fit |
//! | 7, 9, 11 | [`fig07`], [`fig09`], [`fig11`] | u (magenta) and Ψ_min (black) as arrows at the particles |
//!
//! [`write_paper_figures`] draws all of them from the three run directories. Each run's
//! figures are drawn by `write_run_figures` from its `RunData` and a `RunFigures` list
//! (here `PaperRun::figures`; `chargran plot` passes its own, [`super::run_figures`]).

use super::panels;
use super::plot::{
    control_symbols, fig_arrow_field, fig_lambda_approach, fig_observables_vs_control, short, ArrowView,
};
use crate::rundir::{
    read_complete_steps, read_events, read_vector_field, EventRecord, StepColumn, Steps, EVENTS_FILE, STEPS_FILE,
};
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Whether an event has the three finite λ_min points the event figures need.
fn has_lambda_series(e: &EventRecord) -> bool {
    e.analysis.lambda_series.iter().filter(|p| p[0].is_finite() && p[1].is_finite()).count() >= 3
}

/// The event of `candidates` with the largest stress drop at its onset (in the ramp's sense:
/// positive where the event releases the stress the ramp built up; an event whose σ^xy jumps
/// up has a negative one), the first of equal drops; drops not recorded count as the least.
fn largest_drop<'a>(candidates: impl Iterator<Item = &'a EventRecord>) -> Option<&'a EventRecord> {
    let drop = |e: &EventRecord| {
        let d = e.analysis.rearrangement.stress_drop;
        if d.is_finite() {
            d
        } else {
            f64::NEG_INFINITY
        }
    };
    candidates.fold(None, |best: Option<&EventRecord>, e| match best {
        Some(b) if drop(b) >= drop(e) => Some(b),
        _ => Some(e),
    })
}

/// The "typical" event to show in Figs. 6–11: among the events with at least three finite
/// λ_min points, a saddle-node where there is one (the paper's figures show saddle-nodes),
/// the one with the largest stress drop (`largest_drop`); `None` if no event has a λ_min
/// series.
pub fn select_event(events: &[EventRecord]) -> Option<&EventRecord> {
    let any_saddle_node = events.iter().any(|e| has_lambda_series(e) && e.analysis.verdict.saddle_node != Some(false));
    largest_drop(
        events
            .iter()
            .filter(|e| has_lambda_series(e) && (!any_saddle_node || e.analysis.verdict.saddle_node != Some(false))),
    )
}

/// Which event the event figures of a run show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum EventChoice {
    /// The paper's choice, [`select_event`] (`reproduce`).
    Paper,
    /// The largest stress drop among the events with a λ_min series (`plot`'s default).
    LargestDrop,
    /// The event of this index in `events.json` (`plot --event K`).
    Index(usize),
}

// ---------------------------------------------------------------------------------------------
// Figs. 2–5: observables against the control parameter
// ---------------------------------------------------------------------------------------------

/// Axis label of the strain.
const STRAIN_LABEL: &str = "strain γˣʸ";
/// Axis label of the field E^x.
const FIELD_X_LABEL: &str = "field Eˣ [q/d²]";

/// Fig. 2, AQS shear at E = 0: (a) σ^xy, (b) U = U_elas + U_elec (a last value far below the
/// rest drawn at the frame with its value, so that the loading slopes fill the panel), (c) the
/// changes ΔP of |P|, P^x and P^y from the first row (three lines with a legend that gives the
/// start values), against γ^xy; events marked on (a), a red dashed
/// line at each `highlight` strain (the event of Figs. 6–7). Writes `stem.png`, `stem.svg`.
pub fn fig02(stem: &Path, steps: &Steps, highlight: &[f64], not_saddle_node: &[usize]) -> Result<()> {
    fig_observables_vs_control(
        stem,
        steps,
        StepColumn::StrainXy,
        STRAIN_LABEL,
        &[panels::STRESS_XY, panels::ENERGY, panels::POLARIZATION],
        "Fig. 2  AQS shear, E = 0: stress, energy, polarization",
        highlight,
        not_saddle_node,
    )
}

/// Fig. 3, the energy of Fig. 2(b) split: (a) U_elas, (b) U_elec against γ^xy; events
/// marked on both. Writes `stem.png`, `stem.svg`.
pub fn fig03(stem: &Path, steps: &Steps, highlight: &[f64], not_saddle_node: &[usize]) -> Result<()> {
    fig_observables_vs_control(
        stem,
        steps,
        StepColumn::StrainXy,
        STRAIN_LABEL,
        &[panels::ENERGY_ELASTIC, panels::ENERGY_ELECTROSTATIC],
        "Fig. 3  AQS shear, E = 0: elastic and electrostatic energy",
        highlight,
        not_saddle_node,
    )
}

/// Fig. 4, field ramp at γ = 0: (a) σ^xx, (b) U_elas + U_elec, (c) P^x against E^x; events
/// marked on (a), and with a red triangle the steps not flagged as events over which σ^xx jumps
/// (a rearrangement below the event criterion: in the quick paper run E^x = 0.38 → 0.40, where
/// λ_min rises from 5.83 to 6.01 and one particle moves 0.0108 d, against 0.02 d for an event;
/// [`crate::report::plot::Panel::mark_jumps`]). Writes `stem.png`, `stem.svg`.
pub fn fig04(stem: &Path, steps: &Steps, highlight: &[f64], not_saddle_node: &[usize]) -> Result<()> {
    fig_observables_vs_control(
        stem,
        steps,
        StepColumn::FieldX,
        FIELD_X_LABEL,
        &[panels::STRESS_XX, panels::ENERGY, panels::POLARIZATION_X],
        "Fig. 4  field ramp at γ = 0: stress, energy, polarization",
        highlight,
        not_saddle_node,
    )
}

/// Fig. 5, AQS shear under a fixed field E^x (paper: 0.5): (a) σ^xy, (b) U_elas + U_elec,
/// (c) P^x against γ^xy; events marked on (a). Rows of a preceding field ramp (field_x
/// different from the last row's) are left out; the field is quoted in the title.
/// Writes `stem.png`, `stem.svg`.
pub fn fig05(stem: &Path, steps: &Steps, highlight: &[f64], not_saddle_node: &[usize]) -> Result<()> {
    let field = steps.column(StepColumn::FieldX);
    let Some(&e_final) = field.last() else {
        return Err(Error::InvalidState(format!("{}: no rows to plot", steps.path().display())));
    };
    let tol = 1e-9 * e_final.abs().max(1.0);
    let sheared = steps.select_rows(|i| (field[i] - e_final).abs() <= tol);
    fig_observables_vs_control(
        stem,
        &sheared,
        StepColumn::StrainXy,
        STRAIN_LABEL,
        &[panels::STRESS_XY, panels::ENERGY, panels::POLARIZATION_X],
        &format!("Fig. 5  AQS shear at Eˣ = {}: stress, energy, polarization", short(e_final)),
        highlight,
        not_saddle_node,
    )
}

// ---------------------------------------------------------------------------------------------
// Figs. 6, 8, 10: λ_min approaching an event
// ---------------------------------------------------------------------------------------------

/// "   (not a saddle-node: contact opening)" for an event judged not a saddle-node, else "".
pub(crate) fn verdict_note(event: &EventRecord) -> String {
    match (event.analysis.verdict.saddle_node, event.verdict_code_name()) {
        (Some(false), Some(code)) => format!("   (not a saddle-node: {})", code.replace('_', " ")),
        (Some(false), None) => "   (not a saddle-node)".to_string(),
        _ => String::new(),
    }
}

fn lambda_title(fig: u32, what: &str, event: &EventRecord) -> String {
    let symbols = control_symbols(event.analysis.control);
    let verdict = verdict_note(event);
    format!(
        "Fig. {fig}  λ_min before {what} at {} = {}{verdict}",
        symbols.onset,
        short(event.analysis.bracketing.onset)
    )
}

/// Fig. 6: λ_min approaching a plastic event under AQS shear at E = 0 (paper: γ_P ≈ 0.0795,
/// Δγ = 1e-6); see [`fig_lambda_approach`].
pub fn fig06(stem: &Path, event: &EventRecord) -> Result<()> {
    fig_lambda_approach(stem, event, &lambda_title(6, "a shear event", event))
}

/// Fig. 8: λ_min approaching a plastic event of the field ramp (paper: ΔE^x = 1e-4); see
/// [`fig_lambda_approach`].
pub fn fig08(stem: &Path, event: &EventRecord) -> Result<()> {
    fig_lambda_approach(stem, event, &lambda_title(8, "a field-driven event", event))
}

/// Fig. 10: λ_min approaching a plastic event of AQS shear under the field E^x = 0.5 (paper:
/// Δγ = 1e-8); see [`fig_lambda_approach`].
pub fn fig10(stem: &Path, event: &EventRecord) -> Result<()> {
    fig_lambda_approach(stem, event, &lambda_title(10, "a shear event under field", event))
}

// ---------------------------------------------------------------------------------------------
// Figs. 7, 9, 11: the non-affine displacement and the softest mode as arrows
// ---------------------------------------------------------------------------------------------

/// Read the configuration, u and Ψ of `event` (paths relative to the run directory `dir`)
/// and draw [`fig_arrow_field`].
pub(crate) fn fig_event_arrows(
    stem: &Path,
    dir: &Path,
    event: &EventRecord,
    title: &str,
    view: ArrowView,
) -> Result<()> {
    for (key, value) in [("state", &event.files.state), ("u", &event.files.u), ("psi", &event.files.psi)] {
        if value.is_empty() {
            return Err(Error::InvalidState(format!(
                "event at step {} in {}: no '{key}' file recorded",
                event.analysis.step,
                dir.display()
            )));
        }
    }
    let state = crate::io::read_extxyz(&dir.join(&event.files.state))?;
    let u = read_vector_field(&dir.join(&event.files.u), state.n())?;
    let psi = read_vector_field(&dir.join(&event.files.psi), state.n())?;
    fig_arrow_field(stem, &state, &u, &psi, event.analysis.rearrangement.overlap, title, view)
}

fn arrows_title(fig: u32, what: &str, event: &EventRecord) -> String {
    let symbols = control_symbols(event.analysis.control);
    format!("Fig. {fig}  {what}, {} = {}", symbols.onset, short(event.analysis.bracketing.onset))
}

/// Fig. 7: u (magenta) and Ψ_min (black) at the last stable step before a shear event at
/// E = 0 (paper: |u·Ψ| = 0.994, quadrupolar); files of `event` relative to the run directory
/// `dir`. See [`fig_arrow_field`].
pub fn fig07(stem: &Path, dir: &Path, event: &EventRecord, view: ArrowView) -> Result<()> {
    fig_event_arrows(stem, dir, event, &arrows_title(7, "shear event", event), view)
}

/// Fig. 9: u and Ψ_min before a field-driven event (paper: |u·Ψ| = 0.998). See
/// [`fig_arrow_field`].
pub fn fig09(stem: &Path, dir: &Path, event: &EventRecord, view: ArrowView) -> Result<()> {
    fig_event_arrows(stem, dir, event, &arrows_title(9, "field event", event), view)
}

/// Fig. 11: u and Ψ_min before a shear event under the field E^x = 0.5 (paper:
/// |u·Ψ| = 0.999). See [`fig_arrow_field`].
pub fn fig11(stem: &Path, dir: &Path, event: &EventRecord, view: ArrowView) -> Result<()> {
    fig_event_arrows(stem, dir, event, &arrows_title(11, "shear event under field", event), view)
}

// ---------------------------------------------------------------------------------------------
// All of them
// ---------------------------------------------------------------------------------------------

/// The paper's runs that figures are drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum PaperRun {
    /// AQS shear at E = 0: Figs. 2, 3, 6, 7.
    Shear,
    /// The field ramp at γ = 0: Figs. 4, 8, 9.
    Field,
    /// AQS shear under the field E^x = 0.5: Figs. 5, 10, 11.
    ShearUnderField,
}

/// A figure of a run's `steps.csv` against its control: draws `stem.png` and `stem.svg` from
/// the table, the control values to mark with red dashed lines (the onset of the chosen event)
/// and the steps of events judged not saddle-nodes (circled).
pub(crate) type StepsFigureFn<'a> = Box<dyn Fn(&Path, &Steps, &[f64], &[usize]) -> Result<()> + 'a>;
/// A figure of λ_min approaching an event: draws `stem.png` and `stem.svg` from its record.
pub(crate) type LambdaFigureFn<'a> = Box<dyn Fn(&Path, &EventRecord) -> Result<()> + 'a>;
/// A figure of u and Ψ_min of an event: draws `stem.png` and `stem.svg` from its record and
/// the files it names relative to the run directory.
pub(crate) type ArrowFigureFn<'a> = Box<dyn Fn(&Path, &Path, &EventRecord, ArrowView) -> Result<()> + 'a>;

/// The figures drawn from one run directory: file stems (relative to the output folder) and
/// the functions that draw them. The event figures are drawn for the run's chosen event
/// ([`RunData::chosen_event`]) only, and only where there is one.
pub(crate) struct RunFigures<'a> {
    /// Figures of `steps.csv` against the control.
    pub steps: Vec<(String, StepsFigureFn<'a>)>,
    /// λ_min approaching the chosen event.
    pub lambda: Option<(String, LambdaFigureFn<'a>)>,
    /// u and Ψ_min of the chosen event.
    pub arrows: Option<(String, ArrowFigureFn<'a>)>,
}

impl PaperRun {
    /// The paper's figures of this run.
    pub(crate) fn figures(self) -> RunFigures<'static> {
        type PaperStepsFigure = fn(&Path, &Steps, &[f64], &[usize]) -> Result<()>;
        fn steps(list: &[(&str, PaperStepsFigure)]) -> Vec<(String, StepsFigureFn<'static>)> {
            list.iter().map(|&(name, f)| (name.to_string(), Box::new(f) as StepsFigureFn)).collect()
        }
        fn lambda(name: &str, f: fn(&Path, &EventRecord) -> Result<()>) -> Option<(String, LambdaFigureFn<'static>)> {
            Some((name.to_string(), Box::new(f)))
        }
        fn arrows(
            name: &str,
            f: fn(&Path, &Path, &EventRecord, ArrowView) -> Result<()>,
        ) -> Option<(String, ArrowFigureFn<'static>)> {
            Some((name.to_string(), Box::new(f)))
        }
        match self {
            PaperRun::Shear => RunFigures {
                steps: steps(&[
                    ("fig02_stress_energy_polarization", fig02),
                    ("fig03_elastic_electrostatic_energy", fig03),
                ]),
                lambda: lambda("fig06_lambda_shear", fig06),
                arrows: arrows("fig07_nonaffine_shear", fig07),
            },
            PaperRun::Field => RunFigures {
                steps: steps(&[("fig04_field_stress_energy_polarization", fig04)]),
                lambda: lambda("fig08_lambda_field", fig08),
                arrows: arrows("fig09_nonaffine_field", fig09),
            },
            PaperRun::ShearUnderField => RunFigures {
                steps: steps(&[("fig05_shear_under_field", fig05)]),
                lambda: lambda("fig10_lambda_shear_under_field", fig10),
                arrows: arrows("fig11_nonaffine_shear_under_field", fig11),
            },
        }
    }
}

/// What the figures of a run directory are drawn from: its `steps.csv` and `events.json`, read
/// once.
#[derive(Debug, Clone)]
pub(crate) struct RunData {
    /// The run directory.
    pub dir: PathBuf,
    /// The rows of `steps.csv`.
    pub steps: Steps,
    /// The records of `events.json` (none where the file is absent).
    pub events: Vec<EventRecord>,
    /// The line of `steps.csv` left out because it does not end in a newline: a row being
    /// appended while the file was read, or torn by a kill (the writer ends every row with one).
    pub torn_line: Option<usize>,
    /// The event the event figures show.
    pub choice: EventChoice,
}

impl RunData {
    /// Read `DIR/steps.csv` and, where it exists, `DIR/events.json`. A last line without its
    /// newline is left out ([`RunData::torn_line`]); any other fault of the table is an error
    /// naming the file and the line ([`crate::rundir::parse_steps`]).
    pub(crate) fn read(dir: &Path) -> Result<RunData> {
        let (steps, torn_line) = read_complete_steps(&dir.join(STEPS_FILE))?;
        let events_path = dir.join(EVENTS_FILE);
        let events = if events_path.exists() { read_events(&events_path)? } else { Vec::new() };
        Ok(RunData { dir: dir.to_path_buf(), steps, events, torn_line, choice: EventChoice::Paper })
    }

    /// The event the event figures show ([`RunData::choice`]) and its index in `events.json`;
    /// `None` where no event (or not the one asked for) has a λ_min series.
    pub(crate) fn chosen_event(&self) -> Option<(usize, &EventRecord)> {
        let chosen = match self.choice {
            EventChoice::Paper => select_event(&self.events)?,
            EventChoice::LargestDrop => largest_drop(self.events.iter().filter(|e| has_lambda_series(e)))?,
            EventChoice::Index(i) => self.events.get(i).filter(|e| has_lambda_series(e))?,
        };
        self.events.iter().position(|e| std::ptr::eq(e, chosen)).map(|i| (i, chosen))
    }

    /// The steps of the events judged not saddle-nodes (circled on the figures of steps.csv).
    pub(crate) fn not_saddle_node_steps(&self) -> Vec<usize> {
        self.events.iter().filter(|e| e.analysis.verdict.saddle_node == Some(false)).map(|e| e.analysis.step).collect()
    }
}

/// Draw the figures of one run into `out_dir`: each figure of `steps.csv` with the onset of the
/// chosen event ([`RunData::chosen_event`]) marked and the events judged not saddle-nodes
/// circled, then the λ_min and arrow figures of the chosen event where there is one. Returns
/// the stems written (each with `.png` and `.svg`).
pub(crate) fn write_run_figures(
    out_dir: &Path,
    run: &RunData,
    figures: &RunFigures,
    view: ArrowView,
) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let chosen = run.chosen_event().map(|(_, e)| e);
    let highlight: Vec<f64> = chosen.map(|e| e.analysis.bracketing.onset).into_iter().collect();
    let not_saddle_node = run.not_saddle_node_steps();
    for (name, f) in &figures.steps {
        let stem = out_dir.join(name);
        f(&stem, &run.steps, &highlight, &not_saddle_node)?;
        written.push(stem);
    }
    if let Some(event) = chosen {
        if let Some((name, f)) = &figures.lambda {
            let stem = out_dir.join(name);
            f(&stem, event)?;
            written.push(stem);
        }
        if let Some((name, f)) = &figures.arrows {
            let stem = out_dir.join(name);
            f(&stem, &run.dir, event, view)?;
            written.push(stem);
        }
    }
    Ok(written)
}

/// Draw Figs. 2–11 into `out_dir` from the run directories of the three protocols (each
/// optional: a missing run skips its figures): `shear` (E = 0: Figs. 2, 3, 6, 7), `field`
/// (field ramp: Figs. 4, 8, 9) and `shear_field` (shear at E^x = 0.5: Figs. 5, 10, 11); see
/// `write_figures_of`. Returns the stems written (each with `.png` and `.svg`).
pub fn write_paper_figures(
    out_dir: &Path,
    shear: Option<&Path>,
    field: Option<&Path>,
    shear_field: Option<&Path>,
    view: ArrowView,
) -> Result<Vec<PathBuf>> {
    let runs: Vec<(PaperRun, &Path)> =
        [(PaperRun::Shear, shear), (PaperRun::Field, field), (PaperRun::ShearUnderField, shear_field)]
            .into_iter()
            .filter_map(|(run, dir)| Some((run, dir?)))
            .collect();
    write_figures_of(out_dir, &runs, view)
}

/// Draw the figures of each (run, directory) into `out_dir` with [`write_run_figures`] and the
/// run's [`PaperRun::figures`]. The event of Figs. 6–11 is [`select_event`]'s choice; its
/// onset is marked on Figs. 2–5, and events judged not saddle-nodes are circled there. Returns
/// the stems written (each with `.png` and `.svg`).
pub(crate) fn write_figures_of(out_dir: &Path, runs: &[(PaperRun, &Path)], view: ArrowView) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for &(run, dir) in runs {
        written.extend(write_run_figures(out_dir, &RunData::read(dir)?, &run.figures(), view)?);
    }
    Ok(written)
}

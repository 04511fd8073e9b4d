//! `study collect` (docs/studies.md, "Studies"): the units' results gathered into `DIR/summary/`:
//!
//! - `units.csv`: a row per unit: its parameters, its outcome (and, where a ramp found no
//!   stable state, the protocol, the control value there and the last stable value), its event
//!   counts (detected: the steps its ramps flag in `steps.csv`; analysed: those in
//!   `events.json`), the mean and median stress drop of its analysed events, and the moduli at
//!   the study's `moduli_at` values: from H⁺, and the relaxed central-difference slopes with
//!   their worst relative difference from H⁺ and the Maxwell residual (read from the units'
//!   moduli files, which the units wrote: nothing is measured here);
//! - `events.csv`: a row per detected event of every unit, with the unit's parameters, its step,
//!   the control there and the stress drop over the step, and for an analysed event its onset,
//!   exponent, overlaps, drops and verdict (from each ramp's `events.json`);
//! - `summary.md`: the counts, and per set of swept values the mean ± standard error over the
//!   seeds of the breakdown value, the event counts, the stress drops and the moduli (μ and
//!   χˣˣ, H⁺ and relaxed).
//!
//! Everything written is a function of the run directories alone (no wall times), so a study
//! that was interrupted and resumed collects to the same bytes as one that was not.

use super::expand::{ResolvedStudy, Unit};
use super::run::{
    moduli_file_name, protocol_dir_name, read_moduli_file, read_outcome, unit_dir, unit_state, ModuliPoint, UnitState,
};
use crate::io::write_text;
use crate::moduli::Moduli;
use crate::numerical::NumericReport;
use crate::rundir::{read_events, EventRecord, StepColumn};
use crate::{Error, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The moduli columns measured at one control value (`protocol[k].at_C.NAME`), read from a
/// point of the unit's moduli file ([`moduli_values`]): H⁺ (`inspect --moduli`'s keys), then
/// the relaxed slopes (`inspect --numeric`'s), the largest relative difference between the two
/// and the residual of the Maxwell relation e = P^y + E^x χ^{yx} − Σ among the relaxed slopes.
const MODULI_COLUMNS: [&str; 13] = [
    "mu",
    "chi_xx",
    "chi_yy",
    "sigma",
    "e",
    "lambda_min",
    "relaxed.mu",
    "relaxed.chi_xx",
    "relaxed.chi_yy",
    "relaxed.sigma",
    "relaxed.e",
    "relaxed.worst_rel_diff",
    "relaxed.maxwell_residual",
];

/// The values of [`MODULI_COLUMNS`] at a point of a moduli file; NaN where the measurement
/// failed (`null`).
fn moduli_values(point: &ModuliPoint) -> Vec<f64> {
    let hplus = |f: fn(&Moduli) -> f64| point.hplus.as_ref().map_or(f64::NAN, f);
    let relaxed = |f: fn(&NumericReport) -> f64| point.relaxed.as_ref().map_or(f64::NAN, f);
    vec![
        hplus(|m| m.shear_modulus),
        hplus(|m| m.chi.xx),
        hplus(|m| m.chi.yy),
        hplus(|m| m.piezo.total),
        hplus(|m| m.electrostriction),
        hplus(|m| m.lambda_min),
        relaxed(|r| r.shear_modulus),
        relaxed(|r| r.chi.xx),
        relaxed(|r| r.chi.yy),
        relaxed(|r| r.piezo.total),
        relaxed(|r| r.electrostriction),
        point.worst_rel_diff,
        relaxed(|r| r.maxwell.residual),
    ]
}

/// The points of a unit's moduli file: (the `moduli_at` value, the values of
/// [`MODULI_COLUMNS`]). A `null` reads as NaN (a measurement that failed, a NaN written); a
/// missing key or a number of the wrong type is an error naming the file and the key
/// ([`read_moduli_file`]).
fn read_moduli_points(path: &Path) -> Result<Vec<(f64, Vec<f64>)>> {
    let file = read_moduli_file(path)?;
    Ok(file.points.iter().map(|point| (point.at, moduli_values(point))).collect())
}

/// A number for a CSV cell: shortest round trip, empty for NaN.
fn cell(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else {
        format!("{v:?}")
    }
}

/// The parameter columns of a unit (header names and values).
fn parameters(unit: &Unit) -> Vec<(String, String)> {
    let p = &unit.packing;
    let mut cols: Vec<(String, String)> = unit.chain.iter().map(|c| ("chain".to_string(), c.clone())).collect();
    cols.extend([
        ("packing.n".to_string(), p.n.to_string()),
        ("packing.phi".into(), cell(p.phi)),
        ("packing.seed".into(), p.seed.to_string()),
        ("packing.kn".into(), cell(p.kn)),
        ("packing.alpha".into(), cell(p.alpha)),
        ("packing.rc".into(), cell(p.rc)),
        ("packing.l_in".into(), cell(p.l_in)),
        ("packing.dphi".into(), cell(p.dphi)),
    ]);
    for (k, q) in unit.protocol.iter().enumerate() {
        let key = |s: &str| format!("protocol[{}].{s}", k + 1);
        cols.push((key("kind"), q.kind.name().to_string()));
        cols.push((key("direction"), q.direction.name().to_string()));
        cols.push((key("to"), cell(q.to)));
        cols.push((key("step"), cell(q.step)));
        cols.push((key("field"), q.field.map(cell).unwrap_or_default()));
        cols.push((key("tol"), cell(q.tol)));
    }
    cols
}

/// The parameter columns of the study's units: their union in order of first appearance (the
/// units of different chains have different protocols).
fn parameter_columns(study: &ResolvedStudy) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for u in &study.unit {
        for (name, _) in parameters(u) {
            if !names.contains(&name) {
                names.push(name);
            }
        }
    }
    names
}

/// A unit's values in the columns `header` (empty where the unit has no such parameter).
fn parameter_row(header: &[String], unit: &Unit) -> Vec<String> {
    let cols = parameters(unit);
    header.iter().map(|h| cols.iter().find(|c| &c.0 == h).map(|c| c.1.clone()).unwrap_or_default()).collect()
}

/// Mean of the finite values (NaN where none).
fn mean(v: &[f64]) -> f64 {
    let f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if f.is_empty() {
        f64::NAN
    } else {
        f.iter().sum::<f64>() / f.len() as f64
    }
}

/// Median of the finite values (NaN where none).
fn median(v: &[f64]) -> f64 {
    let mut f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if f.is_empty() {
        return f64::NAN;
    }
    f.sort_by(f64::total_cmp);
    let m = f.len() / 2;
    if f.len() % 2 == 1 {
        f[m]
    } else {
        0.5 * (f[m - 1] + f[m])
    }
}

/// Mean and standard error of the finite values, and their count.
fn mean_se(v: &[f64]) -> (f64, f64, usize) {
    let f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    let n = f.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    let m = f.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (m, f64::NAN, n);
    }
    let var = f.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1) as f64;
    (m, (var / n as f64).sqrt(), n)
}

/// `v` to 4 significant figures: a decimal between 10⁻³ and 10⁵ (`0.001234`, `3.5`, `1756`),
/// else with an exponent (`7.012e-4`); trailing zeros of a decimal kept (they are significant).
fn significant(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    if (1e-3..1e5).contains(&a) {
        let decimals = (3 - a.log10().floor() as i32).max(0) as usize;
        format!("{v:.decimals$}")
    } else {
        format!("{v:.3e}")
    }
}

/// `mean ± se (n)` for summary.md: the mean to 4 significant figures ([`significant`]), the
/// standard error to 3.
fn show(v: &[f64]) -> String {
    match mean_se(v) {
        (_, _, 0) => "—".into(),
        (m, se, n) if se.is_nan() => format!("{} (n = {n})", significant(m)),
        (m, se, n) => format!("{} ± {se:.2e} (n = {n})", significant(m)),
    }
}

/// An event a ramp detected: a step flagged in its `steps.csv` (with `events = false`, or past
/// `analyse_first`, a ramp detects and flags events without analysing them).
struct DetectedEvent {
    /// The protocol (1-based).
    protocol: usize,
    /// The step that ended at the event.
    step: usize,
    /// The control's value at that step.
    value: f64,
    /// s·(σ^xy(step − 1) − σ^xy(step)), s the sign of the ramp's step: the stress released over
    /// the whole step (loading included), the drop every detected event has; an analysed
    /// event's `stress_drop` is the drop at its onset.
    step_stress_drop: f64,
    /// Its index among the protocol's analysed events (`events.json`, `event_NNN` files), where
    /// it was analysed.
    analysed: Option<usize>,
}

/// One unit's results.
struct UnitResults {
    state: UnitState,
    /// The analysed events (`events.json`), with their protocol (1-based).
    events: Vec<(usize, EventRecord)>,
    /// Analysed events per protocol.
    events_per_protocol: Vec<usize>,
    /// Every detected event, analysed or not, in protocol and step order.
    detected: Vec<DetectedEvent>,
    /// Detected events per protocol.
    detected_per_protocol: Vec<usize>,
    /// (column name, value) of the moduli.
    moduli: Vec<(String, f64)>,
    /// The strain its shear protocols traversed, |Δγ| times their steps written (0 where the
    /// chain has no shear).
    strain_sheared: f64,
    /// The events detected in its shear protocols.
    shear_events: usize,
}

impl UnitResults {
    /// Detected events per unit strain of shear (NaN where the unit has sheared no step).
    fn events_per_strain(&self) -> f64 {
        if self.strain_sheared > 0.0 {
            self.shear_events as f64 / self.strain_sheared
        } else {
            f64::NAN
        }
    }

    /// The analysed events that are saddle-nodes.
    fn saddle_nodes(&self) -> impl Iterator<Item = &EventRecord> {
        self.events.iter().map(|e| &e.1).filter(|e| e.analysis.verdict.saddle_node == Some(true))
    }

    /// The share of saddle-nodes among the analysed events (NaN where none was analysed).
    fn saddle_node_share(&self) -> f64 {
        if self.events.is_empty() {
            f64::NAN
        } else {
            self.saddle_nodes().count() as f64 / self.events.len() as f64
        }
    }
}

/// The fitted exponent β of each saddle-node among `events`.
fn saddle_node_exponents<'a>(events: impl Iterator<Item = &'a EventRecord>) -> Vec<f64> {
    events
        .filter(|e| e.analysis.verdict.saddle_node == Some(true))
        .filter_map(|e| e.analysis.fit.map(|f| f.exponent))
        .collect()
}

/// The moduli column names of protocol `k` of the study's units (they are the same for every
/// unit: the steps that land on `moduli_at` follow from the parameters).
fn moduli_names(k: usize, at: f64) -> Vec<String> {
    MODULI_COLUMNS.iter().map(|c| format!("protocol[{}].at_{at}.{c}", k + 1)).collect()
}

/// The H⁺ μ and χˣˣ columns of the summary and its figures, each with its relaxed-slope
/// counterpart (`protocol[2].at_0.001.mu`, `protocol[2].at_0.001.relaxed.mu`).
fn headline_moduli(moduli_header: &[String]) -> Vec<(&String, String)> {
    moduli_header
        .iter()
        .filter(|h| !h.contains(".relaxed.") && (h.ends_with(".mu") || h.ends_with(".chi_xx")))
        .map(|h| {
            let (place, symbol) = h.rsplit_once('.').unwrap_or((h, ""));
            (h, format!("{place}.relaxed.{symbol}"))
        })
        .collect()
}

fn unit_results(dir: &Path, study: &ResolvedStudy, unit: &Unit) -> Result<UnitResults> {
    let mut state = unit_state(dir, study, unit)?;
    let udir = unit_dir(dir, unit);
    let mut events = Vec::new();
    let mut events_per_protocol = Vec::new();
    let mut detected = Vec::new();
    let mut detected_per_protocol = Vec::new();
    let mut moduli = Vec::new();
    let (mut strain_sheared, mut shear_events) = (0.0, 0);
    for (k, p) in unit.protocol.iter().enumerate() {
        let pdir = udir.join(protocol_dir_name(k, p));
        let path = pdir.join(crate::rundir::EVENTS_FILE);
        let list = if path.exists() { read_events(&path)? } else { Vec::new() };
        let (found, rows) = detected_events(&pdir, k + 1, p, &list)?;
        // A finished ramp's steps.csv holds its every step (row 0 the start): fewer rows are
        // results lost since.
        if let UnitState::Done(o) = &state {
            if pdir.join("final.xyz").is_file() && rows != p.steps + 1 {
                let missing = vec![format!(
                    "{}/{}: rows of steps 0..={} (it holds {rows} complete rows)",
                    protocol_dir_name(k, p),
                    crate::rundir::STEPS_FILE,
                    p.steps
                )];
                state = UnitState::Damaged { outcome: o.clone(), missing };
            }
        }
        detected_per_protocol.push(found.len());
        if p.control() == crate::control::Control::StrainXy {
            strain_sheared += rows.saturating_sub(1) as f64 * p.signed_step().abs();
            shear_events += found.len();
        }
        detected.extend(found);
        events_per_protocol.push(list.len());
        events.extend(list.into_iter().map(|e| (k + 1, e)));
        // What the unit measured (absent until the protocol's ramp has finished or stopped).
        let file = udir.join(moduli_file_name(k, p));
        let points = if file.exists() { read_moduli_points(&file)? } else { Vec::new() };
        for &at in p.moduli_at(&study.analysis) {
            // The values the ramp's steps land on (where the run wrote a snapshot).
            if super::run::moduli_steps(&[at], p.start, p.signed_step(), p.steps).is_empty() {
                continue;
            }
            let names = moduli_names(k, at);
            let values = match points.iter().find(|(a, _)| a.to_bits() == at.to_bits()) {
                Some((_, values)) => values.clone(),
                None => vec![f64::NAN; MODULI_COLUMNS.len()],
            };
            moduli.extend(names.into_iter().zip(values));
        }
    }
    Ok(UnitResults {
        state,
        events,
        events_per_protocol,
        detected,
        detected_per_protocol,
        moduli,
        strain_sheared,
        shear_events,
    })
}

/// The events of one ramp (protocol `k`, 1-based, in `pdir`): the steps its `steps.csv` flags
/// (a row still being written left out), each matched with its analysis in `analysed` by step,
/// and any analysed event whose row is not written yet (an analysis is recorded before its
/// step's row). None where the ramp has not started. Also the number of complete rows.
fn detected_events(
    pdir: &Path,
    k: usize,
    p: &super::expand::ProtocolParams,
    analysed: &[EventRecord],
) -> Result<(Vec<DetectedEvent>, usize)> {
    let path = pdir.join(crate::rundir::STEPS_FILE);
    if !path.exists() {
        return Ok((Vec::new(), 0));
    }
    let (steps, _) = crate::rundir::read_complete_steps(&path)?;
    let control = p.control();
    let values = steps.column(StepColumn::of_control(control));
    let stress = steps.column(StepColumn::StressXy);
    let sense = p.signed_step().signum();
    let rows = steps.rows();
    let index_of = |step: usize| analysed.iter().position(|e| e.analysis.step == step);
    let mut out = Vec::new();
    for i in steps.event_rows() {
        let step = rows[i].step;
        let step_stress_drop = if i > 0 { sense * (stress[i - 1] - stress[i]) } else { f64::NAN };
        out.push(DetectedEvent { protocol: k, step, value: values[i], step_stress_drop, analysed: index_of(step) });
    }
    for (j, e) in analysed.iter().enumerate() {
        if !out.iter().any(|d| d.step == e.analysis.step) {
            let value = p.start + e.analysis.step as f64 * p.signed_step();
            out.push(DetectedEvent {
                protocol: k,
                step: e.analysis.step,
                value,
                step_stress_drop: f64::NAN,
                analysed: Some(j),
            });
        }
    }
    out.sort_by_key(|d| d.step);
    Ok((out, rows.len()))
}

/// A unit's modulus in column `name` (NaN where it has none).
fn modulus(r: &UnitResults, name: &str) -> f64 {
    r.moduli.iter().find(|m| m.0 == name).map(|m| m.1).unwrap_or(f64::NAN)
}

/// A quantity against a swept parameter: at each of its values, the mean, the standard error
/// and the count over the units done there (the seeds, and the other swept values pooled).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Series {
    /// The swept key (`packing.kn`).
    pub key: String,
    /// The swept parameter in words with its unit, for the x axis (`K_n [q²/d⁴]`).
    pub key_label: String,
    /// The quantity in words, where measured, for the title (`shear modulus μ in shear at
    /// γ = 0.001`).
    pub quantity: String,
    /// The quantity's symbol and unit, for the y axis (`μ [q²/d³]`).
    pub axis: String,
    /// A short name for file names (`breakdown`, `events`, `mean_stress_drop`, a moduli column).
    pub slug: String,
    /// (value, mean, standard error) in ascending value.
    pub points: Vec<(f64, f64, f64)>,
}

/// What `collect` gathered: the files it wrote and the data of the summary's figures.
#[derive(Debug, Clone, Default)]
pub(crate) struct Collected {
    /// The files written.
    pub written: Vec<PathBuf>,
    /// Each quantity against each swept parameter.
    pub series: Vec<Series>,
    /// Every analysed event's stress drop at its onset.
    pub stress_drops: Vec<f64>,
    /// Every analysed event's fitted exponent β.
    pub exponents: Vec<f64>,
    /// Every analysed event's overlap |u · Ψ_min|.
    pub overlaps: Vec<f64>,
    /// Per parameter set (where the study has more than one): its swept values in words
    /// (`N = 4000`) and its analysed events' stress drops at their onsets.
    pub stress_drops_by_set: Vec<(String, Vec<f64>)>,
}

/// The name of a protocol (its `name`, else its kind) and the symbol of its control.
fn protocol_words(
    name: Option<&str>,
    kind: crate::control::Protocol,
    control: crate::control::Control,
) -> (String, &'static str) {
    let symbol = match control {
        crate::control::Control::StrainXy => "γ",
        crate::control::Control::FieldX => "Eˣ",
        crate::control::Control::FieldY => "Eʸ",
    };
    (name.map_or_else(|| kind.name().to_string(), str::to_string), symbol)
}

/// Where a moduli column is measured, in words: `protocol[2].at_0.001` → "in shear_field at
/// γ = 0.001" (the protocol by its `name`, of the first unit that has it).
fn measured_where(study: &ResolvedStudy, place: &str) -> String {
    let Some((protocol, at)) = place.split_once(".at_") else { return format!("at {place}") };
    let k: Option<usize> =
        protocol.strip_prefix("protocol[").and_then(|r| r.strip_suffix(']')).and_then(|k| k.parse().ok());
    let p = k.and_then(|k| study.unit.iter().find_map(|u| u.protocol.get(k.checked_sub(1)?)));
    match p {
        Some(p) => {
            let (name, symbol) = protocol_words(p.name.as_deref(), p.kind, p.control());
            let unit = if symbol == "γ" { "" } else { " q/d²" };
            format!("in {name} at {symbol} = {at}{unit}")
        }
        None => format!("in {protocol} at {at}"),
    }
}

/// A swept key in words with its unit (MODEL.md's units), for an axis: `packing.kn` →
/// "K_n [q²/d⁴]", `protocol[1].to` → "γ at the end of shear" (the protocol by its `name`).
pub(crate) fn parameter_label(study: &ResolvedStudy, key: &str) -> String {
    let packing = [
        ("packing.n", "number of particles N"),
        ("packing.phi", "packing fraction φ"),
        ("packing.kn", "K_n [q²/d⁴]"),
        ("packing.alpha", "α [1/d]"),
        ("packing.rc", "R_c [d]"),
        ("packing.l_in", "initial box side L_in [d]"),
        ("packing.dphi", "compression step dφ"),
    ];
    if let Some((_, label)) = packing.iter().find(|(k, _)| *k == key) {
        return label.to_string();
    }
    let sweeps = study.protocol.iter().chain(study.chain.iter().flat_map(|c| c.protocol.iter()));
    let Some((p, field)) = sweeps.filter_map(|p| Some((p, key.strip_prefix(&format!("{}.", p.key))?))).next() else {
        return key.to_string();
    };
    let control = crate::control::Control::of(p.kind, p.direction);
    let (name, symbol) = protocol_words(p.name.as_deref(), p.kind, control);
    let unit = if symbol == "γ" { "" } else { " [q/d²]" };
    match field {
        "to" => format!("{symbol}{unit} at the end of {name}"),
        "step" => format!("step Δ{symbol}{unit} of {name}"),
        "field" => format!("field Eˣ [q/d²] during {name}")
            .replace('ˣ', if p.direction == crate::control::Direction::Y { "ʸ" } else { "ˣ" }),
        "tol" => format!("force tolerance [q²/d²] of {name}"),
        _ => format!("{field} of {name}"),
    }
}

/// A quantity of the summary's figures: its words (title), its symbol and unit (y axis), its
/// slug (file name) and its value for a unit.
type Quantity<'a> = (String, String, String, Box<dyn Fn(&UnitResults) -> f64 + 'a>);

/// The quantities of the summary's figures: the breakdown value, the events, the mean stress
/// drop and the headline H⁺ moduli.
fn quantities<'a>(study: &ResolvedStudy, moduli_header: &'a [String]) -> Vec<Quantity<'a>> {
    let mut quantities: Vec<Quantity> = vec![
        (
            "control value with no stable state (stopped units)".into(),
            "no stable state at".into(),
            "breakdown".into(),
            Box::new(|r: &UnitResults| match &r.state {
                UnitState::Done(o) if o.is_stopped() => o.value.unwrap_or(f64::NAN),
                _ => f64::NAN,
            }),
        ),
        (
            "events per unit".into(),
            "events per unit".into(),
            "events".into(),
            Box::new(|r: &UnitResults| r.detected.len() as f64),
        ),
        (
            "detected events per unit strain of shear".into(),
            "events per unit strain".into(),
            "events_per_strain".into(),
            Box::new(UnitResults::events_per_strain),
        ),
        (
            "share of saddle-nodes among the analysed events".into(),
            "saddle-nodes / analysed events".into(),
            "saddle_node_share".into(),
            Box::new(UnitResults::saddle_node_share),
        ),
        (
            "mean exponent β of the saddle-nodes".into(),
            "β of λ_min ∝ (c_P − c)^β".into(),
            "saddle_node_exponent".into(),
            Box::new(|r: &UnitResults| mean(&saddle_node_exponents(r.events.iter().map(|e| &e.1)))),
        ),
        (
            "mean stress drop of the analysed events".into(),
            "mean stress drop Δσˣʸ [q²/d³]".into(),
            "mean_stress_drop".into(),
            Box::new(|r: &UnitResults| {
                mean(&r.events.iter().map(|e| e.1.analysis.rearrangement.stress_drop).collect::<Vec<_>>())
            }),
        ),
    ];
    // The figures show the H⁺ moduli (the relaxed slopes are in units.csv and summary.md).
    for (h, _) in headline_moduli(moduli_header) {
        let name = h.clone();
        // "protocol[2].at_0.001.mu" → "shear modulus μ in shear_field at γ = 0.001", "μ [q²/d³]"
        let (place, symbol) = h.rsplit_once('.').unwrap_or((h, ""));
        let (words, axis) =
            if symbol == "mu" { ("shear modulus μ", "μ [q²/d³]") } else { ("polarizability χˣˣ", "χˣˣ [d]") };
        let label = format!("{words} {}", measured_where(study, place));
        quantities.push((
            label,
            axis.into(),
            h.replace(['[', ']'], "").replace('.', "_"),
            Box::new(move |r: &UnitResults| modulus(r, &name)),
        ));
    }
    quantities
}

fn series(study: &ResolvedStudy, results: &[UnitResults], moduli_header: &[String]) -> Vec<Series> {
    let mut out = Vec::new();
    let quantities = quantities(study, moduli_header);
    for key in study.swept_keys() {
        let mut values: Vec<f64> =
            study.unit.iter().filter_map(|u| u.swept.iter().find(|(k, _)| *k == key).map(|x| x.1)).collect();
        values.sort_by(f64::total_cmp);
        values.dedup_by(|a, b| a.to_bits() == b.to_bits());
        let key_label = parameter_label(study, &key);
        for (quantity, axis, slug, f) in &quantities {
            let points: Vec<(f64, f64, f64)> = values
                .iter()
                .map(|&v| {
                    let at: Vec<f64> = study
                        .unit
                        .iter()
                        .zip(results)
                        .filter(|(u, r)| {
                            matches!(r.state, UnitState::Done(_))
                                && u.swept.iter().any(|(k, x)| *k == key && x.to_bits() == v.to_bits())
                        })
                        .map(|(_, r)| f(r))
                        .collect();
                    let (m, se, _) = mean_se(&at);
                    (v, m, se)
                })
                .collect();
            if points.iter().any(|p| p.1.is_finite()) {
                out.push(Series {
                    key: key.clone(),
                    key_label: key_label.clone(),
                    quantity: quantity.clone(),
                    axis: axis.clone(),
                    slug: slug.clone(),
                    points,
                });
            }
        }
    }
    out
}

/// Gather the results of the study in `dir` into `DIR/summary/`.
pub(crate) fn collect(dir: &Path, study: &ResolvedStudy) -> Result<Collected> {
    let mut results = Vec::new();
    for unit in &study.unit {
        results.push(unit_results(dir, study, unit)?);
    }
    refuse_damaged_units(dir, study, &results)?;
    let out = dir.join("summary");
    std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, e))?;

    let parameter_header = parameter_columns(study);
    let moduli_header = moduli_columns(&results);
    let units_path = out.join("units.csv");
    write_text(&units_path, &units_csv(dir, study, &results, &parameter_header, &moduli_header)?)?;
    let events_path = out.join("events.csv");
    write_text(&events_path, &events_csv(study, &results, &parameter_header))?;
    let md_path = out.join("summary.md");
    write_text(&md_path, &summary_markdown(study, &results, &moduli_header))?;
    let all = || results.iter().flat_map(|r| r.events.iter().map(|e| &e.1));
    Ok(Collected {
        written: vec![units_path, events_path, md_path],
        series: series(study, &results, &moduli_header),
        stress_drops: all().map(|e| e.analysis.rearrangement.stress_drop).collect(),
        exponents: all().map(|e| e.analysis.fit.map_or(f64::NAN, |f| f.exponent)).collect(),
        overlaps: all().map(|e| e.analysis.rearrangement.overlap).collect(),
        stress_drops_by_set: stress_drops_by_set(study, &results),
    })
}

/// A done unit whose files were deleted would count fewer events and shift the means: a study
/// with such a unit is refused, not summarized (the error names the first ten and what they lack).
fn refuse_damaged_units(dir: &Path, study: &ResolvedStudy, results: &[UnitResults]) -> Result<()> {
    let damaged: Vec<String> = study
        .unit
        .iter()
        .zip(results)
        .filter_map(|(u, r)| match &r.state {
            UnitState::Damaged { missing, .. } => Some(format!("units/{}: {}", u.name, missing.join(", "))),
            _ => None,
        })
        .collect();
    if !damaged.is_empty() {
        let shown = damaged.iter().take(10).cloned().collect::<Vec<_>>().join("; ");
        let more = if damaged.len() > 10 { format!("; and {} more", damaged.len() - 10) } else { String::new() };
        return Err(Error::in_file(
            dir,
            format!(
                "{} done unit(s) lack results their outcome.json promises ({shown}{more}): the summary would count \
                 fewer events; restore the files, or remove the unit's directory and run the study again to \
                 recompute it",
                damaged.len()
            ),
        ));
    }
    Ok(())
}

/// The union of the units' moduli columns, in the order first met (units with other steps land
/// on other values).
fn moduli_columns(results: &[UnitResults]) -> Vec<String> {
    let mut moduli_header: Vec<String> = Vec::new();
    for r in results {
        for (name, _) in &r.moduli {
            if !moduli_header.contains(name) {
                moduli_header.push(name.clone());
            }
        }
    }
    moduli_header
}

/// `units.csv`: a header, then a row per unit ([`unit_row`]).
fn units_csv(
    dir: &Path,
    study: &ResolvedStudy,
    results: &[UnitResults],
    parameter_header: &[String],
    moduli_header: &[String],
) -> Result<String> {
    let mut units_csv = String::new();
    let n_protocols = study.unit.iter().map(|u| u.protocol.len()).max().unwrap_or(0);
    units_csv += &units_header(parameter_header, n_protocols, moduli_header).join(",");
    units_csv += "\n";
    for (unit, r) in study.unit.iter().zip(results) {
        units_csv += &unit_row(dir, unit, r, parameter_header, n_protocols, moduli_header)?.join(",");
        units_csv += "\n";
    }
    Ok(units_csv)
}

/// The columns of `units.csv`: the unit's index, name and hash, its parameters, its outcome,
/// its event counts and stress drops, the event counts per protocol, and the moduli columns.
fn units_header(parameter_header: &[String], n_protocols: usize, moduli_header: &[String]) -> Vec<String> {
    let mut header: Vec<String> = vec!["index".into(), "name".into(), "hash".into()];
    header.extend(parameter_header.iter().cloned());
    header.extend(
        [
            "outcome",
            "stopped_protocol",
            "stopped_control",
            "stopped_value",
            "last_stable_value",
            "events",
            "analysed_events",
            "saddle_nodes",
            "mean_stress_drop",
            "median_stress_drop",
            "strain_sheared",
            "events_per_strain",
        ]
        .map(String::from),
    );
    header.extend((1..=n_protocols).map(|k| format!("protocol[{k}].events")));
    header.extend((1..=n_protocols).map(|k| format!("protocol[{k}].analysed_events")));
    header.extend(moduli_header.iter().cloned());
    header
}

/// A unit's row of `units.csv` ([`units_header`]): where it stopped is read from its
/// `outcome.json`, the rest from its results `r`.
fn unit_row(
    dir: &Path,
    unit: &Unit,
    r: &UnitResults,
    parameter_header: &[String],
    n_protocols: usize,
    moduli_header: &[String],
) -> Result<Vec<String>> {
    let mut row: Vec<String> = vec![unit.index.to_string(), unit.name.clone(), unit.hash.clone()];
    row.extend(parameter_row(parameter_header, unit));
    let outcome = read_outcome(dir, unit)?;
    let word = r.state.word();
    row.push(word.into());
    let stopped = outcome.as_ref().filter(|o| o.is_stopped());
    row.push(stopped.and_then(|o| o.protocol).map(|p| p.to_string()).unwrap_or_default());
    row.push(stopped.and_then(|o| o.control).map(|c| c.name().to_string()).unwrap_or_default());
    row.push(stopped.and_then(|o| o.value).map(cell).unwrap_or_default());
    row.push(stopped.and_then(|o| o.last_stable).map(cell).unwrap_or_default());
    let drops: Vec<f64> = r.events.iter().map(|(_, e)| e.analysis.rearrangement.stress_drop).collect();
    row.push(r.detected.len().to_string());
    row.push(r.events.len().to_string());
    row.push(r.events.iter().filter(|(_, e)| e.analysis.verdict.saddle_node == Some(true)).count().to_string());
    row.push(cell(mean(&drops)));
    row.push(cell(median(&drops)));
    row.push(cell(r.strain_sheared));
    row.push(cell(r.events_per_strain()));
    row.extend((0..n_protocols).map(|k| r.detected_per_protocol.get(k).map(|c| c.to_string()).unwrap_or_default()));
    row.extend((0..n_protocols).map(|k| r.events_per_protocol.get(k).map(|c| c.to_string()).unwrap_or_default()));
    row.extend(moduli_header.iter().map(|h| cell(modulus(r, h))));
    Ok(row)
}

/// `events.csv`: a header, then a row per detected event of every unit ([`event_row`]).
fn events_csv(study: &ResolvedStudy, results: &[UnitResults], parameter_header: &[String]) -> String {
    let mut events_csv = String::new();
    let mut header: Vec<String> = vec!["unit".into(), "name".into()];
    header.extend(parameter_header.iter().cloned());
    header.extend(
        [
            "protocol",
            "control",
            "event",
            "step",
            "value",
            "analysed",
            "onset",
            "bracket_lo",
            "bracket_hi",
            "exponent",
            "exponent_error",
            "overlap",
            "mode_overlap",
            "stress_drop",
            "step_stress_drop",
            "energy_drop",
            "polarization_jump_x",
            "polarization_jump_y",
            "saddle_node",
            "verdict",
        ]
        .map(String::from),
    );
    events_csv += &header.join(",");
    events_csv += "\n";
    for (unit, r) in study.unit.iter().zip(results) {
        let params: Vec<String> = parameter_row(parameter_header, unit);
        for d in &r.detected {
            events_csv += &event_row(unit, r, &params, d).join(",");
            events_csv += "\n";
        }
    }
    events_csv
}

/// The row of `events.csv` of the detected event `d` of `unit` (whose parameter cells are
/// `params`): where it was analysed, its onset, exponent, overlaps, drops and verdict from the
/// analysis; NaN or empty cells where it was not.
fn event_row(unit: &Unit, r: &UnitResults, params: &[String], d: &DetectedEvent) -> Vec<String> {
    let k = d.protocol;
    // The analysis, found by protocol and index among that protocol's analysed events.
    let record = d.analysed.and_then(|j| r.events.iter().filter(|(p, _)| *p == k).nth(j).map(|e| &e.1));
    let mut row = vec![unit.index.to_string(), unit.name.clone()];
    row.extend(params.iter().cloned());
    row.push(k.to_string());
    row.push(unit.protocol[k - 1].control().name().into());
    row.push(d.analysed.map(|j| j.to_string()).unwrap_or_default());
    row.push(d.step.to_string());
    row.push(cell(d.value));
    row.push(record.is_some().to_string());
    let analysed = |f: fn(&EventRecord) -> f64| record.map(f).unwrap_or(f64::NAN);
    for v in [
        analysed(|e| e.analysis.bracketing.onset),
        analysed(|e| e.analysis.bracketing.bracket[0]),
        analysed(|e| e.analysis.bracketing.bracket[1]),
        analysed(|e| e.analysis.fit.map_or(f64::NAN, |f| f.exponent)),
        analysed(|e| e.analysis.fit.map_or(f64::NAN, |f| f.exponent_error)),
        analysed(|e| e.analysis.rearrangement.overlap),
        analysed(|e| e.analysis.verdict.mode_overlap),
        analysed(|e| e.analysis.rearrangement.stress_drop),
        d.step_stress_drop,
        analysed(|e| e.analysis.rearrangement.energy_drop),
        analysed(|e| e.analysis.rearrangement.polarization_jump[0]),
        analysed(|e| e.analysis.rearrangement.polarization_jump[1]),
    ] {
        row.push(cell(v));
    }
    row.push(record.and_then(|e| e.analysis.verdict.saddle_node).map(|b| b.to_string()).unwrap_or_default());
    row.push(record.and_then(|e| e.verdict_code_name()).unwrap_or_default());
    row
}

/// `summary.md`: the study and its units' states, the table per parameter set, and the
/// statistics of the events.
fn summary_markdown(study: &ResolvedStudy, results: &[UnitResults], moduli_header: &[String]) -> String {
    let mut md = String::new();
    write_study_overview(&mut md, study, results);
    write_parameter_sets(&mut md, study, results, moduli_header);
    write_event_statistics(&mut md, results);
    write_stress_drops_by_set(&mut md, &stress_drops_by_set(study, results));
    md
}

/// A parameter set's swept values in words for a legend or a table: `N = 4000, K_n = 20000`.
fn set_label(swept: &[String], values: &[f64]) -> String {
    let symbols = [
        ("packing.n", "N"),
        ("packing.phi", "φ"),
        ("packing.kn", "K_n"),
        ("packing.alpha", "α"),
        ("packing.rc", "R_c"),
        ("packing.l_in", "L_in"),
        ("packing.dphi", "dφ"),
    ];
    let words: Vec<String> = swept
        .iter()
        .zip(values)
        .map(|(k, &v)| {
            let symbol = symbols.iter().find(|(key, _)| key == k).map_or(k.as_str(), |s| s.1);
            format!("{symbol} = {}", super::expand::brief(v))
        })
        .collect();
    words.join(", ")
}

/// The analysed events' stress drops of each parameter set's done units, labelled by its swept
/// values (a set with no unit done yet left out); empty where the study has one set.
fn stress_drops_by_set(study: &ResolvedStudy, results: &[UnitResults]) -> Vec<(String, Vec<f64>)> {
    let swept = study.swept_keys();
    let sets = parameter_sets(study, &swept);
    if sets.len() < 2 {
        return Vec::new();
    }
    let done = |i: &usize| matches!(results[*i].state, UnitState::Done(_));
    sets.iter()
        .filter(|(_, members)| members.iter().any(done))
        .map(|(values, members)| {
            // The done units', as the row of the set in the table above.
            let drops = members
                .iter()
                .filter(|i| done(i))
                .flat_map(|&i| results[i].events.iter().map(|e| e.1.analysis.rearrangement.stress_drop))
                .collect();
            (set_label(&swept, values), drops)
        })
        .collect()
}

/// The stress drops counted as `summary.md` bins them: |Δσ^xy| in
/// logarithmic bins, 4 per decade, every analysed event with a finite nonzero drop, the
/// negative ones (σ^xy jumping up) counted apart. Returns (log₁₀ lower edge, log₁₀ upper edge,
/// count, of them negative) per bin, and the number of drops binned.
pub(crate) fn stress_drop_bins(drops: &[f64]) -> (Vec<(f64, f64, usize, usize)>, usize) {
    let mut bins = std::collections::BTreeMap::<i64, (usize, usize)>::new();
    let mut n = 0;
    for d in drops.iter().filter(|d| d.is_finite() && **d != 0.0) {
        let b = bins.entry((d.abs().log10() * 4.0).floor() as i64).or_default();
        b.0 += 1;
        b.1 += usize::from(*d < 0.0);
        n += 1;
    }
    (bins.into_iter().map(|(b, (c, neg))| (b as f64 / 4.0, (b + 1) as f64 / 4.0, c, neg)).collect(), n)
}

/// Each parameter set's stress drops (its done units') counted in the bins of the pooled
/// histogram, a column per set (nothing where the study has one set or no drop is finite and
/// nonzero).
fn write_stress_drops_by_set(md: &mut String, sets: &[(String, Vec<f64>)]) {
    let binned: Vec<Vec<(f64, f64, usize, usize)>> = sets.iter().map(|(_, drops)| stress_drop_bins(drops).0).collect();
    let mut edges: Vec<f64> = binned.iter().flatten().map(|b| b.0).collect();
    edges.sort_by(f64::total_cmp);
    edges.dedup();
    if edges.is_empty() {
        return;
    }
    let _ =
        writeln!(md, "\nStress drops |Δσ^xy| per parameter set (the bins above, the done units' events; negative drops counted by size):\n");
    let head: Vec<&str> = sets.iter().map(|(label, _)| label.as_str()).collect();
    let _ = writeln!(md, "| from | to | {} |", head.join(" | "));
    let _ = writeln!(md, "|---|---|{}", "---|".repeat(sets.len()));
    for lo in edges {
        let counts: Vec<String> =
            binned.iter().map(|bins| bins.iter().find(|b| b.0 == lo).map_or(0, |b| b.2).to_string()).collect();
        let _ = writeln!(md, "| {:.3e} | {:.3e} | {} |", 10f64.powf(lo), 10f64.powf(lo + 0.25), counts.join(" | "));
    }
}

/// The head of `summary.md`: the study's name, its units counted by state, and its protocols
/// (or its chains of protocols) in words.
fn write_study_overview(md: &mut String, study: &ResolvedStudy, results: &[UnitResults]) {
    let _ = writeln!(md, "# Study `{}`\n", study.name);
    let mut counts = std::collections::BTreeMap::<&str, usize>::new();
    for r in results {
        *counts.entry(r.state.word()).or_default() += 1;
    }
    let list: Vec<String> = counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
    let p = &study.packing;
    let seeds = if p.seed_counts.is_empty() {
        format!("{} seeds per parameter set", p.seeds.len())
    } else {
        let at: Vec<String> = p.n.iter().zip(&p.seed_counts).map(|(n, c)| format!("{c} at N = {n}")).collect();
        format!("seeds per parameter set: {}", at.join(", "))
    };
    let _ = writeln!(md, "{} units ({}); {seeds}.\n", study.unit.len(), list.join(", "));
    if study.chain.is_empty() {
        let _ = writeln!(
            md,
            "Protocols: {}. Units: `units.csv`; events: `events.csv`.\n",
            describe_protocols(&study.protocol)
        );
    } else {
        let chains: Vec<String> = study
            .chain
            .iter()
            .map(|c| format!("`{}`: {}", c.name.as_deref().unwrap_or(""), describe_protocols(&c.protocol)))
            .collect();
        let _ = writeln!(md, "Chains: {}. Units: `units.csv`; events: `events.csv`.\n", chains.join("; "));
    }
}

/// A chain's protocols in words: each one's kind and the values it ramps to (`field to
/// 0.1|0.2, then shear to 0.002`).
fn describe_protocols(protocols: &[super::file::ProtocolSweep]) -> String {
    let steps: Vec<String> = protocols
        .iter()
        .map(|p| {
            let to: Vec<String> = p.to.iter().map(|&t| super::expand::brief(t)).collect();
            format!("{} to {}", p.kind, to.join("|"))
        })
        .collect();
    steps.join(", then ")
}

/// The table of `summary.md` with a row per parameter set (the units that differ in their seed
/// only): its swept values, its unit counts and the mean ± standard error over its seeds of the
/// breakdown value, the event counts, the mean stress drop and the headline moduli.
fn write_parameter_sets(md: &mut String, study: &ResolvedStudy, results: &[UnitResults], moduli_header: &[String]) {
    let swept = study.swept_keys();
    let _ = writeln!(md, "## Per parameter set (mean ± standard error over seeds)\n");
    if swept.is_empty() {
        let _ = writeln!(md, "No parameter is swept except the seed: one set.\n");
    }
    let mut head: Vec<String> = swept.iter().map(|k| format!("`{k}`")).collect();
    head.extend(
        [
            "units",
            "stopped",
            "no stable state at",
            "events per unit",
            "events per unit strain",
            "analysed per unit",
            "mean stress drop",
            "saddle-nodes (pooled)",
            "β of the saddle-nodes (pooled)",
        ]
        .map(String::from),
    );
    let headline = headline_moduli(moduli_header);
    for (h, relaxed) in &headline {
        head.push(format!("`{h}`"));
        head.push(format!("`{relaxed}`"));
    }
    let _ = writeln!(md, "| {} |", head.join(" | "));
    let _ = writeln!(md, "|{}|", vec!["---"; head.len()].join("|"));
    for (key, members) in &parameter_sets(study, &swept) {
        let row = parameter_set_row(key, members, results, &headline);
        let _ = writeln!(md, "| {} |", row.join(" | "));
    }
    let _ = writeln!(md);
}

/// The parameter sets of the study: the values of the `swept` keys (NaN where a unit has no
/// such key) and the indices of the units that have them, in the order of their first unit.
fn parameter_sets(study: &ResolvedStudy, swept: &[String]) -> Vec<(Vec<f64>, Vec<usize>)> {
    let mut sets: Vec<(Vec<f64>, Vec<usize>)> = Vec::new();
    for (i, u) in study.unit.iter().enumerate() {
        let key: Vec<f64> =
            swept.iter().map(|k| u.swept.iter().find(|(s, _)| s == k).map(|x| x.1).unwrap_or(f64::NAN)).collect();
        match sets.iter_mut().find(|(k, _)| k.iter().zip(&key).all(|(a, b)| a.to_bits() == b.to_bits())) {
            Some((_, members)) => members.push(i),
            None => sets.push((key, vec![i])),
        }
    }
    sets
}

/// The row of a parameter set (swept values `key`, units `members`) in the table of
/// [`write_parameter_sets`]: the means are over its done units.
fn parameter_set_row(
    key: &[f64],
    members: &[usize],
    results: &[UnitResults],
    headline: &[(&String, String)],
) -> Vec<String> {
    let mut row: Vec<String> = key.iter().map(|&v| super::expand::brief(v)).collect();
    row.push(members.len().to_string());
    let stopped: Vec<f64> = members
        .iter()
        .filter_map(|&i| match &results[i].state {
            UnitState::Done(o) if o.is_stopped() => o.value,
            _ => None,
        })
        .collect();
    row.push(stopped.len().to_string());
    row.push(show(&stopped));
    let done: Vec<usize> =
        members.iter().copied().filter(|&i| matches!(results[i].state, UnitState::Done(_))).collect();
    row.push(show(&done.iter().map(|&i| results[i].detected.len() as f64).collect::<Vec<_>>()));
    row.push(show(&done.iter().map(|&i| results[i].events_per_strain()).collect::<Vec<_>>()));
    row.push(show(&done.iter().map(|&i| results[i].events.len() as f64).collect::<Vec<_>>()));
    row.push(show(
        &done
            .iter()
            .map(|&i| {
                mean(&results[i].events.iter().map(|e| e.1.analysis.rearrangement.stress_drop).collect::<Vec<_>>())
            })
            .collect::<Vec<_>>(),
    ));
    // Pooled over the set's analysed events: a seed with few events weighs by its events.
    let analysed: usize = done.iter().map(|&i| results[i].events.len()).sum();
    let saddle_nodes: usize = done.iter().map(|&i| results[i].saddle_nodes().count()).sum();
    row.push(if analysed == 0 {
        "—".into()
    } else {
        format!("{saddle_nodes} of {analysed} ({:.0} %)", 100.0 * saddle_nodes as f64 / analysed as f64)
    });
    row.push(show(&saddle_node_exponents(done.iter().flat_map(|&i| results[i].events.iter().map(|e| &e.1)))));
    for (h, relaxed) in headline {
        for column in [h.as_str(), relaxed] {
            row.push(show(&done.iter().map(|&i| modulus(&results[i], column)).collect::<Vec<_>>()));
        }
    }
    row
}

/// The events section of `summary.md`: the number detected and analysed; n, min, median and max
/// of the analysed events' stress and energy drops, exponents β and overlaps and of every
/// detected event's stress drop over its step; then the stress drops in bins.
fn write_event_statistics(md: &mut String, results: &[UnitResults]) {
    let all: Vec<&EventRecord> = results.iter().flat_map(|r| r.events.iter().map(|e| &e.1)).collect();
    let detected: Vec<f64> = results.iter().flat_map(|r| r.detected.iter().map(|d| d.step_stress_drop)).collect();
    let _ = writeln!(md, "## Events ({} detected, {} of them analysed)\n", detected.len(), all.len());
    let _ = writeln!(
        md,
        "The stress and energy drops at the onset, β and the overlap are those of the analysed events; the \
         drop over the step is every detected event's (loading over the step included).\n"
    );
    let _ = writeln!(md, "| quantity | n | min | median | max |");
    let _ = writeln!(md, "|---|---|---|---|---|");
    let quantities: [(&str, fn(&EventRecord) -> f64); 4] = [
        ("stress drop", |e| e.analysis.rearrangement.stress_drop),
        ("energy drop", |e| e.analysis.rearrangement.energy_drop),
        ("exponent β", |e| e.analysis.fit.map_or(f64::NAN, |f| f.exponent)),
        ("overlap |u·Ψ_min|", |e| e.analysis.rearrangement.overlap),
    ];
    let rows = quantities
        .iter()
        .map(|(name, f)| (*name, all.iter().map(|e| f(e)).collect::<Vec<f64>>()))
        .chain(std::iter::once(("stress drop over the step", detected.clone())));
    for (name, v) in rows {
        let v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
        let min = v.iter().copied().fold(f64::INFINITY, f64::min);
        let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if v.is_empty() {
            let _ = writeln!(md, "| {name} | 0 | — | — | — |");
        } else {
            let _ = writeln!(md, "| {name} | {} | {min:.4e} | {:.4e} | {max:.4e} |", v.len(), median(&v));
        }
    }
    write_stress_drop_histogram(md, &all);
}

/// The analysed events' stress drops |Δσ^xy| counted in logarithmic bins, one decade in four
/// (nothing where no drop is finite and nonzero).
fn write_stress_drop_histogram(md: &mut String, all: &[&EventRecord]) {
    let drops: Vec<f64> =
        all.iter().map(|e| e.analysis.rearrangement.stress_drop.abs()).filter(|x| x.is_finite() && *x > 0.0).collect();
    if !drops.is_empty() {
        let _ = writeln!(md, "\nStress drops |Δσ^xy| in logarithmic bins (4 per decade):\n");
        let _ = writeln!(md, "| from | to | count |");
        let _ = writeln!(md, "|---|---|---|");
        let mut bins = std::collections::BTreeMap::<i64, usize>::new();
        for d in &drops {
            *bins.entry((d.log10() * 4.0).floor() as i64).or_default() += 1;
        }
        for (b, c) in bins {
            let _ =
                writeln!(md, "| {:.3e} | {:.3e} | {c} |", 10f64.powf(b as f64 / 4.0), 10f64.powf((b + 1) as f64 / 4.0));
        }
    }
}

//! The paper's Tables 1 and 2 and the Maxwell relation, from the moduli files the study wrote
//! at the runs' `moduli_at` snapshots (the H⁺ theory and the relaxed central-difference slopes,
//! [`crate::study::run::measure_moduli`]; nothing is measured here): each as CSV (full
//! precision) and as a markdown table beside the paper's values.

use super::plan::ReportRun;
use crate::io::read_extxyz;
use crate::moduli::Moduli;
use crate::numerical::NumericReport;
use crate::numerical::{FIELD_STEP, STRAIN_STEP};
use crate::rundir::EventRecord;
use crate::study::run::{moduli_steps, read_moduli_file, ModuliPoint};
use crate::{Error, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The paper's Table 1 fields E^x.
pub(crate) const TABLE1_FIELDS: [f64; 10] = [0.5, 3.0, 5.5, 8.0, 10.5, 12.5, 14.0, 18.5, 23.5, 28.0];
/// The paper's Table 2 strains γ (at E^x = 0.5).
pub(crate) const TABLE2_STRAINS: [f64; 11] =
    [0.005, 0.016, 0.027, 0.035, 0.042, 0.048, 0.056, 0.064, 0.074, 0.088, 0.094];
/// The paper's Table 1 (slope, theory) beside each field.
const PAPER_TABLE1: [(f64, f64); 10] = [
    (6.18738e-4, 6.18405e-4),
    (3.57812e-4, 3.57507e-4),
    (3.02051e-4, 3.02004e-4),
    (3.54587e-4, 3.54383e-4),
    (3.65511e-4, 3.65198e-4),
    (3.51213e-4, 3.50964e-4),
    (3.12568e-4, 3.12398e-4),
    (3.45697e-4, 3.45082e-4),
    (3.51897e-4, 3.82520e-4),
    (6.02561e-4, 5.97835e-4),
];
/// The paper's Table 2 (slope, A + B) beside each strain.
const PAPER_TABLE2: [(f64, f64); 11] = [
    (-1.19916e-1, -9.96377e-2),
    (-4.78695e-2, -4.79077e-2),
    (-6.96405e-2, -6.96368e-2),
    (-5.41307e-2, -5.34648e-2),
    (-3.69254e-3, -3.49026e-3),
    (-9.40170e-3, -9.58365e-3),
    (-2.64813e-2, -2.60177e-2),
    (-5.75430e-2, -5.77707e-2),
    (-1.08118e-1, -1.08517e-1),
    (-1.57305e-2, -1.59015e-2),
    (-3.45504e-2, -3.30663e-2),
];

/// Whether the numeric stencil around `c` (±2δ₀) meets an event onset of `events`.
fn near_event(events: &[EventRecord], c: f64, reach: f64) -> Option<f64> {
    events.iter().map(|e| e.analysis.bracketing.onset).find(|&o| (o - c).abs() <= reach)
}

/// A table as CSV and as markdown.
#[derive(Debug, Clone, Default)]
pub(crate) struct Table {
    /// The CSV text (header and rows, floats at full precision).
    pub csv: String,
    /// The markdown table.
    pub markdown: String,
}

/// The measured tables, the rows left out (and why), and the largest relative difference or
/// residual of all.
#[derive(Debug, Clone, Default)]
pub(crate) struct Measured {
    /// Table 1: χ^xx.
    pub polarizability: Table,
    /// Table 2: Σ.
    pub piezoelectric: Table,
    /// The Maxwell relation at the states of Table 2.
    pub maxwell: Table,
    /// Rows skipped, with the reason.
    pub skipped: Vec<String>,
    /// The largest rel. diff / residual.
    pub worst: f64,
}

/// The points of a run's moduli file (`K-PROTOCOL.moduli.json`), read as the study wrote them.
struct ModuliPoints {
    path: PathBuf,
    points: Vec<ModuliPoint>,
}

/// The two measurements of a point of a moduli file.
struct MeasuredPoint<'a> {
    /// The snapshot measured, relative to the unit's directory.
    snapshot: &'a str,
    hplus: &'a Moduli,
    relaxed: &'a NumericReport,
}

/// A measured point of a moduli file, or why it is not there.
enum Point<'a> {
    /// Both the H⁺ moduli and the relaxed slopes.
    Measured(MeasuredPoint<'a>),
    /// The measurement failed (the reason the study recorded).
    Failed(String),
    /// The ramp stopped before the value.
    NotReached,
}

impl ModuliPoints {
    /// The moduli file of `run` in the study directory `study_dir`; none where it has no
    /// `moduli_at` value on its steps.
    fn read(study_dir: &Path, run: &ReportRun) -> Result<ModuliPoints> {
        let path = study_dir.join(&run.moduli);
        if !path.exists() {
            return Ok(ModuliPoints { path, points: Vec::new() });
        }
        let points = read_moduli_file(&path)?.points;
        Ok(ModuliPoints { path, points })
    }

    /// The point at the `moduli_at` value `at`.
    fn at(&self, at: f64) -> Result<Point<'_>> {
        let Some(p) = self.points.iter().find(|p| p.at == at) else { return Ok(Point::NotReached) };
        if let Some(reason) = &p.failed {
            return Ok(Point::Failed(reason.clone()));
        }
        match (&p.hplus, &p.relaxed) {
            (Some(hplus), Some(relaxed)) => {
                Ok(Point::Measured(MeasuredPoint { snapshot: &p.snapshot, hplus, relaxed }))
            }
            _ => Err(Error::in_file(
                &self.path,
                format!("not a moduli file: the point at {at} has neither both measurements nor a key 'failed'"),
            )),
        }
    }
}

/// The values of `values` that the ramp of `run` was set to land on (its moduli file has a
/// point at each one the ramp reached).
fn planned(study_dir: &Path, run: &ReportRun, values: &[f64]) -> Result<Vec<f64>> {
    let settings = crate::rundir::read_settings(&study_dir.join(&run.dir))?;
    Ok(values
        .iter()
        .copied()
        .filter(|&v| !moduli_steps(&[v], settings.start, settings.step, settings.steps).is_empty())
        .collect())
}

impl Measured {
    /// Table 1 at the fields of the field run `run` (of the study in `study_dir`) with its
    /// `events`.
    pub(crate) fn polarizability(&mut self, study_dir: &Path, run: &ReportRun, events: &[EventRecord]) -> Result<()> {
        let t = &mut self.polarizability;
        t.csv = String::from("field_x,slope_numeric,theory,rel_diff\n");
        t.markdown = String::from(
            "| E^x | slope (numeric) | theory χ^xx | rel. diff | paper slope | paper theory |\n|---|---|---|---|---|---|\n",
        );
        let moduli = ModuliPoints::read(study_dir, run)?;
        for e in planned(study_dir, run, &TABLE1_FIELDS)? {
            if let Some(o) = near_event(events, e, 2.0 * FIELD_STEP) {
                self.skipped.push(format!(
                    "Table 1: E^x = {e} skipped (event onset at {o:.9} within the stencil ±{})",
                    2.0 * FIELD_STEP
                ));
                continue;
            }
            let p = match moduli.at(e)? {
                Point::Measured(p) => p,
                Point::NotReached => {
                    self.skipped.push(format!("Table 1: E^x = {e} skipped (the field run stopped before it)"));
                    continue;
                }
                Point::Failed(reason) => {
                    self.skipped.push(format!("Table 1: E^x = {e} skipped (the moduli were not measured: {reason})"));
                    continue;
                }
            };
            let (slope, theory, rel) = (p.relaxed.chi.xx, p.hplus.chi.xx, p.relaxed.rel_diff.chi.xx);
            self.worst = self.worst.max(rel);
            writeln!(t.csv, "{e:?},{slope:?},{theory:?},{rel:?}").ok();
            let idx = TABLE1_FIELDS.iter().position(|&v| v == e).expect("listed");
            writeln!(
                t.markdown,
                "| {e} | {slope:.6e} | {theory:.6e} | {rel:.1e} | {:.5e} | {:.5e} |",
                PAPER_TABLE1[idx].0, PAPER_TABLE1[idx].1
            )
            .ok();
        }
        Ok(())
    }

    /// Table 2 and the Maxwell relation at the strains of the run under field `run` (of the
    /// study in `study_dir`) with its `events`.
    pub(crate) fn piezoelectric(&mut self, study_dir: &Path, run: &ReportRun, events: &[EventRecord]) -> Result<()> {
        let (t2, mx) = (&mut self.piezoelectric, &mut self.maxwell);
        t2.csv = String::from("strain_xy,slope_numeric,affine_Py,nonaffine,theory_total,rel_diff\n");
        mx.csv = String::from("strain_xy,field_x,e_numeric,rhs_numeric,e_theory,rhs_theory,residual\n");
        t2.markdown = String::from("| γ | slope (numeric) | P^y (A) | non-affine (B) | A + B | rel. diff | paper slope | paper A + B |\n|---|---|---|---|---|---|---|---|\n");
        mx.markdown = String::from("| γ | e numeric | P^y + E^x χ^yx − Σ (numeric) | e theory | rhs theory | residual |\n|---|---|---|---|---|---|\n");
        let moduli = ModuliPoints::read(study_dir, run)?;
        for g in planned(study_dir, run, &TABLE2_STRAINS)? {
            if let Some(o) = near_event(events, g, 2.0 * STRAIN_STEP) {
                self.skipped.push(format!(
                    "Table 2: γ = {g} skipped (event onset at {o:.9} within the stencil ±{})",
                    2.0 * STRAIN_STEP
                ));
                continue;
            }
            let p = match moduli.at(g)? {
                Point::Measured(p) => p,
                Point::NotReached => {
                    self.skipped.push(format!("Table 2: γ = {g} skipped (the run stopped before it)"));
                    continue;
                }
                Point::Failed(reason) => {
                    self.skipped.push(format!("Table 2: γ = {g} skipped (the moduli were not measured: {reason})"));
                    continue;
                }
            };
            let (sig, rel) = (p.relaxed.piezo.total, p.relaxed.rel_diff.piezo);
            let (a, b, total) = (p.hplus.piezo.affine, p.hplus.piezo.nonaffine, p.hplus.piezo.total);
            self.worst = self.worst.max(rel);
            writeln!(t2.csv, "{g:?},{sig:?},{a:?},{b:?},{total:?},{rel:?}").ok();
            let idx = TABLE2_STRAINS.iter().position(|&v| v == g).expect("listed");
            writeln!(
                t2.markdown,
                "| {g} | {sig:.6e} | {a:.6e} | {b:.6e} | {total:.6e} | {rel:.1e} | {:.5e} | {:.5e} |",
                PAPER_TABLE2[idx].0, PAPER_TABLE2[idx].1
            )
            .ok();
            // E^x of the measured state (the Maxwell relation's P^y is A).
            let ex = read_extxyz(&study_dir.join(&run.unit_dir).join(p.snapshot))?.field[0];
            let (e_num, e_th) = (p.relaxed.electrostriction, p.hplus.electrostriction);
            let (rhs_num, residual) = (p.relaxed.maxwell.rhs, p.relaxed.maxwell.residual);
            let rhs_th = p.relaxed.maxwell_theory.rhs;
            self.worst = self.worst.max(residual);
            writeln!(mx.csv, "{g:?},{ex:?},{e_num:?},{rhs_num:?},{e_th:?},{rhs_th:?},{residual:?}").ok();
            writeln!(mx.markdown, "| {g} | {e_num:.6e} | {rhs_num:.6e} | {e_th:.6e} | {rhs_th:.6e} | {residual:.1e} |")
                .ok();
        }
        Ok(())
    }
}

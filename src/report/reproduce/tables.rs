//! The paper's Tables 1 and 2 and the Maxwell relation, measured at snapshots of the runs by
//! relaxed central differences beside the H⁺ theory: each as CSV (full precision) and as a
//! markdown table beside the paper's values.

use crate::control::Control;
use crate::io::read_extxyz;
use crate::moduli::Moduli;
use crate::numerical::{derivatives, relative_difference, Maxwell, FIELD_STEP, STRAIN_STEP};
use crate::observables::{polarization, ForceField};
use crate::response::LinearResponse;
use crate::rundir::EventRecord;
use crate::spectrum::Solver;
use crate::state::State;
use crate::Result;
use std::fmt::Write as _;
use std::path::Path;

/// The paper's Table 1 fields E^x.
pub const TABLE1_FIELDS: [f64; 10] = [0.5, 3.0, 5.5, 8.0, 10.5, 12.5, 14.0, 18.5, 23.5, 28.0];
/// The paper's Table 2 strains γ (at E^x = 0.5).
pub const TABLE2_STRAINS: [f64; 11] = [0.005, 0.016, 0.027, 0.035, 0.042, 0.048, 0.056, 0.064, 0.074, 0.088, 0.094];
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

/// Steps of a ramp from `start` that land on the table values within range.
pub fn table_steps(values: &[f64], start: f64, step: f64, steps: usize) -> Vec<(f64, usize)> {
    values
        .iter()
        .filter_map(|&v| {
            let k = ((v - start) / step).round();
            (k >= 1.0 && k as usize <= steps && ((start + k * step) - v).abs() < 1e-9).then_some((v, k as usize))
        })
        .collect()
}

/// Whether the numeric stencil around `c` (±2δ₀) meets an event onset of `events`.
fn near_event(events: &[EventRecord], c: f64, reach: f64) -> Option<f64> {
    events.iter().map(|e| e.onset).find(|&o| (o - c).abs() <= reach)
}

/// A table as CSV and as markdown.
#[derive(Debug, Clone, Default)]
pub struct Table {
    /// The CSV text (header and rows, floats at full precision).
    pub csv: String,
    /// The markdown table.
    pub markdown: String,
}

/// The measured tables, the rows left out (and why), and the largest relative difference or
/// residual of all.
#[derive(Debug, Clone, Default)]
pub struct Measured {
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

/// The snapshot of step `k` of the run in `dir` with its linear response, if the run got there.
fn snapshot(dir: &Path, k: usize) -> Result<Option<(State, ForceField, LinearResponse, Moduli)>> {
    let path = dir.join(format!("snapshots/step_{k:06}.xyz"));
    if !path.exists() {
        return Ok(None);
    }
    let s = read_extxyz(&path)?;
    let mut ff = ForceField::new(&s)?;
    let lr = LinearResponse::new(&s, &mut ff, &Solver::default())?;
    let m = lr.moduli(&s, f64::NAN);
    Ok(Some((s, ff, lr, m)))
}

impl Measured {
    /// Table 1 at the (field, step) snapshots `at` of the field run in `dir` with its `events`.
    pub fn measure_polarizability(&mut self, dir: &Path, at: &[(f64, usize)], events: &[EventRecord]) -> Result<()> {
        let t = &mut self.polarizability;
        t.csv = String::from("field_x,slope_numeric,theory,rel_diff\n");
        t.markdown = String::from(
            "| E^x | slope (numeric) | theory χ^xx | rel. diff | paper slope | paper theory |\n|---|---|---|---|---|---|\n",
        );
        for &(e, k) in at {
            if let Some(o) = near_event(events, e, 2.0 * FIELD_STEP) {
                self.skipped.push(format!(
                    "Table 1: E^x = {e} skipped (event onset at {o:.9} within the stencil ±{})",
                    2.0 * FIELD_STEP
                ));
                continue;
            }
            let Some((s, mut ff, lr, m)) = snapshot(dir, k)? else {
                self.skipped.push(format!("Table 1: E^x = {e} skipped (the field run stopped before it)"));
                continue;
            };
            let [dpx, _, _] = derivatives(&s, &mut ff, &Solver::default(), &lr, Control::FieldX, FIELD_STEP, true)?;
            let rel = relative_difference(dpx.value, m.chi.xx, &[m.chi.xx, m.chi.xy, m.chi.yy]);
            self.worst = self.worst.max(rel);
            writeln!(t.csv, "{e:?},{:?},{:?},{:?}", dpx.value, m.chi.xx, rel).ok();
            let idx = TABLE1_FIELDS.iter().position(|&v| v == e).expect("listed");
            writeln!(
                t.markdown,
                "| {e} | {:.6e} | {:.6e} | {:.1e} | {:.5e} | {:.5e} |",
                dpx.value, m.chi.xx, rel, PAPER_TABLE1[idx].0, PAPER_TABLE1[idx].1
            )
            .ok();
        }
        Ok(())
    }

    /// Table 2 and the Maxwell relation at the (strain, step) snapshots `at` of the run under
    /// field in `dir` with its `events`.
    pub fn measure_piezoelectric(&mut self, dir: &Path, at: &[(f64, usize)], events: &[EventRecord]) -> Result<()> {
        let (t2, mx) = (&mut self.piezoelectric, &mut self.maxwell);
        t2.csv = String::from("strain_xy,slope_numeric,affine_Py,nonaffine,theory_total,rel_diff\n");
        mx.csv = String::from("strain_xy,field_x,e_numeric,rhs_numeric,e_theory,rhs_theory,residual\n");
        t2.markdown = String::from("| γ | slope (numeric) | P^y (A) | non-affine (B) | A + B | rel. diff | paper slope | paper A + B |\n|---|---|---|---|---|---|---|---|\n");
        mx.markdown = String::from("| γ | e numeric | P^y + E^x χ^yx − Σ (numeric) | e theory | rhs theory | residual |\n|---|---|---|---|---|---|\n");
        for &(g, k) in at {
            if let Some(o) = near_event(events, g, 2.0 * STRAIN_STEP) {
                self.skipped.push(format!(
                    "Table 2: γ = {g} skipped (event onset at {o:.9} within the stencil ±{})",
                    2.0 * STRAIN_STEP
                ));
                continue;
            }
            let Some((s, mut ff, lr, m)) = snapshot(dir, k)? else {
                self.skipped.push(format!("Table 2: γ = {g} skipped (the run stopped before it)"));
                continue;
            };
            let [sig, _, _] = derivatives(&s, &mut ff, &Solver::default(), &lr, Control::StrainXy, STRAIN_STEP, true)?;
            let [_, chi_yx, e_num] =
                derivatives(&s, &mut ff, &Solver::default(), &lr, Control::FieldX, FIELD_STEP, true)?;
            let (a, b) = (m.piezo.affine, m.piezo.nonaffine);
            let rel = relative_difference(sig.value, m.piezo.total, &[a, b, a + b]);
            self.worst = self.worst.max(rel);
            writeln!(t2.csv, "{g:?},{:?},{a:?},{b:?},{:?},{rel:?}", sig.value, m.piezo.total).ok();
            let idx = TABLE2_STRAINS.iter().position(|&v| v == g).expect("listed");
            writeln!(
                t2.markdown,
                "| {g} | {:.6e} | {a:.6e} | {b:.6e} | {:.6e} | {rel:.1e} | {:.5e} | {:.5e} |",
                sig.value, m.piezo.total, PAPER_TABLE2[idx].0, PAPER_TABLE2[idx].1
            )
            .ok();
            let py = polarization(&s)[1];
            let ex = s.field[0];
            let numeric = Maxwell::new(e_num.value, py, ex, chi_yx.value, sig.value);
            let theory = Maxwell::new(m.electrostriction, py, ex, m.chi.xy, m.piezo.total);
            let (rhs_num, rhs_th, residual) = (numeric.rhs, theory.rhs, numeric.residual);
            self.worst = self.worst.max(residual);
            writeln!(
                mx.csv,
                "{g:?},{ex:?},{:?},{rhs_num:?},{:?},{rhs_th:?},{residual:?}",
                e_num.value, m.electrostriction
            )
            .ok();
            writeln!(
                mx.markdown,
                "| {g} | {:.6e} | {rhs_num:.6e} | {:.6e} | {rhs_th:.6e} | {residual:.1e} |",
                e_num.value, m.electrostriction
            )
            .ok();
        }
        Ok(())
    }
}

//! `chargran inspect CONFIG.xyz [--json] [--forces FORCES.npy]`: the observables of one state.

use crate::io::{npy::write_npy_f64, read_extxyz};
use crate::observables::{polarization, Evaluation, ForceField};
use crate::state::State;
use crate::Result;
use serde::Serialize;
use std::path::PathBuf;

/// Options of `inspect`.
#[derive(Debug, Clone, Default)]
pub struct InspectOptions {
    /// The configuration to read.
    pub config: PathBuf,
    /// Print one JSON object instead of a table.
    pub json: bool,
    /// Write the N×2 forces here as `.npy`.
    pub forces: Option<PathBuf>,
}

/// Energies of a state [energy].
#[derive(Debug, Clone, Serialize)]
pub struct EnergyReport {
    /// U.
    pub total: f64,
    /// U_elas.
    pub elastic: f64,
    /// U_elec.
    pub electrostatic: f64,
    /// U_field.
    pub field: f64,
}

/// Stress components [energy/length²].
#[derive(Debug, Clone, Serialize)]
pub struct StressReport {
    /// σ^xx.
    pub xx: f64,
    /// σ^xy.
    pub xy: f64,
    /// σ^yy.
    pub yy: f64,
}

/// Polarization [q/length].
#[derive(Debug, Clone, Serialize)]
pub struct PolarizationReport {
    /// P^x.
    pub x: f64,
    /// P^y.
    pub y: f64,
}

/// The JSON object `inspect --json` prints (the keys, in order).
#[derive(Debug, Clone, Serialize)]
pub struct InspectReport {
    /// N.
    pub n: usize,
    /// L [length].
    pub box_length: f64,
    /// γ.
    pub strain_xy: f64,
    /// [E^x, E^y].
    pub field: [f64; 2],
    /// Energies.
    pub energy: EnergyReport,
    /// Stress.
    pub stress: StressReport,
    /// p = −(σ^xx + σ^yy)/2.
    pub pressure: f64,
    /// P.
    pub polarization: PolarizationReport,
    /// max_i |F_i|.
    pub max_force: f64,
}

impl InspectReport {
    /// Collect the observables of a state from its evaluation.
    pub fn new(state: &State, ev: &Evaluation) -> Self {
        let s = ev.stress();
        let p = polarization(state);
        Self {
            n: state.n(),
            box_length: state.cell.length,
            strain_xy: state.cell.strain_xy,
            field: state.field,
            energy: EnergyReport {
                total: ev.energy_total(),
                elastic: ev.energy_elastic,
                electrostatic: ev.energy_electrostatic,
                field: ev.energy_field,
            },
            stress: StressReport { xx: s[0], xy: s[1], yy: s[2] },
            pressure: ev.pressure(),
            polarization: PolarizationReport { x: p[0], y: p[1] },
            max_force: ev.max_force(),
        }
    }

    /// A short human-readable table with units.
    pub fn table(&self) -> String {
        let mut t = String::new();
        let mut row = |k: &str, v: String, unit: &str| t.push_str(&format!("{k:<22} {v:>24}  {unit}\n"));
        row("N", self.n.to_string(), "");
        row("box length L", format!("{:.10}", self.box_length), "[d_small]");
        row("strain γ^xy", format!("{:.6e}", self.strain_xy), "");
        row("field (E^x, E^y)", format!("({}, {})", self.field[0], self.field[1]), "[q/d²]");
        row("U total", format!("{:.12e}", self.energy.total), "[q²/d]");
        row("U elastic", format!("{:.12e}", self.energy.elastic), "[q²/d]");
        row("U electrostatic", format!("{:.12e}", self.energy.electrostatic), "[q²/d]");
        row("U field", format!("{:.12e}", self.energy.field), "[q²/d]");
        row("σ^xx", format!("{:.10e}", self.stress.xx), "[q²/d³]");
        row("σ^xy", format!("{:.10e}", self.stress.xy), "[q²/d³]");
        row("σ^yy", format!("{:.10e}", self.stress.yy), "[q²/d³]");
        row("pressure", format!("{:.10e}", self.pressure), "[q²/d³]");
        row("P^x", format!("{:.10e}", self.polarization.x), "[q/d]");
        row("P^y", format!("{:.10e}", self.polarization.y), "[q/d]");
        row("max |F_i|", format!("{:.3e}", self.max_force), "[q²/d²]");
        t
    }
}

/// Evaluate a configuration file: its state, force field and evaluation.
pub fn load_and_evaluate(path: &std::path::Path) -> Result<(State, ForceField, Evaluation)> {
    let state = read_extxyz(path)?;
    let mut ff = ForceField::new(&state)?;
    let ev = ff.evaluate(&state)?;
    Ok((state, ff, ev))
}

/// Run `inspect`; returns what it prints.
pub fn run(opts: &InspectOptions) -> Result<String> {
    let (state, _ff, ev) = load_and_evaluate(&opts.config)?;
    if let Some(path) = &opts.forces {
        let flat: Vec<f64> = ev.forces.iter().flat_map(|f| [f[0], f[1]]).collect();
        write_npy_f64(path, &[state.n(), 2], &flat)?;
    }
    let report = InspectReport::new(&state, &ev);
    Ok(if opts.json {
        serde_json::to_string(&report).expect("report serializes") + "\n"
    } else {
        report.table()
    })
}

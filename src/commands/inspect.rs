//! `chargran inspect CONFIG.xyz [--json] [--forces FORCES.npy]`: the observables of one state.

use super::LinearAlgebraArg;
use crate::hessian::Hessian;
use crate::io::{npy::write_npy_f64, read_extxyz};
use crate::moduli::Moduli;
use crate::observables::{polarization, Evaluation, ForceField};
use crate::response::LinearResponse;
use crate::spectrum::Modes;
use crate::state::State;
use crate::{Error, Result};
use serde::Serialize;
use std::path::PathBuf;

/// Print the observables of a configuration (energies, stress, pressure, polarization, max force).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct InspectArgs {
    /// Extended XYZ configuration (MODEL.md format).
    pub config: PathBuf,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write the N×2 forces as little-endian float64 .npy.
    #[arg(long, value_name = "FORCES.npy")]
    pub forces: Option<PathBuf>,
    /// Report the K lowest eigenvalues of the Hessian on the translation complement.
    #[arg(long, value_name = "K")]
    pub modes: Option<usize>,
    /// Report the moduli (χ, Σ, dP^y/dγ, e, μ, μ_Born) from H⁺.
    #[arg(long)]
    pub moduli: bool,
    /// Also measure the moduli by central differences of relaxed states (Richardson).
    #[arg(long)]
    pub numeric: bool,
    /// Write the 2N×2N Hessian: sparse (CSR, scipy.sparse.load_npz) for a path ending in .npz, else dense .npy (N ≤ 8000).
    #[arg(long, value_name = "H.npz|H.npy")]
    pub hessian: Option<PathBuf>,
    /// Write the 2N×K lowest eigenvectors as .npy (K from --modes, default 1).
    #[arg(long, value_name = "V.npy")]
    pub eigvecs: Option<PathBuf>,
    /// The route of the factorizations.
    #[command(flatten)]
    pub linear_algebra: LinearAlgebraArg,
}

pub(crate) use crate::numerical::NumericReport;

/// Energies of a state [qÂ²/d].
#[derive(Debug, Clone, Serialize)]
pub(crate) struct EnergyReport {
    /// U.
    pub total: f64,
    /// U_elas.
    pub elastic: f64,
    /// U_elec.
    pub electrostatic: f64,
    /// U_field.
    pub field: f64,
}

/// Stress components [q²/d³].
#[derive(Debug, Clone, Serialize)]
pub(crate) struct StressReport {
    /// σ^xx.
    pub xx: f64,
    /// σ^xy.
    pub xy: f64,
    /// σ^yy.
    pub yy: f64,
}

/// Polarization [q/d].
#[derive(Debug, Clone, Serialize)]
pub(crate) struct PolarizationReport {
    /// P^x.
    pub x: f64,
    /// P^y.
    pub y: f64,
}

/// The JSON object `inspect --json` prints (the keys, in order).
#[derive(Debug, Clone, Serialize)]
pub(crate) struct InspectReport {
    /// N.
    pub n: usize,
    /// L [d].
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
    /// K lowest non-translational eigenvalues, ascending.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub modes: Option<Vec<f64>>,
    /// Moduli from H⁺.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub moduli: Option<Moduli>,
    /// Moduli from relaxed finite differences.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub numeric: Option<NumericReport>,
    /// Warnings (not at equilibrium, unstable).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

impl InspectReport {
    /// Collect the observables of a state from its evaluation.
    pub(crate) fn new(state: &State, ev: &Evaluation) -> Self {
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
            modes: None,
            moduli: None,
            numeric: None,
            warnings: Vec::new(),
        }
    }

    /// A short human-readable table with units.
    pub(crate) fn table(&self) -> String {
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
        if let Some(m) = &self.modes {
            for (k, l) in m.iter().enumerate() {
                row(&format!("λ_{}", k + 1), format!("{l:.12e}"), "[q²/d³]");
            }
        }
        if let Some(m) = &self.moduli {
            row("χ^xx", format!("{:.10e}", m.chi.xx), "[d]");
            row("χ^xy", format!("{:.10e}", m.chi.xy), "");
            row("χ^yy", format!("{:.10e}", m.chi.yy), "");
            row("Σ = dP^x/dγ", format!("{:.10e}", m.piezo.total), "[q/d]");
            row("  affine P^y", format!("{:.10e}", m.piezo.affine), "[q/d]");
            row("  non-affine", format!("{:.10e}", m.piezo.nonaffine), "[q/d]");
            row("dP^y/dγ", format!("{:.10e}", m.dpy_dgamma), "[q/d]");
            row("e = dσ^xy/dE^x", format!("{:.10e}", m.electrostriction), "[q/d]");
            row("μ = dσ^xy/dγ", format!("{:.10e}", m.shear_modulus), "[q²/d³]");
            row("μ_Born", format!("{:.10e}", m.born_shear), "[q²/d³]");
            row("λ_min", format!("{:.10e}", m.lambda_min), "[q²/d³]");
        }
        if let Some(nm) = &self.numeric {
            t.push_str(&numeric_table(nm));
        }
        for w in &self.warnings {
            t.push_str(&format!("warning: {w}\n"));
        }
        t
    }
}

/// The text of `inspect --numeric` (without `--json`): each modulus measured by relaxed central
/// differences, its Richardson error estimate and its relative difference from the H⁺ formula
/// above it, then the Maxwell relation both ways and the steps of the differences.
fn numeric_table(nm: &NumericReport) -> String {
    let mut t = String::from("numeric moduli (relaxed central differences):\n");
    t.push_str(&format!("{:<22} {:>24}  {:>10}  {:>10}\n", "", "numeric", "± error", "vs H⁺"));
    let (e, r) = (&nm.error, &nm.rel_diff);
    let rows = [
        ("χ^xx", nm.chi.xx, e.chi.xx, r.chi.xx, "[d]"),
        ("χ^xy", nm.chi.xy, e.chi.xy, r.chi.xy, "[d]"),
        ("χ^yx", nm.chi.yx, e.chi.yx, r.chi.yx, "[d]"),
        ("χ^yy", nm.chi.yy, e.chi.yy, r.chi.yy, "[d]"),
        ("Σ = dP^x/dγ", nm.piezo.total, e.piezo, r.piezo, "[q/d]"),
        ("dP^y/dγ", nm.dpy_dgamma, e.dpy_dgamma, r.dpy_dgamma, "[q/d]"),
        ("e = dσ^xy/dE^x", nm.electrostriction, e.electrostriction, r.electrostriction, "[q/d]"),
        ("μ = dσ^xy/dγ", nm.shear_modulus, e.shear_modulus, r.shear_modulus, "[q²/d³]"),
        ("μ_Born", nm.born_shear, e.born_shear, r.born_shear, "[q²/d³]"),
    ];
    for (k, v, err, rel, unit) in rows {
        t.push_str(&format!("{k:<22} {v:>24.10e}  {err:>10.2e}  {rel:>10.2e}  {unit}\n"));
    }
    for (k, m) in [("Maxwell (numeric)", &nm.maxwell), ("Maxwell (H⁺)", &nm.maxwell_theory)] {
        t.push_str(&format!(
            "{k:<22} e = {:.10e}, P^y + E^x χ^yx − Σ = {:.10e}, relative residual {:.2e}  [q/d]\n",
            m.lhs, m.rhs, m.residual
        ));
    }
    t.push_str(&format!("{:<22} δγ = {:e}, δE = {:e} [q/d²]\n", "steps", nm.steps.strain, nm.steps.field));
    t
}

/// Evaluate a configuration file: its state, force field and evaluation.
pub(crate) fn load_and_evaluate(path: &std::path::Path) -> Result<(State, ForceField, Evaluation)> {
    let state = read_extxyz(path)?;
    let mut ff = ForceField::new(&state)?;
    let ev = ff.evaluate(&state)?;
    Ok((state, ff, ev))
}

/// Largest N for which `--hessian` writes the dense matrix: (2N)² float64 is 2 GB at N = 8000.
/// Larger systems are written sparse (`.npz`).
pub const MAX_DENSE_HESSIAN_N: usize = 8000;

/// Whether `--hessian PATH` asks for the sparse form: a path ending in `.npz`.
fn is_npz(path: &std::path::Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("npz"))
}

/// `--hessian PATH`: H (2N × 2N, index 2i + α, translations not removed) as a
/// `scipy.sparse.load_npz`-compatible CSR `.npz` where PATH ends in `.npz`, else as a dense
/// `.npy` (N ≤ [`MAX_DENSE_HESSIAN_N`]).
fn write_hessian(path: &std::path::Path, state: &State, ff: &ForceField) -> Result<()> {
    let h = Hessian::assemble(state, &ff.potential, &ff.list);
    let dim = h.dim();
    if is_npz(path) {
        let (row_start, columns, values) = h.to_csr();
        let csr = crate::io::npy::Csr { shape: [dim, dim], row_start: &row_start, columns: &columns, values: &values };
        return crate::io::npy::write_npz_csr(path, &csr);
    }
    if state.n() > MAX_DENSE_HESSIAN_N {
        return Err(Error::InvalidArgument(format!(
            "--hessian {}: the dense 2N × 2N Hessian of N = {} particles would take {:.1} GB; give a path ending in \
             .npz for the sparse matrix (scipy.sparse.load_npz reads it), or use N ≤ {MAX_DENSE_HESSIAN_N}",
            path.display(),
            state.n(),
            (dim * dim * 8) as f64 / 1e9
        )));
    }
    let dense = h.to_dense();
    let flat: Vec<f64> = (0..dim).flat_map(|r| (0..dim).map(move |c| (r, c))).map(|(r, c)| dense[(r, c)]).collect();
    write_npy_f64(path, &[dim, dim], &flat)
}

/// `inspect` reads one state: a directory is refused with what to pass instead (for a run
/// directory, its files that hold a state), not with the operating system's "Is a directory".
fn refuse_directory(path: &std::path::Path) -> Result<()> {
    if !path.is_dir() {
        return Ok(());
    }
    let d = path.display();
    let hint = if path.join(crate::rundir::SETTINGS_FILE).exists() {
        let mut files: Vec<String> = ["final.xyz", crate::rundir::INPUT_FILE]
            .iter()
            .filter(|f| path.join(f).exists())
            .map(|f| path.join(f).display().to_string())
            .collect();
        if path.join("snapshots").is_dir() {
            files.push(format!("a snapshot {d}/snapshots/step_K.xyz"));
        }
        format!("{d} is a run directory: pass one of its states, {}", files.join(", or "))
    } else {
        format!("{d} is a directory: pass a state file (extended XYZ, MODEL.md format), e.g. {d}/NAME.xyz")
    };
    Err(Error::InvalidArgument(format!("inspect reads one configuration file; {hint}")))
}

/// Run `inspect`; returns what it prints.
pub fn run(opts: &InspectArgs) -> Result<String> {
    // Outputs are checked before any work, and none may be the input or another output.
    let mut paths: Vec<(&str, &std::path::Path)> = vec![("input", &opts.config)];
    for (option, path) in [("--forces", &opts.forces), ("--hessian", &opts.hessian), ("--eigvecs", &opts.eigvecs)] {
        if let Some(p) = path {
            crate::io::check_output_path(p, option)?;
            paths.push((option, p));
        }
    }
    crate::io::refuse_same_file(&paths)?;
    if opts.modes == Some(0) {
        return Err(Error::InvalidArgument("--modes 0: ask for at least 1 mode".into()));
    }
    refuse_directory(&opts.config)?;
    let (state, mut ff, ev) = load_and_evaluate(&opts.config)?;
    let solver = opts.linear_algebra.solver();
    let available = 2 * state.n() - 2;
    if let Some(k) = opts.modes.filter(|&k| k > available) {
        return Err(Error::InvalidArgument(format!(
            "--modes {k}: {} has N = {} particles, so H has 2N − 2 = {available} modes on the complement of the \
             translations",
            opts.config.display(),
            state.n()
        )));
    }
    if let Some(path) = &opts.forces {
        let flat: Vec<f64> = ev.forces.iter().flat_map(|f| [f[0], f[1]]).collect();
        write_npy_f64(path, &[state.n(), 2], &flat)?;
    }
    let mut report = InspectReport::new(&state, &ev);

    if let Some(path) = &opts.hessian {
        write_hessian(path, &state, &ff)?;
    }
    let want_modes = opts.modes.unwrap_or(0).max(if opts.eigvecs.is_some() { 1 } else { 0 });
    let need_spectrum = want_modes > 0 || opts.moduli || opts.numeric;
    if need_spectrum {
        let fmax = ev.max_force();
        if fmax > 1e-6 {
            report.warnings.push(format!(
                "max|F| = {fmax:.3e} > 1e-6: the state is not at mechanical equilibrium; moduli are not meaningful (relax it first)"
            ));
        }
        let lr = LinearResponse::new(&state, &mut ff, &solver);
        let modes: Modes = match &lr {
            Ok(lr) => lr.lowest_modes(want_modes.max(1))?,
            Err(_) => {
                report.warnings.push("the Hessian is not positive definite on the translation complement: an unstable state (λ_min ≤ 0); moduli are undefined".into());
                solver.restricted_modes(
                    &Hessian::assemble(&state, &ff.potential, &ff.list),
                    want_modes.max(1),
                    &ff.list,
                )?
            }
        };
        if want_modes > 0 {
            report.modes = Some(modes.values[..want_modes.min(modes.values.len())].to_vec());
        }
        if let Some(path) = &opts.eigvecs {
            let k = want_modes.min(modes.vectors.len());
            let dim = 2 * state.n();
            let flat: Vec<f64> = (0..dim).flat_map(|r| modes.vectors[..k].iter().map(move |v| v[r])).collect();
            write_npy_f64(path, &[dim, k], &flat)?;
        }
        if let (Ok(lr), true) = (&lr, opts.moduli || opts.numeric) {
            let m = lr.moduli(&state, modes.values[0]);
            report.moduli = Some(m);
            if opts.numeric {
                report.numeric = Some(NumericReport::new(&state, &mut ff, &solver, lr, &m)?);
            }
        }
    }
    Ok(if opts.json { serde_json::to_string(&report).expect("report serializes") + "\n" } else { report.table() })
}

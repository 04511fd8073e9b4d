//! The AQS loop in LAMMPS (`chargran export IN.xyz --lammps DIR --protocol shear|field`) and
//! the reader of what it writes (`chargran import-lammps DIR -o RUN_DIR`).
//!
//! The loop is the one LAMMPS users write: for k = 0, 1, …, n the control is set to
//! c_k = start + k·step (evaluated by LAMMPS, which may end an ulp away from chargran's
//! `RampSettings::value_at`: the tilt moves by ~1e-20 L; `import-lammps` records chargran's value),
//! then `minimize 0.0 TOL` with `min_modify norm max`, so that it stops at max_i |F_i| ≤ TOL,
//! chargran's criterion (step 0 relaxes the input, as chargran's step 0 does). The setup,
//! units and signs are those of [`super::lammps`].
//!
//! - **Shear.** `change_box all xy final (c_k − round(c_0))·L remap units box`: the tilt of
//!   MODEL.md's lattice b = (γL, L) reduced as the export reduces it; `remap` maps every atom
//!   affinely, x → x + Δγ·y, and LAMMPS's unwrapped coordinates follow chargran's tracked ones
//!   (x_u = x + i_x L + i_y xy with the new tilt). The field stays the state's (`fix efield`):
//!   shear under a field.
//! - **Field.** `fix efield` is redefined at each step with E = c_k along the ramped axis; its
//!   energy, −Σ q_i r_i·E over unwrapped positions, is in `pe` (`fix_modify energy yes`): the
//!   U_field of MODEL.md ("Energy").
//! - **Minimizer.** `min_style cg` with `min_modify dmax 0.01` (the default 0.1 lets a line
//!   search push a pair inside the Hertz tables' inner end, which stops LAMMPS); `fix enforce2d`.
//! - **Output.** After each minimization a line of [`STEPS_FILE`] (`print … append`): k, c_k,
//!   the timestep (the minimizer's iterations accumulate in it), `pe`, `pxx pyy pxy press`
//!   (−σ, and p), U_elas, U_elec, U_field and max_i |F_i|; and a dump [`dump_name`]`(k)`
//!   (`write_dump … id type q diameter xu yu`, sorted by id, 17 digits). The log holds the
//!   minimizer's thermo output.
//! - A ramp whose tilt would leave [−L/2, L/2] gets `box tilt large` (LAMMPS refuses such a
//!   box otherwise; versions from 2023 on accept it without the command, and refuse the command).

use super::lammps::{format_setup, LammpsExport};
use crate::control::Control;
use crate::state::State;
use crate::{Error, Result};
use std::fmt::Write as _;
use std::path::Path;

/// The table the loop writes, one line per step (columns [`STEPS_COLUMNS`]).
pub const STEPS_FILE: &str = "steps.lammps";
/// The ramp's settings, as `run.toml` writes them: what `import-lammps` records.
pub const RAMP_FILE: &str = "ramp.toml";
/// The export's copy of the input state (species, parameters, tracked positions of step 0's
/// start): what `import-lammps` builds each step's state from.
pub const INPUT_COPY: &str = "input.xyz";
/// The columns of [`STEPS_FILE`].
pub const STEPS_COLUMNS: [&str; 12] =
    ["k", "control", "timestep", "pe", "pxx", "pyy", "pxy", "press", "uelas", "uelec", "ufield", "fmax"];

/// The ramp a loop runs: chargran's `RampSettings` of the same names (this module sits below
/// the run directories).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AqsRamp {
    /// The control ramped.
    pub control: Control,
    /// Its value at step 0.
    pub start: f64,
    /// Its signed increment per step.
    pub step: f64,
    /// Number of steps.
    pub steps: usize,
    /// Force tolerance max_i |F_i| of every minimization [q²/d²].
    pub tol: f64,
}

impl AqsRamp {
    /// The control at step k: start + k·step, as chargran computes it.
    pub fn value_at(&self, k: usize) -> f64 {
        self.start + k as f64 * self.step
    }
}

/// The dump of step k.
pub fn dump_name(k: usize) -> String {
    format!("step_{k}.dump")
}

/// The control's axis in `fix efield` (0: E^x, 1: E^y), None for the strain.
fn field_axis(control: Control) -> Option<usize> {
    match control {
        Control::StrainXy => None,
        Control::FieldX => Some(0),
        Control::FieldY => Some(1),
    }
}

/// The loop's input script for the ramp `ramp` from `state`, exported as `export`.
pub fn format_protocol_input(state: &State, export: &LammpsExport, ramp: &AqsRamp) -> String {
    let report = &export.report;
    let n_hertz = report.hertz.first().map_or(0, |t| t.points);
    let n_coulomb = report.coulomb.first().map_or(0, |t| t.points);
    let mut setup = format_setup(state, report, n_hertz, n_coulomb);
    let shift = ramp.start.round();
    let last = ramp.value_at(ramp.steps);
    if ramp.control == Control::StrainXy && ((ramp.start - shift).abs() > 0.5 || (last - shift).abs() > 0.5) {
        setup = setup.replacen("read_data", "box tilt large\nread_data", 1);
    }
    let mut s = format!(
        "# AQS {} ramp of chargran: {} steps of {:?} from {:?}, each minimized to max|F| <= {:?} [q^2/d^2].\n\
         # One line per step in {STEPS_FILE}, a dump per step (step_K.dump); `chargran import-lammps DIR -o RUN`\n\
         # turns them into a run directory.\n",
        ramp.control.name(),
        ramp.steps,
        ramp.step,
        ramp.start,
        ramp.tol
    );
    s.push_str(&setup);
    s.push_str(
        "fix enforce2d all enforce2d\ncompute uelas all pair table 1 epair\ncompute uelec all pair table 2 epair\n\
         variable fnorm atom sqrt(fx*fx+fy*fy)\ncompute fmax all reduce max v_fnorm\n\
         thermo_style custom step pe pxx pyy pxy press c_uelas c_uelec f_efield c_fmax\n\
         thermo_modify norm no format float %.17g\nthermo 100\n\
         # max_i |F_i| <= tol, chargran's criterion; a short largest move keeps pairs inside the tables.\n\
         min_style cg\nmin_modify norm max dmax 0.01\n",
    );
    let _ = writeln!(s, "print \"# {}\" file {STEPS_FILE} screen no", STEPS_COLUMNS.join(" "));
    let _ = writeln!(s, "variable k loop 0 {}\nvariable c equal {:?}+v_k*{:?}", ramp.steps, ramp.start, ramp.step);
    s.push_str("label aqs\n");
    match field_axis(ramp.control) {
        None => {
            let _ = writeln!(s, "variable tilt equal (v_c-{shift:?})*lx");
            s.push_str("if \"${k} > 0\" then \"change_box all xy final $(v_tilt:%.17g) remap units box\"\n");
        }
        Some(axis) => {
            let other = state.field[1 - axis];
            let (ex, ey) = if axis == 0 {
                ("$(v_c:%.17g)".to_string(), format!("{other:e}"))
            } else {
                (format!("{other:e}"), "$(v_c:%.17g)".to_string())
            };
            let _ = writeln!(
                s,
                "if \"${{k}} > 0\" then \"unfix efield\" \"fix efield all efield {ex} {ey} 0.0\" \"fix_modify efield energy yes\""
            );
        }
    }
    let _ = writeln!(s, "minimize 0.0 {:e} 1000000 10000000", ramp.tol);
    s.push_str(
        "print \"${k} $(v_c:%.17g) $(step) $(pe:%.17g) $(pxx:%.17g) $(pyy:%.17g) $(pxy:%.17g) $(press:%.17g) \
         $(c_uelas:%.17g) $(c_uelec:%.17g) $(f_efield:%.17g) $(c_fmax:%.17g)\" append steps.lammps screen no\n\
         write_dump all custom step_${k}.dump id type q diameter xu yu modify sort id format float %.17g\n\
         next k\njump SELF aqs\n",
    );
    s
}

/// One line of [`STEPS_FILE`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LammpsStep {
    /// k.
    pub k: usize,
    /// The control value c_k.
    pub control: f64,
    /// LAMMPS's timestep after the minimization (iterations so far).
    pub timestep: u64,
    /// `pe` = U [q²/d].
    pub pe: f64,
    /// `pxx`, `pyy`, `pxy` (= −σ) [q²/d³].
    pub pressure_tensor: [f64; 3],
    /// `press` = p [q²/d³].
    pub press: f64,
    /// U_elas, U_elec, U_field [q²/d].
    pub energies: [f64; 3],
    /// max_i |F_i| [q²/d²].
    pub max_force: f64,
}

/// Read [`STEPS_FILE`]; errors name the file and line.
pub fn read_lammps_steps(path: &Path) -> Result<Vec<LammpsStep>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |m: String| Error::Input { path: path.to_path_buf(), line: Some(i + 1), message: m };
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|t| t.parse::<f64>().map_err(|_| bad(format!("'{t}' is not a number"))))
            .collect::<Result<_>>()?;
        if v.len() != STEPS_COLUMNS.len() {
            return Err(bad(format!(
                "{} values, expected {} ({})",
                v.len(),
                STEPS_COLUMNS.len(),
                STEPS_COLUMNS.join(" ")
            )));
        }
        rows.push(LammpsStep {
            k: v[0] as usize,
            control: v[1],
            timestep: v[2] as u64,
            pe: v[3],
            pressure_tensor: [v[4], v[5], v[6]],
            press: v[7],
            energies: [v[8], v[9], v[10]],
            max_force: v[11],
        });
    }
    Ok(rows)
}

/// The tracked positions of a dump of `write_dump … id type q diameter xu yu`, checked against
/// `input` (ids 1..=N in order, the same diameters and charges).
pub fn read_dump_positions(path: &Path, input: &State) -> Result<Vec<[f64; 2]>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines().enumerate();
    let header = lines.by_ref().find(|(_, l)| l.starts_with("ITEM: ATOMS"));
    let bad = |line: usize, m: String| Error::Input { path: path.to_path_buf(), line: Some(line), message: m };
    match header {
        Some((_, l)) if l.trim() == "ITEM: ATOMS id type q diameter xu yu" => {}
        Some((i, l)) => {
            return Err(bad(i + 1, format!("columns '{l}', expected 'ITEM: ATOMS id type q diameter xu yu'")))
        }
        None => return Err(Error::in_file(path, "no 'ITEM: ATOMS' line: not a dump of the exported loop")),
    }
    let mut positions = Vec::with_capacity(input.n());
    for (i, line) in lines {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|t| t.parse::<f64>().map_err(|_| bad(i + 1, format!("'{t}' is not a number"))))
            .collect::<Result<_>>()?;
        let k = positions.len();
        if v.len() != 6 || v[0] != (k + 1) as f64 || k >= input.n() {
            return Err(bad(i + 1, format!("expected atom id {} of {} with 6 columns", k + 1, input.n())));
        }
        if v[2] != input.charges[k] || v[3] != input.diameters[k] {
            return Err(bad(i + 1, format!("atom {}: charge and diameter differ from the export's input.xyz", k + 1)));
        }
        positions.push([v[4], v[5]]);
    }
    if positions.len() != input.n() {
        return Err(Error::in_file(
            path,
            format!("{} atoms, the export's input.xyz has {}", positions.len(), input.n()),
        ));
    }
    Ok(positions)
}

/// The state of a step: `input` with the dump's tracked positions and the control at `value`.
pub fn step_state(input: &State, positions: Vec<[f64; 2]>, control: Control, value: f64) -> State {
    let mut s = input.clone();
    s.positions = positions;
    match field_axis(control) {
        None => s.cell.strain_xy = value,
        Some(axis) => s.field[axis] = value,
    }
    s
}

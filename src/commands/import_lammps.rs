//! `chargran import-lammps DIR -o RUN_DIR [--force]`: the output of an exported AQS loop
//! (`chargran export … --protocol shear|field`, run by LAMMPS in DIR) as a run directory
//! (docs/run-directories.md), so that `plot`, `inspect` and `read_run` read it.
//!
//! What it writes: `run.toml` (the ramp's settings as the export recorded them, no event
//! analysis), `input.xyz`, `steps.csv`, `snapshots/step_NNNNNN.xyz` for every step and
//! `final.xyz` (where LAMMPS completed every step). In `steps.csv` the energies, stress,
//! pressure and max|F| are LAMMPS's (σ = −pxx, −pxy, −pyy); P is computed from the dump's
//! tracked positions (MODEL.md, "Observables"); `iterations` is the minimizer's iterations
//! (LAMMPS's timestep advance); `event` is chargran's criterion, the largest non-affine
//! displacement of the step (MODEL.md, "Plastic events") beyond `event_displacement`;
//! `lambda_min` is NaN: LAMMPS computes no Hessian (`chargran inspect --modes` on a snapshot
//! gives it). No events are analysed (no `events.json`).

use crate::branch::nonaffine_displacement;
use crate::flat::max_particle_norm;
use crate::io::lammps_aqs::{
    dump_name, read_dump_positions, read_lammps_steps, step_state, LammpsStep, INPUT_COPY, RAMP_FILE, STEPS_FILE,
};
use crate::io::{read_extxyz, write_extxyz};
use crate::observables::polarization;
use crate::rundir::{prepare_new_run, write_settings, Provenance, RampSettings, StepRow, RUN_FORMAT};
use crate::state::State;
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Turn the output of an exported LAMMPS AQS loop into a run directory.
#[derive(Debug, Clone, clap::Args)]
pub struct ImportLammpsArgs {
    /// The export directory where LAMMPS ran the loop (ramp.toml, input.xyz, steps.lammps, step_K.dump).
    pub dir: PathBuf,
    /// Output run directory.
    #[arg(short = 'o', long = "out", value_name = "RUN_DIR", required = true)]
    pub out: PathBuf,
    /// Replace an existing chargran run directory (only its own files are removed).
    #[arg(long)]
    pub force: bool,
}

/// The ramp's settings the export recorded in `DIR/ramp.toml`.
fn read_ramp(dir: &Path) -> Result<RampSettings> {
    let path = dir.join(RAMP_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| {
        Error::io(&path, std::io::Error::new(e.kind(), format!("{e}: not an export of `chargran export --protocol`")))
    })?;
    toml::from_str(&text).map_err(|e| Error::in_file(&path, format!("not the ramp of an export: {e}")))
}

/// The steps.csv row of LAMMPS's step `row`, at `state`.
fn step_row(row: &LammpsStep, state: &State, iterations: u64, event: bool) -> StepRow {
    let [pxx, pyy, pxy] = row.pressure_tensor;
    let p = polarization(state);
    StepRow {
        step: row.k,
        strain_xy: state.cell.strain_xy,
        field_x: state.field[0],
        field_y: state.field[1],
        energy_total: row.pe,
        energy_elastic: row.energies[0],
        energy_electrostatic: row.energies[1],
        energy_field: row.energies[2],
        stress_xx: -pxx,
        stress_xy: -pxy,
        stress_yy: -pyy,
        pressure: row.press,
        polarization_x: p[0],
        polarization_y: p[1],
        max_force: row.max_force,
        lambda_min: f64::NAN,
        iterations: iterations as usize,
        event,
    }
}

/// Run `import-lammps`; returns what it prints.
pub fn run(cmd: &ImportLammpsArgs) -> Result<String> {
    let mut ramp = read_ramp(&cmd.dir)?;
    let input = read_extxyz(&cmd.dir.join(INPUT_COPY))?;
    let rows = read_lammps_steps(&cmd.dir.join(STEPS_FILE))?;
    let steps_path = cmd.dir.join(STEPS_FILE);
    if rows.is_empty() {
        return Err(Error::in_file(&steps_path, "no steps: LAMMPS has not run the loop (lmp -in in.lammps)"));
    }
    for (k, r) in rows.iter().enumerate() {
        // LAMMPS's own arithmetic may end an ulp away from start + k·step: the states take
        // chargran's value, and a line of another step is refused.
        let c = ramp.value_at(k);
        if r.k != k || !((r.control - c).abs() <= 1e-12 * c.abs().max(ramp.step.abs())) {
            return Err(Error::in_file(
                &steps_path,
                format!(
                    "line of step {} at {:?}: expected step {k} at {:?} (ramp.toml)",
                    r.k,
                    r.control,
                    ramp.value_at(k)
                ),
            ));
        }
    }
    let lock = prepare_new_run(&cmd.out, cmd.force, &cmd.dir.join(INPUT_COPY))?;
    let run_input = std::path::absolute(cmd.out.join(crate::rundir::INPUT_FILE)).unwrap_or_default();
    ramp.format = RUN_FORMAT;
    ramp.input = run_input;
    ramp.analyse_events = false;
    ramp.provenance = Provenance::of_this_process();
    write_settings(&cmd.out, &ramp)?;
    write_extxyz(&cmd.out.join(crate::rundir::INPUT_FILE), &input)?;
    std::fs::create_dir_all(cmd.out.join("snapshots")).map_err(|e| Error::io(&cmd.out, e))?;
    let mut text = crate::rundir::steps::header_line();
    let (mut previous, mut last_timestep, mut unconverged, mut events) = (None::<State>, 0u64, Vec::new(), 0usize);
    for r in &rows {
        let positions = read_dump_positions(&cmd.dir.join(dump_name(r.k)), &input)?;
        let state = step_state(&input, positions, ramp.control, ramp.value_at(r.k));
        let event = previous.as_ref().is_some_and(|before| {
            max_particle_norm(&nonaffine_displacement(before, &state, ramp.control, ramp.step))
                > ramp.event_displacement
        });
        events += usize::from(event);
        if !(r.max_force <= ramp.tol) {
            unconverged.push(r.k);
        }
        text.push_str(&step_row(r, &state, r.timestep - last_timestep.min(r.timestep), event).to_line());
        last_timestep = r.timestep;
        if r.k > 0 {
            write_extxyz(&cmd.out.join(format!("snapshots/step_{:06}.xyz", r.k)), &state)?;
        }
        previous = Some(state);
    }
    crate::io::write_text(&cmd.out.join(crate::rundir::STEPS_FILE), &text)?;
    let done = rows.len() == ramp.steps + 1;
    if let (true, Some(last)) = (done, &previous) {
        write_extxyz(&cmd.out.join("final.xyz"), last)?;
    }
    drop(lock);
    let mut out = format!(
        "{}: {} of {} steps from {}, {events} events (chargran's criterion; not analysed), {}\n",
        cmd.out.display(),
        rows.len() - 1,
        ramp.steps,
        cmd.dir.display(),
        if done { "finished" } else { "unfinished (LAMMPS stopped early)" }
    );
    if !unconverged.is_empty() {
        out.push_str(&format!("note: max|F| above tol {:e} at steps {unconverged:?}\n", ramp.tol));
    }
    Ok(out)
}

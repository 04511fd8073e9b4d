//! A run's snapshots as one multi-frame extended XYZ (docs/run-directories.md, "Trajectories"): the frames that
//! OVITO plays as an animation and ASE reads with `ase.io.read(path, ":")`.
//!
//! Each frame is the snapshot's state as chargran writes every configuration
//! ([`format_extxyz`]: the same columns, the Lattice of the sheared cell, `strain_xy`, `field`
//! and the potential's parameters), its info line followed by the keys of the step's row of
//! `steps.csv`: `step`, `energy` (U_elas + U_elec + U_field [q²/d], the key ASE takes as the
//! frame's energy) and `event` (1 where the step ends at a plastic event, else 0, as in
//! `steps.csv`). Frames come in step order.

use crate::io::{check_output_path, format_extxyz, read_extxyz, write_text};
use crate::rundir::{read_complete_steps, read_settings, StepRow, STEPS_FILE};
use crate::{Error, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// What [`write_trajectory`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Trajectory {
    /// The steps of the frames, in the file's order.
    pub steps: Vec<usize>,
    /// Snapshots left out: their step has no complete row in `steps.csv` yet (a run killed
    /// between the snapshot and the row, whose resume removes the snapshot).
    pub left_out: Vec<usize>,
    /// N, the particles of every frame.
    pub n: usize,
}

/// The snapshots of the run directory `dir` (`snapshots/step_NNNNNN.xyz`), as (step, path) in
/// step order; a run without a `snapshots/` folder has none. The directory must be a run
/// directory (its `run.toml` read as [`read_settings`] reads it).
pub fn snapshot_files(dir: &Path) -> Result<Vec<(usize, PathBuf)>> {
    read_settings(dir)?;
    let folder = dir.join("snapshots");
    if !folder.is_dir() {
        return Ok(Vec::new());
    }
    let mut found = Vec::new();
    for entry in std::fs::read_dir(&folder).map_err(|e| Error::io(&folder, e))? {
        let entry = entry.map_err(|e| Error::io(&folder, e))?;
        let name = entry.file_name();
        // Temporaries (".step_…") and the user's own files are not snapshots.
        let Some(step) = name.to_str().and_then(snapshot_step) else { continue };
        found.push((step, entry.path()));
    }
    found.sort();
    Ok(found)
}

/// The step of a snapshot's file name `step_NNNNNN.xyz` (at least six digits).
fn snapshot_step(name: &str) -> Option<usize> {
    let digits = name.strip_prefix("step_")?.strip_suffix(".xyz")?;
    if digits.len() < 6 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// One frame: the snapshot `state`'s extended XYZ with the row's keys after its info line.
fn frame(text: &str, row: &StepRow) -> String {
    let (count, rest) = text.split_once('\n').expect("a formatted state has a count line");
    let (info, body) = rest.split_once('\n').expect("a formatted state has an info line");
    format!("{count}\n{info} step={} energy={:?} event={}\n{body}", row.step, row.energy_total, u8::from(row.event))
}

/// Write the snapshots of the run directory `dir` to `out` as one multi-frame extended XYZ
/// (the module's layout), atomically. `option` names the output in messages (`-o` for the
/// program, `path` for Python). Refused: a directory that is not a run directory, one without
/// snapshots, an output path that is a directory or inside the run's `snapshots/`, and a
/// snapshot whose strain and field are not those of its step's row in `steps.csv` (a file that
/// is not the run's).
pub fn write_trajectory(dir: &Path, out: &Path, option: &str) -> Result<Trajectory> {
    let snapshots = snapshot_files(dir)?;
    check_output_path(out, option)?;
    if snapshots.is_empty() {
        return Err(Error::in_file(
            dir,
            "the run has no snapshots (snapshots/step_NNNNNN.xyz): start it with --save-every 10 for one every 10 \
             steps",
        ));
    }
    let mut refused: Vec<(&str, &Path)> = vec![(option, out)];
    refused.extend(snapshots.iter().map(|(_, p)| ("snapshot", p.as_path())));
    crate::io::refuse_same_file(&refused)?;
    let (steps, _) = read_complete_steps(&dir.join(STEPS_FILE))?;
    let mut text = String::new();
    let mut written = Trajectory { steps: Vec::new(), left_out: Vec::new(), n: 0 };
    for (step, path) in &snapshots {
        let Some(row) = steps.rows().iter().find(|r| r.step == *step) else {
            written.left_out.push(*step);
            continue;
        };
        let state = read_extxyz(path)?;
        if state.cell.strain_xy.to_bits() != row.strain_xy.to_bits()
            || state.field[0].to_bits() != row.field_x.to_bits()
            || state.field[1].to_bits() != row.field_y.to_bits()
        {
            return Err(Error::in_file(
                path,
                format!(
                    "strain_xy = {:?}, field = ({:?}, {:?}), but step {step} of steps.csv is at strain_xy = {:?}, \
                     field = ({:?}, {:?}): not this run's snapshot",
                    state.cell.strain_xy, state.field[0], state.field[1], row.strain_xy, row.field_x, row.field_y
                ),
            ));
        }
        written.n = state.n();
        text.push_str(&frame(&format_extxyz(&state), row));
        written.steps.push(*step);
    }
    if written.steps.is_empty() {
        return Err(Error::in_file(
            dir,
            "no snapshot has its step in steps.csv yet (the run was stopped before its first snapshot's row)",
        ));
    }
    write_text(out, &text)?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshot_names_are_step_and_six_or_more_digits() {
        assert_eq!(snapshot_step("step_000050.xyz"), Some(50));
        assert_eq!(snapshot_step("step_1000000.xyz"), Some(1_000_000));
        assert_eq!(snapshot_step("step_50.xyz"), None);
        assert_eq!(snapshot_step(".step_000050.xyz.tmp"), None);
        assert_eq!(snapshot_step("step_00005a.xyz"), None);
    }
}

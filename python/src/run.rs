//! The run-directory files through the library's readers (`chargran::rundir`): `steps.csv` as
//! numpy columns, `events.json` and `run.toml` as Python objects, `stopped.json`'s reason.
//! `chargran.read_run` (python/chargran/_run.py) puts them together.

use crate::errors::OrRaise;
use crate::values::to_python;
use chargran::rundir::{self, StepColumn, STEP_COLUMNS};
use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// _read_steps(path) -> dict: the columns of a `steps.csv`, in the file's column order
/// (docs/run-directories.md, "Run directories"), as numpy arrays: `step` and `iterations` int64, `event` bool,
/// the others float64 in their units (strain_xy; field_x, field_y [q/d²]; energies [q²/d];
/// stress_xx, stress_xy, stress_yy, pressure [q²/d³]; polarization_x, polarization_y [q/d];
/// max_force [q²/d²]; lambda_min [q²/d³]).
#[pyfunction]
fn _read_steps<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let steps = rundir::read_steps(&path).or_raise(py)?;
    let d = PyDict::new(py);
    for &column in StepColumn::ALL {
        let name = column.name();
        match column {
            StepColumn::Step | StepColumn::Iterations => {
                let ints: Vec<i64> = steps
                    .rows()
                    .iter()
                    .map(|r| if column == StepColumn::Step { r.step as i64 } else { r.iterations as i64 })
                    .collect();
                d.set_item(name, PyArray1::from_vec(py, ints))?
            }
            StepColumn::Event => {
                d.set_item(name, PyArray1::from_vec(py, steps.rows().iter().map(|r| r.event).collect()))?
            }
            _ => d.set_item(name, PyArray1::from_vec(py, steps.column(column)))?,
        }
    }
    Ok(d)
}

/// _read_events(path) -> list[dict]: the records of an `events.json` (docs/run-directories.md, "`events.json`"),
/// read by the library's reader (a value missing or null in the file is None).
#[pyfunction]
fn _read_events<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let events = rundir::read_events(&path).or_raise(py)?;
    Ok(to_python(py, &events)?.into_bound(py))
}

/// _read_settings(dir) -> dict: the `run.toml` of a run directory, read and checked by the
/// library (every key; another format is refused with InputError).
#[pyfunction]
fn _read_settings<'py>(py: Python<'py>, dir: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let settings = rundir::read_settings(&dir).or_raise(py)?;
    Ok(to_python(py, &settings)?.into_bound(py))
}

/// _stopped_reason(dir) -> str | None: why the run in `dir` stopped early (its `stopped.json`),
/// None where it did not.
#[pyfunction]
fn _stopped_reason(dir: PathBuf) -> Option<String> {
    rundir::stopped_reason(&dir)
}

/// _write_trajectory(dir, path) -> dict: the snapshots of the run directory `dir` as one
/// multi-frame extended XYZ at `path`, as `chargran trajectory DIR -o PATH` writes it (same
/// bytes; docs/run-directories.md, "Trajectories"); returns its summary (steps: the frames' steps, left_out: the
/// snapshots without a row in steps.csv yet, n).
#[pyfunction]
fn _write_trajectory<'py>(py: Python<'py>, dir: PathBuf, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let written = rundir::write_trajectory(&dir, &path, "path").or_raise(py)?;
    Ok(to_python(py, &written)?.into_bound(py))
}

/// _snapshot_files(dir) -> list[(int, str)]: the snapshots of the run directory `dir` as
/// (step, path), in step order.
#[pyfunction]
fn _snapshot_files(py: Python<'_>, dir: PathBuf) -> PyResult<Vec<(usize, PathBuf)>> {
    rundir::snapshot_files(&dir).or_raise(py)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(_read_steps, m)?)?;
    m.add_function(wrap_pyfunction!(_read_events, m)?)?;
    m.add_function(wrap_pyfunction!(_read_settings, m)?)?;
    m.add_function(wrap_pyfunction!(_stopped_reason, m)?)?;
    m.add_function(wrap_pyfunction!(_write_trajectory, m)?)?;
    m.add_function(wrap_pyfunction!(_snapshot_files, m)?)?;
    // The columns of steps.csv, in the order they are written.
    m.add("STEP_COLUMNS", STEP_COLUMNS.to_vec())?;
    Ok(())
}

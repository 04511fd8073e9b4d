//! The protocols from Python: `relax`, `prepare` and the AQS ramps (`shear`, `field`) into
//! run directories, with the command-line program's settings and defaults. They release the
//! GIL while they compute, on `threads=` worker threads (`watch::on_threads`), and report to
//! a `progress` callable (`watch::Watch`); Ctrl-C (or any signal whose Python handler raises,
//! or an exception of the callable) stops them: the ramps between steps, after the step's
//! checkpoint (the directory resumes to the same files), `prepare` at its next progress report
//! (nothing is written), `relax` between its stages and every 100 FIRE iterations.

use crate::errors::{invalid_argument, OrRaise};
use crate::values::to_python;
use crate::watch::{on_threads, Watch};
use crate::State;
use chargran::control::Control;
use chargran::io::read_extxyz;
use chargran::minimize::{relax_watched, Method, RelaxOptions};
use chargran::observables::ForceField;
use chargran::protocols::prepare::{default_l_in, prepare_until, PrepareOptions};
use chargran::protocols::ramp::start;
use chargran::protocols::request::{OptionNames, RampRequest};
use chargran::spectrum::Solver;
use chargran::state::PotentialParams;
use pyo3::prelude::*;
use std::path::{Path, PathBuf};

fn parse_method(py: Python<'_>, s: &str) -> PyResult<Method> {
    match s {
        "auto" => Ok(Method::Auto),
        "fire" => Ok(Method::Fire),
        "newton" => Ok(Method::Newton),
        _ => Err(invalid_argument(py, format!("minimizer {s:?}: expected \"auto\", \"fire\" or \"newton\""))),
    }
}

/// relax(state, tol=1e-10, minimizer="auto", max_iter=200000, threads=None) -> (State, dict):
/// relax `state` at its strain and field, as `chargran relax` does (same minimizer, same bits):
/// `tol` is the force tolerance max_i |F_i| [q²/d²]; `minimizer` "auto" (Newton, FIRE where
/// the Hessian is indefinite, Newton polish), "fire" (FIRE 2.0) or "newton"; `max_iter` caps
/// the iterations of the whole relaxation; `threads` the worker threads (default:
/// `set_num_threads`'s, else one per core). Returns the relaxed state (tracked positions, not
/// wrapped) and the report of `chargran relax --json`: converged (max|F| ≤ tol, or within the
/// force floor where tol lies below it, and λ_min > 0), path (the methods taken), iterations,
/// force_evaluations, hessian_evaluations, max_force [q²/d²], energy [q²/d], lambda_min
/// [q²/d³], wall_time_s [s], and force_floor [q²/d²] only where the minimum ended above tol at
/// the floor (MODEL.md, "The force floor"). A relaxation that does not converge is returned
/// with converged False (not raised). Ctrl-C stops it between its stages and every 100 FIRE
/// iterations and raises KeyboardInterrupt.
#[pyfunction]
#[pyo3(signature = (state, tol = 1e-10, minimizer = "auto", max_iter = 200_000, threads = None))]
fn relax<'py>(
    py: Python<'py>,
    state: &State,
    tol: f64,
    minimizer: &str,
    max_iter: usize,
    threads: Option<usize>,
) -> PyResult<(State, Bound<'py, PyAny>)> {
    chargran::minimize::check_tolerance(tol).map_err(|m| invalid_argument(py, format!("tol={m}")))?;
    if max_iter == 0 {
        return Err(invalid_argument(py, "max_iter=0: the relaxation needs at least 1 iteration"));
    }
    let options = RelaxOptions { tol, method: parse_method(py, minimizer)?, max_iter, ..Default::default() };
    let mut s = state.inner.clone();
    let watch = Watch::new("relax", None);
    // As `chargran relax` does: a force field of its own, built at the input state.
    let outcome = on_threads(py, threads, || -> chargran::Result<_> {
        let mut ff = ForceField::new(&s)?;
        Ok(relax_watched(&mut s, &mut ff, &Solver::default(), &options, None, &watch)?.report)
    })?;
    let report = watch.finish(py, outcome)?;
    Ok((State::of(s), to_python(py, &report)?.into_bound(py)))
}

/// prepare(n=1000, phi=0.9, seed=1, l_in=None, dphi=0.01, kn=20000.0, alpha=0.1, rc=12.5,
/// threads=None, progress=None) -> (State, dict): the paper's preparation protocol, as
/// `chargran prepare` runs it with the same options (same bits): `n` disks (a multiple of 4;
/// half small d = 1, half large 1.4, half of each charged +1), placed at random (seed `seed`)
/// in a box of side `l_in` [d] (default 50·√(n/1000)), damped MD, compression in
/// packing-fraction steps `dphi` to `phi`, final relaxation; `kn` [q²/d⁴], `alpha` [1/d] and
/// `rc` [d] are the potential's parameters; `threads` the worker threads; `progress` a callable
/// given a dict at each stage and compression step (python/chargran/_progress.py), None for
/// none. Returns the packing and the summary of `chargran prepare --json` (n, box_length [d],
/// phi, pressure [q²/d³], max_force [q²/d²], lambda_min [q²/d³], rattlers, mean_contacts,
/// md_steps, compression_steps, compression_iterations, compression_steps_at_budget, seed,
/// wall_time_s [s], stage_times_s (placement, damped_md, compression, final_relaxation [s]),
/// final_relaxation). Ctrl-C, or an exception raised by `progress`, stops it at its next
/// progress report and is raised.
#[pyfunction]
#[pyo3(signature = (n = 1000, phi = 0.9, seed = 1, l_in = None, dphi = 0.01, kn = 20000.0, alpha = 0.1, rc = 12.5, threads = None, progress = None))]
#[allow(clippy::too_many_arguments)]
fn prepare<'py>(
    py: Python<'py>,
    n: usize,
    phi: f64,
    seed: u64,
    l_in: Option<f64>,
    dphi: f64,
    kn: f64,
    alpha: f64,
    rc: f64,
    threads: Option<usize>,
    progress: Option<Py<PyAny>>,
) -> PyResult<(State, Bound<'py, PyAny>)> {
    let options = PrepareOptions {
        n,
        phi,
        seed,
        l_in: l_in.unwrap_or_else(|| default_l_in(n)),
        dphi,
        params: PotentialParams { kn, alpha, rc },
        ..Default::default()
    };
    chargran::protocols::prepare::validate(&options).or_raise(py)?;
    let watch = Watch::new("prepare", progress);
    let outcome = on_threads(py, threads, || {
        prepare_until(&options, |stage, fraction| watch.prepare_progress(stage, fraction), || watch.stop_reason())
    })?;
    let (state, summary) = watch.finish(py, outcome)?;
    Ok((State::of(state), to_python(py, &summary)?.into_bound(py)))
}

/// The request of a new ramp, as `chargran shear|field` makes it (src/commands/ramp.rs), the
/// options named as the Python functions name them.
#[allow(clippy::too_many_arguments)]
fn new_run_request(
    input: &Path,
    control: Control,
    step: Option<f64>,
    steps: Option<usize>,
    to: Option<f64>,
    tol: Option<f64>,
    save_every: Option<usize>,
    event_analysis: bool,
) -> RampRequest {
    let field = control != Control::StrainXy;
    let (to_opt, step_opt) = if field { ("to_field", "dfield") } else { ("to_strain", "dgamma") };
    RampRequest {
        step,
        steps,
        to,
        tol,
        save_every,
        analyse_events: event_analysis,
        names: OptionNames { step: step_opt, steps: "steps", to: to_opt, placeholders: ("", "") },
        ..RampRequest::new(control, input.to_path_buf())
    }
}

/// _ramp(control, input, out, resume, step, steps, to, tol, save_every, force, event_analysis,
/// direction_given, threads, progress) -> dict: the work of `chargran.shear` and `chargran.field` (which document
/// it): start a run in `out` from the configuration file `input`, or continue the run in `out`
/// when `resume`, on `threads` worker threads (run.toml records the count), reporting to
/// `progress` (a callable or None). Returns the run's summary (steps, events detected, analysed_events,
/// final_control, wall_time_s, median_step_s, mean_event_analysis_s [s]).
#[pyfunction]
#[pyo3(signature = (control, input, out, resume, step, steps, to, tol, save_every, force, event_analysis, direction_given, threads = None, progress = None))]
#[allow(clippy::too_many_arguments)]
fn _ramp<'py>(
    py: Python<'py>,
    control: &str,
    input: Option<PathBuf>,
    out: PathBuf,
    resume: bool,
    step: Option<f64>,
    steps: Option<usize>,
    to: Option<f64>,
    tol: Option<f64>,
    save_every: Option<usize>,
    force: bool,
    event_analysis: bool,
    direction_given: bool,
    threads: Option<usize>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let control = match control {
        "strain_xy" => Control::StrainXy,
        "field_x" => Control::FieldX,
        "field_y" => Control::FieldY,
        c => return Err(invalid_argument(py, format!("control {c:?}: expected strain_xy, field_x or field_y"))),
    };
    let field = control != Control::StrainXy;
    let (to_opt, step_opt) = if field { ("to_field", "dfield") } else { ("to_strain", "dgamma") };
    let watch = Watch::new(if field { "field" } else { "shear" }, progress);
    let summary = if resume {
        let given = [
            ("a starting state", input.is_some()),
            ("steps", steps.is_some()),
            (to_opt, to.is_some()),
            (step_opt, step.is_some()),
            ("tol", tol.is_some()),
            ("save_every", save_every.is_some()),
            ("direction", direction_given),
            ("force", force),
            ("event_analysis", !event_analysis),
        ];
        let conflicting: Vec<&str> = given.iter().filter(|g| g.1).map(|g| g.0).collect();
        if !conflicting.is_empty() {
            return Err(invalid_argument(
                py,
                format!(
                    "resume=True continues the run in {} with the settings in its run.toml; it takes no {}: to change \
                 settings, start a new run",
                    out.display(),
                    conflicting.join(", ")
                ),
            ));
        }
        let result =
            on_threads(py, threads, || chargran::protocols::ramp::resume(&out, &watch, Some(&control.protocol())))?;
        watch.finish(py, result)?
    } else {
        let input = input.ok_or_else(|| invalid_argument(py, "a starting state (a State or a file) is required"))?;
        let request = new_run_request(&input, control, step, steps, to, tol, save_every, event_analysis);
        // The step's magnitude is checked before the input is read.
        request.magnitude().or_raise(py)?;
        let settings = read_extxyz(&input).and_then(|state| request.resolve(&state)).or_raise(py)?;
        let result = on_threads(py, threads, || start(&settings, &out, force, &watch))?;
        watch.finish(py, result)?
    };
    Ok(to_python(py, &summary)?.into_bound(py))
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(relax, m)?)?;
    m.add_function(wrap_pyfunction!(prepare, m)?)?;
    m.add_function(wrap_pyfunction!(_ramp, m)?)?;
    Ok(())
}

//! `chargran bench relax CONFIG.xyz [--dgamma 1e-4] [--tol 1e-10] [--repeat N] [--skip-fire]
//! [--json]`: times one AQS step from a relaxed state: the fast path (predictor and chord on the
//! previous factorization), a cold relaxation, and FIRE alone.

use super::{check_repeat, median_time};
use crate::commands::LinearAlgebraArg;
use crate::control::Control;
use crate::io::read_extxyz;
use crate::minimize::{relax, Method, RelaxOptions, Warm};
use crate::observables::ForceField;
use crate::response::LinearResponse;
use crate::spectrum::Solver;
use crate::state::State;
use crate::{Error, Result};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

/// Time one AQS step (fast path, cold auto, FIRE) from a relaxed state.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct RelaxArgs {
    /// Extended XYZ configuration (a relaxed state).
    pub config: PathBuf,
    /// Affine shear step Δγ.
    #[arg(allow_hyphen_values = true, long, default_value = "1e-4")]
    pub dgamma: f64,
    /// Force tolerance max_i |F_i| [q²/d²].
    #[arg(allow_hyphen_values = true, long, default_value = "1e-10")]
    pub tol: f64,
    /// Repetitions of the fast path (median reported).
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
    /// Skip the slow FIRE reference.
    #[arg(long)]
    pub skip_fire: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// The route of the factorizations.
    #[command(flatten)]
    pub linear_algebra: LinearAlgebraArg,
}

/// Timings of one AQS step.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct BenchRelaxReport {
    /// AQS step on the fast path: affine step + linear-response predictor + chord iterations +
    /// factorization and λ_min at the new state (the previous factorization given, as inside a
    /// protocol) [s], median.
    pub fast_step_s: f64,
    /// Path and iterations of the fast step.
    pub fast_path: String,
    /// Iterations of the fast step.
    pub fast_iterations: usize,
    /// `relax --minimizer auto` from the affinely sheared state, nothing given [s].
    pub auto_cold_s: f64,
    /// Its path.
    pub auto_cold_path: String,
    /// FIRE 2.0 alone from the affinely sheared state [s].
    pub fire_s: Option<f64>,
    /// FIRE iterations.
    pub fire_iterations: Option<usize>,
    /// max|F| positions difference between the fast and FIRE minima (max_i |Δr_i|).
    pub fast_vs_fire_max_dr: Option<f64>,
    /// λ_min at the new minimum.
    pub lambda_min: f64,
}

/// The fast path's median time, and its last step: path, iterations, λ_min, the minimum.
struct FastStep {
    seconds: f64,
    path: String,
    iterations: usize,
    lambda_min: f64,
    state: State,
}

/// Run `bench relax`; returns what it prints.
pub(crate) fn run(opts: &RelaxArgs) -> Result<String> {
    // The checks of `shear --dgamma` and `--tol`, before any work.
    if !(opts.dgamma.is_finite() && opts.dgamma > 0.0) {
        return Err(Error::InvalidArgument(format!("--dgamma {:?}: the step must be a positive number", opts.dgamma)));
    }
    crate::minimize::check_tolerance(opts.tol).map_err(|m| Error::InvalidArgument(format!("--tol {m}")))?;
    check_repeat("--repeat", opts.repeat)?;
    let base = read_extxyz(&opts.config)?;
    let end = base.cell.strain_xy + opts.dgamma;
    crate::state::check_strain(end).map_err(|m| {
        Error::InvalidArgument(format!(
            "--dgamma {:?} from the input's strain {:?} would end the step at {end:?}: {m}",
            opts.dgamma, base.cell.strain_xy
        ))
    })?;
    let mut ff = ForceField::new(&base)?;
    let solver = opts.linear_algebra.solver();
    let ropts = RelaxOptions { tol: opts.tol, ..Default::default() };
    let fast = time_fast_step(opts, &base, &mut ff, &solver, &ropts)?;
    let mut sheared = base.clone();
    sheared.cell.shear_affinely(&mut sheared.positions, opts.dgamma);
    let mut cold = sheared.clone();
    let t = Instant::now();
    let rc = relax(&mut cold, &mut ff, &solver, &ropts, None)?;
    let auto_cold_s = t.elapsed().as_secs_f64();
    let (fire_s, fire_iterations, dr) = if opts.skip_fire {
        (None, None, None)
    } else {
        let mut f = sheared.clone();
        let t = Instant::now();
        let rf = relax(&mut f, &mut ff, &solver, &RelaxOptions { method: Method::Fire, ..ropts }, None)?;
        let el = t.elapsed().as_secs_f64();
        let dr = f
            .positions
            .iter()
            .zip(&fast.state.positions)
            .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
            .fold(0.0, crate::flat::max_or_nan);
        (Some(el), Some(rf.report.iterations), Some(dr))
    };
    let report = BenchRelaxReport {
        fast_step_s: fast.seconds,
        fast_path: fast.path,
        fast_iterations: fast.iterations,
        auto_cold_s,
        auto_cold_path: rc.report.path.clone(),
        fire_s,
        fire_iterations,
        fast_vs_fire_max_dr: dr,
        lambda_min: fast.lambda_min,
    };
    Ok(if opts.json {
        serde_json::to_string(&report).expect("serializes") + "\n"
    } else {
        format_report(opts, &report, base.n())
    })
}

/// Time the fast path `opts.repeat` times from `base`: the affine step, the predictor and the
/// relaxation warm-started from `base`'s factorization and Ψ_min, as inside a protocol.
fn time_fast_step(
    opts: &RelaxArgs,
    base: &State,
    ff: &mut ForceField,
    solver: &Solver,
    ropts: &RelaxOptions,
) -> Result<FastStep> {
    let lr0 = LinearResponse::new(base, ff, solver)?;
    let psi0 = lr0.factor().lowest_modes(1, None, solver.eigen_tolerance)?.vectors.remove(0);
    let mut fast =
        FastStep { seconds: f64::NAN, path: String::new(), iterations: 0, lambda_min: f64::NAN, state: base.clone() };
    let mut failed = None;
    fast.seconds = median_time(opts.repeat, || {
        if failed.is_some() {
            return;
        }
        let mut s = base.clone();
        s.cell.shear_affinely(&mut s.positions, opts.dgamma);
        lr0.predict(base, Control::StrainXy, opts.dgamma, &mut s);
        match relax(&mut s, ff, solver, ropts, Some(Warm { response: &lr0, psi_min: Some(&psi0) })) {
            Ok(r) => {
                fast.path = r.report.path.clone();
                fast.iterations = r.report.iterations;
                fast.lambda_min = r.report.lambda_min;
                fast.state = s;
            }
            Err(e) => failed = Some(e),
        }
    });
    match failed {
        Some(e) => Err(e),
        None => Ok(fast),
    }
}

/// The lines `bench relax` prints for a state of `n` particles.
fn format_report(opts: &RelaxArgs, report: &BenchRelaxReport, n: usize) -> String {
    let mut t = format!(
        "AQS step Δγ = {:e} to max|F| ≤ {:e}, N = {}, {} threads\n",
        opts.dgamma,
        opts.tol,
        n,
        rayon::current_num_threads()
    );
    t += &format!(
        "  fast path (predictor + {}, {} its, incl. λ_min): {:.1} ms (median of {})\n",
        report.fast_path,
        report.fast_iterations,
        report.fast_step_s * 1e3,
        opts.repeat
    );
    t += &format!("  auto, cold ({}):            {:.1} ms\n", report.auto_cold_path, report.auto_cold_s * 1e3);
    if let (Some(s), Some(i), Some(d)) = (report.fire_s, report.fire_iterations, report.fast_vs_fire_max_dr) {
        t += &format!("  FIRE 2.0 alone: {:.2} s, {} iterations; max |Δr| vs fast path {:.2e}\n", s, i, d);
    }
    t
}

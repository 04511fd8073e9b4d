//! `chargran bench forces CONFIG.xyz [--repeat N] [--threads T] [--json]`: times full
//! evaluations of energy + forces + stress at a fixed state, the neighbour list reused as it
//! would be inside a minimizer (each evaluation recomputes everything from positions).

use crate::io::read_extxyz;
use crate::neighbor::DEFAULT_SKIN;
use crate::observables::{evaluate, ForceField};
use crate::potential::Kernel;
use crate::sparse::LinearAlgebra;
use crate::{Error, Result};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

/// The most repetitions a benchmark times: each one's time is kept for the median (8 bytes),
/// and a million force evaluations already take some 20 minutes at N = 1000 (1.2 ms each on
/// one thread).
pub const MAX_REPEAT: usize = 1_000_000;

/// `option` N within 1..=[`MAX_REPEAT`].
pub(crate) fn check_repeat(option: &str, n: usize) -> Result<()> {
    if (1..=MAX_REPEAT).contains(&n) {
        Ok(())
    } else {
        Err(Error::InvalidArgument(format!("{option} {n} must lie in 1..={MAX_REPEAT}")))
    }
}

/// Options of `bench forces`.
#[derive(Debug, Clone)]
pub struct BenchForcesOptions {
    /// The configuration.
    pub config: PathBuf,
    /// Number of timed evaluations.
    pub repeat: usize,
    /// Threads (None: one per core).
    pub threads: Option<usize>,
    /// Coulomb kernel.
    pub kernel: Kernel,
    /// JSON output.
    pub json: bool,
}

/// Result of `bench forces`.
#[derive(Debug, Clone, Serialize)]
pub struct BenchForcesReport {
    /// Mean wall time per evaluation [s].
    pub per_eval_s: f64,
    /// Pairs inside the cutoff.
    pub pairs: usize,
    /// Threads used.
    pub threads: usize,
    /// Fastest single evaluation [s].
    pub min_eval_s: f64,
    /// Pairs in the Verlet list (cutoff + skin).
    pub listed_pairs: usize,
    /// Number of timed evaluations.
    pub repeat: usize,
    /// "tabulated" or "exact".
    pub kernel: String,
}

/// Run the benchmark; returns what it prints.
pub fn run(opts: &BenchForcesOptions) -> Result<String> {
    check_repeat("--repeat", opts.repeat)?;
    let state = read_extxyz(&opts.config)?;
    let report = super::with_threads(opts.threads, || -> Result<BenchForcesReport> {
        let ff = ForceField::with(&state, opts.kernel, DEFAULT_SKIN)?;
        // Pairs strictly inside the cutoff.
        let rc2 = ff.potential.cutoff().powi(2);
        let pairs = ff
            .list
            .pairs()
            .filter(|&(i, j)| {
                let (a, b) = (state.positions[i], state.positions[j]);
                let (dx, dy) = state.cell.minimum_image(b[0] - a[0], b[1] - a[1]);
                dx * dx + dy * dy < rc2
            })
            .count();
        // Warm-up.
        for _ in 0..3 {
            std::hint::black_box(evaluate(&state, &ff.potential, &ff.list));
        }
        let mut times = Vec::with_capacity(opts.repeat);
        let start = Instant::now();
        for _ in 0..opts.repeat {
            let t = Instant::now();
            std::hint::black_box(evaluate(std::hint::black_box(&state), &ff.potential, &ff.list));
            times.push(t.elapsed().as_secs_f64());
        }
        let total = start.elapsed().as_secs_f64();
        Ok(BenchForcesReport {
            per_eval_s: total / opts.repeat as f64,
            pairs,
            threads: rayon::current_num_threads(),
            min_eval_s: times.iter().cloned().fold(f64::INFINITY, crate::flat::min_or_nan),
            listed_pairs: ff.list.n_pairs(),
            repeat: opts.repeat,
            kernel: match opts.kernel {
                Kernel::Exact => "exact".into(),
                Kernel::Tabulated => "tabulated".into(),
            },
        })
    })??;
    Ok(if opts.json {
        serde_json::to_string(&report).expect("serializes") + "\n"
    } else {
        format!(
            "energy + forces + stress, N = {}, {} pairs inside R_c ({} listed), {} thread(s), {} kernel\n\
             per evaluation: {:.3} ms (mean of {}), fastest {:.3} ms\n",
            state.n(),
            report.pairs,
            report.listed_pairs,
            report.threads,
            report.kernel,
            report.per_eval_s * 1e3,
            report.repeat,
            report.min_eval_s * 1e3
        )
    })
}

/// Options of `bench hessian`.
#[derive(Debug, Clone)]
pub struct BenchHessianOptions {
    /// The configuration (a relaxed state).
    pub config: PathBuf,
    /// Repetitions of each timed stage (the median is reported).
    pub repeat: usize,
    /// Also time the full dense eigendecomposition.
    pub dense: bool,
    /// The routes timed: `dense` or `sparse` alone, or both with `auto`.
    pub linear_algebra: LinearAlgebra,
    /// JSON output.
    pub json: bool,
    /// Only the sparse route's symbolic analysis ([`FactorSize`]).
    pub analysis_only: bool,
}

/// The size of the sparse route's Cholesky factor of the pinned operator, from its symbolic
/// analysis alone (`bench hessian --analysis-only`): what a factorization will store, known
/// before any is computed.
#[derive(Debug, Clone, Serialize)]
pub struct FactorSize {
    /// Particles.
    pub n: usize,
    /// Pairs in the neighbour list (inside the cutoff plus skin): the pattern analysed.
    pub listed_pairs: usize,
    /// Stored entries of the pinned operator's lower triangle.
    pub nnz_operator: usize,
    /// Stored entries of its Cholesky factor L (supernodes store their diagonal blocks whole).
    pub nnz_factor: usize,
    /// The memory L's values take (8 bytes an entry) [MB]: one factorization; the numeric
    /// factorization needs its workspace beside it, and a run may hold a few factors.
    pub factor_mb: f64,
    /// The ordering and symbolic factorization [s].
    pub symbolic_s: f64,
}

/// `bench hessian --analysis-only`: the symbolic analysis of `state`'s pattern.
fn factor_size(state: &crate::state::State, r: usize) -> Result<FactorSize> {
    use crate::sparse::{BlockPattern, SparseAnalysis};
    let ff = ForceField::new(state)?;
    // Every repetition is the analysis reported (the last one's is kept): at N = 9·10⁴ one
    // takes seconds, so none is done beside the timed ones.
    let mut analysis = None;
    let symbolic_s = median_time(r, || analysis = Some(SparseAnalysis::new(BlockPattern::of_list(&ff.list), true)));
    let analysis = analysis.expect("repeat ≥ 1, checked by the caller")?;
    Ok(FactorSize {
        n: state.n(),
        listed_pairs: ff.list.neighbors.len(),
        nnz_operator: analysis.nnz_lower(),
        nnz_factor: analysis.nnz_factor(),
        factor_mb: 8.0 * analysis.nnz_factor() as f64 / 1e6,
        symbolic_s,
    })
}

/// Median wall times [s] and sizes of one route's pipeline, given the assembled Hessian.
#[derive(Debug, Clone, Serialize)]
pub struct RouteTimes {
    /// Sparse route: the block pattern of the list laid out and analysed (AMD, symbolic
    /// Cholesky), done once per neighbour-list build.
    pub symbolic_s: Option<f64>,
    /// The factorization from the assembled Hessian (dense: H' and its Cholesky; sparse: the
    /// values of the pinned operator and its numeric Cholesky, the analysis reused).
    pub factorize_s: f64,
    /// Lowest eigenpair by shift-invert Lanczos from a random start, given the factorization.
    pub lowest_mode_s: f64,
    /// Lowest eigenpair warm-started from a perturbed Ψ_min, given the factorization.
    pub lowest_mode_warm_s: f64,
    /// 10 lowest modes, given the factorization.
    pub ten_modes_s: f64,
    /// Ξ, μ_Born and the H⁺ solves of all moduli, given the factorization.
    pub moduli_s: f64,
    /// Everything `inspect --modes 10 --moduli` does after reading the file.
    pub inspect_modes_moduli_s: f64,
    /// Stored entries of the factorized operator's lower triangle.
    pub nnz_operator: usize,
    /// Stored entries of its Cholesky factor L.
    pub nnz_factor: usize,
    /// λ_min found.
    pub lambda_min: f64,
}

/// The Hessian pipeline on the dense and the sparse route.
#[derive(Debug, Clone, Serialize)]
pub struct BenchHessianReport {
    /// Particles.
    pub n: usize,
    /// Hessian assembly from pair blocks [s].
    pub assemble_s: f64,
    /// Scalar nonzeros of H (2 × 2 blocks of the interacting pairs, both triangles, and the
    /// diagonal blocks).
    pub nnz_hessian: usize,
    /// The dense route (unless `--linear-algebra sparse`).
    pub dense: Option<RouteTimes>,
    /// The sparse route (unless `--linear-algebra dense`).
    pub sparse: Option<RouteTimes>,
    /// The route `auto` takes at this N.
    pub auto_route: LinearAlgebra,
    /// Full dense eigendecomposition (with --dense) [s].
    pub dense_eigen_s: Option<f64>,
    /// Threads.
    pub threads: usize,
}

pub(crate) fn median_time(repeat: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..repeat)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// Time one route (`route` is dense or sparse) on `state` with its assembled Hessian `h`.
fn time_route(
    state: &crate::state::State,
    h: &crate::hessian::Hessian,
    route: LinearAlgebra,
    r: usize,
) -> Result<RouteTimes> {
    use crate::response::LinearResponse;
    use crate::sparse::{BlockPattern, SparseAnalysis};
    use crate::spectrum::RestrictedFactor;
    let mut ff = ForceField::new(state)?;
    ff.linear_algebra = route;
    let symbolic_s = (route == LinearAlgebra::Sparse).then(|| {
        median_time(r, || {
            std::hint::black_box(SparseAnalysis::new(BlockPattern::of_list(&ff.list), true).expect("analysis"));
        })
    });
    let factor = RestrictedFactor::factorize(h, 0.0, &ff)?;
    let factorize_s = median_time(r, || {
        std::hint::black_box(RestrictedFactor::factorize(h, 0.0, &ff).ok());
    });
    let (nnz_operator, nnz_factor) = factor.nnz();
    let mut lambda_min = f64::NAN;
    let mut psi = Vec::new();
    let lowest_mode_s = median_time(r, || {
        let m = factor.lowest_modes(1, None, 1e-10).expect("lowest mode");
        lambda_min = m.values[0];
        psi = m.vectors[0].clone();
    });
    // A warm start as a protocol has it: the previous step's Ψ_min, slightly off.
    let mut start = psi.clone();
    for (k, x) in start.iter_mut().enumerate() {
        *x += 1e-2 * ((k as f64 * 0.618).fract() - 0.5) / (psi.len() as f64).sqrt();
    }
    let lowest_mode_warm_s = median_time(r, || {
        std::hint::black_box(factor.lowest_modes(1, Some(&start), 1e-10).expect("lowest mode"));
    });
    let ten_modes_s = median_time(r, || {
        std::hint::black_box(factor.lowest_modes(10, None, 1e-10).expect("modes"));
    });
    let lr = LinearResponse::new(state, &mut ff)?;
    let moduli_s = median_time(r, || {
        std::hint::black_box(lr.moduli(state, lambda_min));
    });
    let inspect_modes_moduli_s = median_time(r, || {
        let mut ff = ForceField::new(state).expect("force field");
        ff.linear_algebra = route;
        let ev = ff.evaluate(state).expect("evaluate");
        std::hint::black_box(ev);
        let lr = LinearResponse::new(state, &mut ff).expect("stable");
        let modes = lr.factor().lowest_modes(10, None, 1e-10).expect("modes");
        std::hint::black_box(lr.moduli(state, modes.values[0]));
    });
    Ok(RouteTimes {
        symbolic_s,
        factorize_s,
        lowest_mode_s,
        lowest_mode_warm_s,
        ten_modes_s,
        moduli_s,
        inspect_modes_moduli_s,
        nnz_operator,
        nnz_factor,
        lambda_min,
    })
}

/// Run `bench hessian`.
pub fn run_hessian(opts: &BenchHessianOptions) -> Result<String> {
    use crate::hessian::Hessian;
    use crate::spectrum::dense_modes;
    check_repeat("--repeat", opts.repeat)?;
    let state = read_extxyz(&opts.config)?;
    let r = opts.repeat;
    if opts.analysis_only {
        if opts.linear_algebra == LinearAlgebra::Dense {
            return Err(Error::InvalidArgument(
                "--analysis-only analyses the sparse route's factor; it cannot be combined with --linear-algebra dense"
                    .into(),
            ));
        }
        let size = factor_size(&state, r)?;
        return Ok(if opts.json {
            serde_json::to_string(&size).expect("serializes") + "\n"
        } else {
            format!(
                "Sparse Cholesky of the pinned Hessian, N = {} ({} listed pairs), symbolic analysis only (median of {r}: {:.2} ms)\n  stored: operator {}, L {} ({:.0} MB of values)\n",
                size.n,
                size.listed_pairs,
                size.symbolic_s * 1e3,
                size.nnz_operator,
                size.nnz_factor,
                size.factor_mb
            )
        });
    }
    let ff = ForceField::new(&state)?;
    let h = Hessian::assemble(&state, &ff.potential, &ff.list);
    let assemble_s = median_time(r, || {
        std::hint::black_box(Hessian::assemble(&state, &ff.potential, &ff.list));
    });
    let timed = |route: LinearAlgebra| -> Result<Option<RouteTimes>> {
        if opts.linear_algebra == LinearAlgebra::Auto || opts.linear_algebra == route {
            time_route(&state, &h, route, r).map(Some)
        } else {
            Ok(None)
        }
    };
    let dense = timed(LinearAlgebra::Dense)?;
    let sparse = timed(LinearAlgebra::Sparse)?;
    let dense_eigen_s = if opts.dense {
        Some(median_time(1, || {
            std::hint::black_box(dense_modes(&h, usize::MAX).expect("dense"));
        }))
    } else {
        None
    };
    let report = BenchHessianReport {
        n: state.n(),
        assemble_s,
        nnz_hessian: 4 * h.n + 8 * h.pairs.len(),
        dense,
        sparse,
        auto_route: LinearAlgebra::Auto.resolved(state.n()),
        dense_eigen_s,
        threads: rayon::current_num_threads(),
    };
    Ok(if opts.json {
        serde_json::to_string(&report).expect("serializes") + "\n"
    } else {
        let ms = |s: f64| format!("{:10.2} ms", s * 1e3);
        let mut t = format!(
            "Hessian pipeline, N = {}, {} threads (median of {}); auto takes the {} route\n",
            state.n(),
            report.threads,
            r,
            report.auto_route
        );
        t += &format!("  assemble H              {}   nnz(H) = {}\n", ms(assemble_s), report.nnz_hessian);
        for (name, route) in [("dense", &report.dense), ("sparse", &report.sparse)] {
            let Some(x) = route else { continue };
            t += &format!("  {name} route\n");
            if let Some(s) = x.symbolic_s {
                t += &format!("    symbolic (AMD)        {}\n", ms(s));
            }
            t += &format!(
                "    factorize             {}   stored: operator {}, L {}\n",
                ms(x.factorize_s),
                x.nnz_operator,
                x.nnz_factor
            );
            t += &format!("    λ_min (Lanczos, cold) {}   λ_min = {:.12}\n", ms(x.lowest_mode_s), x.lambda_min);
            t += &format!("    λ_min (Lanczos, warm) {}\n", ms(x.lowest_mode_warm_s));
            t += &format!("    10 lowest modes       {}\n", ms(x.ten_modes_s));
            t += &format!("    moduli (H⁺ solves)    {}\n", ms(x.moduli_s));
            t += &format!("    inspect --modes 10 --moduli (no I/O) {}\n", ms(x.inspect_modes_moduli_s));
        }
        if let Some(d) = dense_eigen_s {
            t += &format!("  dense eigen (all)       {}\n", ms(d));
        }
        t
    })
}

/// Options of `bench relax`.
#[derive(Debug, Clone)]
pub struct BenchRelaxOptions {
    /// A relaxed configuration.
    pub config: PathBuf,
    /// Affine shear step Δγ.
    pub dgamma: f64,
    /// Force tolerance.
    pub tol: f64,
    /// Repetitions of the fast path (median reported).
    pub repeat: usize,
    /// Skip the (slow) FIRE reference.
    pub skip_fire: bool,
    /// How the restricted Hessian is factorized.
    pub linear_algebra: LinearAlgebra,
    /// JSON output.
    pub json: bool,
}

/// Timings of one AQS step.
#[derive(Debug, Clone, Serialize)]
pub struct BenchRelaxReport {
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

/// Run `bench relax`.
pub fn run_relax(opts: &BenchRelaxOptions) -> Result<String> {
    use crate::control::Control;
    use crate::minimize::{relax, Method, RelaxOptions, Warm};
    use crate::response::LinearResponse;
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
    ff.linear_algebra = opts.linear_algebra;
    let lr0 = LinearResponse::new(&base, &mut ff)?;
    let psi0 = lr0.factor().lowest_modes(1, None, 1e-10)?.vectors.remove(0);
    let ropts = RelaxOptions { tol: opts.tol, ..Default::default() };
    let mut sheared = base.clone();
    sheared.cell.shear_affinely(&mut sheared.positions, opts.dgamma);
    let mut fast_state = base.clone();
    let mut fast_path = String::new();
    let mut fast_iterations = 0;
    let mut lambda_min = f64::NAN;
    let mut failed = None;
    let fast_step_s = median_time(opts.repeat, || {
        if failed.is_some() {
            return;
        }
        let mut s = base.clone();
        s.cell.shear_affinely(&mut s.positions, opts.dgamma);
        lr0.predict(&base, Control::StrainXy, opts.dgamma, &mut s);
        match relax(&mut s, &mut ff, &ropts, Some(Warm { response: &lr0, psi_min: Some(&psi0) })) {
            Ok(r) => {
                fast_path = r.report.path.clone();
                fast_iterations = r.report.iterations;
                lambda_min = r.report.lambda_min;
                fast_state = s;
            }
            Err(e) => failed = Some(e),
        }
    });
    if let Some(e) = failed {
        return Err(e);
    }
    let mut cold = sheared.clone();
    let t = Instant::now();
    let rc = relax(&mut cold, &mut ff, &ropts, None)?;
    let auto_cold_s = t.elapsed().as_secs_f64();
    let (fire_s, fire_iterations, dr) = if opts.skip_fire {
        (None, None, None)
    } else {
        let mut f = sheared.clone();
        let t = Instant::now();
        let rf = relax(&mut f, &mut ff, &RelaxOptions { method: Method::Fire, ..ropts }, None)?;
        let el = t.elapsed().as_secs_f64();
        let dr = f
            .positions
            .iter()
            .zip(&fast_state.positions)
            .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
            .fold(0.0, crate::flat::max_or_nan);
        (Some(el), Some(rf.report.iterations), Some(dr))
    };
    let report = BenchRelaxReport {
        fast_step_s,
        fast_path,
        fast_iterations,
        auto_cold_s,
        auto_cold_path: rc.report.path.clone(),
        fire_s,
        fire_iterations,
        fast_vs_fire_max_dr: dr,
        lambda_min,
    };
    Ok(if opts.json {
        serde_json::to_string(&report).expect("serializes") + "\n"
    } else {
        let mut t = format!(
            "AQS step Δγ = {:e} to max|F| ≤ {:e}, N = {}, {} threads\n",
            opts.dgamma,
            opts.tol,
            base.n(),
            rayon::current_num_threads()
        );
        t += &format!(
            "  fast path (predictor + {}, {} its, incl. λ_min): {:.1} ms (median of {})\n",
            report.fast_path,
            report.fast_iterations,
            fast_step_s * 1e3,
            opts.repeat
        );
        t += &format!("  auto, cold ({}):            {:.1} ms\n", report.auto_cold_path, auto_cold_s * 1e3);
        if let (Some(s), Some(i), Some(d)) = (fire_s, fire_iterations, dr) {
            t += &format!("  FIRE 2.0 alone: {:.2} s, {} iterations; max |Δr| vs fast path {:.2e}\n", s, i, d);
        }
        t
    })
}

//! `chargran bench hessian CONFIG.xyz [--repeat N] [--dense] [--linear-algebra ...]
//! [--analysis-only] [--json]`: times the Hessian pipeline (assembly, factorization, lowest
//! modes, moduli) on the dense and the sparse route.

use super::{check_repeat, median_time};
use crate::commands::LinearAlgebraArg;
use crate::io::read_extxyz;
use crate::observables::ForceField;
use crate::sparse::LinearAlgebra;
use crate::{Error, Result};
use serde::Serialize;
use std::path::PathBuf;

/// Time the Hessian pipeline: assembly, factorization, lowest modes, moduli.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct HessianArgs {
    /// Extended XYZ configuration (a relaxed state).
    pub config: PathBuf,
    /// Repetitions per stage (median reported).
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
    /// Also time the full dense eigendecomposition of the restricted Hessian.
    #[arg(long)]
    pub dense: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// The routes timed: `dense` or `sparse` alone, or both with `auto`.
    #[command(flatten)]
    pub linear_algebra: LinearAlgebraArg,
    /// Stop after the sparse route's symbolic analysis: the stored entries of the Cholesky
    /// factor and the memory their values take, without factorizing (whether a system fits
    /// in memory, before it is run).
    #[arg(long = "analysis-only", conflicts_with = "dense")]
    pub analysis_only: bool,
}

/// The size of the sparse route's Cholesky factor of the pinned operator, from its symbolic
/// analysis alone (`bench hessian --analysis-only`): what a factorization will store, known
/// before any is computed.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct FactorSize {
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
pub(crate) struct RouteTimes {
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
pub(crate) struct BenchHessianReport {
    /// Particles.
    pub n: usize,
    /// Hessian assembly from pair blocks [s].
    pub assemble_s: f64,
    /// Scalar nonzeros of H (2 × 2 blocks of the interacting pairs, both triangles, and the
    /// diagonal blocks).
    pub nnz_hessian: usize,
    /// The dense route (unless `--linear-algebra sparse`).
    pub dense: Option<RouteTimes>,
    /// The sparse route (with `auto` or `--linear-algebra sparse`).
    pub sparse: Option<RouteTimes>,
    /// The preconditioned route (with `--linear-algebra preconditioned`): its "factorize" is
    /// the contact network's Cholesky and the Davidson check of positive definiteness, whose
    /// mode is then λ_min.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preconditioned: Option<RouteTimes>,
    /// The route `auto` takes at this N.
    pub auto_route: LinearAlgebra,
    /// Full dense eigendecomposition (with --dense) [s].
    pub dense_eigen_s: Option<f64>,
    /// Threads.
    pub threads: usize,
}

/// Time one route (`route` is dense, sparse or preconditioned) on `state` with its assembled Hessian `h`.
fn time_route(
    state: &crate::state::State,
    h: &crate::hessian::Hessian,
    route: LinearAlgebra,
    r: usize,
) -> Result<RouteTimes> {
    use crate::response::LinearResponse;
    use crate::sparse::{BlockPattern, SparseAnalysis};
    use crate::spectrum::Solver;
    let mut ff = ForceField::new(state)?;
    let solver = Solver::new(route);
    let symbolic_s = (route == LinearAlgebra::Sparse).then(|| {
        median_time(r, || {
            std::hint::black_box(SparseAnalysis::new(BlockPattern::of_list(&ff.list), true).expect("analysis"));
        })
    });
    let factor = solver.factorize(h, 0.0, &ff.list)?;
    let factorize_s = median_time(r, || {
        std::hint::black_box(solver.factorize(h, 0.0, &ff.list).ok());
    });
    let (nnz_operator, nnz_factor) = factor.nnz();
    let mut lambda_min = f64::NAN;
    let mut psi = Vec::new();
    let lowest_mode_s = median_time(r, || {
        let m = factor.lowest_modes(1, None, solver.eigen_tolerance).expect("lowest mode");
        lambda_min = m.values[0];
        psi = m.vectors[0].clone();
    });
    // A warm start as a protocol has it: the previous step's Ψ_min, slightly off.
    let mut start = psi.clone();
    for (k, x) in start.iter_mut().enumerate() {
        *x += 1e-2 * ((k as f64 * 0.618).fract() - 0.5) / (psi.len() as f64).sqrt();
    }
    let lowest_mode_warm_s = median_time(r, || {
        std::hint::black_box(factor.lowest_modes(1, Some(&start), solver.eigen_tolerance).expect("lowest mode"));
    });
    let ten_modes_s = median_time(r, || {
        std::hint::black_box(factor.lowest_modes(10, None, solver.eigen_tolerance).expect("modes"));
    });
    let lr = LinearResponse::new(state, &mut ff, &solver)?;
    let moduli_s = median_time(r, || {
        std::hint::black_box(lr.moduli(state, lambda_min));
    });
    let inspect_modes_moduli_s = median_time(r, || {
        // A fresh solver, as a new process has it: its symbolic analysis is timed too.
        let mut ff = ForceField::new(state).expect("force field");
        let solver = Solver::new(route);
        let ev = ff.evaluate(state).expect("evaluate");
        std::hint::black_box(ev);
        let lr = LinearResponse::new(state, &mut ff, &solver).expect("stable");
        let modes = lr.factor().lowest_modes(10, None, solver.eigen_tolerance).expect("modes");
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

/// Run `bench hessian`; returns what it prints.
pub(crate) fn run(opts: &HessianArgs) -> Result<String> {
    use crate::hessian::Hessian;
    use crate::spectrum::dense_modes;
    check_repeat("--repeat", opts.repeat)?;
    let state = read_extxyz(&opts.config)?;
    let r = opts.repeat;
    let routes = opts.linear_algebra.route();
    if opts.analysis_only {
        if routes == LinearAlgebra::Dense {
            return Err(Error::InvalidArgument(
                "--analysis-only analyses the sparse route's factor; it cannot be combined with --linear-algebra dense"
                    .into(),
            ));
        }
        return Ok(format_factor_size(&factor_size(&state, r)?, r, opts.json));
    }
    let ff = ForceField::new(&state)?;
    let h = Hessian::assemble(&state, &ff.potential, &ff.list);
    let assemble_s = median_time(r, || {
        std::hint::black_box(Hessian::assemble(&state, &ff.potential, &ff.list));
    });
    let timed = |route: LinearAlgebra| -> Result<Option<RouteTimes>> {
        if routes == LinearAlgebra::Auto || routes == route {
            time_route(&state, &h, route, r).map(Some)
        } else {
            Ok(None)
        }
    };
    let dense = timed(LinearAlgebra::Dense)?;
    let sparse = timed(LinearAlgebra::Sparse)?;
    let preconditioned =
        if routes == LinearAlgebra::Preconditioned { Some(time_route(&state, &h, routes, r)?) } else { None };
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
        preconditioned,
        auto_route: LinearAlgebra::Auto.resolved(state.n()),
        dense_eigen_s,
        threads: rayon::current_num_threads(),
    };
    Ok(if opts.json { serde_json::to_string(&report).expect("serializes") + "\n" } else { format_report(&report, r) })
}

/// What `bench hessian --analysis-only` prints.
fn format_factor_size(size: &FactorSize, r: usize, json: bool) -> String {
    if json {
        return serde_json::to_string(size).expect("serializes") + "\n";
    }
    format!(
        "Sparse Cholesky of the pinned Hessian, N = {} ({} listed pairs), symbolic analysis only (median of {r}: {:.2} ms)\n  stored: operator {}, L {} ({:.0} MB of values)\n",
        size.n,
        size.listed_pairs,
        size.symbolic_s * 1e3,
        size.nnz_operator,
        size.nnz_factor,
        size.factor_mb
    )
}

/// The table `bench hessian` prints (medians of `r` repetitions).
fn format_report(report: &BenchHessianReport, r: usize) -> String {
    let ms = |s: f64| format!("{:10.2} ms", s * 1e3);
    let mut t = format!(
        "Hessian pipeline, N = {}, {} threads (median of {}); auto takes the {} route\n",
        report.n, report.threads, r, report.auto_route
    );
    t += &format!("  assemble H              {}   nnz(H) = {}\n", ms(report.assemble_s), report.nnz_hessian);
    for (name, route) in
        [("dense", &report.dense), ("sparse", &report.sparse), ("preconditioned", &report.preconditioned)]
    {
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
        t += &format!("    λ_min (cold)          {}   λ_min = {:.12}\n", ms(x.lowest_mode_s), x.lambda_min);
        t += &format!("    λ_min (warm)          {}\n", ms(x.lowest_mode_warm_s));
        t += &format!("    10 lowest modes       {}\n", ms(x.ten_modes_s));
        t += &format!("    moduli (H⁺ solves)    {}\n", ms(x.moduli_s));
        t += &format!("    inspect --modes 10 --moduli (no I/O) {}\n", ms(x.inspect_modes_moduli_s));
    }
    if let Some(d) = report.dense_eigen_s {
        t += &format!("  dense eigen (all)       {}\n", ms(d));
    }
    t
}

//! `chargran bench forces CONFIG.xyz [--repeat N] [--threads T] [--json]`: times full
//! evaluations of energy + forces + stress at a fixed state, the neighbour list reused as it
//! would be inside a minimizer (each evaluation recomputes everything from positions).

use super::check_repeat;
use crate::io::read_extxyz;
use crate::neighbor::DEFAULT_SKIN;
use crate::observables::{evaluate, ForceField};
use crate::potential::Kernel;
use crate::Result;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

/// Time full energy + forces + stress evaluations (the neighbour list reused).
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct ForcesArgs {
    /// Extended XYZ configuration.
    pub config: PathBuf,
    /// Number of timed evaluations.
    #[arg(long, default_value_t = 200)]
    pub repeat: usize,
    /// Coulomb kernel: the tabulated fast path or the exact erfc reference.
    #[arg(long, value_enum, default_value_t = KernelArg::Tabulated)]
    pub kernel: KernelArg,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `--kernel`: the library's [`Kernel`], as the command line names it.
// Doc comments on the variants would be listed in `--help` beside each value.
#[allow(missing_docs)]
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub(crate) enum KernelArg {
    Tabulated,
    Exact,
}

impl From<KernelArg> for Kernel {
    fn from(k: KernelArg) -> Kernel {
        match k {
            KernelArg::Tabulated => Kernel::Tabulated,
            KernelArg::Exact => Kernel::Exact,
        }
    }
}

/// Result of `bench forces`.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct BenchForcesReport {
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

/// Run `bench forces` on `threads` threads (None: one per core); returns what it prints.
pub(crate) fn run(opts: &ForcesArgs, threads: Option<usize>) -> Result<String> {
    let kernel = Kernel::from(opts.kernel);
    check_repeat("--repeat", opts.repeat)?;
    let state = read_extxyz(&opts.config)?;
    let report = crate::commands::with_threads(threads, || -> Result<BenchForcesReport> {
        let ff = ForceField::with(&state, kernel, DEFAULT_SKIN)?;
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
            kernel: match kernel {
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

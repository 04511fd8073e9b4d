//! `chargran bench forces|relax|hessian|scaling`: benchmarks of the core kernels, one file
//! each, and what they share: the bound on repetitions and the median of timed repetitions.

pub(crate) mod forces;
pub(crate) mod hessian;
pub(crate) mod relax;
pub(crate) mod scaling;

use super::{printed, GlobalArgs, Outcome};
use crate::{Error, Result};
use std::time::Instant;

/// The most repetitions a benchmark times: each one's time is kept for the median (8 bytes),
/// and a million force evaluations already take some 20 minutes at N = 1000 (1.2 ms each on
/// one thread).
pub(crate) const MAX_REPEAT: usize = 1_000_000;

/// `option` N within 1..=[`MAX_REPEAT`].
pub(crate) fn check_repeat(option: &str, n: usize) -> Result<()> {
    if (1..=MAX_REPEAT).contains(&n) {
        Ok(())
    } else {
        Err(Error::InvalidArgument(format!("{option} {n} must lie in 1..={MAX_REPEAT}")))
    }
}

/// Median wall time [s] of `repeat` calls of `f`.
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

/// Benchmarks of the core kernels.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchCommand,
}

// Each subcommand's help comes from its arguments' doc comment, in its own file; a doc comment
// here would replace it.
#[derive(Debug, Clone, clap::Subcommand)]
enum BenchCommand {
    Forces(forces::ForcesArgs),
    Relax(relax::RelaxArgs),
    Scaling(scaling::ScalingArgs),
    #[command(hide = true)]
    ScalingPoint(scaling::ScalingPointArgs),
    Hessian(hessian::HessianArgs),
}

/// Run a benchmark: what it prints, and whether it succeeded.
pub fn run(cmd: &BenchArgs, global: &GlobalArgs) -> Outcome {
    printed(match &cmd.what {
        BenchCommand::Forces(c) => forces::run(c, global.threads),
        BenchCommand::Relax(c) => relax::run(c),
        BenchCommand::Scaling(c) => scaling::run(c, global.threads),
        BenchCommand::ScalingPoint(c) => scaling::run_point(c),
        BenchCommand::Hessian(c) => hessian::run(c),
    })
}

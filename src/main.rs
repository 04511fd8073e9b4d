//! The `chargran` command: parses arguments and calls the library (`chargran::commands`).

use chargran::commands;
use chargran::potential::Kernel;
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "chargran", version, about = "Plasticity of charged amorphous granular solids (AQS shear and field ramps, exact Hessians, moduli)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the observables of a configuration (energies, stress, pressure, polarization, max force).
    Inspect {
        /// Extended XYZ configuration (MODEL.md format).
        config: PathBuf,
        /// Print exactly one JSON object on stdout.
        #[arg(long)]
        json: bool,
        /// Write the N×2 forces as little-endian float64 .npy.
        #[arg(long, value_name = "FORCES.npy")]
        forces: Option<PathBuf>,
        /// Report the K lowest eigenvalues of the Hessian on the translation complement.
        #[arg(long, value_name = "K")]
        modes: Option<usize>,
        /// Report the moduli (χ, Σ, dP^y/dγ, e, μ, μ_Born) from H⁺.
        #[arg(long)]
        moduli: bool,
        /// Also measure the moduli by central differences of relaxed states (Richardson).
        #[arg(long)]
        numeric: bool,
        /// Write the 2N×2N Hessian as .npy.
        #[arg(long, value_name = "H.npy")]
        hessian: Option<PathBuf>,
        /// Write the 2N×K lowest eigenvectors as .npy (K from --modes, default 1).
        #[arg(long, value_name = "V.npy")]
        eigvecs: Option<PathBuf>,
    },
    /// Benchmarks of the core kernels.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Time full energy + forces + stress evaluations (the neighbour list reused).
    Forces {
        /// Extended XYZ configuration.
        config: PathBuf,
        /// Number of timed evaluations.
        #[arg(long, default_value_t = 200)]
        repeat: usize,
        /// Worker threads (default: one per core).
        #[arg(long)]
        threads: Option<usize>,
        /// Coulomb kernel: the tabulated fast path or the exact erfc reference.
        #[arg(long, value_enum, default_value_t = KernelArg::Tabulated)]
        kernel: KernelArg,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Time the Hessian pipeline: assembly, factorization, lowest modes, moduli.
    Hessian {
        /// Extended XYZ configuration (a relaxed state).
        config: PathBuf,
        /// Repetitions per stage (median reported).
        #[arg(long, default_value_t = 5)]
        repeat: usize,
        /// Also time the full dense eigendecomposition of the restricted Hessian.
        #[arg(long)]
        dense: bool,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum KernelArg {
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Inspect { config, json, forces, modes, moduli, numeric, hessian, eigvecs } => {
            commands::inspect::run(&commands::inspect::InspectOptions { config, json, forces, modes, moduli, numeric, hessian, eigvecs })
        }
        Command::Bench { what: BenchCommand::Forces { config, repeat, threads, kernel, json } } => {
            commands::bench::run(&commands::bench::BenchForcesOptions { config, repeat, threads, kernel: kernel.into(), json })
        }
        Command::Bench { what: BenchCommand::Hessian { config, repeat, dense, json } } => {
            commands::bench::run_hessian(&commands::bench::BenchHessianOptions { config, repeat, dense, json })
        }
    };
    match result {
        Ok(out) => {
            print!("{out}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("chargran: error: {e}");
            ExitCode::from(2)
        }
    }
}

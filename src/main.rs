//! The `chargran` command: parses arguments and calls the library (`chargran::commands`).

use chargran::commands;
use chargran::potential::Kernel;
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "chargran",
    version,
    about = "Plasticity of charged amorphous granular solids (AQS shear and field ramps, exact Hessians, moduli)"
)]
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
    /// Reproduce the paper: packing, all protocols, events, Tables 1–2, Maxwell relation, figures 1–11, report.md.
    Reproduce {
        /// Output directory (re-running continues where it stopped).
        #[arg(long, default_value = "report")]
        out: PathBuf,
        /// Seed of the packing.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Shortened ranges: the same pipeline in a few minutes.
        #[arg(long)]
        quick: bool,
        /// Protocol chains run at the same time, the threads shared out among them (default: all
        /// three where there are at least 2 threads: the chains are independent, and with more
        /// chains than cores none is left idle while the last one finishes).
        #[arg(long)]
        jobs: Option<usize>,
        /// Worker threads in all (default: one per core).
        #[arg(long)]
        threads: Option<usize>,
        /// No progress output.
        #[arg(long)]
        quiet: bool,
    },
    /// Prepare a packing: random placement, damped MD, quasi-static compression, final relaxation.
    Prepare {
        /// Number of particles (multiple of 4).
        #[arg(long, default_value_t = 1000)]
        n: usize,
        /// Target packing fraction.
        #[arg(long, default_value_t = 0.9)]
        phi: f64,
        /// Seed of the random placement.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Initial (dilute) box side [d].
        #[arg(long = "l-in", default_value_t = 50.0)]
        l_in: f64,
        /// Output configuration.
        #[arg(short = 'o', long = "output", value_name = "OUT.xyz")]
        output: PathBuf,
        /// Picture of the packing (PNG, or SVG by extension); default OUT.png.
        #[arg(long, value_name = "OUT.png")]
        picture: Option<PathBuf>,
        /// Packing-fraction step of the compression.
        #[arg(long, default_value_t = 0.01)]
        dphi: f64,
        /// Hertz stiffness K_n.
        #[arg(long, default_value_t = 20000.0)]
        kn: f64,
        /// Coulomb damping α [1/d].
        #[arg(long, default_value_t = 0.1)]
        alpha: f64,
        /// Coulomb cutoff R_c [d].
        #[arg(long, default_value_t = 12.5)]
        rc: f64,
        /// Worker threads (the result is bit-identical for any count).
        #[arg(long)]
        threads: Option<usize>,
        /// Print the summary as one JSON object.
        #[arg(long)]
        json: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// AQS simple shear: affine steps Δγ + minimization, every plastic event analysed.
    Shear {
        /// Input configuration (omit with --resume).
        input: Option<PathBuf>,
        /// Output run directory.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Continue the run in DIR from its checkpoint.
        #[arg(long, value_name = "DIR")]
        resume: Option<PathBuf>,
        /// Number of steps.
        #[arg(long)]
        steps: Option<usize>,
        /// Shear until this strain.
        #[arg(long = "to-strain", value_name = "G")]
        to_strain: Option<f64>,
        /// Strain step.
        #[arg(long, default_value_t = 1e-4)]
        dgamma: f64,
        /// Force tolerance of every minimization.
        #[arg(long, default_value_t = 1e-10)]
        tol: f64,
        /// Write a snapshot every K steps (0: none).
        #[arg(long = "save-every", default_value_t = 0)]
        save_every: usize,
        /// Overwrite an existing run directory.
        #[arg(long)]
        force: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Only detect events (no bracketing, series, overlaps).
        #[arg(long)]
        no_event_analysis: bool,
    },
    /// Electric-field ramp at fixed strain: E raised by ΔE + minimization, events analysed.
    Field {
        /// Input configuration (omit with --resume).
        input: Option<PathBuf>,
        /// Output run directory.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Continue the run in DIR from its checkpoint.
        #[arg(long, value_name = "DIR")]
        resume: Option<PathBuf>,
        /// Number of steps.
        #[arg(long)]
        steps: Option<usize>,
        /// Raise the field component until this value.
        #[arg(long = "to-field", value_name = "E")]
        to_field: Option<f64>,
        /// Field step.
        #[arg(long, default_value_t = 0.01)]
        de: f64,
        /// Field component raised: x or y.
        #[arg(long, default_value = "x")]
        direction: String,
        /// Force tolerance of every minimization.
        #[arg(long, default_value_t = 1e-10)]
        tol: f64,
        /// Write a snapshot every K steps (0: none).
        #[arg(long = "save-every", default_value_t = 0)]
        save_every: usize,
        /// Overwrite an existing run directory.
        #[arg(long)]
        force: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Only detect events (no bracketing, series, overlaps).
        #[arg(long)]
        no_event_analysis: bool,
    },
    /// Relax a configuration at its strain and field to max|F| ≤ tol with λ_min > 0.
    Relax {
        /// Input extended XYZ configuration.
        input: PathBuf,
        /// Output configuration (tracked positions, not wrapped); written even if not converged.
        #[arg(short = 'o', long = "output", value_name = "OUT.xyz")]
        output: PathBuf,
        /// Force tolerance max_i |F_i| [q²/d²].
        #[arg(long, default_value_t = 1e-10)]
        tol: f64,
        /// Minimizer: auto (Newton with FIRE fallback), fire (FIRE 2.0), newton.
        #[arg(long, default_value = "auto")]
        minimizer: String,
        /// Iteration cap.
        #[arg(long, default_value_t = 200_000)]
        max_iter: usize,
        /// Print the report as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Check every analysed event of a run directory: continue each branch from its lower end by
    /// guarded Newton alone to past the upper end; a minimum there is a false onset.
    VerifyEvents {
        /// The run directory (of `shear` or `field`).
        dir: PathBuf,
        /// How far past the upper end to look for a minimum (at least one bracket width).
        #[arg(long, default_value_t = 3e-11)]
        past: f64,
        /// Continuation steps from the lower end to the target.
        #[arg(long, default_value_t = 8)]
        steps: usize,
        /// Worker threads (default: one per core).
        #[arg(long)]
        threads: Option<usize>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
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
    /// Time one AQS step (fast path, cold auto, FIRE) from a relaxed state.
    Relax {
        /// Extended XYZ configuration (a relaxed state).
        config: PathBuf,
        /// Affine shear step Δγ.
        #[arg(long, default_value_t = 1e-4)]
        dgamma: f64,
        /// Force tolerance.
        #[arg(long, default_value_t = 1e-10)]
        tol: f64,
        /// Repetitions of the fast path (median reported).
        #[arg(long, default_value_t = 5)]
        repeat: usize,
        /// Skip the slow FIRE reference.
        #[arg(long)]
        skip_fire: bool,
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
    // Dense factorizations split their work 2 ways whatever the pool size, so results are
    // bit-identical for any --threads (faer's default split follows the thread count).
    faer::set_global_parallelism(faer::Par::rayon(2));
    let result = match cli.command {
        Command::Inspect { config, json, forces, modes, moduli, numeric, hessian, eigvecs } => {
            commands::inspect::run(&commands::inspect::InspectOptions {
                config,
                json,
                forces,
                modes,
                moduli,
                numeric,
                hessian,
                eigvecs,
            })
        }
        Command::Bench { what: BenchCommand::Forces { config, repeat, threads, kernel, json } } => {
            commands::bench::run(&commands::bench::BenchForcesOptions {
                config,
                repeat,
                threads,
                kernel: kernel.into(),
                json,
            })
        }
        Command::Reproduce { out, seed, quick, jobs, threads, quiet } => commands::with_threads(threads, || {
            let jobs = match jobs {
                Some(0) => return Err(chargran::Error::InvalidArgument("--jobs must be at least 1".into())),
                Some(j) => j,
                None => {
                    if rayon::current_num_threads() >= 2 {
                        3
                    } else {
                        1
                    }
                }
            };
            chargran::report::reproduce::reproduce(&chargran::report::reproduce::ReproduceOptions {
                out,
                seed,
                quick,
                quiet,
                jobs,
            })
        })
        .and_then(|r| r),
        Command::Prepare { n, phi, seed, l_in, output, picture, dphi, kn, alpha, rc, threads, json, quiet } => {
            let params = chargran::state::PotentialParams { kn, alpha, rc };
            let options =
                chargran::protocols::prepare::PrepareOptions { n, phi, seed, l_in, dphi, params, ..Default::default() };
            commands::with_threads(threads, || {
                commands::prepare::run(&commands::prepare::PrepareCommand { options, output, picture, json, quiet })
            })
            .and_then(|r| r)
        }
        Command::Shear {
            input,
            out,
            resume,
            steps,
            to_strain,
            dgamma,
            tol,
            save_every,
            force,
            quiet,
            no_event_analysis,
        } => commands::ramp::run(&commands::ramp::RampCommand {
            input,
            out,
            resume,
            control: chargran::moduli::Control::StrainXy,
            step: dgamma,
            steps,
            to: to_strain,
            tol,
            save_every,
            force,
            quiet,
            no_event_analysis,
        }),
        Command::Field {
            input,
            out,
            resume,
            steps,
            to_field,
            de,
            direction,
            tol,
            save_every,
            force,
            quiet,
            no_event_analysis,
        } => {
            let control = match direction.as_str() {
                "x" => Ok(chargran::moduli::Control::FieldX),
                "y" => Ok(chargran::moduli::Control::FieldY),
                d => Err(chargran::Error::InvalidArgument(format!("--direction {d}: expected x or y"))),
            };
            control.and_then(|control| {
                commands::ramp::run(&commands::ramp::RampCommand {
                    input,
                    out,
                    resume,
                    control,
                    step: de,
                    steps,
                    to: to_field,
                    tol,
                    save_every,
                    force,
                    quiet,
                    no_event_analysis,
                })
            })
        }
        Command::Relax { input, output, tol, minimizer, max_iter, json } => commands::relax::parse_method(&minimizer)
            .and_then(|method| {
                let options = chargran::minimize::RelaxOptions { tol, method, max_iter, ..Default::default() };
                commands::relax::run(&commands::relax::RelaxCommand { input, output, options, json })
            }),
        Command::Bench { what: BenchCommand::Relax { config, dgamma, tol, repeat, skip_fire, json } } => {
            commands::bench::run_relax(&commands::bench::BenchRelaxOptions {
                config,
                dgamma,
                tol,
                repeat,
                skip_fire,
                json,
            })
        }
        Command::VerifyEvents { dir, past, steps, threads, json } => commands::with_threads(threads, || {
            commands::verify::run(&commands::verify::VerifyCommand { dir, past, steps, json })
        })
        .and_then(|r| r),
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

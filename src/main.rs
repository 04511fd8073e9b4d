//! The `chargran` command: parses arguments and calls the library (`chargran::commands`).

use chargran::commands;
use chargran::potential::Kernel;
use chargran::sparse::LinearAlgebra;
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
    /// Worker threads (default: one per core; results are bit-identical for any count).
    #[arg(long, global = true, value_name = "T")]
    threads: Option<usize>,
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
        /// Write the 2N×2N Hessian: sparse (CSR, scipy.sparse.load_npz) for a path ending in .npz, else dense .npy (N ≤ 8000).
        #[arg(long, value_name = "H.npz|H.npy")]
        hessian: Option<PathBuf>,
        /// Write the 2N×K lowest eigenvectors as .npy (K from --modes, default 1).
        #[arg(long, value_name = "V.npy")]
        eigvecs: Option<PathBuf>,
        /// How the restricted Hessian is factorized: dense, sparse, or auto (the faster route for
        /// the system's size) [default: auto].
        #[arg(long = "linear-algebra", value_name = "auto|dense|sparse")]
        linear_algebra: Option<LinearAlgebra>,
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
        #[arg(allow_hyphen_values = true, long, default_value_t = 0.9)]
        phi: f64,
        /// Seed of the random placement.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Initial (dilute) box side [d]; default 50·√(N/1000) (50 at N = 1000).
        #[arg(allow_hyphen_values = true, long = "l-in")]
        l_in: Option<f64>,
        /// Output configuration.
        #[arg(short = 'o', long = "output", value_name = "OUT.xyz")]
        output: PathBuf,
        /// Picture of the packing (PNG, or SVG by extension); default OUT.png.
        #[arg(long, value_name = "OUT.png", conflicts_with = "no_picture")]
        picture: Option<PathBuf>,
        /// Write no picture.
        #[arg(long)]
        no_picture: bool,
        /// Packing-fraction step of the compression.
        #[arg(allow_hyphen_values = true, long, default_value_t = 0.01)]
        dphi: f64,
        /// Hertz stiffness K_n.
        #[arg(allow_hyphen_values = true, long, default_value_t = 20000.0)]
        kn: f64,
        /// Coulomb damping α [1/d].
        #[arg(allow_hyphen_values = true, long, default_value_t = 0.1)]
        alpha: f64,
        /// Coulomb cutoff R_c [d].
        #[arg(allow_hyphen_values = true, long, default_value_t = 12.5)]
        rc: f64,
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
        /// Shear until this strain (below the input's strain: shear back).
        #[arg(allow_hyphen_values = true, long = "to-strain", value_name = "G")]
        to_strain: Option<f64>,
        /// Strain step, its magnitude [default: 1e-4].
        #[arg(allow_hyphen_values = true, long)]
        dgamma: Option<f64>,
        /// Force tolerance of every minimization [default: 1e-10].
        #[arg(allow_hyphen_values = true, long)]
        tol: Option<f64>,
        /// Write a snapshot every K steps [default: 0, none].
        #[arg(long = "save-every")]
        save_every: Option<usize>,
        /// Replace an existing chargran run directory (only its own files are removed).
        #[arg(long)]
        force: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Only detect events (no bracketing, series, overlaps).
        #[arg(long)]
        no_event_analysis: bool,
        /// How the restricted Hessian is factorized: dense, sparse, or auto (the faster route for
        /// the system's size) [default: auto].
        #[arg(long = "linear-algebra", value_name = "auto|dense|sparse")]
        linear_algebra: Option<LinearAlgebra>,
    },
    /// Electric-field ramp at fixed strain: E changed by ΔE + minimization, events analysed.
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
        /// Ramp the field component to this value (below the input's: lower it).
        #[arg(allow_hyphen_values = true, long = "to-field", value_name = "E")]
        to_field: Option<f64>,
        /// Field step, its magnitude [default: 0.01].
        #[arg(allow_hyphen_values = true, long)]
        de: Option<f64>,
        /// Field component ramped: x or y [default: x].
        #[arg(long)]
        direction: Option<String>,
        /// Force tolerance of every minimization [default: 1e-10].
        #[arg(allow_hyphen_values = true, long)]
        tol: Option<f64>,
        /// Write a snapshot every K steps [default: 0, none].
        #[arg(long = "save-every")]
        save_every: Option<usize>,
        /// Replace an existing chargran run directory (only its own files are removed).
        #[arg(long)]
        force: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Only detect events (no bracketing, series, overlaps).
        #[arg(long)]
        no_event_analysis: bool,
        /// How the restricted Hessian is factorized: dense, sparse, or auto (the faster route for
        /// the system's size) [default: auto].
        #[arg(long = "linear-algebra", value_name = "auto|dense|sparse")]
        linear_algebra: Option<LinearAlgebra>,
    },
    /// Relax a configuration at its strain and field to max|F| ≤ tol with λ_min > 0.
    Relax {
        /// Input extended XYZ configuration.
        input: PathBuf,
        /// Output configuration (tracked positions, not wrapped); written even if not converged.
        #[arg(short = 'o', long = "output", value_name = "OUT.xyz")]
        output: PathBuf,
        /// Force tolerance max_i |F_i| [q²/d²].
        #[arg(allow_hyphen_values = true, long, default_value_t = 1e-10)]
        tol: f64,
        /// Minimizer: auto (Newton with FIRE fallback), fire (FIRE 2.0), newton.
        #[arg(long, default_value = "auto")]
        minimizer: String,
        /// Iteration cap of the whole relaxation (chord, Newton and FIRE iterations together).
        #[arg(long, default_value_t = 200_000)]
        max_iter: usize,
        /// Print the report as one JSON object.
        #[arg(long)]
        json: bool,
        /// How the restricted Hessian is factorized: dense, sparse, or auto (the faster route for
        /// the system's size) [default: auto].
        #[arg(long = "linear-algebra", value_name = "auto|dense|sparse")]
        linear_algebra: Option<LinearAlgebra>,
    },
    /// Write a configuration for LAMMPS: data file, pair tables of the exact potential, input script.
    Export {
        /// Input extended XYZ configuration.
        input: PathBuf,
        /// Output directory for data.lammps, hertz.table, coulomb.table and in.lammps (created if missing).
        #[arg(long, value_name = "DIR", required = true)]
        lammps: PathBuf,
        /// Largest overlap the Hertz tables cover [d] (default: twice the state's largest, at least 1e-3).
        #[arg(allow_hyphen_values = true, long = "max-overlap", value_name = "D")]
        max_overlap: Option<f64>,
        /// Bound on each table's interpolation error, relative to its largest force and energy
        /// (the library's `io::lammps::DEFAULT_TOLERANCE`; 1e-8 makes the Hertz table 8× shorter).
        #[arg(allow_hyphen_values = true, long, default_value = "1e-9")]
        tolerance: f64,
        /// Replace the export's files in a non-empty directory (other files are left as they are).
        #[arg(long)]
        force: bool,
        /// Print the summary as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Check every analysed event of a run directory: continue each branch from its lower end by
    /// guarded Newton alone to past the upper end; a minimum there is a false onset (exit status 9).
    VerifyEvents {
        /// The run directory (of `shear` or `field`).
        dir: PathBuf,
        /// How far past the upper end to look for a minimum (at least one bracket width).
        #[arg(allow_hyphen_values = true, long, default_value_t = 3e-11)]
        past: f64,
        /// Continuation steps from the lower end to the target.
        #[arg(long, default_value_t = 8)]
        steps: usize,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Figures of one run directory (stress, energy, polarization and λ_min against the control,
    /// the λ_min approach and u, Ψ_min of an event) as PNG and SVG.
    Plot {
        /// The run directory (of `shear` or `field`, a study unit's included).
        dir: PathBuf,
        /// Folder for the figures [default: DIR/figures].
        #[arg(long, value_name = "FIGDIR")]
        out: Option<PathBuf>,
    },
    /// Studies: sweeps and ensembles of packings and protocols from a study file (README, "Studies").
    Study {
        #[command(subcommand)]
        what: StudyCommand,
    },
    /// Benchmarks of the core kernels.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

#[derive(Subcommand)]
enum StudyCommand {
    /// Run every unit of a study here, J at a time (a killed run resumes with the same command).
    Run {
        /// The study file (TOML).
        study: PathBuf,
        /// The study directory.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Units run at the same time, each on --threads threads (default: the cores shared out).
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Accept an edited study file: add its new units, keep the finished ones.
        #[arg(long)]
        allow_changed: bool,
        /// No progress output.
        #[arg(long)]
        quiet: bool,
    },
    /// Start or resume one unit of a study directory (what a Slurm array task runs).
    Unit {
        /// The study directory.
        dir: PathBuf,
        /// The unit's index (study.resolved.toml).
        #[arg(long)]
        index: usize,
        /// No log lines.
        #[arg(long)]
        quiet: bool,
    },
    /// Per unit: done, stopped, running, failed (with the error) or pending; the Slurm state where squeue answers.
    Status {
        /// The study directory.
        dir: PathBuf,
    },
    /// Gather the units' results into DIR/summary (units.csv, events.csv, summary.md).
    Collect {
        /// The study directory.
        dir: PathBuf,
    },
    /// Print a bundled study file (`paper` is the one `reproduce` runs); without NAME, list them.
    Example {
        /// The bundled study's name.
        name: Option<String>,
    },
    /// Write DIR/slurm/array.sbatch, a job array with one task per unit; --submit calls sbatch.
    Slurm {
        /// The study file (TOML).
        study: PathBuf,
        /// The study directory (on a file system the compute nodes share).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Submit the array with sbatch and record the job id in DIR/slurm/job_id.
        #[arg(long)]
        submit: bool,
        /// Slurm partition.
        #[arg(long)]
        partition: Option<String>,
        /// Time limit of a task (Slurm's format, e.g. 4:00:00).
        #[arg(long)]
        time: Option<String>,
        /// CPUs (and threads) per task.
        #[arg(long = "cpus-per-task", default_value_t = 1)]
        cpus_per_task: usize,
        /// Memory per task (e.g. 2G).
        #[arg(long)]
        mem: Option<String>,
        /// Most tasks running at once (the array's %K).
        #[arg(long = "max-running")]
        max_running: Option<usize>,
        /// Accept an edited study file: add its new units, keep the finished ones.
        #[arg(long)]
        allow_changed: bool,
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
        #[arg(allow_hyphen_values = true, long, default_value_t = 1e-4)]
        dgamma: f64,
        /// Force tolerance.
        #[arg(allow_hyphen_values = true, long, default_value_t = 1e-10)]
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
        /// How the restricted Hessian is factorized: dense, sparse, or auto (the faster route for
        /// the system's size) [default: auto].
        #[arg(long = "linear-algebra", value_name = "auto|dense|sparse")]
        linear_algebra: Option<LinearAlgebra>,
    },
    /// Time the stages of an AQS step against N: one packing per N (prepared with --seed, or
    /// read from DIR/packings/nN.xyz), each measured in a process of its own; writes
    /// DIR/scaling.csv (rewritten after every N; N already there are skipped), DIR/prepare.csv
    /// and DIR/scaling.png/.svg.
    Scaling {
        /// The system sizes, comma-separated (each a multiple of 4).
        #[arg(long = "n", value_name = "N,N,...", default_value = "1000,2000,5000,10000")]
        sizes: String,
        /// The output directory.
        #[arg(long)]
        out: PathBuf,
        /// Regular AQS steps (Δγ = 1e-4) timed per N; their median is step_s.
        #[arg(long, default_value_t = 3)]
        steps: usize,
        /// The seed of the packings prepared here.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// How the restricted Hessian is factorized: dense, sparse, or auto (the faster route for
        /// the system's size) [default: auto].
        #[arg(long = "linear-algebra", value_name = "auto|dense|sparse")]
        linear_algebra: Option<LinearAlgebra>,
        /// No progress lines.
        #[arg(long)]
        quiet: bool,
    },
    /// One N of `bench scaling`, measured in this process: one JSON line.
    #[command(hide = true)]
    ScalingPoint {
        /// A relaxed packing.
        config: PathBuf,
        /// Regular AQS steps timed.
        #[arg(long, default_value_t = 3)]
        steps: usize,
        /// The factorization route.
        #[arg(long = "linear-algebra", value_name = "auto|dense|sparse")]
        linear_algebra: Option<LinearAlgebra>,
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
        /// How the restricted Hessian is factorized: dense, sparse, or auto (the faster route for
        /// the system's size) [default: auto].
        #[arg(long = "linear-algebra", value_name = "auto|dense|sparse")]
        linear_algebra: Option<LinearAlgebra>,
        /// Stop after the sparse route's symbolic analysis: the stored entries of the Cholesky
        /// factor and the memory their values take, without factorizing (whether a system fits
        /// in memory, before it is run).
        #[arg(long = "analysis-only", conflicts_with = "dense")]
        analysis_only: bool,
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

/// Print `text` on stdout. A closed pipe (`chargran inspect … | head -0`) ends the program
/// quietly with the I/O exit code; any other failure (a full disk) is reported.
fn print_stdout(text: &str) -> std::result::Result<(), ExitCode> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Err(ExitCode::from(chargran::error::EXIT_IO)),
        Err(e) => {
            report(&chargran::Error::io("standard output", e));
            Err(ExitCode::from(chargran::error::EXIT_IO))
        }
    }
}

/// Print an error on stderr (a closed stderr is ignored: there is nowhere else to say it).
fn report(e: &chargran::Error) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "chargran: error: {e}");
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let threads = cli.threads;
    let (output, result) = match commands::with_threads(threads, || dispatch(cli.command, threads)) {
        Ok(r) => r,
        Err(e) => (String::new(), Err(e)),
    };
    if let Err(code) = print_stdout(&output) {
        return code;
    }
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            report(&e);
            ExitCode::from(e.exit_code())
        }
    }
}

/// Run a command: what it prints on stdout, and whether it succeeded (a command can print a
/// report and still fail, e.g. `relax` that did not converge).
fn dispatch(command: Command, threads: Option<usize>) -> (String, chargran::Result<()>) {
    let result = match command {
        Command::Inspect { config, json, forces, modes, moduli, numeric, hessian, eigvecs, linear_algebra } => {
            commands::inspect::run(&commands::inspect::InspectOptions {
                config,
                json,
                forces,
                modes,
                moduli,
                numeric,
                hessian,
                eigvecs,
                linear_algebra: linear_algebra.unwrap_or_default(),
            })
        }
        Command::Bench { what: BenchCommand::Forces { config, repeat, kernel, json } } => {
            commands::bench::run(&commands::bench::BenchForcesOptions {
                config,
                repeat,
                threads,
                kernel: kernel.into(),
                json,
            })
        }
        Command::Reproduce { out, seed, quick, jobs, quiet } => (|| {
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
            chargran::report::reproduce::reproduce(
                &chargran::report::reproduce::ReproduceOptions { out, seed, quick, jobs },
                &chargran::commands::progress::Terminal::steps(quiet),
            )
        })(),
        Command::Prepare { n, phi, seed, l_in, output, picture, no_picture, dphi, kn, alpha, rc, json, quiet } => {
            let params = chargran::state::PotentialParams { kn, alpha, rc };
            let options = chargran::protocols::prepare::PrepareOptions {
                n,
                phi,
                seed,
                l_in: l_in.unwrap_or_else(|| chargran::protocols::prepare::default_l_in(n)),
                dphi,
                params,
                ..Default::default()
            };
            commands::prepare::run(&commands::prepare::PrepareCommand {
                options,
                output,
                picture,
                no_picture,
                json,
                quiet,
            })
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
            linear_algebra,
        } => commands::ramp::run(&commands::ramp::RampCommand {
            input,
            out,
            resume,
            control: chargran::control::Control::StrainXy,
            direction_given: false,
            step: dgamma,
            steps,
            to: to_strain,
            tol,
            save_every,
            force,
            quiet,
            no_event_analysis,
            linear_algebra,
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
            linear_algebra,
        } => {
            let control = match direction.as_deref().unwrap_or("x") {
                "x" => Ok(chargran::control::Control::FieldX),
                "y" => Ok(chargran::control::Control::FieldY),
                d => Err(chargran::Error::InvalidArgument(format!("--direction {d}: expected x or y"))),
            };
            control.and_then(|control| {
                commands::ramp::run(&commands::ramp::RampCommand {
                    input,
                    out,
                    resume,
                    control,
                    direction_given: direction.is_some(),
                    step: de,
                    steps,
                    to: to_field,
                    tol,
                    save_every,
                    force,
                    quiet,
                    no_event_analysis,
                    linear_algebra,
                })
            })
        }
        Command::Relax { input, output, tol, minimizer, max_iter, json, linear_algebra } => {
            return match commands::relax::parse_method(&minimizer) {
                Ok(method) => {
                    let options = chargran::minimize::RelaxOptions { tol, method, max_iter, ..Default::default() };
                    commands::relax::run(&commands::relax::RelaxCommand {
                        input,
                        output,
                        options,
                        json,
                        linear_algebra: linear_algebra.unwrap_or_default(),
                    })
                }
                Err(e) => (String::new(), Err(e)),
            }
        }
        Command::Bench {
            what: BenchCommand::Relax { config, dgamma, tol, repeat, skip_fire, json, linear_algebra },
        } => commands::bench::run_relax(&commands::bench::BenchRelaxOptions {
            config,
            dgamma,
            tol,
            repeat,
            skip_fire,
            json,
            linear_algebra: linear_algebra.unwrap_or_default(),
        }),
        Command::Export { input, lammps, max_overlap, tolerance, force, json } => {
            commands::export::run(&commands::export::ExportCommand {
                input,
                lammps,
                options: chargran::io::lammps::ExportOptions { max_overlap, tolerance },
                force,
                json,
            })
        }
        Command::Study { what } => match what {
            StudyCommand::Run { study, out, jobs, allow_changed, quiet } => {
                return commands::study::run(&commands::study::RunCommand {
                    study,
                    out,
                    jobs,
                    threads,
                    allow_changed,
                    quiet,
                })
            }
            StudyCommand::Unit { dir, index, quiet } => commands::study::unit(&dir, index, quiet),
            StudyCommand::Status { dir } => return commands::study::status(&dir),
            StudyCommand::Collect { dir } => commands::study::collect(&dir),
            StudyCommand::Example { name } => commands::study::example(name.as_deref()),
            StudyCommand::Slurm {
                study,
                out,
                submit,
                partition,
                time,
                cpus_per_task,
                mem,
                max_running,
                allow_changed,
            } => commands::study::slurm(&commands::study::SlurmCommand {
                study,
                out,
                submit,
                allow_changed,
                options: chargran::study::slurm::SlurmOptions {
                    partition,
                    time,
                    cpus_per_task,
                    mem,
                    max_running,
                    program: PathBuf::new(),
                },
            }),
        },
        Command::Plot { dir, out } => commands::plot::run(&commands::plot::PlotCommand { dir, out }),
        Command::VerifyEvents { dir, past, steps, json } => {
            // The report is printed whatever it finds; false onsets make the exit status 9.
            let display = dir.display().to_string();
            return match commands::verify::run(&commands::verify::VerifyCommand { dir, past, steps, json }) {
                Ok((out, 0)) => (out, Ok(())),
                Ok((out, n)) => (
                    out,
                    Err(chargran::Error::CheckFailed(format!(
                        "{display}: {n} false onset{} (a minimum past the upper end)",
                        if n == 1 { "" } else { "s" }
                    ))),
                ),
                Err(e) => (String::new(), Err(e)),
            };
        }
        Command::Bench { what: BenchCommand::Scaling { sizes, out, steps, seed, linear_algebra, quiet } } => {
            commands::scaling::parse_sizes(&sizes).and_then(|sizes| {
                commands::scaling::run_scaling(&commands::scaling::ScalingOptions {
                    sizes,
                    out,
                    steps,
                    seed,
                    linear_algebra: linear_algebra.unwrap_or_default(),
                    threads,
                    quiet,
                })
            })
        }
        Command::Bench { what: BenchCommand::ScalingPoint { config, steps, linear_algebra } } => {
            commands::scaling::run_point(&config, steps, linear_algebra.unwrap_or_default())
        }
        Command::Bench {
            what: BenchCommand::Hessian { config, repeat, dense, json, linear_algebra, analysis_only },
        } => commands::bench::run_hessian(&commands::bench::BenchHessianOptions {
            config,
            repeat,
            dense,
            json,
            linear_algebra: linear_algebra.unwrap_or_default(),
            analysis_only,
        }),
    };
    match result {
        Ok(out) => (out, Ok(())),
        Err(e) => (String::new(), Err(e)),
    }
}

//! The `chargran` command: parses the arguments, runs the command (`chargran::commands`, where
//! each command's options and help texts are declared), prints what it returns and exits with
//! its status.

use chargran::commands::{
    bench, export, field, inspect, plot, prepare, printed, relax, reproduce, shear, study, trajectory, verify,
    GlobalArgs, Outcome,
};
use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "chargran",
    version,
    about = "Plasticity of charged amorphous granular solids (AQS shear and field ramps, exact Hessians, moduli)"
)]
struct Cli {
    #[command(flatten)]
    global: GlobalArgs,
    #[command(subcommand)]
    command: Command,
}

// The commands in the order `--help` lists them; each one's help is its arguments' doc comment
// (a doc comment here would replace it).
#[derive(Subcommand)]
enum Command {
    Inspect(inspect::InspectArgs),
    Reproduce(reproduce::ReproduceArgs),
    Prepare(prepare::PrepareArgs),
    Shear(shear::ShearArgs),
    Field(field::FieldArgs),
    Relax(relax::RelaxArgs),
    Export(export::ExportArgs),
    ImportLammps(chargran::commands::import_lammps::ImportLammpsArgs),
    VerifyEvents(verify::VerifyEventsArgs),
    Plot(plot::PlotArgs),
    Trajectory(trajectory::TrajectoryArgs),
    Study(study::StudyArgs),
    Bench(bench::BenchArgs),
}

/// Run a command: what it prints on stdout, and whether it succeeded.
fn dispatch(command: &Command, global: &GlobalArgs) -> Outcome {
    match command {
        Command::Inspect(c) => printed(inspect::run(c)),
        Command::Reproduce(c) => printed(reproduce::run(c)),
        Command::Prepare(c) => printed(prepare::run(c)),
        Command::Shear(c) => printed(shear::run(c)),
        Command::Field(c) => printed(field::run(c)),
        Command::Relax(c) => relax::run(c),
        Command::Export(c) => printed(export::run(c)),
        Command::ImportLammps(c) => printed(chargran::commands::import_lammps::run(c)),
        Command::VerifyEvents(c) => verify::run(c),
        Command::Plot(c) => printed(plot::run(c)),
        Command::Trajectory(c) => printed(trajectory::run(c)),
        Command::Study(c) => study::run(c, global),
        Command::Bench(c) => bench::run(c, global),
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
    let (output, result) =
        match chargran::commands::with_threads(cli.global.threads, || dispatch(&cli.command, &cli.global)) {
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

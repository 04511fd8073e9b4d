//! `chargran relax IN.xyz -o OUT.xyz [--tol 1e-10] [--minimizer auto|fire|newton]
//! [--max-iter N] [--json]`: relax at the file's strain and field, write the result (tracked
//! positions kept, not wrapped) and print the minimizer's report.

use super::{LinearAlgebraArg, Outcome};
use crate::io::{read_extxyz, write_extxyz};
use crate::minimize::{relax, Method, MinReport, RelaxOptions};
use crate::observables::ForceField;
use crate::{Error, Result};
use std::path::PathBuf;

/// Relax a configuration at its strain and field to max|F| ≤ tol with λ_min > 0.
#[derive(Debug, Clone, clap::Args)]
pub struct RelaxArgs {
    /// Input extended XYZ configuration.
    pub input: PathBuf,
    /// Output configuration (tracked positions, not wrapped); written even if not converged.
    #[arg(short = 'o', long = "output", value_name = "OUT.xyz")]
    pub output: PathBuf,
    /// Force tolerance max_i |F_i| [q²/d²].
    #[arg(allow_hyphen_values = true, long, default_value = "1e-10")]
    pub tol: f64,
    /// Minimizer: auto (Newton with FIRE fallback), fire (FIRE 2.0), newton.
    #[arg(long, default_value = "auto")]
    pub minimizer: String,
    /// Iteration cap of the whole relaxation (chord, Newton and FIRE iterations together).
    #[arg(long, default_value_t = 200_000)]
    pub max_iter: usize,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// The route of the factorizations.
    #[command(flatten)]
    pub linear_algebra: LinearAlgebraArg,
}

/// Human-readable report.
pub(crate) fn format_report(r: &MinReport) -> String {
    format!(
        "converged            {}\npath                 {}\niterations           {}\nforce evaluations    {}\n\
         hessian evaluations  {}\nmax |F_i|            {:.3e} [q²/d²]\nenergy U             {:.12e} [q²/d]\n\
         λ_min                {:.6e} [q²/d³]\nwall time            {:.3} s\n",
        r.converged,
        r.path,
        r.iterations,
        r.force_evaluations,
        r.hessian_evaluations,
        r.max_force,
        r.energy,
        r.lambda_min,
        r.wall_time_s
    )
}

/// Run `relax`: what it prints, and whether it succeeded. The output file is written whether
/// or not the minimizer converged; not converging is then an error, and the report is printed
/// all the same.
pub fn run(cmd: &RelaxArgs) -> Outcome {
    match relax_and_report(cmd) {
        Ok((text, converged)) => {
            let result = if converged {
                Ok(())
            } else {
                Err(Error::NotConverged(format!(
                    "{}: minimizer did not reach max|F| ≤ {:e} with λ_min > 0 within --max-iter {} (last state written \
                     to {})",
                    cmd.input.display(),
                    cmd.tol,
                    cmd.max_iter,
                    cmd.output.display()
                )))
            };
            (text, result)
        }
        Err(e) => (String::new(), Err(e)),
    }
}

fn relax_and_report(cmd: &RelaxArgs) -> Result<(String, bool)> {
    let method = parse_method(&cmd.minimizer)?;
    let options = RelaxOptions { tol: cmd.tol, method, max_iter: cmd.max_iter, ..Default::default() };
    crate::minimize::check_tolerance(options.tol).map_err(|m| Error::InvalidArgument(format!("--tol {m}")))?;
    if options.max_iter == 0 {
        return Err(Error::InvalidArgument("--max-iter must be at least 1".into()));
    }
    crate::io::check_output_path(&cmd.output, "-o")?;
    crate::io::refuse_same_file(&[("input", &cmd.input), ("-o", &cmd.output)])?;
    let mut state = read_extxyz(&cmd.input)?;
    let mut ff = ForceField::new(&state)?;
    let relaxed = relax(&mut state, &mut ff, &cmd.linear_algebra.solver(), &options, None)?;
    write_extxyz(&cmd.output, &state)?;
    let r = &relaxed.report;
    let text = if cmd.json { serde_json::to_string(r).expect("serializes") + "\n" } else { format_report(r) };
    Ok((text, r.converged))
}

/// Parse `--minimizer`.
pub(crate) fn parse_method(s: &str) -> Result<Method> {
    match s {
        "auto" => Ok(Method::Auto),
        "fire" => Ok(Method::Fire),
        "newton" => Ok(Method::Newton),
        _ => Err(Error::InvalidArgument(format!("--minimizer {s}: expected auto, fire or newton"))),
    }
}

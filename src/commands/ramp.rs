//! `chargran shear IN.xyz --out DIR [--steps N | --to-strain G] [--dgamma 1e-4] [--tol 1e-10]
//! [--save-every K]`, `chargran field IN.xyz --out DIR [--steps N | --to-field E] [--de 0.01]
//! [--direction x|y]`, and `--resume DIR` for either (see `protocols::ramp`).
//!
//! `--dgamma` and `--de` are the step's magnitude; a `--to-strain` (`--to-field`) below the
//! input's value makes a ramp that lowers the control (shear reversal, a falling field), with
//! the same outputs. `--steps N` alone raises it.
//!
//! `--resume DIR` continues a run with the settings of its `run.toml`: it takes no input, no
//! `--out` and no setting of the run (those are refused, naming the option), only `--quiet`
//! and `--threads`; a finished run is not extended (docs/run-directories.md, "Run directories").

use super::progress::Terminal;
use super::LinearAlgebraArg;
use crate::control::Control;
use crate::io::read_extxyz;
use crate::protocols::ramp::{resume, start, RampSummary};
use crate::protocols::request::{OptionNames, RampRequest};
use crate::{Error, Result};
use std::path::PathBuf;

/// The field component `--direction` names (x where it is not given), for `field` and
/// `export --protocol field`.
pub(crate) fn field_control(direction: Option<&str>) -> Result<Control> {
    match direction.unwrap_or("x") {
        "x" => Ok(Control::FieldX),
        "y" => Ok(Control::FieldY),
        d => Err(Error::InvalidArgument(format!("--direction {d}: expected x or y"))),
    }
}

/// The options of `shear` and `field` that come before the ramp's own (its target and step):
/// where the ramp starts and what it writes. The shared options are two structs, with each
/// command's own declared between them, so that `--help` lists them in the order of a ramp.
#[derive(Debug, Clone, clap::Args)]
pub struct RampStart {
    /// Input configuration (omit with --resume).
    pub input: Option<PathBuf>,
    /// Output run directory.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Continue the run in DIR from its checkpoint.
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// Number of steps.
    #[arg(long)]
    pub steps: Option<usize>,
}

/// The options of `shear` and `field` that come after the ramp's own: the settings of every
/// step. `None` where an option was not given (`--resume` refuses them).
#[derive(Debug, Clone, clap::Args)]
pub struct RampOptions {
    /// Force tolerance max_i |F_i| of every minimization [q²/d²] [default: 1e-10].
    #[arg(allow_hyphen_values = true, long)]
    pub tol: Option<f64>,
    /// Write a snapshot every K steps [default: 0, none].
    #[arg(long = "save-every")]
    pub save_every: Option<usize>,
    /// Replace an existing chargran run directory (only its own files are removed).
    #[arg(long)]
    pub force: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Only detect events (no bracketing, series, overlaps).
    #[arg(long)]
    pub no_event_analysis: bool,
    /// The route of the factorizations, recorded resolved in run.toml.
    #[command(flatten)]
    pub linear_algebra: LinearAlgebraArg,
}

/// The ramp's own options, as `shear` and `field` name them: its control, target and step.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Ramp {
    /// The control ramped.
    pub control: Control,
    /// `--to-strain` or `--to-field`.
    pub to: Option<f64>,
    /// `--dgamma` or `--de`: the step's magnitude (default
    /// [`DEFAULT_DGAMMA`](crate::protocols::request::DEFAULT_DGAMMA) or
    /// [`DEFAULT_DE`](crate::protocols::request::DEFAULT_DE)).
    pub step: Option<f64>,
    /// Whether `--direction` was given (`field` only).
    pub direction_given: bool,
}

fn format_summary(s: &RampSummary, dir: &std::path::Path) -> String {
    let events = format!("{} events{}", s.events, crate::rundir::analysed_note(s.events, s.analysed_events));
    let head = format!("{}: {} steps, {events}, final control {:.9}", dir.display(), s.steps, s.final_control);
    // A resume of a finished run runs no step: there is no step time to report.
    if s.median_step_s.is_nan() {
        return format!("{head}; the run is finished (nothing to run: it is not extended)\n");
    }
    let analysis = if s.mean_event_analysis_s.is_nan() {
        "no event analysed".to_string()
    } else {
        format!("mean event analysis {:.2} s", s.mean_event_analysis_s)
    };
    format!("{head}; wall {:.1} s (median step {:.3} s, {analysis})\n", s.wall_time_s, s.median_step_s)
}

/// Run `shear` or `field`: what it prints.
pub(crate) fn run(from: &RampStart, ramp: &Ramp, opts: &RampOptions) -> Result<String> {
    let names = OptionNames::command_line(ramp.control);
    if let Some(dir) = &from.resume {
        let given = [
            ("an input configuration", from.input.is_some()),
            ("--out", from.out.is_some()),
            ("--steps", from.steps.is_some()),
            (names.to, ramp.to.is_some()),
            (names.step, ramp.step.is_some()),
            ("--tol", opts.tol.is_some()),
            ("--save-every", opts.save_every.is_some()),
            ("--direction", ramp.direction_given),
            ("--force", opts.force),
            ("--no-event-analysis", opts.no_event_analysis),
            ("--linear-algebra", opts.linear_algebra.linear_algebra.is_some()),
        ];
        let conflicting: Vec<&str> = given.iter().filter(|g| g.1).map(|g| g.0).collect();
        if !conflicting.is_empty() {
            return Err(Error::InvalidArgument(format!(
                "--resume {} continues the run with the settings in its run.toml; it takes no {} (only --quiet and \
                 --threads): to change settings, start a new run",
                dir.display(),
                conflicting.join(", ")
            )));
        }
        let s = resume(dir, &Terminal::steps(opts.quiet), Some(&ramp.control.protocol()))?;
        return Ok(format_summary(&s, dir));
    }
    let input = from
        .input
        .clone()
        .ok_or_else(|| Error::InvalidArgument("an input configuration is required (or --resume DIR)".into()))?;
    let out = from.out.clone().ok_or_else(|| Error::InvalidArgument("--out DIR is required".into()))?;
    let request = RampRequest {
        step: ramp.step,
        steps: from.steps,
        to: ramp.to,
        tol: opts.tol,
        save_every: opts.save_every,
        analyse_events: !opts.no_event_analysis,
        linear_algebra: opts.linear_algebra.route(),
        ..RampRequest::new(ramp.control, input)
    };
    // The step's magnitude is checked before the input is read.
    request.magnitude()?;
    let settings = request.resolve(&read_extxyz(&request.input)?)?;
    let s = start(&settings, &out, opts.force, &Terminal::steps(opts.quiet))?;
    Ok(format_summary(&s, &out))
}

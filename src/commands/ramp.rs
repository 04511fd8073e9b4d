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
//! and `--threads`; a finished run is not extended (README, "Run directories").

use super::progress::Terminal;
use crate::control::Control;
use crate::io::read_extxyz;
use crate::protocols::ramp::{default_settings, protocol_of, resume, start, steps_to, RampSummary};
use crate::{Error, Result};
use std::path::PathBuf;

/// Default strain step Δγ (MODEL.md, "Protocols").
pub const DEFAULT_DGAMMA: f64 = 1e-4;
/// Default field step ΔE.
pub const DEFAULT_DE: f64 = 0.01;
/// Default force tolerance.
pub const DEFAULT_TOL: f64 = 1e-10;

/// Options common to `shear` and `field`; `None` where the option was not given.
#[derive(Debug, Clone)]
pub struct RampCommand {
    /// Input configuration (None with --resume).
    pub input: Option<PathBuf>,
    /// Output directory.
    pub out: Option<PathBuf>,
    /// Resume this directory.
    pub resume: Option<PathBuf>,
    /// Control.
    pub control: Control,
    /// Whether `--direction` was given (field only).
    pub direction_given: bool,
    /// Increment per step (default [`DEFAULT_DGAMMA`] or [`DEFAULT_DE`]).
    pub step: Option<f64>,
    /// Number of steps.
    pub steps: Option<usize>,
    /// Target control value.
    pub to: Option<f64>,
    /// Force tolerance (default [`DEFAULT_TOL`]).
    pub tol: Option<f64>,
    /// Snapshot interval (default 0: none).
    pub save_every: Option<usize>,
    /// Replace an existing run directory.
    pub force: bool,
    /// No progress bar.
    pub quiet: bool,
    /// Skip event analysis.
    pub no_event_analysis: bool,
    /// How the restricted Hessian is factorized (default `auto`, recorded resolved in run.toml).
    pub linear_algebra: Option<crate::sparse::LinearAlgebra>,
}

fn format_summary(s: &RampSummary, dir: &std::path::Path) -> String {
    let events = format!("{} events{}", s.events, crate::rundir::analysed_note(s.events, s.analysed_events));
    format!(
        "{}: {} steps, {events}, final control {:.9}; wall {:.1} s (median step {:.3} s, mean event analysis {:.2} s)\n",
        dir.display(),
        s.steps,
        s.final_control,
        s.wall_time_s,
        s.median_step_s,
        s.mean_event_analysis_s
    )
}

/// Run `shear` or `field`.
pub fn run(cmd: &RampCommand) -> Result<String> {
    let field = cmd.control != Control::StrainXy;
    let (to_opt, step_opt) = if field { ("--to-field", "--de") } else { ("--to-strain", "--dgamma") };
    if let Some(dir) = &cmd.resume {
        let given = [
            ("an input configuration", cmd.input.is_some()),
            ("--out", cmd.out.is_some()),
            ("--steps", cmd.steps.is_some()),
            (to_opt, cmd.to.is_some()),
            (step_opt, cmd.step.is_some()),
            ("--tol", cmd.tol.is_some()),
            ("--save-every", cmd.save_every.is_some()),
            ("--direction", cmd.direction_given),
            ("--force", cmd.force),
            ("--no-event-analysis", cmd.no_event_analysis),
            ("--linear-algebra", cmd.linear_algebra.is_some()),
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
        let s = resume(dir, &Terminal::steps(cmd.quiet), Some(protocol_of(cmd.control)))?;
        return Ok(format_summary(&s, dir));
    }
    let input = cmd
        .input
        .clone()
        .ok_or_else(|| Error::InvalidArgument("an input configuration is required (or --resume DIR)".into()))?;
    let out = cmd.out.clone().ok_or_else(|| Error::InvalidArgument("--out DIR is required".into()))?;
    let magnitude = cmd.step.unwrap_or(if field { DEFAULT_DE } else { DEFAULT_DGAMMA });
    if !(magnitude.is_finite() && magnitude > 0.0) {
        return Err(Error::InvalidArgument(format!(
            "{step_opt} {magnitude}: the step must be a positive number, its magnitude (a ramp lowers the control \
             when {to_opt} lies below the input's value)"
        )));
    }
    let c0 = cmd.control.value(&read_extxyz(&input)?);
    let (step, steps) = match (cmd.steps, cmd.to) {
        (Some(_), Some(_)) => return Err(Error::InvalidArgument(format!("give either --steps or {to_opt}, not both"))),
        (Some(n), None) => (magnitude, n),
        (None, Some(target)) => steps_to(c0, target, magnitude).map_err(|m| {
            Error::InvalidArgument(format!(
                "{to_opt} {target} with {step_opt} {magnitude} from the input's {} = {c0}: {m}",
                cmd.control.name()
            ))
        })?,
        (None, None) => return Err(Error::InvalidArgument(format!("give --steps N or {to_opt} VALUE"))),
    };
    let mut settings = default_settings(input, cmd.control, c0, step, steps);
    settings.tol = cmd.tol.unwrap_or(DEFAULT_TOL);
    settings.save_every = cmd.save_every.unwrap_or(0);
    settings.analyse_events = !cmd.no_event_analysis;
    settings.linear_algebra = cmd.linear_algebra.unwrap_or_default();
    let s = start(&settings, &out, cmd.force, &Terminal::steps(cmd.quiet))?;
    Ok(format_summary(&s, &out))
}

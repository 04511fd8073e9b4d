//! `chargran shear IN.xyz --out DIR [--steps N | --to-strain G] [--dgamma 1e-4] [--tol 1e-10]
//! [--save-every K]`, `chargran field IN.xyz --out DIR [--steps N | --to-field E] [--de 0.01]
//! [--direction x|y]`, and `--resume DIR` for either (see `protocols::ramp`).

use crate::io::read_extxyz;
use crate::moduli::Control;
use crate::protocols::ramp::{default_settings, resume, start, RampSummary};
use crate::{Error, Result};
use std::path::PathBuf;

/// Options common to `shear` and `field`.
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
    /// Increment per step.
    pub step: f64,
    /// Number of steps.
    pub steps: Option<usize>,
    /// Target control value.
    pub to: Option<f64>,
    /// Force tolerance.
    pub tol: f64,
    /// Snapshot interval.
    pub save_every: usize,
    /// Overwrite an existing run directory.
    pub force: bool,
    /// No progress bar.
    pub quiet: bool,
    /// Skip event analysis.
    pub no_event_analysis: bool,
}

fn format_summary(s: &RampSummary, dir: &std::path::Path) -> String {
    format!(
        "{}: {} steps, {} events, final control {:.9}; wall {:.1} s (median step {:.3} s, mean event analysis {:.2} s)\n",
        dir.display(),
        s.steps,
        s.events,
        s.final_control,
        s.wall_time_s,
        s.median_step_s,
        s.mean_event_analysis_s
    )
}

/// Run `shear` or `field`.
pub fn run(cmd: &RampCommand) -> Result<String> {
    let (to_opt, step_opt) =
        if cmd.control == Control::StrainXy { ("--to-strain", "--dgamma") } else { ("--to-field", "--de") };
    if let Some(dir) = &cmd.resume {
        if cmd.input.is_some() || cmd.out.is_some() {
            return Err(Error::InvalidArgument("--resume DIR takes no input file and no --out".into()));
        }
        let s = resume(dir, cmd.quiet)?;
        return Ok(format_summary(&s, dir));
    }
    let input = cmd
        .input
        .clone()
        .ok_or_else(|| Error::InvalidArgument("an input configuration is required (or --resume DIR)".into()))?;
    let out = cmd.out.clone().ok_or_else(|| Error::InvalidArgument("--out DIR is required".into()))?;
    if !(cmd.step.is_finite() && cmd.step > 0.0) {
        return Err(Error::InvalidArgument(format!("{step_opt} {} must be positive", cmd.step)));
    }
    let c0 = cmd.control.value(&read_extxyz(&input)?);
    let steps = match (cmd.steps, cmd.to) {
        (Some(_), Some(_)) => return Err(Error::InvalidArgument(format!("give either --steps or {to_opt}, not both"))),
        (Some(n), None) => n,
        (None, Some(target)) => {
            let n = ((target - c0) / cmd.step).round();
            if !(n >= 1.0) {
                return Err(Error::InvalidArgument(format!(
                    "{to_opt} {target}: the input is already at {c0}; the target must lie beyond it by at least one step"
                )));
            }
            n as usize
        }
        (None, None) => return Err(Error::InvalidArgument(format!("give --steps N or {to_opt} VALUE"))),
    };
    let mut settings = default_settings(input, cmd.control, c0, cmd.step, steps);
    settings.tol = cmd.tol;
    settings.save_every = cmd.save_every;
    settings.analyse_events = !cmd.no_event_analysis;
    let s = start(&settings, &out, cmd.force, cmd.quiet)?;
    Ok(format_summary(&s, &out))
}

//! `chargran field IN.xyz --out DIR [--steps N | --to-field E] [--de 0.01] [--direction x|y]`
//! and `chargran field --resume DIR`: a field ramp at fixed strain (`ramp` holds what it shares
//! with `shear`).

use super::ramp::{self, Ramp, RampOptions, RampStart};
use crate::Result;

/// Electric-field ramp at fixed strain: E changed by ΔE + minimization, events analysed.
#[derive(Debug, Clone, clap::Args)]
pub struct FieldArgs {
    /// The input or the run resumed, the output, the number of steps.
    #[command(flatten)]
    pub from: RampStart,
    /// Ramp the field component to this value [q/d²] (below the input's: lower it).
    #[arg(allow_hyphen_values = true, long = "to-field", value_name = "E")]
    pub to_field: Option<f64>,
    /// Field step, its magnitude [q/d²] [default: 0.01].
    #[arg(allow_hyphen_values = true, long)]
    pub de: Option<f64>,
    /// Field component ramped: x or y [default: x].
    #[arg(long)]
    pub direction: Option<String>,
    /// The settings of every step.
    #[command(flatten)]
    pub options: RampOptions,
}

/// Run `field`; returns what it prints. `--direction` is checked first, before `--resume`
/// refuses it.
pub fn run(cmd: &FieldArgs) -> Result<String> {
    let control = ramp::field_control(cmd.direction.as_deref())?;
    let ramp = Ramp { control, to: cmd.to_field, step: cmd.de, direction_given: cmd.direction.is_some() };
    ramp::run(&cmd.from, &ramp, &cmd.options)
}

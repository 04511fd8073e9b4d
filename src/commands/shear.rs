//! `chargran shear IN.xyz --out DIR [--steps N | --to-strain G] [--dgamma 1e-4]` and
//! `chargran shear --resume DIR`: an AQS shear ramp (`ramp` holds what it shares with `field`).

use super::ramp::{self, Ramp, RampOptions, RampStart};
use crate::control::Control;
use crate::Result;

/// AQS simple shear: affine steps Δγ + minimization, every plastic event analysed.
#[derive(Debug, Clone, clap::Args)]
pub struct ShearArgs {
    /// The input or the run resumed, the output, the number of steps.
    #[command(flatten)]
    pub from: RampStart,
    /// Shear until this strain γ (below the input's strain: shear back).
    #[arg(allow_hyphen_values = true, long = "to-strain", value_name = "G")]
    pub to_strain: Option<f64>,
    /// Strain step Δγ, its magnitude [default: 1e-4].
    #[arg(allow_hyphen_values = true, long)]
    pub dgamma: Option<f64>,
    /// The settings of every step.
    #[command(flatten)]
    pub options: RampOptions,
}

/// Run `shear`; returns what it prints.
pub fn run(cmd: &ShearArgs) -> Result<String> {
    let ramp = Ramp { control: Control::StrainXy, to: cmd.to_strain, step: cmd.dgamma, direction_given: false };
    ramp::run(&cmd.from, &ramp, &cmd.options)
}

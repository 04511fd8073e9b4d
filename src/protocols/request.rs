//! A request for a new ramp, as `chargran shear|field`, Python's `chargran.shear|field` and a
//! study's protocol ask for one: the step's magnitude, the number of steps or the target, the
//! tolerance, snapshots, the event analysis and the linear-algebra route, each with its default.
//! [`RampRequest::resolve`] turns it into the [`RampSettings`] a run starts with, at the
//! control value of the input state, refusing what cannot be run with the reason named by the
//! caller's own option names ([`OptionNames`]).

use super::ramp::{default_settings, step_resolution, steps_to, RampSettings};
use crate::control::Control;
use crate::sparse::LinearAlgebra;
use crate::state::State;
use crate::{Error, Result};
use std::path::PathBuf;

/// Default strain step Δγ (MODEL.md, "Protocols").
pub(crate) const DEFAULT_DGAMMA: f64 = 1e-4;
/// Default field step ΔE.
pub(crate) const DEFAULT_DE: f64 = 0.01;
/// Default force tolerance of every minimization.
pub(crate) const DEFAULT_TOL: f64 = 1e-10;

/// How a caller names the options of a ramp in its messages (`--dgamma`, or Python's
/// `dgamma`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OptionNames {
    /// The step's magnitude (`--dgamma`, `--de`).
    pub step: &'static str,
    /// The number of steps (`--steps`).
    pub steps: &'static str,
    /// The target (`--to-strain`, `--to-field`).
    pub to: &'static str,
    /// What follows each of `steps` and `to` where the message asks for one of them (` N` and
    /// ` VALUE` on the command line; nothing in Python).
    pub placeholders: (&'static str, &'static str),
}

impl OptionNames {
    /// The options of `chargran shear` (γ) and `chargran field` (E^x, E^y).
    pub(crate) fn command_line(control: Control) -> OptionNames {
        let (step, to) =
            if control == Control::StrainXy { ("--dgamma", "--to-strain") } else { ("--de", "--to-field") };
        OptionNames { step, steps: "--steps", to, placeholders: (" N", " VALUE") }
    }
}

/// A new ramp of `control` from the state at `input`, before the input's control value is
/// known. `None` stands for the default.
#[derive(Debug, Clone, PartialEq)]
pub struct RampRequest {
    /// The control ramped.
    pub control: Control,
    /// The input configuration as run.toml records it.
    pub input: PathBuf,
    /// The step's magnitude (default `DEFAULT_DGAMMA` or `DEFAULT_DE`); the sign of the
    /// step is that of `to` − start.
    pub step: Option<f64>,
    /// The number of steps, raising the control (exactly one of `steps` and `to`).
    pub steps: Option<usize>,
    /// The control value the ramp ends at (below the input's: the ramp lowers the control).
    pub to: Option<f64>,
    /// Force tolerance of every minimization (default `DEFAULT_TOL`).
    pub tol: Option<f64>,
    /// Snapshot interval in steps (default 0: none).
    pub save_every: Option<usize>,
    /// Analyse events (bracket, λ series, overlaps).
    pub analyse_events: bool,
    /// Analyse only the first this many events (0: all).
    pub analyse_first: usize,
    /// How the restricted Hessian is factorized (recorded resolved in run.toml).
    pub linear_algebra: LinearAlgebra,
    /// The caller's names of the options, for its messages.
    pub names: OptionNames,
}

impl RampRequest {
    /// A request of `control` from `input` with every default, named as the command line names
    /// its options; give `steps` or `to` before resolving it.
    pub fn new(control: Control, input: PathBuf) -> RampRequest {
        RampRequest {
            control,
            input,
            step: None,
            steps: None,
            to: None,
            tol: None,
            save_every: None,
            analyse_events: true,
            analyse_first: 0,
            linear_algebra: LinearAlgebra::Auto,
            names: OptionNames::command_line(control),
        }
    }

    /// The step's magnitude: as given, or the control's default; refused where it is not a
    /// positive number.
    pub fn magnitude(&self) -> Result<f64> {
        let magnitude =
            self.step.unwrap_or(if self.control == Control::StrainXy { DEFAULT_DGAMMA } else { DEFAULT_DE });
        if !(magnitude.is_finite() && magnitude > 0.0) {
            return Err(Error::InvalidArgument(format!(
                "{} {magnitude}: the step must be a positive number, its magnitude (a ramp lowers the control when {} \
                 lies below the input's value)",
                self.names.step, self.names.to
            )));
        }
        Ok(magnitude)
    }

    /// The signed step and the number of steps of the ramp from the control value `start`.
    pub(crate) fn steps_from(&self, start: f64) -> Result<(f64, usize)> {
        let n = self.names;
        let magnitude = self.magnitude()?;
        match (self.steps, self.to) {
            (Some(_), Some(_)) => Err(Error::InvalidArgument(format!("give either {} or {}, not both", n.steps, n.to))),
            (Some(steps), None) => Ok((magnitude, steps)),
            (None, Some(target)) => steps_to(start, target, magnitude).map_err(|m| {
                Error::InvalidArgument(format!(
                    "{} {target} with {} {magnitude} from the input's {} = {start}: {m}",
                    n.to,
                    n.step,
                    self.control.name()
                ))
            }),
            (None, None) => Err(Error::InvalidArgument(format!(
                "give {}{} or {}{}",
                n.steps, n.placeholders.0, n.to, n.placeholders.1
            ))),
        }
    }

    /// The settings of the ramp from `input`, the state at [`RampRequest::input`]: its
    /// defaults filled in, its steps counted from the input's control value, and a step below
    /// the control's resolution over the ramp refused (`step_resolution`). The run itself
    /// checks every other setting when it starts ([`super::ramp::validate`]).
    pub fn resolve(&self, input: &State) -> Result<RampSettings> {
        let start = self.control.value(input);
        let (step, steps) = self.steps_from(start)?;
        step_resolution(self.control, start, step, steps)
            .map_err(|m| Error::InvalidArgument(format!("{} {:?}: {m}", self.names.step, step.abs())))?;
        let mut settings = default_settings(self.input.clone(), self.control, start, step, steps);
        settings.tol = self.tol.unwrap_or(DEFAULT_TOL);
        settings.save_every = self.save_every.unwrap_or(0);
        settings.analyse_events = self.analyse_events;
        settings.analyse_first = self.analyse_first;
        settings.linear_algebra = self.linear_algebra;
        Ok(settings)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_counts_its_steps_from_the_start_and_names_the_callers_options() {
        let shear = |steps: Option<usize>, to: Option<f64>, step: Option<f64>| RampRequest {
            steps,
            to,
            step,
            ..RampRequest::new(Control::StrainXy, PathBuf::from("in.xyz"))
        };
        assert_eq!(shear(None, Some(0.0135), None).steps_from(0.0).unwrap(), (DEFAULT_DGAMMA, 135));
        assert_eq!(shear(None, Some(0.0), None).steps_from(0.0135).unwrap(), (-DEFAULT_DGAMMA, 135));
        assert_eq!(shear(Some(7), None, Some(1e-3)).steps_from(0.5).unwrap(), (1e-3, 7));
        let message = |r: RampRequest| r.steps_from(0.0).unwrap_err().to_string();
        assert!(message(shear(Some(3), Some(0.1), None)).contains("give either --steps or --to-strain, not both"));
        assert!(message(shear(None, None, None)).contains("give --steps N or --to-strain VALUE"));
        assert!(message(shear(Some(3), None, Some(-1e-4))).contains("--dgamma -0.0001: the step must be a positive"));
        assert!(message(shear(None, Some(4e-5), None)).contains("--to-strain 0.00004 with --dgamma 0.0001"));
        let python = RampRequest {
            names: OptionNames { step: "dfield", steps: "steps", to: "to_field", placeholders: ("", "") },
            ..RampRequest::new(Control::FieldY, PathBuf::from("in.xyz"))
        };
        assert_eq!(python.magnitude().unwrap(), DEFAULT_DE);
        assert!(message(python).contains("give steps or to_field"));
    }
}

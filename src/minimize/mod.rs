//! Energy minimizers (MODEL.md protocols; issue "Minimizers"):
//!
//! - [`mod@fire`]: FIRE 2.0, the paper's minimizer and the robust fallback;
//! - `newton`: guarded Newton with the exact Hessian on the translation complement — the fast
//!   path from a linear-response prediction, and the polish to the f64 floor;
//! - [`trust_region`]: trust-region Newton–CG preconditioned by the contact network, for
//!   indefinite states without a factor of H (the preconditioned route past an event);
//! - [`relax`]: the front end, a driver over those minimizers as stages ([`Stage`]: chord,
//!   Newton, FIRE with hand-offs to Newton, the push off a saddle). A minimum is a minimum: the
//!   result has max_i |F_i| ≤ tol **and** λ_min > 0 on the translation complement; a saddle is
//!   pushed off along its unstable mode.

pub mod fire;
pub(crate) mod newton;
mod stages;
pub mod trust_region;

pub use fire::{fire, fire_core, FireParams, FireReport, FireTrace};
pub(crate) use newton::newton_polish_near;
pub use newton::{
    accelerated_chord, chord_polish, conjugate_gradient, newton_polish, preconditioned_newton, CgSolution, ChordReport,
    KrylovReport, NewtonOptions, NewtonReport,
};

pub use stages::{relax, relax_watched, Stage};
pub use trust_region::{trust_region_newton, TrustRegionOptions, TrustRegionReport};

use crate::hessian::Hessian;
use crate::response::LinearResponse;
use crate::state::State;
use crate::{Error, Result};
use serde::Serialize;

/// Which minimizer `relax` uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Newton first; FIRE when the Hessian is indefinite or Newton fails; Newton polish after.
    #[default]
    Auto,
    /// FIRE 2.0 only.
    Fire,
    /// Newton only (fails on an indefinite Hessian).
    Newton,
}

/// Settings of [`relax`].
#[derive(Debug, Clone, Copy, Serialize, serde::Deserialize)]
pub struct RelaxOptions {
    /// Force tolerance: max_i |F_i| ≤ tol [q²/d²].
    pub tol: f64,
    /// Minimizer.
    pub method: Method,
    /// Iteration cap of the whole relaxation: chord, Newton and FIRE iterations together.
    pub max_iter: usize,
    /// FIRE parameters.
    pub fire: FireParams,
    /// The flow criterion \[d\]: a relaxation whose particles have moved farther than this on
    /// average from its starting state is stopped as flowing (see [`mean_displacement`]), where
    /// `None` lets it run to `max_iter`. A packing that flows under a field has no minimum: its
    /// energy falls without bound as the ± charges drift apart, so iterating on only costs time.
    #[serde(default)]
    pub flow_displacement: Option<f64>,
}

impl Default for RelaxOptions {
    fn default() -> Self {
        Self {
            tol: 1e-10,
            method: Method::Auto,
            max_iter: 200_000,
            fire: FireParams::default(),
            flow_displacement: None,
        }
    }
}

/// The coarsest force tolerance a minimization accepts [q²/d²]: prepare's compression steps
/// relax to it, the coarsest chargran itself asks for. An AQS step of Δγ = 10⁻⁴ leaves the
/// affinely displaced packing with max|F| = 0.31 (the paper's packing, N = 1000) and 0.37 (the
/// N = 200 test packing), so a tolerance far above this would take that unrelaxed state for a
/// minimum.
pub(crate) const MAX_TOLERANCE: f64 = 1e-3;

/// A force tolerance in (0, `MAX_TOLERANCE`], else the reason (the `relax`, `shear`, `field`
/// and `bench relax` options and a study's `tol` are checked by it).
pub fn check_tolerance(tol: f64) -> std::result::Result<(), String> {
    if tol.is_finite() && tol > 0.0 && tol <= MAX_TOLERANCE {
        Ok(())
    } else {
        Err(format!(
            "{tol:e} must be a positive force tolerance of at most {MAX_TOLERANCE:e} (coarser, an affinely \
             displaced state would pass for a minimum)"
        ))
    }
}

/// The particles' mean displacement (1/N) Σ_i |x_i − x⁰_i| between two flat position vectors of
/// tracked (never wrapped) positions \[d\].
pub fn mean_displacement(x: &[f64], origin: &[f64]) -> f64 {
    let n = x.len() / 2;
    if n == 0 {
        return 0.0;
    }
    let total: f64 = x
        .chunks_exact(2)
        .zip(origin.chunks_exact(2))
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
        .sum();
    total / n as f64
}

/// The force floor of `state` [q²/d²] (MODEL.md, "The force floor"): the spacing of
/// f64 numbers at the largest coordinate |x|, times the stiffest diagonal entry of the Hessian
/// `h` (of this state or a nearby one). A coordinate can only be set to within half that
/// spacing, and moving particle i alone by δ changes F_i by H_ii δ, so below about half this
/// value max|F| is round-off of the positions themselves, not of the arithmetic: chord
/// iterations at a minimum stall at 0.52 (N = 1000) and 0.55 (N = 4000) of it. It grows with
/// the box: about 0.9e-10 at the paper's N = 1000 (L = 35.9), 1.7e-10 from L = 64 (N ≈ 3200).
pub fn force_floor(state: &State, h: &Hessian) -> f64 {
    let x_max = state.positions.iter().flat_map(|p| [p[0].abs(), p[1].abs()]).fold(0.0f64, crate::flat::max_or_nan);
    let spacing = if x_max.is_finite() && x_max > 0.0 { f64::from_bits(x_max.to_bits() + 1) - x_max } else { 0.0 };
    let stiffest = h.diagonal.iter().map(|b| b[0].max(b[2])).fold(0.0f64, crate::flat::max_or_nan);
    spacing * stiffest
}

/// What a relaxation did.
#[derive(Debug, Clone, Serialize)]
pub struct MinReport {
    /// max|F| ≤ tol and λ_min > 0.
    pub converged: bool,
    /// Total iterations (chord + Newton + FIRE steps).
    pub iterations: usize,
    /// Force evaluations.
    pub force_evaluations: usize,
    /// Hessian assemblies.
    pub hessian_evaluations: usize,
    /// Final max_i |F_i|.
    pub max_force: f64,
    /// Final total energy U.
    pub energy: f64,
    /// λ_min of the restricted Hessian at the final state (NaN if not computed).
    pub lambda_min: f64,
    /// The path taken, e.g. "chord", "newton", "newton+fire+newton", "+saddle-push" where it
    /// applied: the names of `stages` joined by "+" (`Stage::path`).
    pub path: String,
    /// The stages taken, in order (written as `path`).
    #[serde(skip)]
    pub stages: Vec<Stage>,
    /// Wall time \[s\].
    pub wall_time_s: f64,
    /// Where the flow criterion stopped the relaxation.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flowed: Option<Flowed>,
    /// Where the minimum was accepted above `tol` because its minimizer stalled within the
    /// force floor ([`force_floor`]): that floor. Absent where max|F| ≤ tol.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub force_floor: Option<f64>,
}

/// A relaxation stopped by the flow criterion ([`RelaxOptions::flow_displacement`]).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Flowed {
    /// The particles' mean displacement from the relaxation's starting state \[d\].
    pub mean_displacement: f64,
    /// The criterion it exceeded \[d\].
    pub criterion: f64,
}

impl MinReport {
    /// An error carrying this report when not converged.
    pub fn ensure_converged(&self) -> Result<()> {
        if self.converged {
            Ok(())
        } else if let Some(flow) = self.flowed {
            Err(Error::NotConverged(format!(
                "the packing flows: its particles moved {:.3} d on average (more than the flow criterion's {} d), \
                 max|F| = {:.3e} after {} iterations ({})",
                flow.mean_displacement, flow.criterion, self.max_force, self.iterations, self.path
            )))
        } else {
            Err(Error::NotConverged(format!(
                "max|F| = {:.3e}, λ_min = {:.3e} after {} iterations ({})",
                self.max_force, self.lambda_min, self.iterations, self.path
            )))
        }
    }
}

/// The result of [`relax`]: the report, and at a stable final state its factorized linear
/// response and lowest mode (protocols reuse both for the next step's predictor and warm start).
pub struct Relaxed {
    /// What happened.
    pub report: MinReport,
    /// H, Ξ, μ_Born and the factorization at the final state (None if it is not stable).
    pub response: Option<LinearResponse>,
    /// Ψ_min at the final state (None if not computed).
    pub psi_min: Option<Vec<f64>>,
}

/// A previous nearby minimum's linear response, for the chord fast path and warm starts.
pub struct Warm<'a> {
    /// Its factorized response.
    pub response: &'a LinearResponse,
    /// Its Ψ_min.
    pub psi_min: Option<&'a [f64]>,
}

//! Energy minimizers (MODEL.md protocols; issue "Minimizers"):
//!
//! - [`fire`]: FIRE 2.0, the paper's minimizer and the robust fallback;
//! - [`newton`]: guarded Newton with the exact Hessian on the translation complement — the fast
//!   path from a linear-response prediction, and the polish to the f64 floor;
//! - [`relax`]: the front end. A minimum is a minimum: the result has max_i |F_i| ≤ tol **and**
//!   λ_min > 0 on the translation complement; a saddle is pushed off along its unstable mode.

pub mod fire;
pub mod newton;

pub use fire::{fire, fire_core, FireParams, FireReport, FireTrace};
pub use newton::{
    accelerated_chord, chord_polish, conjugate_gradient, newton_polish, preconditioned_newton, ChordReport,
    KrylovReport, NewtonOptions, NewtonReport,
};

use crate::flat::displace;
use crate::hessian::Hessian;
use crate::observables::ForceField;
use crate::response::LinearResponse;
use crate::spectrum::restricted_modes;
use crate::state::State;
use crate::{Error, Result};
use serde::Serialize;
use std::time::Instant;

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
    /// Force tolerance: max_i |F_i| ≤ tol [energy/length].
    pub tol: f64,
    /// Minimizer.
    pub method: Method,
    /// Iteration cap of the whole relaxation: chord, Newton and FIRE iterations together.
    pub max_iter: usize,
    /// FIRE parameters.
    pub fire: FireParams,
    /// The flow criterion [d]: a relaxation whose particles have moved farther than this on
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
pub const MAX_TOLERANCE: f64 = 1e-3;

/// A force tolerance in (0, [`MAX_TOLERANCE`]], else the reason (the `relax`, `shear`, `field`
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
/// tracked (never wrapped) positions [length].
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

/// The force floor of `state` [energy/length] (MODEL.md, "The force floor"): the spacing of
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
    /// The path taken, e.g. "chord", "newton", "newton+fire+newton", "+saddle-push" where it applied.
    pub path: String,
    /// Wall time [s].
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
    /// The particles' mean displacement from the relaxation's starting state [d].
    pub mean_displacement: f64,
    /// The criterion it exceeded [d].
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

/// One guarded-Newton attempt of [`relax`] from `state` (LM-shifted where indefinite under
/// `Method::Auto`, converged at the force floor where it stalls there): its report with `state`
/// moved to its last iterate, or None
/// where Newton failed (`state` unchanged). Non-finite numbers are an error, not a reason to try
/// another minimizer.
fn newton_attempt(
    state: &mut State,
    ff: &mut ForceField,
    opts: &RelaxOptions,
    max_iter: usize,
) -> Result<Option<NewtonReport>> {
    let nopts = NewtonOptions::to_tolerance(opts.tol, max_iter)
        .allowing_indefinite(opts.method == Method::Auto)
        .accepting_force_floor();
    let mut trial = state.clone();
    match newton_polish(&mut trial, ff, &nopts) {
        Ok(rep) => {
            *state = trial;
            Ok(Some(rep))
        }
        Err(e @ Error::Numerical(_)) => Err(e),
        Err(_) => Ok(None),
    }
}

/// On the sparse route, `relax` leaves a state with max|F| above this [energy/length] to FIRE
/// down to [`SPARSE_FAR_HANDOFF`] before the first Newton attempt. A factorization there costs
/// thousands of force evaluations, and far from a minimum Newton does not get there: from a
/// freshly compressed packing at N = 4000 (max|F| ≈ 18, about half a contact force at φ = 0.9)
/// Levenberg–Marquardt steps drove max|F| up to 170 and held it there for 60 iterations
/// (152 s). The dense route, and every start below this (an AQS step of Δγ = 1e-4 relaxed from
/// its affine state starts at max|F| ≈ 0.4 at N = 1000), keep Newton first.
const SPARSE_FAR_FROM_MINIMUM: f64 = 1.0;

/// FIRE's first hand-off tolerance to Newton on the sparse route after a start far from a
/// minimum ([`SPARSE_FAR_FROM_MINIMUM`]) or a failed first Newton attempt (the affine state of
/// a step past a plastic event); 1e-4 otherwise. At N = 4000 FIRE took 17.6 k iterations from
/// max|F| = 18 to 1e-2 (52 s) and Newton from 1e-2 to 1e-10 took 5 (9 s), where FIRE on to
/// 1e-4 would have cost 7.6 k iterations (22 s) more. After a failed attempt at an event the
/// same holds: at N = 10⁴ such a relaxation took 7.8 k iterations instead of 20.4 k (nearly all
/// of them FIRE's; 394 s instead of 491 s) and reached the same minimum.
const SPARSE_FAR_HANDOFF: f64 = 1e-2;

/// The iteration cap of `relax`'s first Newton attempt. Far from a minimum (a packing after
/// compression, a step with no stable state) Newton crawls by Levenberg–Marquardt steps, one
/// factorization or more each, where FIRE would get there by force evaluations alone. On the
/// dense route (N < 2000 under `auto`) a factorization costs about a hundred force evaluations
/// and the cap stays 200, as it always was; on the sparse route it costs 600 (N = 2000) to
/// several thousand, and 200 such iterations took 190 s of a 289 s `prepare --n 2000`, so
/// there the cap is 20 before FIRE takes over (near a minimum Newton needs only a few).
fn first_newton_iterations(state: &State, ff: &ForceField) -> usize {
    if ff.linear_algebra.uses_sparse(state.n()) {
        20
    } else {
        200
    }
}

/// Relax `state` in place: with `warm`, chord iterations on the previous factorization first
/// (the fast path after a small control step and a linear-response prediction); then Newton,
/// modified (Levenberg–Marquardt) where the Hessian is indefinite; FIRE 2.0 as the fallback;
/// finally λ_min > 0 is verified and a saddle is pushed off along its unstable mode.
/// Not converging is not an `Err`: the report says so and the state is the last iterate.
pub fn relax(state: &mut State, ff: &mut ForceField, opts: &RelaxOptions, warm: Option<Warm>) -> Result<Relaxed> {
    let start = Instant::now();
    let evals0 = ff.evaluations;
    let mut iterations = 0;
    let mut hessians = 0;
    let mut path: Vec<&str> = Vec::new();
    let mut pushes = 0;
    let mut try_chord = warm.is_some() && opts.method != Method::Fire;
    let sparse = ff.linear_algebra.uses_sparse(state.n());
    // Iterations still allowed: `max_iter` bounds the whole relaxation (chord, Newton and FIRE
    // iterations together), whatever path it takes.
    let left = |iterations: usize| opts.max_iter.saturating_sub(iterations);
    // The flow criterion, asked by FIRE (the only minimizer that can wander far).
    let origin = state.flat_positions();
    let mut flowed: Option<Flowed> = None;
    let mut flows = |x: &[f64]| match opts.flow_displacement {
        Some(criterion) => {
            let moved = mean_displacement(x, &origin);
            if moved > criterion {
                flowed = Some(Flowed { mean_displacement: moved, criterion });
            }
            moved > criterion
        }
        None => false,
    };
    loop {
        let mut done = false;
        // Where the last minimizer stalled within the force floor above tol: that floor.
        let mut at_floor: Option<f64> = None;
        if try_chord {
            try_chord = false;
            path.push("chord");
            let w = warm.as_ref().expect("checked");
            let mut trial = state.clone();
            let rep =
                accelerated_chord(&mut trial, ff, w.response.factor(), opts.tol, 25.min(left(iterations)), false)?;
            iterations += rep.iterations;
            // A chord run that stalls above tol but within the force floor (from the nearby
            // state's Hessian) is at a minimum as well as f64 positions can tell: refactorizing
            // for Newton would only stall there again.
            if rep.at_minimum(&trial, &w.response.hessian) {
                if !rep.converged {
                    at_floor = Some(force_floor(&trial, &w.response.hessian));
                }
                *state = trial;
                done = true;
            }
        }
        // Newton first, unless the sparse route's factorizations would crawl (see
        // `SPARSE_FAR_FROM_MINIMUM`).
        let far =
            !done && sparse && opts.method == Method::Auto && ff.evaluate(state)?.max_force() > SPARSE_FAR_FROM_MINIMUM;
        let newton_first = !done && opts.method != Method::Fire && !far && left(iterations) > 0;
        if newton_first {
            path.push("newton");
            match newton_attempt(state, ff, opts, first_newton_iterations(state, ff).min(left(iterations)))? {
                Some(rep) => {
                    iterations += rep.iterations;
                    hessians += rep.iterations;
                    done = rep.converged;
                    at_floor = rep.force_floor;
                }
                None => hessians += 1,
            }
            if !done && opts.method == Method::Newton {
                break;
            }
        }
        // FIRE down to a hand-off tolerance, then Newton again; tighten until FIRE reaches tol.
        // FIRE runs only where Newton did not converge, so on the sparse route a Newton attempt
        // before it has failed (see `SPARSE_FAR_HANDOFF`).
        let mut handoff = if opts.method == Method::Fire {
            opts.tol
        } else {
            opts.tol.max(if sparse && (far || newton_first) { SPARSE_FAR_HANDOFF } else { 1e-4 })
        };
        while !done && left(iterations) > 0 {
            path.push("fire");
            let rep = fire(state, ff, &opts.fire, handoff, left(iterations), &mut flows)?;
            iterations += rep.iterations;
            if !rep.converged {
                if rep.stopped {
                    path.push("flows");
                }
                break;
            }
            if handoff <= opts.tol {
                done = true;
                break;
            }
            if left(iterations) == 0 {
                break;
            }
            path.push("newton");
            if let Some(rep) = newton_attempt(state, ff, opts, 50.min(left(iterations)))? {
                iterations += rep.iterations;
                hessians += rep.iterations;
                done = rep.converged;
                at_floor = rep.force_floor;
            }
            handoff = (handoff * 1e-2).max(opts.tol);
        }
        if !done {
            break;
        }
        // A minimum, not a saddle: λ_min > 0 on the translation complement.
        hessians += 1;
        match LinearResponse::new(state, ff) {
            Ok(lr) => {
                let psi0 = warm.as_ref().and_then(|w| w.psi_min);
                let mode = lr.factor().lowest_modes(1, psi0, 1e-10)?;
                let lambda_min = mode.values[0];
                let ev = ff.evaluate(state)?;
                let within = ev.max_force() <= opts.tol || at_floor.is_some_and(|f| ev.max_force() <= f);
                let report = MinReport {
                    converged: lambda_min > 0.0 && within,
                    iterations,
                    force_evaluations: ff.evaluations - evals0,
                    hessian_evaluations: hessians,
                    max_force: ev.max_force(),
                    energy: ev.energy_total(),
                    lambda_min,
                    path: path.join("+"),
                    wall_time_s: start.elapsed().as_secs_f64(),
                    flowed: None,
                    force_floor: at_floor.filter(|_| ev.max_force() > opts.tol),
                };
                let psi = mode.vectors.into_iter().next();
                return Ok(Relaxed { report, response: Some(lr), psi_min: psi });
            }
            Err(e @ Error::Numerical(_)) => return Err(e),
            Err(_) if pushes < 5 && left(iterations) > 0 => {
                // At (or next to) a saddle: step along the unstable mode, the way that lowers U.
                pushes += 1;
                path.push("saddle-push");
                let h = Hessian::assemble(state, &ff.potential, &ff.list);
                let modes = restricted_modes(&h, 1, ff)?;
                let psi = &modes.vectors[0];
                let eps = 1e-2;
                let mut best: Option<(State, f64)> = None;
                for sign in [1.0, -1.0] {
                    let mut s = state.clone();
                    displace(&mut s, psi, sign * eps);
                    let e = ff.evaluate(&s)?.energy_total();
                    if best.as_ref().is_none_or(|b| e < b.1) {
                        best = Some((s, e));
                    }
                }
                *state = best.expect("two candidates").0;
            }
            Err(_) => break,
        }
    }
    let ev = ff.evaluate(state)?;
    Ok(Relaxed {
        report: MinReport {
            converged: false,
            iterations,
            force_evaluations: ff.evaluations - evals0,
            hessian_evaluations: hessians,
            max_force: ev.max_force(),
            energy: ev.energy_total(),
            lambda_min: f64::NAN,
            path: path.join("+"),
            wall_time_s: start.elapsed().as_secs_f64(),
            flowed,
            force_floor: None,
        },
        response: None,
        psi_min: None,
    })
}

//! Newton's method with the exact Hessian on the complement of the translations, guarded by a
//! backtracking line search: δr = H⁺ F, accepted when it lowers the energy (or, at the f64
//! floor where energy differences are round-off, when it lowers max|F|). Near a minimum it
//! converges quadratically, so a state within the basin reaches max|F| ~ 1e-13 in a few steps.
//! It requires H positive definite on the complement and reports an error otherwise; the
//! minimizer front end falls back to FIRE in that case.

use super::{displace, flat_forces};
use crate::hessian::Hessian;
use crate::observables::{Evaluation, ForceField};
use crate::spectrum::RestrictedFactor;
use crate::state::State;
use crate::{Error, Result};

/// Settings of the Newton polish.
#[derive(Debug, Clone, Copy)]
pub struct NewtonOptions {
    /// Stop when max_i |F_i| ≤ tol [energy/length].
    pub tol: f64,
    /// Iteration cap.
    pub max_iter: usize,
    /// After reaching `tol`, keep iterating while max|F| still falls by 2× (to the f64 floor).
    pub to_floor: bool,
}

impl Default for NewtonOptions {
    fn default() -> Self {
        Self { tol: 1e-10, max_iter: 40, to_floor: false }
    }
}

/// What a Newton polish did.
#[derive(Debug, Clone)]
pub struct NewtonReport {
    /// Whether max|F| ≤ tol was reached.
    pub converged: bool,
    /// Newton iterations (Hessian factorizations).
    pub iterations: usize,
    /// Force evaluations.
    pub force_evaluations: usize,
    /// Final max_i |F_i|.
    pub max_force: f64,
    /// Final total energy U.
    pub energy: f64,
    /// Final evaluation.
    pub evaluation: Evaluation,
}

/// Relax `state` in place by guarded Newton iterations. Errors if the Hessian is not positive
/// definite on the translation complement at some iterate (the state is left at the last
/// accepted iterate), or if a step cannot be accepted.
pub fn newton_polish(state: &mut State, ff: &mut ForceField, opts: &NewtonOptions) -> Result<NewtonReport> {
    let mut ev = ff.evaluate(state)?;
    let mut evals = 1;
    let mut fmax = ev.max_force();
    let mut iterations = 0;
    let mut reached = fmax <= opts.tol;
    while iterations < opts.max_iter && !(reached && !opts.to_floor) {
        let h = Hessian::assemble(state, &ff.potential, &ff.list);
        let factor = RestrictedFactor::new(&h)?;
        iterations += 1;
        let step = factor.solve(&flat_forces(&ev));
        let e0 = ev.energy_total();
        let mut alpha = 1.0;
        let mut accepted = None;
        for _ in 0..30 {
            let mut trial = state.clone();
            displace(&mut trial, &step, alpha);
            let tev = ff.evaluate(&trial)?;
            evals += 1;
            let tf = tev.max_force();
            // At the floor the energy change is round-off: judge by the force there.
            let e_noise = 1e-13 * (ev.energy_elastic.abs() + ev.energy_electrostatic.abs() + ev.energy_field.abs());
            if tev.energy_total() < e0 - e_noise || (tev.energy_total() <= e0 + e_noise && tf < fmax) {
                accepted = Some((trial, tev, tf));
                break;
            }
            alpha *= 0.5;
        }
        let Some((trial, tev, tf)) = accepted else {
            if reached {
                break; // at the floor: no step improves further
            }
            return Err(Error::NotConverged(format!(
                "Newton line search failed at max|F| = {fmax:.3e} after {iterations} iterations"
            )));
        };
        let improvement = fmax / tf;
        *state = trial;
        ev = tev;
        fmax = tf;
        if fmax <= opts.tol {
            if reached && improvement < 2.0 {
                break;
            }
            reached = true;
        }
    }
    Ok(NewtonReport {
        converged: fmax <= opts.tol,
        iterations,
        force_evaluations: evals,
        max_force: fmax,
        energy: ev.energy_total(),
        evaluation: ev,
    })
}

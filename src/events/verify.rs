//! An independent check of an onset bracket: is there a minimum on the branch past its upper
//! end? From the lower end's minimum the control is stepped in equal steps to a target past
//! the upper end (above it on a raising ramp, below it on a lowering one), each step relaxed by guarded Newton alone (no predictor, no chord
//! iterations, none of the bracketing's trials), a failed step bisected a few times. A
//! reported onset is false when this finds a minimum at the target.

use super::EVENT_DISPLACEMENT;
use crate::branch::step::response_after;
use crate::branch::{Budgets, ControlStep};
use crate::control::Control;
use crate::minimize::{force_floor, NewtonOptions};
use crate::observables::ForceField;
use crate::spectrum::Solver;
use crate::state::State;
use crate::{Error, Result};
use serde::Serialize;

/// Halvings of a failed continuation step, at most.
const MAX_BISECTIONS: usize = 40;

/// The furthest minimum found by continuation.
#[derive(Debug, Clone, Serialize)]
pub struct Continuation {
    /// The control value the continuation aimed at.
    pub target: f64,
    /// The control value farthest toward the target where a minimum was found.
    pub last_minimum: f64,
    /// λ_min there.
    pub lambda_min: f64,
    /// The control value nearest to it, toward the target, where guarded Newton found none
    /// (None where the target was reached).
    pub first_failure: Option<f64>,
    /// The state of the last minimum.
    #[serde(skip)]
    pub state: State,
}

/// A minimum at `c` from the minimum `from`: guarded Newton to the floor from the affinely
/// stepped state, positive definite at every iterate, within the event criterion of `from`.
/// The polish ends at the last state it factorized: next to a fold the saddle can lie closer
/// than the round-off step F_floor/λ_min, and a step that does not halve max|F| could cross it.
fn guarded_minimum(
    from: &State,
    ff: &mut ForceField,
    solver: &Solver,
    control: Control,
    c: f64,
    tol: f64,
) -> Result<Option<(State, f64)>> {
    let step = ControlStep::to(from, control, c, tol);
    let opts = NewtonOptions::to_floor_factorized(tol, Budgets::CONTINUATION.guarded).accepting_force_floor();
    let (s, newton) = step.guarded(ff, solver, &opts);
    let factorized = match newton {
        Ok(rep) if rep.converged => rep.final_factor,
        Ok(_) | Err(Error::InvalidState(_)) | Err(Error::NotConverged(_)) => return Ok(None),
        Err(e) => return Err(e),
    };
    if step.max_nonaffine(&s) > EVENT_DISPLACEMENT {
        return Ok(None);
    }
    let Some(response) = response_after(&s, ff, solver, factorized)? else { return Ok(None) };
    let (lambda, _) = response.softest_mode(None)?;
    Ok((lambda > 0.0).then_some((s, lambda)))
}

/// `s` itself where it is a minimum to `tol`: max_i |F_i| ≤ tol, or at the force floor where
/// that lies above tol (MODEL.md, "The force floor": from N ≈ 3200 on the ramps' minima end
/// there), and a positive-definite Hessian, with its λ_min.
fn minimum_as_is(s: &State, ff: &mut ForceField, solver: &Solver, tol: f64) -> Result<Option<(State, f64)>> {
    let max_force = ff.evaluate(s)?.max_force();
    if !max_force.is_finite() {
        return Ok(None);
    }
    let Some(response) = response_after(s, ff, solver, None)? else { return Ok(None) };
    if !(max_force <= tol.max(force_floor(s, &response.hessian))) {
        return Ok(None);
    }
    let (lambda, _) = response.softest_mode(None)?;
    Ok((lambda > 0.0).then(|| (s.clone(), lambda)))
}

/// Continue from the minimum `lower` to `target` in `steps` equal steps (module
/// documentation), bisecting a failed step until it is shorter than `resolution`. `lower` must
/// be a minimum at its control value (an error otherwise).
#[allow(clippy::too_many_arguments)]
pub fn continue_branch(
    lower: &State,
    ff: &mut ForceField,
    solver: &Solver,
    control: Control,
    target: f64,
    steps: usize,
    resolution: f64,
    tol: f64,
) -> Result<Continuation> {
    let c0 = control.value(lower);
    let h = (target - c0) / steps.max(1) as f64;
    let start = match guarded_minimum(lower, ff, solver, control, c0, tol)? {
        Some(found) => Some(found),
        // Next to a fold the polish's round-off step F_floor/λ_min can cross the saddle (see
        // `guarded_minimum`): the saved state then stands as it is where it is a minimum to the
        // tolerance (seen at a lower end with λ_min = 7e-4, 1e-13 short of its onset).
        None => minimum_as_is(lower, ff, solver, tol)?,
    };
    let Some((mut cur, mut lambda)) = start else {
        return Err(Error::InvalidState(format!(
            "the lower-end state at {} = {c0:e} is not a minimum",
            control.name()
        )));
    };
    let mut failure = None;
    for k in 1..=steps.max(1) {
        let c = if k == steps.max(1) { target } else { c0 + h * k as f64 };
        match guarded_minimum(&cur, ff, solver, control, c, tol)? {
            Some((s, l)) => {
                cur = s;
                lambda = l;
            }
            None => {
                failure = Some(c);
                break;
            }
        }
    }
    if let Some(mut f) = failure {
        for _ in 0..MAX_BISECTIONS {
            if (f - control.value(&cur)).abs() <= resolution {
                break;
            }
            let mid = 0.5 * (control.value(&cur) + f);
            match guarded_minimum(&cur, ff, solver, control, mid, tol)? {
                Some((s, l)) => {
                    cur = s;
                    lambda = l;
                }
                None => f = mid,
            }
        }
        failure = Some(f);
    }
    Ok(Continuation {
        target,
        last_minimum: control.value(&cur),
        lambda_min: lambda,
        first_failure: failure,
        state: cur,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::minimize::{relax, RelaxOptions};

    /// A minimum taken as it is must be accepted at the force floor where that lies above the
    /// tolerance (the ramps' minima from N ≈ 3200 on), and refused above the floor. Here the
    /// paper's N = 1000 packing, relaxed, is held to a tolerance far below its floor
    /// (≈ 0.9e-10): its max|F| is below the floor, so it stands; moved by 1e-7 d, it does not.
    #[test]
    fn a_minimum_as_it_is_stands_at_the_force_floor_and_not_above_it() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/packing_seed21.xyz");
        let mut s = crate::io::read_extxyz(&path).unwrap();
        let mut ff = ForceField::new(&s).unwrap();
        let solver = Solver::default();
        relax(&mut s, &mut ff, &solver, &RelaxOptions::default(), None).unwrap().report.ensure_converged().unwrap();
        let response = response_after(&s, &mut ff, &solver, None).unwrap().unwrap();
        let floor = force_floor(&s, &response.hessian);
        let max_force = ff.evaluate(&s).unwrap().max_force();
        let tol = 1e-3 * floor;
        assert!(max_force > tol && max_force <= floor, "max|F| = {max_force:e}, floor {floor:e}");
        let (kept, lambda) = minimum_as_is(&s, &mut ff, &solver, tol).unwrap().expect("a minimum at the floor");
        assert!(lambda > 0.0 && kept.positions == s.positions);
        let mut moved = s.clone();
        moved.positions[7][0] += 1e-7;
        assert!(ff.evaluate(&moved).unwrap().max_force() > floor);
        assert!(minimum_as_is(&moved, &mut ff, &solver, tol).unwrap().is_none());
    }
}

//! One step of the control from a minimum, in the parts every step along a branch is made of
//! (MODEL.md, "Plastic events" and "Lagged factorization"): the affinely stepped state, the
//! state moved on by the linear-response predictor, accelerated chord iterations on a nearby
//! factorization, guarded Newton from the affine state, and the step's non-affine displacement.
//! The protocol step ([`super::fast_step`], [`super::branch_step`]), the event trials
//! (`events::trial`), the continuation check (`events::verify`) and the relaxed central
//! differences (`numerical`) compose these parts, each with its own [`Budgets`].

use super::nonaffine_displacement;
use crate::control::Control;
use crate::flat::max_particle_norm;
use crate::hessian::Hessian;
use crate::minimize::newton::KRYLOV_NEWTON_ITERATIONS;
use crate::minimize::{accelerated_chord, newton_polish_near, ChordReport, NewtonOptions, NewtonReport};
use crate::observables::ForceField;
use crate::response::LinearResponse;
use crate::spectrum::{RestrictedFactor, Solver};
use crate::state::State;
use crate::{Error, Result};
use std::sync::Arc;

/// The iteration budgets of a step's parts. Each composition has its own (the associated
/// constants); a part a composition does not take has a budget of 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Budgets {
    /// Accelerated chord iterations on the factorization of a nearby state
    /// (`ControlStep::chord`): one force evaluation and one pair of triangular solves each.
    pub chord: usize,
    /// Whether the chord iterations go on below the tolerance while max|F| still halves, down
    /// to the f64 floor: where the residual force matters (close to an onset δr ~ F/λ_min, and
    /// central differences difference two minima).
    pub chord_to_floor: bool,
    /// Guarded Newton iterations (Hessian assemblies) that polish the state where the chord
    /// iterations ended.
    pub polish: usize,
    /// Guarded Newton iterations from the affinely stepped state (`ControlStep::guarded`).
    pub guarded: usize,
    /// Newton steps solved by conjugate gradients preconditioned with a lagged factorization,
    /// where the chord iterations on it stalled (MODEL.md, "Lagged factorization").
    pub krylov: usize,
}

impl Budgets {
    /// No part: the base of the compositions below.
    const NONE: Budgets = Budgets { chord: 0, chord_to_floor: false, polish: 0, guarded: 0, krylov: 0 };

    /// The fast path of a protocol step ([`super::fast_step`]): predictor and chord iterations
    /// on the chord base's factorization (again after a refactorization where they stall), and
    /// on the sparse route preconditioned Newton where they stall on a lagged one.
    pub const FAST: Budgets = Budgets { chord: 20, krylov: KRYLOV_NEWTON_ITERATIONS, ..Self::NONE };

    /// [`Budgets::FAST`] on the preconditioned route: preconditioned Newton from the predicted
    /// state, without chord iterations. A chord iteration there is a whole CG solve on the base's
    /// Hessian and, at N = 10⁴, lowered max|F| by 5–70 % a step (contacts open and close under
    /// the step), where a Newton step's few CG iterations on the new Hessian gain a decade or more.
    pub const FAST_PRECONDITIONED: Budgets = Budgets { chord: 0, ..Self::FAST };

    /// The guarded branch step ([`super::branch_step`]): chord iterations from the affine state
    /// on the base's own factorization, kept where they reach a minimum close to the base, else
    /// guarded Newton from the affine state.
    pub(crate) const BRANCH: Budgets = Budgets { chord: 12, guarded: 60, ..Self::NONE };

    /// An event trial (`events::trial`): the fast trial's chord iterations and its guarded
    /// polish to the floor, which tells a minimum from the ghost of one, and the guarded trial
    /// from the affine state.
    pub(crate) const TRIAL: Budgets = Budgets { chord: 12, polish: 6, guarded: 60, ..Self::NONE };

    /// A point of the λ_min series on the approach to an onset: the trial's parts with a longer
    /// chord, to the floor.
    pub(crate) const SERIES_TRIAL: Budgets = Budgets { chord: 40, chord_to_floor: true, ..Self::TRIAL };

    /// A step of the continuation check (`events::verify`): guarded Newton alone.
    pub(crate) const CONTINUATION: Budgets = Budgets { guarded: 60, ..Self::NONE };

    /// A relaxed state of a central difference (`numerical`): for those tiny perturbations
    /// chord iterations on the base's factorization reach the f64 floor in a few cheap steps;
    /// Newton polishes where they do not reach the minimum.
    pub(crate) const CENTRAL_DIFFERENCE: Budgets =
        Budgets { chord: 60, chord_to_floor: true, polish: 30, ..Self::NONE };
}

/// A step of the control by `delta` from the minimum `from`, toward a minimum with
/// max_i |F_i| ≤ `tol`.
#[derive(Clone, Copy)]
pub(crate) struct ControlStep<'a> {
    /// The minimum the step starts from.
    pub from: &'a State,
    /// The control parameter.
    pub control: Control,
    /// Its change δc.
    pub delta: f64,
    /// Force tolerance max_i |F_i| of the minimum the step looks for.
    pub tol: f64,
}

impl<'a> ControlStep<'a> {
    /// The step by `delta` from `from`.
    pub(crate) fn new(from: &'a State, control: Control, delta: f64, tol: f64) -> Self {
        ControlStep { from, control, delta, tol }
    }

    /// The step from `from` to the control value `c`.
    pub(crate) fn to(from: &'a State, control: Control, c: f64, tol: f64) -> Self {
        Self::new(from, control, c - control.value(from), tol)
    }

    /// The affinely stepped state (shear: the tracked positions and the box; field: the field
    /// alone).
    pub(crate) fn affine(&self) -> State {
        let mut s = self.from.clone();
        self.control.apply(&mut s, self.delta);
        s
    }

    /// The affine state moved on by the predictor of `response`, `from`'s linear response, with
    /// the H⁺ of `factor`: `response`'s own, or a lagged one (MODEL.md, "Lagged factorization").
    pub(crate) fn predicted(&self, response: &LinearResponse, factor: &RestrictedFactor) -> State {
        let mut s = self.affine();
        response.predict_on(factor, self.from, self.control, self.delta, &mut s);
        s
    }

    /// Accelerated chord iterations from `s` on `factor` to the step's tolerance, within
    /// `budgets.chord` iterations (on to the floor where `budgets.chord_to_floor`). They only
    /// ask for a lower max|F|, so they can end on a saddle or in another basin: each
    /// composition judges the end state.
    pub(crate) fn chord(
        &self,
        s: &mut State,
        ff: &mut ForceField,
        factor: &RestrictedFactor,
        budgets: &Budgets,
    ) -> Result<ChordReport> {
        accelerated_chord(s, ff, factor, self.tol, budgets.chord, budgets.chord_to_floor)
    }

    /// Guarded Newton with `opts` (their `max_iter` a composition's `guarded` budget) from the
    /// affine state, without predictor: the state where it stopped, and how it ended. It needs a
    /// positive-definite Hessian at every iterate, and from the base's minimum it approaches
    /// the new one from its stiff side, so it cannot cross the saddle: it follows the branch
    /// while it exists and fails where it has ended.
    pub(crate) fn guarded(
        &self,
        ff: &mut ForceField,
        solver: &Solver,
        opts: &NewtonOptions,
    ) -> (State, Result<NewtonReport>) {
        self.guarded_near(ff, solver, opts, None)
    }

    /// [`ControlStep::guarded`] with every iterate's check of positive definiteness started
    /// from `start`, the base's Ψ_min ([`newton_polish_near`]).
    pub(crate) fn guarded_near(
        &self,
        ff: &mut ForceField,
        solver: &Solver,
        opts: &NewtonOptions,
        start: Option<&[f64]>,
    ) -> (State, Result<NewtonReport>) {
        let mut s = self.affine();
        let report = newton_polish_near(&mut s, ff, solver, opts, start);
        (s, report)
    }

    /// The non-affine displacement u of the step from `from` to `s` (MODEL.md, "Plastic
    /// events").
    pub(crate) fn nonaffine(&self, s: &State) -> Vec<f64> {
        nonaffine_displacement(self.from, s, self.control, self.delta)
    }

    /// max_i |u_i| of the step from `from` to `s` [d]: what the event criterion reads.
    pub(crate) fn max_nonaffine(&self, s: &State) -> f64 {
        max_particle_norm(&self.nonaffine(s))
    }
}

/// The linear response at `s`, where guarded Newton ended: from the Hessian and factorization
/// of its last iteration where it ended at a state it factorized (`final_factor`), else
/// factorized now by `solver`. None where the Hessian there is not positive definite.
pub(crate) fn response_after(
    s: &State,
    ff: &mut ForceField,
    solver: &Solver,
    final_factor: Option<(Arc<Hessian>, RestrictedFactor)>,
) -> Result<Option<LinearResponse>> {
    match final_factor {
        Some((h, f)) => LinearResponse::from_factorized(s, ff, solver, h, f).map(Some),
        None => match LinearResponse::new(s, ff, solver) {
            Ok(r) => Ok(Some(r)),
            Err(Error::InvalidState(_)) => Ok(None),
            Err(e) => Err(e),
        },
    }
}

//! Trials: relaxations at a control value c from a stable point of the branch, each recorded
//! with why it was accepted or rejected (the `trials` of `events.json`).
//!
//! Two ways to reach the branch at c from a minimum at c₀ short of c (c₀ < c on a raising ramp,
//! c₀ > c on a lowering one):
//! - the fast trial: the linear-response predictor r + H⁺(∂F/∂c)(c − c₀), accelerated chord
//!   iterations on the base's factorization, then guarded Newton to the f64 floor. Chord
//!   iterations only ask for a small |F|, and near the fold the saddle lies within
//!   ~λ_min/|∂³U| of the minimum (MODEL.md, "Plastic events", trap 3), so a fast trial can end
//!   on the saddle and find an indefinite Hessian although the minimum still exists;
//! - the guarded trial: guarded Newton (energy line search, positive-definite Hessian required at
//!   every iterate) from the affinely stepped base, without predictor. From the base minimum the
//!   iterates approach the new minimum from its stiff side (in the normal form
//!   U = a x³/3 − μ x, Newton from x₀ > x₁ = sqrt(μ/a) stays above x₁), so it cannot reach the
//!   saddle: it finds the minimum where one exists within the step, and fails where none does.

use super::bracket::{Branch, BranchTrial};
use super::trial_record::{TrialOutcome, TrialPath, TrialRecord, TrialStage};
use super::GHOST_LIMITED_BRACKET;
use crate::branch::step::response_after;
use crate::branch::{lambda_slope, Budgets, ControlStep, Point};
use crate::control::Control;
use crate::flat::{dot, max_particle_norm};
use crate::minimize::{newton_polish_near, NewtonOptions, NewtonReport};
use crate::observables::ForceField;
use crate::observe::Observer;
use crate::spectrum::Solver;
use crate::state::State;
use crate::{Error, Result};

/// A trial's result: the stable point where it found one, and its record.
pub(crate) type Trial = BranchTrial<Point>;

/// A trial that found no point, with its outcome.
fn rejected(mut record: TrialRecord, outcome: TrialOutcome) -> Trial {
    record.outcome = outcome;
    Trial { point: None, record }
}

/// How guarded Newton ended, for a trial: its report, or the trial's outcome where it failed
/// (a Hessian not positive definite at an iterate, a failed line search).
fn guarded_outcome(newton: Result<NewtonReport>) -> Result<std::result::Result<NewtonReport, TrialOutcome>> {
    match newton {
        Ok(rep) => Ok(Ok(rep)),
        Err(Error::InvalidState(_)) => Ok(Err(TrialOutcome::Indefinite)),
        Err(Error::NotConverged(_)) => Ok(Err(TrialOutcome::NotConverged)),
        Err(e) => Err(e),
    }
}

/// The physical branch of an event: trials relax the packing with the force field.
///
/// Its own methods take and record control values c as they are. As a [`Branch`] it is seen
/// in the ramp's direction: the bracketing's coordinate is `direction`·c, so that it always
/// advances upward, and a ramp that lowers the control (shear reversal, a falling field) is
/// bracketed by the same algorithm as one that raises it.
pub(crate) struct ForceBranch<'a> {
    /// The force field (its neighbour list follows the trials).
    pub ff: &'a mut ForceField,
    /// How the trials' Hessians are factorized and their modes taken.
    pub solver: &'a Solver,
    /// The control parameter.
    pub control: Control,
    /// Force tolerance max_i |F_i| of a minimum.
    pub tol: f64,
    /// The event criterion: largest per-particle non-affine move of a step on the branch [d].
    pub limit: f64,
    /// +1 where the ramp raises the control, −1 where it lowers it.
    pub direction: f64,
    /// Where each trial is reported as it begins, as a sub-stage of the ramp's step.
    pub progress: TrialProgress<'a>,
}

/// Reports the trials of an event's analysis to an observer as sub-stages ([`Observer::stage`]):
/// an analysis runs tens of relaxations, and without them the progress would stand still.
pub(crate) struct TrialProgress<'a> {
    /// The observer told.
    pub observer: &'a dyn Observer,
    /// How the analysis is named: "event 2 (step 127)".
    pub label: String,
    /// Trials begun so far.
    pub trials: std::cell::Cell<usize>,
}

impl<'a> TrialProgress<'a> {
    /// The trials of the analysis named `label`, reported to `observer`.
    pub(crate) fn new(observer: &'a dyn Observer, label: String) -> Self {
        Self { observer, label, trials: std::cell::Cell::new(0) }
    }

    /// A trial begins (`stage`: of which part of the analysis).
    fn begin(&self, stage: TrialStage) {
        let j = self.trials.get() + 1;
        self.trials.set(j);
        let part = match stage {
            TrialStage::Bracket => "bracket",
            TrialStage::Retry => "guarded retry",
            TrialStage::Continuation => "continuation",
            TrialStage::Series => "λ_min series",
        };
        self.observer.stage(&format!("{}: analysis, trial {j} ({part})", self.label));
    }
}

impl ForceBranch<'_> {
    /// The coordinate in which the branch is bracketed: `direction`·c (module documentation of
    /// [`ForceBranch`]).
    pub(crate) fn progress(&self, p: &Point) -> f64 {
        self.direction * self.control.value(&p.state)
    }

    fn record(&self, stage: TrialStage, path: TrialPath, base: &Point, c: f64) -> TrialRecord {
        self.progress.begin(stage);
        TrialRecord {
            stage,
            path,
            control: c,
            base: self.control.value(&base.state),
            outcome: TrialOutcome::NotConverged,
            lambda_min: f64::NAN,
            max_force: f64::NAN,
            max_nonaffine: f64::NAN,
            newton_iterations: 0,
            chord_iterations: 0,
        }
    }

    /// The rejection of a relaxation that did not converge or left the branch (moved a particle
    /// beyond the event criterion), if it did either.
    fn rejection(&self, converged: bool, record: &TrialRecord) -> Option<TrialOutcome> {
        if !converged {
            Some(TrialOutcome::NotConverged)
        } else if record.max_nonaffine > self.limit {
            Some(TrialOutcome::Crossed)
        } else {
            None
        }
    }

    /// The step from `base` to c.
    fn step<'a>(&self, base: &'a Point, c: f64) -> ControlStep<'a> {
        ControlStep::to(&base.state, self.control, c, self.tol)
    }

    /// Finish a trial whose relaxation ended at `s` after a Newton polish `rep` to the floor
    /// (with `max_iter` its cap): the criterion, then the point with λ_min and Ψ_min.
    fn finish(
        &mut self,
        step: &ControlStep,
        s: State,
        rep: NewtonReport,
        max_iter: usize,
        base: &Point,
        mut record: TrialRecord,
    ) -> Result<Trial> {
        record.newton_iterations += rep.iterations;
        record.max_force = rep.max_force;
        record.max_nonaffine = step.max_nonaffine(&s);
        if let Some(outcome) = self.rejection(rep.converged, &record) {
            return Ok(rejected(record, outcome));
        }
        // Still halving at the cap: the state is not at the floor, where a minimum is told
        // from the ghost of one.
        let halving = rep.history.len() >= 2 && {
            let h = &rep.history[rep.history.len() - 2..];
            h[0] >= 2.0 * h[1]
        };
        if rep.iterations >= max_iter && rep.final_factor.is_none() && halving {
            return Ok(rejected(record, TrialOutcome::FloorNotReached));
        }
        // Where the polish ended at a state it had factorized (positive definite), that
        // factorization serves.
        let Some(response) = response_after(&s, self.ff, self.solver, rep.final_factor)? else {
            return Ok(rejected(record, TrialOutcome::Indefinite));
        };
        let point = Point::at(s, response, &base.psi_min, self.ff)?;
        record.lambda_min = point.lambda_min;
        if !(point.lambda_min > 0.0) {
            return Ok(rejected(record, TrialOutcome::Indefinite));
        }
        record.outcome = TrialOutcome::Stable;
        Ok(Trial { point: Some(point), record })
    }

    /// The options of guarded Newton to the floor within `max_iter` iterations, ending at the
    /// last state it factorized (whose factorization then serves the point).
    fn to_floor(&self, max_iter: usize) -> NewtonOptions {
        NewtonOptions::to_floor_factorized(self.tol, max_iter)
    }

    /// The fast trial from `base` to c (module documentation), within `budgets` (the chord
    /// iterations and the guarded polish). With `budgets.chord_to_floor` the chord iterates on
    /// down to the floor (each iteration a force evaluation and a pair of triangular solves), so
    /// that the guarded polish usually ends at its first factorization; the series points ask
    /// for it, where the residual force matters.
    pub(crate) fn chord_trial(&mut self, base: &Point, c: f64, stage: TrialStage, budgets: &Budgets) -> Result<Trial> {
        let mut record = self.record(stage, TrialPath::Chord, base, c);
        let step = self.step(base, c);
        let factor = base.response.factor();
        let mut s = step.predicted(&base.response, factor);
        let chord = step.chord(&mut s, self.ff, factor, budgets)?;
        record.chord_iterations = chord.iterations;
        record.max_force = chord.max_force;
        record.max_nonaffine = step.max_nonaffine(&s);
        if let Some(outcome) = self.rejection(chord.converged, &record) {
            return Ok(rejected(record, outcome));
        }
        // Just past the onset the ghost of the saddle-node has forces ~ (c − c_P)|∂F/∂c| that can
        // be below `tol` (for a field step |∂F/∂c| = |q_i| = 1): the state counts as stable only
        // if guarded Newton also polishes it to the floor with a positive-definite Hessian.
        let polish =
            newton_polish_near(&mut s, self.ff, self.solver, &self.to_floor(budgets.polish), Some(&base.psi_min));
        match guarded_outcome(polish)? {
            Ok(rep) => self.finish(&step, s, rep, budgets.polish, base, record),
            Err(outcome) => Ok(rejected(record, outcome)),
        }
    }

    /// The guarded trial from `base` to c (module documentation), within `budgets.guarded`
    /// iterations.
    pub(crate) fn newton_trial(&mut self, base: &Point, c: f64, stage: TrialStage, budgets: &Budgets) -> Result<Trial> {
        let mut record = self.record(stage, TrialPath::GuardedNewton, base, c);
        let step = self.step(base, c);
        let (s, newton) = step.guarded_near(self.ff, self.solver, &self.to_floor(budgets.guarded), Some(&base.psi_min));
        match guarded_outcome(newton)? {
            Ok(rep) => self.finish(&step, s, rep, budgets.guarded, base, record),
            Err(outcome) => {
                // Where guarded Newton stopped (its last accepted iterate).
                record.max_force = self.ff.evaluate(&s)?.max_force();
                record.max_nonaffine = step.max_nonaffine(&s);
                Ok(rejected(record, outcome))
            }
        }
    }

    /// A point of the λ_min series at c (below the bracketed onset, where the minimum exists):
    /// the fast trial with a longer chord ([`Budgets::SERIES_TRIAL`]: close to the onset
    /// δr ~ F/λ_min, so the residual force matters), the guarded trial where it fails. Returns
    /// the records of both attempts.
    pub(crate) fn series_trial(&mut self, base: &Point, c: f64) -> Result<(Option<Point>, Vec<TrialRecord>)> {
        let budgets = Budgets::SERIES_TRIAL;
        let fast = self.chord_trial(base, c, TrialStage::Series, &budgets)?;
        if fast.point.is_some() {
            return Ok((fast.point, vec![fast.record]));
        }
        let guarded = self.newton_trial(base, c, TrialStage::Series, &budgets)?;
        Ok((guarded.point, vec![fast.record, guarded.record]))
    }

    /// How close to the onset a trial can still be told from the saddle-node's ghost, with `p`
    /// the lower end. Past c_P by μ the force along Ψ_min never falls below μ s,
    /// s = |Ψ_min · ∂F/∂c|: a ghost state has max_i |F_i| ~ μ s max_i |Ψ_i|, and for a field
    /// control (∂F/∂E = q, |q_i| = 1) that stays below `tol` over a few 1e-10, where trials were
    /// seen to pass for minima (λ_min frozen from trial to trial). Under shear |∂F/∂γ| = |Ξ| is
    /// large, the ghost's Newton iterates turn indefinite and fail the trial down to the
    /// requested tolerance, so the resolution is 0.
    pub(crate) fn ghost_resolution(&self, p: &Point) -> f64 {
        if self.control == Control::StrainXy {
            return 0.0;
        }
        let dfdc = self.control.force_derivative(&p.state, &p.response.xi);
        let sensitivity = dot(&p.psi_min, &dfdc).abs() * max_particle_norm(&p.psi_min);
        if sensitivity > 0.0 {
            self.tol / sensitivity
        } else {
            f64::INFINITY
        }
    }

    /// How closely a stable state at the force floor resolves the onset, with `p` the lower end:
    /// μ = |Ψ_min · F| / |Ψ_min · ∂F/∂c|, the residual force along Ψ_min over the rate at which
    /// the control drives it. The state is off its minimum along Ψ_min by as much as the
    /// minimum μ away in the control, so near the onset, where minimum and saddle close in on
    /// each other, its trials can end on either side within ~μ of c_P, and λ_min at D from c_P
    /// is off by ~μ/(2D). For most events μ ≲ 10⁻¹³; a mode on one particle carries a residual
    /// as large as the floor itself (5·10⁻¹¹ at N = 1000) and can reach 5·10⁻¹³ (measured on the
    /// seed-21 shear: onsets from 1e-14 perturbations of the start scattered by 6.7·10⁻¹³ where
    /// μ = 5.3·10⁻¹³, by 3.6·10⁻¹⁴ where μ = 3.6·10⁻¹⁴).
    pub(crate) fn floor_resolution(&self, p: &Point) -> f64 {
        let dfdc = self.control.force_derivative(&p.state, &p.response.xi);
        let residual = dot(&p.psi_min, &p.evaluation.flat_forces()).abs();
        let rate = dot(&p.psi_min, &dfdc).abs();
        if rate > 0.0 {
            residual / rate
        } else {
            f64::INFINITY
        }
    }
}

/// The branch in the ramp's direction: control values are `direction`·c, the slope is
/// d λ_min / d(direction·c), and a trial to `x` goes to c = `direction`·x (multiplying by ±1 is
/// exact, so a raising ramp's bracketing is bit for bit what it was before lowering ramps).
impl Branch for ForceBranch<'_> {
    type Point = Point;
    fn control(&self, p: &Point) -> f64 {
        self.progress(p)
    }
    fn lambda_min(&self, p: &Point) -> f64 {
        p.lambda_min
    }
    fn lambda_slope(&mut self, p: &Point) -> Result<f64> {
        Ok(self.direction * lambda_slope(p, self.ff, self.control)?)
    }
    fn resolution(&self, p: &Point) -> f64 {
        self.ghost_resolution(p).min(GHOST_LIMITED_BRACKET)
    }
    fn fast_trial(&mut self, base: &Point, x: f64) -> Result<Trial> {
        let c = self.direction * x;
        self.chord_trial(base, c, TrialStage::Bracket, &Budgets::TRIAL)
    }
    fn guarded_trial(&mut self, base: &Point, x: f64, stage: TrialStage) -> Result<Trial> {
        let c = self.direction * x;
        self.newton_trial(base, c, stage, &Budgets::TRIAL)
    }
    fn set_aside(&self, p: &mut Point) {
        p.set_aside();
    }
}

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
use super::GHOST_LIMITED_BRACKET;
use crate::branch::{lambda_slope, nonaffine_displacement, point_with, Point};
use crate::control::Control;
use crate::flat::{dot, max_particle_norm};
use crate::minimize::{accelerated_chord, newton_polish, NewtonOptions, NewtonReport};
use crate::observables::ForceField;
use crate::response::LinearResponse;
use crate::state::State;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// Why a trial was accepted or rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialOutcome {
    /// A minimum on the branch: max|F| at the floor, λ_min > 0, no particle moved beyond the
    /// event criterion.
    Stable,
    /// A minimum (or an iterate) that moved some particle beyond the event criterion: the trial
    /// left the branch.
    Crossed,
    /// Guarded Newton met a Hessian that is not positive definite (or λ_min ≤ 0 at the end).
    Indefinite,
    /// The iteration cap or the line search stopped the relaxation above the force tolerance.
    NotConverged,
    /// The polish to the f64 floor stopped at its iteration cap with max|F| still halving.
    FloorNotReached,
}

/// Which part of the analysis a trial belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialStage {
    /// A fast trial narrowing the onset bracket.
    Bracket,
    /// The guarded retry of a bracketing trial that the fast path rejected.
    Retry,
    /// A guarded step of the continuation that re-examines an inconsistent bracket.
    Continuation,
    /// A point of the λ_min series on the approach.
    Series,
}

/// How a trial relaxed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialPath {
    /// Predictor, accelerated chord iterations, guarded Newton polish to the floor.
    Chord,
    /// Guarded Newton from the affinely stepped base, to the floor.
    GuardedNewton,
}

/// One trial as recorded in `events.json`.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct TrialRecord {
    /// The stage of the analysis.
    pub stage: TrialStage,
    /// The relaxation used.
    pub path: TrialPath,
    /// The control value c of the trial.
    pub control: f64,
    /// The control value of the stable point it started from.
    pub base: f64,
    /// Accepted (`stable`) or why not.
    pub outcome: TrialOutcome,
    /// λ_min at the final state (null where it was not computed).
    pub lambda_min: f64,
    /// max_i |F_i| at the final state [q²/d²].
    pub max_force: f64,
    /// max_i |u_i| of the non-affine displacement from the base [d].
    pub max_nonaffine: f64,
    /// Newton iterations (Hessian assemblies).
    pub newton_iterations: usize,
    /// Chord iterations (force evaluations on the base's factorization).
    pub chord_iterations: usize,
}

/// A trial's result: the stable point where it found one, and its record.
pub type Trial = BranchTrial<Point>;

/// A trial that found no point, with its outcome.
fn rejected(mut record: TrialRecord, outcome: TrialOutcome) -> Trial {
    record.outcome = outcome;
    Trial { point: None, record }
}

/// Accelerated chord iterations of a bracketing trial.
pub const BRACKET_CHORD_ITERATIONS: usize = 12;

/// Iteration cap of a guarded trial.
pub const GUARDED_MAX_ITERATIONS: usize = 60;

/// The physical branch of an event: trials relax the packing with the force field.
///
/// Its own methods take and record control values c as they are. As a [`Branch`] it is seen
/// in the ramp's direction: the bracketing's coordinate is `direction`·c, so that it always
/// advances upward, and a ramp that lowers the control (shear reversal, a falling field) is
/// bracketed by the same algorithm as one that raises it.
pub struct ForceBranch<'a> {
    /// The force field (its neighbour list follows the trials).
    pub ff: &'a mut ForceField,
    /// The control parameter.
    pub control: Control,
    /// Force tolerance max_i |F_i| of a minimum.
    pub tol: f64,
    /// The event criterion: largest per-particle non-affine move of a step on the branch [d].
    pub limit: f64,
    /// +1 where the ramp raises the control, −1 where it lowers it.
    pub direction: f64,
}

impl ForceBranch<'_> {
    /// The coordinate in which the branch is bracketed: `direction`·c (module documentation of
    /// [`ForceBranch`]).
    pub fn progress(&self, p: &Point) -> f64 {
        self.direction * self.control.value(&p.state)
    }

    fn record(&self, stage: TrialStage, path: TrialPath, base: &Point, c: f64) -> TrialRecord {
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

    /// The state stepped affinely from `base` to c (shear: tracked positions and box; field:
    /// the field alone).
    fn stepped(&self, base: &Point, c: f64) -> (State, f64) {
        let dc = c - self.control.value(&base.state);
        let mut s = base.state.clone();
        self.control.apply(&mut s, dc);
        (s, dc)
    }

    /// Finish a trial whose relaxation ended at `s` after a Newton polish `rep` to the floor
    /// (with `max_iter` its cap): the criterion, then the point with λ_min and Ψ_min.
    fn finish(
        &mut self,
        s: State,
        rep: NewtonReport,
        max_iter: usize,
        base: &Point,
        dc: f64,
        mut record: TrialRecord,
    ) -> Result<Trial> {
        record.newton_iterations += rep.iterations;
        record.max_force = rep.max_force;
        record.max_nonaffine = max_particle_norm(&nonaffine_displacement(&base.state, &s, self.control, dc));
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
        let response = match rep.final_factor {
            // The polish ended at a state it had factorized (positive definite): reuse it.
            Some((h, f)) => LinearResponse::from_factorized(&s, self.ff, h, f)?,
            None => match LinearResponse::new(&s, self.ff) {
                Ok(r) => r,
                Err(Error::InvalidState(_)) => return Ok(rejected(record, TrialOutcome::Indefinite)),
                Err(e) => return Err(e),
            },
        };
        let point = point_with(s, response, base, self.ff)?;
        record.lambda_min = point.lambda_min;
        if !(point.lambda_min > 0.0) {
            return Ok(rejected(record, TrialOutcome::Indefinite));
        }
        record.outcome = TrialOutcome::Stable;
        Ok(Trial { point: Some(point), record })
    }

    /// Guarded Newton to the floor from `s`; the trial's outcome where it fails.
    fn guarded_polish(
        &mut self,
        s: &mut State,
        max_iter: usize,
    ) -> Result<std::result::Result<NewtonReport, TrialOutcome>> {
        let opts = NewtonOptions::to_floor_factorized(self.tol, max_iter);
        match newton_polish(s, self.ff, &opts) {
            Ok(rep) => Ok(Ok(rep)),
            Err(Error::InvalidState(_)) => Ok(Err(TrialOutcome::Indefinite)),
            Err(Error::NotConverged(_)) => Ok(Err(TrialOutcome::NotConverged)),
            Err(e) => Err(e),
        }
    }

    /// The fast trial from `base` to c (module documentation).
    /// `chord_to_floor`: iterate the chord on down to the floor (each iteration a force
    /// evaluation and a pair of triangular solves), so that the guarded polish usually ends at
    /// its first factorization; the series points ask for it, where the residual force matters.
    pub fn chord_trial(
        &mut self,
        base: &Point,
        c: f64,
        stage: TrialStage,
        chord_iterations: usize,
        chord_to_floor: bool,
    ) -> Result<Trial> {
        let mut record = self.record(stage, TrialPath::Chord, base, c);
        let (mut s, dc) = self.stepped(base, c);
        base.response.predict(&base.state, self.control, dc, &mut s);
        let chord =
            accelerated_chord(&mut s, self.ff, base.response.factor(), self.tol, chord_iterations, chord_to_floor)?;
        record.chord_iterations = chord.iterations;
        record.max_force = chord.max_force;
        record.max_nonaffine = max_particle_norm(&nonaffine_displacement(&base.state, &s, self.control, dc));
        if let Some(outcome) = self.rejection(chord.converged, &record) {
            return Ok(rejected(record, outcome));
        }
        // Just past the onset the ghost of the saddle-node has forces ~ (c − c_P)|∂F/∂c| that can
        // be below `tol` (for a field step |∂F/∂c| = |q_i| = 1): the state counts as stable only
        // if guarded Newton also polishes it to the floor with a positive-definite Hessian.
        let max_iter = 6;
        match self.guarded_polish(&mut s, max_iter)? {
            Ok(rep) => self.finish(s, rep, max_iter, base, dc, record),
            Err(outcome) => Ok(rejected(record, outcome)),
        }
    }

    /// The guarded trial from `base` to c (module documentation).
    pub fn newton_trial(&mut self, base: &Point, c: f64, stage: TrialStage) -> Result<Trial> {
        let mut record = self.record(stage, TrialPath::GuardedNewton, base, c);
        let (mut s, dc) = self.stepped(base, c);
        match self.guarded_polish(&mut s, GUARDED_MAX_ITERATIONS)? {
            Ok(rep) => self.finish(s, rep, GUARDED_MAX_ITERATIONS, base, dc, record),
            Err(outcome) => {
                // Where guarded Newton stopped (its last accepted iterate).
                record.max_force = self.ff.evaluate(&s)?.max_force();
                record.max_nonaffine = max_particle_norm(&nonaffine_displacement(&base.state, &s, self.control, dc));
                Ok(rejected(record, outcome))
            }
        }
    }

    /// A point of the λ_min series at c (below the bracketed onset, where the minimum exists):
    /// the fast trial with a longer chord (close to the onset δr ~ F/λ_min, so the residual
    /// force matters), the guarded trial where it fails. Returns the records of both attempts.
    pub fn series_trial(&mut self, base: &Point, c: f64) -> Result<(Option<Point>, Vec<TrialRecord>)> {
        let fast = self.chord_trial(base, c, TrialStage::Series, 40, true)?;
        if fast.point.is_some() {
            return Ok((fast.point, vec![fast.record]));
        }
        let guarded = self.newton_trial(base, c, TrialStage::Series)?;
        Ok((guarded.point, vec![fast.record, guarded.record]))
    }

    /// How close to the onset a trial can still be told from the saddle-node's ghost, with `p`
    /// the lower end. Past c_P by μ the force along Ψ_min never falls below μ s,
    /// s = |Ψ_min · ∂F/∂c|: a ghost state has max_i |F_i| ~ μ s max_i |Ψ_i|, and for a field
    /// control (∂F/∂E = q, |q_i| = 1) that stays below `tol` over a few 1e-10, where trials were
    /// seen to pass for minima (λ_min frozen from trial to trial). Under shear |∂F/∂γ| = |Ξ| is
    /// large, the ghost's Newton iterates turn indefinite and fail the trial down to the
    /// requested tolerance, so the resolution is 0.
    pub fn ghost_resolution(&self, p: &Point) -> f64 {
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
}

impl ForceBranch<'_> {
    /// How closely a stable state at the force floor resolves the onset, with `p` the lower end:
    /// μ = |Ψ_min · F| / |Ψ_min · ∂F/∂c|, the residual force along Ψ_min over the rate at which
    /// the control drives it. The state is off its minimum along Ψ_min by as much as the
    /// minimum μ away in the control, so near the onset, where minimum and saddle close in on
    /// each other, its trials can end on either side within ~μ of c_P, and λ_min at D from c_P
    /// is off by ~μ/(2D). For most events μ ≲ 10⁻¹³; a mode on one particle carries a residual
    /// as large as the floor itself (5·10⁻¹¹ at N = 1000) and can reach 5·10⁻¹³ (measured on the
    /// seed-21 shear: onsets from 1e-14 perturbations of the start scattered by 6.7·10⁻¹³ where
    /// μ = 5.3·10⁻¹³, by 3.6·10⁻¹⁴ where μ = 3.6·10⁻¹⁴).
    pub fn floor_resolution(&self, p: &Point) -> f64 {
        let dfdc = self.control.force_derivative(&p.state, &p.response.xi);
        let forces: Vec<f64> = p.evaluation.forces.iter().flatten().copied().collect();
        let residual = dot(&p.psi_min, &forces).abs();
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
        self.chord_trial(base, c, TrialStage::Bracket, BRACKET_CHORD_ITERATIONS, false)
    }
    fn guarded_trial(&mut self, base: &Point, x: f64, stage: TrialStage) -> Result<Trial> {
        let c = self.direction * x;
        self.newton_trial(base, c, stage)
    }
    fn set_aside(&self, p: &mut Point) {
        p.set_aside();
    }
}

//! The record of one trial of an event analysis (the `trials` of `events.json`): its stage,
//! its relaxation and why it was accepted or rejected. The bracketing ([`super::bracket`])
//! keeps these records over any branch and the physical branch ([`super::trial`]) writes
//! them, so they sit below both: the bracketing does not depend on how a trial relaxes.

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
    /// max_i |u_i| of the non-affine displacement from the base \[d\].
    pub max_nonaffine: f64,
    /// Newton iterations (Hessian assemblies).
    pub newton_iterations: usize,
    /// Chord iterations (force evaluations on the base's factorization).
    pub chord_iterations: usize,
}

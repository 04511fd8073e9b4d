//! Following a branch of minima under a control (MODEL.md, "AQS" and "Plastic events"): a
//! stable point with its factorized response and softest mode, the non-affine displacement of
//! a step, the parts every step is made of (`step`: affine, predicted, chord and guarded
//! Newton, with their iteration [`Budgets`]), the fast step (linear-response predictor and
//! accelerated chord on the previous factorization), the guarded-Newton branch step that cannot
//! cross a saddle, the regular protocol step with the event criterion, and dλ_min/dc along the
//! branch. The event analysis (`events`) and the protocols are built on these.
//!
//! **Criterion.** A step is an event when its relaxed state is not continuously connected to
//! the previous one (see `events` for why the displacement test is the right one): a step is
//! stable when a relaxation from the previous state converges to a minimum and moves no
//! particle non-affinely by more than the event displacement, or when guarded Newton follows
//! the branch from the previous minimum.

pub(crate) mod step;

pub use step::Budgets;
pub(crate) use step::ControlStep;

use crate::control::Control;
use crate::flat::{displace, dot, max_particle_norm, project_out_translations};
use crate::hessian::Hessian;
use crate::minimize::{force_floor, preconditioned_newton, relax, ChordReport, NewtonOptions, RelaxOptions, Relaxed};
use crate::observables::{Evaluation, ForceField};
use crate::response::LinearResponse;
use crate::spectrum::{lowest_mode_preconditioned, RestrictedFactor, Solver};
use crate::state::State;
use crate::Result;
use std::sync::Arc;

/// Safety limit on the per-particle non-affine move of a guarded-Newton branch step \[d\]. The
/// guarded Newton iteration requires a positive-definite Hessian at every iterate, so it cannot
/// cross a saddle into another basin; this limit only catches a step that jumped anyway.
pub const BRANCH_DISPLACEMENT_LIMIT: f64 = 0.2;

/// Most AQS steps one factorization serves on the sparse route (MODEL.md, "Lagged
/// factorization"): a point this many steps after the factorized state factorizes its own.
pub const LAGGED_MAX_AGE: usize = 8;

/// A step whose chord iterations on a lagged factorization needed more than this many
/// iterations factorizes at its new point: the lagged Hessian no longer describes the branch
/// well enough for the next step.
pub(crate) const LAGGED_CHORD_ITERATIONS: usize = 12;

/// A step finished by preconditioned Newton ([`preconditioned_newton`]) that needed more than
/// this many CG iterations in all factorizes at its new point, as one with too many chord
/// iterations does.
pub(crate) const LAGGED_CG_ITERATIONS: usize = 40;

/// The factorization a point's next step uses for its predictor and chord iterations: the
/// point's own, or, on the sparse route, that of a state up to [`LAGGED_MAX_AGE`] steps back
/// along the branch (MODEL.md, "Lagged factorization").
#[derive(Clone)]
pub struct ChordBase {
    /// The factorized restricted Hessian.
    pub factor: Arc<RestrictedFactor>,
    /// Steps since the factorized state (0: the point's own).
    pub age: usize,
    /// The factorized state and the reference state of the neighbour list its Hessian was
    /// assembled over, where it is not the point's own (a resume factorizes it again from
    /// them, with the same bits).
    pub origin: Option<(State, State)>,
}

impl ChordBase {
    /// The point's own factorization (computed now where `response` defers it).
    pub(crate) fn own(response: &LinearResponse) -> Self {
        ChordBase { factor: response.shared_factor(), age: 0, origin: None }
    }

    /// The factorization at `state`, from its Hessian assembled over the list built at
    /// `list_reference` (the same computation as the step that first made it, on `solver`).
    pub(crate) fn rebuild(state: State, list_reference: State, age: usize, solver: &Solver) -> Result<Self> {
        let mut own_ff = ForceField::new(&list_reference)?;
        own_ff.list.update(&state)?;
        let h = Hessian::assemble(&state, &own_ff.potential, &own_ff.list);
        let factor = solver.factorize(&h, 0.0, &own_ff.list)?;
        Ok(ChordBase { factor: Arc::new(factor), age, origin: Some((state, list_reference)) })
    }
}

/// A relaxed, stable state with what the next step needs.
#[derive(Clone)]
pub struct Point {
    /// The state (relaxed).
    pub state: State,
    /// Its observables.
    pub evaluation: Evaluation,
    /// Its factorized linear response.
    pub response: LinearResponse,
    /// λ_min.
    pub lambda_min: f64,
    /// Ψ_min.
    pub psi_min: Vec<f64>,
    /// Iterations of the relaxation that produced it.
    pub iterations: usize,
    /// The lagged factorization its next step's predictor and chord iterations use (MODEL.md,
    /// "Lagged factorization"), or None where that is the point's own, `response`'s. The own
    /// factorization is held by `response` alone, so that releasing it there
    /// ([`Point::set_aside`]) frees it.
    pub chord: Option<ChordBase>,
}

impl Point {
    /// The one constructor of a point (the others below compute what it takes): a point whose
    /// next step uses its own factorization (computed when that step asks for it where
    /// `response` defers it).
    pub(crate) fn new(
        state: State,
        evaluation: Evaluation,
        response: LinearResponse,
        lambda_min: f64,
        psi_min: Vec<f64>,
        iterations: usize,
    ) -> Point {
        Point { state, evaluation, response, lambda_min, psi_min, iterations, chord: None }
    }

    /// The same point, its next step using the lagged factorization `chord` (MODEL.md, "Lagged
    /// factorization").
    pub(crate) fn lagging(self, chord: ChordBase) -> Point {
        Point { chord: Some(chord), ..self }
    }

    /// Build a point from a relaxation result at `state`: None where it is not a minimum.
    pub fn from_relaxed(state: State, relaxed: Relaxed, ff: &mut ForceField) -> Result<Option<Point>> {
        if !relaxed.report.converged {
            return Ok(None);
        }
        let (Some(response), Some(psi)) = (relaxed.response, relaxed.psi_min) else { return Ok(None) };
        let evaluation = ff.evaluate(&state)?;
        let (lambda_min, iterations) = (relaxed.report.lambda_min, relaxed.report.iterations);
        Ok(Some(Point::new(state, evaluation, response, lambda_min, psi, iterations)))
    }

    /// The point at the relaxed state `s` with its factorized `response`: λ_min and Ψ_min by
    /// Lanczos warm-started from `warm`, a nearby point's Ψ_min (λ_min may come out ≤ 0; the
    /// caller checks).
    pub(crate) fn at(s: State, response: LinearResponse, warm: &[f64], ff: &mut ForceField) -> Result<Point> {
        let (lambda_min, psi_min) = response.softest_mode(Some(warm))?;
        let evaluation = ff.evaluate(&s)?;
        Ok(Point::new(s, evaluation, response, lambda_min, psi_min, 0))
    }

    /// The point at the relaxed state `s`, factorized now, as [`Point::at`]: None where the
    /// Hessian is not positive definite or λ_min ≤ 0.
    pub(crate) fn stable_at(s: State, warm: &[f64], ff: &mut ForceField, solver: &Solver) -> Result<Option<Point>> {
        let Ok(response) = LinearResponse::new(&s, ff, solver) else { return Ok(None) };
        let p = Point::at(s, response, warm, ff)?;
        Ok((p.lambda_min > 0.0).then_some(p))
    }

    /// Steps since the factorization its next step uses (0: the point's own).
    pub fn chord_age(&self) -> usize {
        self.chord.as_ref().map_or(0, |c| c.age)
    }

    /// The factorization its next step's predictor and chord iterations use.
    pub(crate) fn chord_base(&self) -> ChordBase {
        self.chord.clone().unwrap_or_else(|| ChordBase::own(&self.response))
    }

    /// Keep the point for its data only, not as the base of further steps: drop its
    /// factorizations (its own is computed again, bit for bit, where it is asked for; a lagged
    /// one is not needed by anything but a next step). Every stable point of an event analysis
    /// is kept, and at N = 1000 each factorization is 32 MB.
    pub fn set_aside(&mut self) {
        self.response.release_factor();
        self.chord = None;
    }

    /// Whether it holds a factorization now (its own or a lagged one).
    pub fn holds_factor(&self) -> bool {
        self.response.holds_factor() || self.chord.is_some()
    }
}

/// The non-affine displacement of a step `before → after` whose control changed by `delta`:
/// u = r_after − r_before − (affine part), translations removed (MODEL.md). Under a field step
/// the whole displacement is non-affine.
pub fn nonaffine_displacement(before: &State, after: &State, control: Control, delta: f64) -> Vec<f64> {
    let mut u = Vec::with_capacity(2 * before.n());
    for (a, b) in before.positions.iter().zip(&after.positions) {
        let affine_x = if control == Control::StrainXy { delta * a[1] } else { 0.0 };
        u.push(b[0] - a[0] - affine_x);
        u.push(b[1] - a[1]);
    }
    project_out_translations(&mut u);
    u
}

/// One step of a protocol.
pub struct Step {
    /// The new relaxed point.
    pub point: Point,
    /// Whether the step ended at a plastic event.
    pub event: bool,
    /// max_i |u_i| of the step.
    pub max_nonaffine: f64,
}

/// Follow the stable branch from `from` by `delta`: when the branch continues, the new point
/// with its factorization, λ_min > 0 and Ψ_min (warm-started from `from`'s); None when it does
/// not. Chord iterations from the affinely stepped state on `from`'s own factorization first
/// (cheap; their result is kept when no particle moved non-affinely by more than `trust`), then
/// guarded Newton from the affinely stepped state without predictor
/// (`ControlStep::guarded`), which follows the branch while it exists and fails when it has
/// ended (`Budgets::BRANCH`).
pub fn branch_step(
    from: &Point,
    ff: &mut ForceField,
    solver: &Solver,
    control: Control,
    delta: f64,
    tol: f64,
    trust: f64,
) -> Result<Option<Point>> {
    let step = ControlStep::new(&from.state, control, delta, tol);
    Ok(branch_point(from, ff, solver, &step, trust)?.map(|(p, _)| p))
}

/// [`branch_step`] along `step` from `from`, with the new point's max_i |u_i|.
fn branch_point(
    from: &Point,
    ff: &mut ForceField,
    solver: &Solver,
    step: &ControlStep,
    trust: f64,
) -> Result<Option<(Point, f64)>> {
    let budgets = Budgets::BRANCH;
    let mut s = step.affine();
    let chord = step.chord(&mut s, ff, from.response.factor(), &budgets)?;
    // The chord iterations only ask for a lower max|F|, so they could cross a saddle: a result
    // that moved particles by more than `trust` is re-done by guarded Newton.
    let chord_moved = chord.at_minimum(&s, &from.response.hessian).then(|| step.max_nonaffine(&s));
    let (s, moved) = match chord_moved {
        Some(moved) if moved <= trust => (s, moved),
        _ => {
            let opts = NewtonOptions::to_tolerance(step.tol, budgets.guarded).accepting_force_floor();
            let (s, newton) = step.guarded(ff, solver, &opts);
            match newton {
                Ok(rep) if rep.converged => {}
                _ => return Ok(None),
            }
            let moved = step.max_nonaffine(&s);
            (s, moved)
        }
    };
    if moved > BRANCH_DISPLACEMENT_LIMIT {
        return Ok(None);
    }
    Ok(Point::stable_at(s, &from.psi_min, ff, solver)?.map(|p| (p, moved)))
}

/// The fast path of a regular step ([`Budgets::FAST`]): predictor and Anderson-accelerated
/// chord iterations on `from`'s chord factorization, then λ_min and Ψ_min at the new state.
/// None when the chord reaches neither tol nor the force floor, or the new state is not stable.
///
/// On the dense route (and wherever the policy below asks for it) the new point factorizes its
/// own Hessian and λ_min comes from shift-invert Lanczos on it, as at every step before lagged
/// factorizations. On the sparse route a factorization serves up to [`LAGGED_MAX_AGE`] steps
/// (MODEL.md, "Lagged factorization"): the new point's own factorization is deferred (computed
/// only if an analysis asks for it) and λ_min comes from Davidson's method on the new Hessian,
/// preconditioned with the lagged factorization. Where the chord iterations stall there, the
/// step goes on by Newton steps solved with conjugate gradients preconditioned by the same
/// factorization ([`preconditioned_newton`]) before anything is factorized. A new point
/// factorizes its own when its factorization would be older than [`LAGGED_MAX_AGE`] steps, or
/// when its chord iterations needed more than `LAGGED_CHORD_ITERATIONS` (or the CG iterations
/// that finished them more than `LAGGED_CG_ITERATIONS`).
pub fn fast_step(
    from: &Point,
    ff: &mut ForceField,
    solver: &Solver,
    control: Control,
    delta: f64,
    tol: f64,
) -> Result<Option<Point>> {
    // `from`'s state and the list its Hessian was assembled over, taken before the step moves
    // anything: a resume rebuilds `from`'s factorization from them where the new point keeps
    // that one. Only the sparse route lags, so only it needs them.
    let mut base = from.chord_base();
    let from_origin = base.factor.is_sparse().then(|| (from.state.clone(), ff.list.reference_state(&from.state)));
    if base.origin.is_none() {
        base.origin = from_origin.clone();
    }
    // Below the force floor no iteration can tell a state from its neighbours one ulp away
    // (MODEL.md, "The force floor"): the chord iterations stop at the floor where it is above
    // tol (N ≳ 3200) rather than crawl along it until they stall.
    let tol = tol.max(force_floor(&from.state, &from.response.hessian));
    let step = ControlStep::new(&from.state, control, delta, tol);
    let Some(fast) = fast_chord(&step, from, ff, solver, base, from_origin)? else { return Ok(None) };
    fast_point(from, ff, solver, fast)
}

/// Where the chord iterations of [`fast_step`] ended at a minimum ([`fast_chord`]).
struct FastChord {
    /// The end state.
    state: State,
    /// The chord iterations, with the Newton steps that finished them, counted over every
    /// attempt.
    chord: ChordReport,
    /// The factorization they ended on, which the new point's next step would lag.
    base: ChordBase,
    /// Whether `base` was factorized where the iterations stalled.
    refreshed: bool,
    /// The CG iterations of the preconditioned Newton steps that finished them, if any did.
    cg_iterations: Option<usize>,
}

/// The chord iterations of [`fast_step`]: on the chord base's factorization, finished on the
/// sparse route by preconditioned Newton; again on `from`'s own where a lagged one misled them;
/// where they still stall above the force floor, on a factorization where they stalled. None
/// where that fails too.
fn fast_chord(
    step: &ControlStep,
    from: &Point,
    ff: &mut ForceField,
    solver: &Solver,
    mut base: ChordBase,
    from_origin: Option<(State, State)>,
) -> Result<Option<FastChord>> {
    // On the preconditioned route a chord iteration is a whole CG solve on the base's Hessian,
    // where a Newton step preconditioned by its contact network costs a few CG iterations on the
    // new one (MODEL.md, "The preconditioned route"): two chord iterations after the predictor,
    // then inexact Newton.
    let budgets = if base.factor.is_preconditioned() { Budgets::FAST_PRECONDITIONED } else { Budgets::FAST };
    let at_minimum = |chord: &ChordReport, s: &State| chord.at_minimum(s, &from.response.hessian);
    let mut s = step.predicted(&from.response, &base.factor);
    let mut chord = step.chord(&mut s, ff, &base.factor, &budgets)?;
    // On the sparse route a stalled chord run goes on by Newton steps solved with conjugate
    // gradients preconditioned by the same factorization (MODEL.md, "Lagged factorization"): the
    // few directions along which the factorized Hessian misleads the chord cost a few CG
    // iterations, where a new factorization costs seconds at N = 10⁴.
    let mut cg_iterations = None;
    if (base.factor.is_sparse() || base.factor.is_preconditioned()) && !at_minimum(&chord, &s) {
        let krylov = preconditioned_newton(&mut s, ff, &base.factor, step.tol, budgets.krylov)?;
        chord = ChordReport { iterations: chord.iterations + krylov.chord.iterations, ..krylov.chord };
        cg_iterations = Some(krylov.cg_iterations);
    }
    if base.age > 0 && !at_minimum(&chord, &s) {
        // The lagged factorization misled the predictor or the chord iterations (a mode that
        // softened since, a contact that changed): take the step again as on the dense route,
        // on `from`'s own factorization. Without this, such a step went on to guarded Newton
        // where the eager route took the fast path (N = 2000: 4.7 s against 1.0 s a step).
        base = ChordBase { factor: from.response.shared_factor(), age: 0, origin: from_origin };
        let spent = chord.iterations;
        cg_iterations = None;
        s = step.predicted(&from.response, &base.factor);
        chord = step.chord(&mut s, ff, &base.factor, &budgets)?;
        chord.iterations += spent;
    }
    let stalled = !at_minimum(&chord, &s);
    let mut fast = FastChord { state: s, chord, base, refreshed: false, cg_iterations };
    // A chord run that stalls within the force floor is at the minimum (MODEL.md, "The force
    // floor"): refactorizing would only stall there again.
    if stalled && !refactorized(step, ff, solver, &mut fast, &budgets)? {
        return Ok(None);
    }
    Ok(Some(fast))
}

/// The chord iterations of [`fast_step`] stalled above the force floor: the chord Hessian no
/// longer describes the step (a contact closed or opened, or the lagged factorization is too
/// old). Refactorize once where they stalled and continue (a Shamanskii-type update); whether
/// that reaches the minimum (false where the factorization fails).
fn refactorized(
    step: &ControlStep,
    ff: &mut ForceField,
    solver: &Solver,
    fast: &mut FastChord,
    budgets: &Budgets,
) -> Result<bool> {
    let s = &mut fast.state;
    ff.list.update(s)?;
    let list_reference = ff.list.reference_state(s);
    let h = Hessian::assemble(s, &ff.potential, &ff.list);
    let Ok(fresh) = solver.factorize(&h, 0.0, &ff.list) else {
        return Ok(false);
    };
    fast.base = ChordBase { factor: Arc::new(fresh), age: 0, origin: Some((s.clone(), list_reference)) };
    fast.refreshed = true;
    let more = step.chord(s, ff, &fast.base.factor, budgets)?;
    fast.chord = ChordReport { iterations: fast.chord.iterations + more.iterations, ..more };
    Ok(fast.chord.at_minimum(s, &h))
}

/// The new point of [`fast_step`] where its chord iterations ended, with λ_min > 0 and Ψ_min
/// warm-started from `from`'s (None where λ_min ≤ 0 or the Hessian does not factorize): on
/// the lagged factorization where the policy of [`fast_step`] keeps it, else on its own.
fn fast_point(from: &Point, ff: &mut ForceField, solver: &Solver, fast: FastChord) -> Result<Option<Point>> {
    let age = fast.base.age + 1;
    // The factorization still describes the branch well where the chord iterations alone
    // converged quickly, or the CG iterations that finished them were few.
    let well_described = match fast.cg_iterations {
        Some(cg) => cg <= LAGGED_CG_ITERATIONS,
        None => fast.chord.iterations <= LAGGED_CHORD_ITERATIONS,
    };
    let lag = fast.base.factor.is_sparse() && age <= LAGGED_MAX_AGE && (fast.refreshed || well_described);
    if lag {
        let response = LinearResponse::deferred(&fast.state, ff, solver)?;
        match lagged_mode(&response, &fast.base, &from.psi_min, solver.eigen_tolerance) {
            Ok((lambda_min, psi_min)) => {
                if !(lambda_min > 0.0) {
                    return Ok(None);
                }
                let iterations = fast.chord.iterations;
                let p = Point::new(fast.state, fast.chord.evaluation, response, lambda_min, psi_min, iterations);
                return Ok(Some(p.lagging(ChordBase { age, ..fast.base })));
            }
            // Davidson did not converge on the lagged preconditioner: the point factorizes its
            // own Hessian below, as on the dense route.
            Err(crate::Error::Numerical(_)) => {}
            Err(e) => return Err(e),
        }
    }
    let Ok(response) = LinearResponse::near(&fast.state, ff, solver, &from.psi_min) else { return Ok(None) };
    let (lambda_min, psi_min) = response.softest_mode(Some(&from.psi_min))?;
    if !(lambda_min > 0.0) {
        return Ok(None);
    }
    let iterations = fast.chord.iterations;
    Ok(Some(Point::new(fast.state, fast.chord.evaluation, response, lambda_min, psi_min, iterations)))
}

/// λ_min and Ψ_min of `response`'s Hessian by Davidson's method preconditioned with the lagged
/// factorization of `base` (MODEL.md, "Lagged factorization"), warm-started from `warm`, to the
/// eigensolver tolerance `tol`.
fn lagged_mode(response: &LinearResponse, base: &ChordBase, warm: &[f64], tol: f64) -> Result<(f64, Vec<f64>)> {
    if crate::testhook::forced_failure("davidson") {
        return Err(crate::Error::Numerical("Davidson failure forced by the test hook".into()));
    }
    let (mut mode, _) = lowest_mode_preconditioned(&response.hessian, base.factor.as_ref(), warm, tol)?;
    Ok((mode.values[0], mode.vectors.remove(0)))
}

/// A regular protocol step from `from`: the control changes by `delta`; the fast path
/// (predictor, accelerated chord, [`fast_step`]) finds the minimum on most steps; where it fails
/// or the step moved a particle by more than the criterion, the branch is followed by guarded
/// Newton from the affinely stepped state ([`branch_step`]); where that fails too, the affinely
/// stepped state is relaxed without predictor (the AQS path) and the step is an event if that
/// minimum lies farther than the criterion from the previous one (otherwise the branch simply
/// continued where guarded Newton could not follow it). `event_displacement` is the criterion
/// \[d\] (the run's `EventSettings::event_displacement`).
pub fn regular_step(
    from: &Point,
    ff: &mut ForceField,
    solver: &Solver,
    control: Control,
    delta: f64,
    opts: &RelaxOptions,
    event_displacement: f64,
) -> Result<Step> {
    let step = ControlStep::new(&from.state, control, delta, opts.tol);
    if let Some(p) = fast_step(from, ff, solver, control, delta, opts.tol)? {
        let max_nonaffine = step.max_nonaffine(&p.state);
        if max_nonaffine <= event_displacement {
            return Ok(Step { max_nonaffine, point: p, event: false });
        }
    }
    if let Some((point, max_nonaffine)) = branch_point(from, ff, solver, &step, event_displacement)? {
        return Ok(Step { max_nonaffine, point, event: false });
    }
    // The branch has ended: relax the affinely stepped state (no predictor) to the new minimum.
    let mut s = step.affine();
    let relaxed = relax(&mut s, ff, solver, opts, None)?;
    relaxed.report.ensure_converged()?;
    let point = Point::from_relaxed(s, relaxed, ff)?
        .ok_or_else(|| crate::Error::NotConverged("relaxation after a plastic event".into()))?;
    let max_nonaffine = step.max_nonaffine(&point.state);
    Ok(Step { max_nonaffine, point, event: max_nonaffine > event_displacement })
}

/// dλ_min/dc along the branch at the stable point `p`. By first-order perturbation theory
/// λ′ = Ψᵀ (dH/dc) Ψ, with dH/dc the total derivative along the branch's tangent
/// dr/dc = H⁺ ∂F/∂c (the predictor's direction). It is taken by central differences of the
/// Rayleigh quotient Ψᵀ H Ψ at (r ± ε dr/dc, c ± ε): H along that straight line is smooth
/// (the √ singularity is in the branch r(c), not in H), so ε only has to be small against the
/// scale of the contacts; it moves no particle by more than 1e-5 d.
pub fn lambda_slope(p: &Point, ff: &mut ForceField, control: Control) -> Result<f64> {
    let tangent = p.response.tangent(&p.state, control);
    // The largest move of a particle, the affine one of a shear included. Rounding in Ψᵀ H Ψ is
    // ~1e-16 Σ|H_ij Ψ_i Ψ_j| (Hertz contacts make H's entries ~1e4), so the move must not be
    // much smaller than 1e-5 d; the central difference's own error is ~(move / overlap)².
    let affine = if control == Control::StrainXy { p.state.cell.length } else { 0.0 };
    let eps = 1e-5 / (max_particle_norm(&tangent) + affine);
    let mut quotient = [0.0; 2];
    let mut hpsi = vec![0.0; p.psi_min.len()];
    for (q, sign) in quotient.iter_mut().zip([1.0, -1.0]) {
        let mut s = p.state.clone();
        control.apply(&mut s, sign * eps);
        displace(&mut s, &tangent, sign * eps);
        ff.list.update(&s)?;
        // The serial product: the bracketing trials follow this slope, and with the parallel
        // product's other rounding the field-lowering event of `tests/reverse_ramp.rs` got a
        // bracket whose upper end the continuation check reaches with a minimum. The trial that
        // set that upper end, one guarded step of the ghost-limited width (2.9e-10) from the
        // final lower end, met negative curvature; `verify-events`' steps of half that width
        // reach a minimum there, and a little past it. The serial product keeps every event
        // analysis as it was.
        Hessian::assemble(&s, &ff.potential, &ff.list).matvec_serial(&p.psi_min, &mut hpsi);
        *q = dot(&p.psi_min, &hpsi);
    }
    Ok((quotient[0] - quotient[1]) / (2.0 * eps))
}

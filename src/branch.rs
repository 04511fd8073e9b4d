//! Following a branch of minima under a control (MODEL.md, "AQS" and "Plastic events"): a
//! stable point with its factorized response and softest mode, the non-affine displacement of
//! a step, the fast step (linear-response predictor and accelerated chord on the previous
//! factorization), the guarded-Newton branch step that cannot cross a saddle, the regular
//! protocol step with the event criterion, and dλ_min/dc along the branch. The event analysis
//! (`events`) and the protocols are built on these.
//!
//! **Criterion.** A step is an event when its relaxed state is not continuously connected to
//! the previous one (see `events` for why the displacement test is the right one): a step is
//! stable when a relaxation from the previous state converges to a minimum and moves no
//! particle non-affinely by more than the event displacement, or when guarded Newton follows
//! the branch from the previous minimum.

use crate::control::Control;
use crate::flat::{displace, dot, max_particle_norm, project_out_translations};
use crate::hessian::Hessian;
use crate::minimize::newton::KRYLOV_NEWTON_ITERATIONS;
use crate::minimize::{
    accelerated_chord, newton_polish, preconditioned_newton, relax, NewtonOptions, RelaxOptions, Relaxed,
};
use crate::observables::{Evaluation, ForceField};
use crate::response::LinearResponse;
use crate::spectrum::{lowest_mode_preconditioned, RestrictedFactor};
use crate::state::State;
use crate::Result;
use std::sync::Arc;

/// Safety limit on the per-particle non-affine move of a guarded-Newton branch step [d]. The
/// guarded Newton iteration requires a positive-definite Hessian at every iterate, so it cannot
/// cross a saddle into another basin; this limit only catches a step that jumped anyway.
pub const BRANCH_DISPLACEMENT_LIMIT: f64 = 0.2;

/// Accelerated chord iterations allowed on the previous step's factorization in a step's
/// fast path.
pub const FAST_CHORD_ITERATIONS: usize = 20;

/// Most AQS steps one factorization serves on the sparse route (MODEL.md, "Lagged
/// factorization"): a point this many steps after the factorized state factorizes its own.
pub const LAGGED_MAX_AGE: usize = 8;

/// A step whose chord iterations on a lagged factorization needed more than this many
/// iterations factorizes at its new point: the lagged Hessian no longer describes the branch
/// well enough for the next step.
pub const LAGGED_CHORD_ITERATIONS: usize = 12;

/// A step finished by preconditioned Newton ([`preconditioned_newton`]) that needed more than
/// this many CG iterations in all factorizes at its new point, as one with too many chord
/// iterations does.
pub const LAGGED_CG_ITERATIONS: usize = 40;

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
    pub fn own(response: &LinearResponse) -> Self {
        ChordBase { factor: response.shared_factor(), age: 0, origin: None }
    }

    /// The factorization at `state`, from its Hessian assembled over the list built at
    /// `list_reference` (the same computation as the step that first made it).
    pub fn rebuild(state: State, list_reference: State, age: usize, ff: &ForceField) -> Result<Self> {
        let mut own_ff = ForceField::new(&list_reference)?;
        own_ff.linear_algebra = ff.linear_algebra;
        own_ff.list.update(&state)?;
        let h = Hessian::assemble(&state, &own_ff.potential, &own_ff.list);
        let factor = RestrictedFactor::factorize(&h, 0.0, &own_ff)?;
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
    /// A point whose next step uses its own factorization (computed when that step asks for it
    /// where `response` defers it).
    pub fn new(
        state: State,
        evaluation: Evaluation,
        response: LinearResponse,
        lambda_min: f64,
        psi_min: Vec<f64>,
        iterations: usize,
    ) -> Point {
        Point { state, evaluation, response, lambda_min, psi_min, iterations, chord: None }
    }

    /// Build a point from a relaxation result at `state`.
    pub fn from_relaxed(state: State, relaxed: Relaxed, ff: &mut ForceField) -> Result<Option<Point>> {
        if !relaxed.report.converged {
            return Ok(None);
        }
        let (Some(response), Some(psi)) = (relaxed.response, relaxed.psi_min) else { return Ok(None) };
        let evaluation = ff.evaluate(&state)?;
        Ok(Some(Point::new(state, evaluation, response, relaxed.report.lambda_min, psi, relaxed.report.iterations)))
    }

    /// Steps since the factorization its next step uses (0: the point's own).
    pub fn chord_age(&self) -> usize {
        self.chord.as_ref().map_or(0, |c| c.age)
    }

    /// The factorization its next step's predictor and chord iterations use.
    pub fn chord_base(&self) -> ChordBase {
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

/// Follow the stable branch from `from` by `delta`: the relaxed state, or None when the branch
/// does not continue. Chord iterations on `from`'s factorization first (cheap; their result is
/// kept when no particle moved non-affinely by more than `trust`), then guarded Newton (energy line search,
/// positive-definite Hessian required at every iterate) from the affinely stepped state
/// without predictor, which follows the branch while it exists and fails when it has ended.
fn follow_branch(
    from: &Point,
    ff: &mut ForceField,
    control: Control,
    delta: f64,
    tol: f64,
    predict: bool,
    trust: f64,
) -> Result<Option<State>> {
    let mut s = from.state.clone();
    control.apply(&mut s, delta);
    let start = s.clone();
    if predict {
        from.response.predict(&from.state, control, delta, &mut s);
    }
    let chord = accelerated_chord(&mut s, ff, from.response.factor(), tol, 12, false)?;
    // The chord iterations only ask for a lower max|F|, so they could cross a saddle: a result
    // that moved particles by more than `trust` is re-done by guarded Newton.
    let trusted = chord.at_minimum(&s, &from.response.hessian)
        && max_particle_norm(&nonaffine_displacement(&from.state, &s, control, delta)) <= trust;
    if !trusted {
        s = start;
        let opts = NewtonOptions::to_tolerance(tol, 60).accepting_force_floor();
        match newton_polish(&mut s, ff, &opts) {
            Ok(rep) if rep.converged => {}
            _ => return Ok(None),
        }
    }
    let u = nonaffine_displacement(&from.state, &s, control, delta);
    if max_particle_norm(&u) > BRANCH_DISPLACEMENT_LIMIT {
        return Ok(None);
    }
    Ok(Some(s))
}

/// [`follow_branch`] and, when the branch continues, the new point with its factorization,
/// λ_min > 0 and Ψ_min (warm-started from `from`'s). `trust` as in [`follow_branch`].
pub fn branch_step(
    from: &Point,
    ff: &mut ForceField,
    control: Control,
    delta: f64,
    tol: f64,
    trust: f64,
) -> Result<Option<Point>> {
    let Some(s) = follow_branch(from, ff, control, delta, tol, false, trust)? else { return Ok(None) };
    point_at(s, from, ff)
}

/// The fast path of a regular step: predictor and Anderson-accelerated chord iterations on
/// `from`'s chord factorization, then λ_min and Ψ_min at the new state. None when the chord
/// reaches neither tol nor the force floor, or the new state is not stable.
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
/// when its chord iterations needed more than [`LAGGED_CHORD_ITERATIONS`] (or the CG iterations
/// that finished them more than [`LAGGED_CG_ITERATIONS`]).
pub fn fast_step(from: &Point, ff: &mut ForceField, control: Control, delta: f64, tol: f64) -> Result<Option<Point>> {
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
    let tol = tol.max(crate::minimize::force_floor(&from.state, &from.response.hessian));
    let (mut s, mut chord) = predict_and_chord(from, ff, control, delta, &base.factor, tol)?;
    // On the sparse route a stalled chord run goes on by Newton steps solved with conjugate
    // gradients preconditioned by the same factorization (MODEL.md, "Lagged factorization"): the
    // few directions along which the factorized Hessian misleads the chord cost a few CG
    // iterations, where a new factorization costs seconds at N = 10⁴.
    let mut cg_iterations = None;
    if base.factor.is_sparse() && !chord.at_minimum(&s, &from.response.hessian) {
        let krylov = preconditioned_newton(&mut s, ff, &base.factor, tol, KRYLOV_NEWTON_ITERATIONS)?;
        chord = crate::minimize::ChordReport { iterations: chord.iterations + krylov.chord.iterations, ..krylov.chord };
        cg_iterations = Some(krylov.cg_iterations);
    }
    if base.age > 0 && !chord.at_minimum(&s, &from.response.hessian) {
        // The lagged factorization misled the predictor or the chord iterations (a mode that
        // softened since, a contact that changed): take the step again as on the dense route,
        // on `from`'s own factorization. Without this, such a step went on to guarded Newton
        // where the eager route took the fast path (N = 2000: 4.7 s against 1.0 s a step).
        base = ChordBase { factor: from.response.shared_factor(), age: 0, origin: from_origin };
        let spent = chord.iterations;
        cg_iterations = None;
        (s, chord) = predict_and_chord(from, ff, control, delta, &base.factor, tol)?;
        chord.iterations += spent;
    }
    // A chord run that stalls within the force floor is at the minimum (MODEL.md, "The force
    // floor"): refactorizing would only stall there again.
    let mut refreshed = false;
    if !chord.at_minimum(&s, &from.response.hessian) {
        // The chord Hessian no longer describes the step (a contact closed or opened, or the
        // lagged factorization is too old): refactorize once where the chord stalled and
        // continue (a Shamanskii-type update).
        ff.list.update(&s)?;
        let list_reference = ff.list.reference_state(&s);
        let h = Hessian::assemble(&s, &ff.potential, &ff.list);
        let Ok(fresh) = RestrictedFactor::factorize(&h, 0.0, ff) else {
            return Ok(None);
        };
        base = ChordBase { factor: Arc::new(fresh), age: 0, origin: Some((s.clone(), list_reference)) };
        refreshed = true;
        let more = accelerated_chord(&mut s, ff, &base.factor, tol, FAST_CHORD_ITERATIONS, false)?;
        chord = crate::minimize::ChordReport { iterations: chord.iterations + more.iterations, ..more };
        if !chord.at_minimum(&s, &h) {
            return Ok(None);
        }
    }
    let age = base.age + 1;
    // The factorization still describes the branch well where the chord iterations alone
    // converged quickly, or the CG iterations that finished them were few.
    let well_described = match cg_iterations {
        Some(cg) => cg <= LAGGED_CG_ITERATIONS,
        None => chord.iterations <= LAGGED_CHORD_ITERATIONS,
    };
    let lag = base.factor.is_sparse() && age <= LAGGED_MAX_AGE && (refreshed || well_described);
    if lag {
        let response = LinearResponse::deferred(&s, ff)?;
        let davidson = if crate::testhook::forced_failure("davidson") {
            Err(crate::Error::Numerical("Davidson failure forced by the test hook".into()))
        } else {
            lowest_mode_preconditioned(&response.hessian, &base.factor, &from.psi_min, 1e-10)
        };
        match davidson {
            Ok((mut mode, _)) => {
                let lambda_min = mode.values[0];
                if !(lambda_min > 0.0) {
                    return Ok(None);
                }
                let psi_min = mode.vectors.remove(0);
                return Ok(Some(Point {
                    state: s,
                    evaluation: chord.evaluation,
                    response,
                    lambda_min,
                    psi_min,
                    iterations: chord.iterations,
                    chord: Some(ChordBase { age, ..base }),
                }));
            }
            // Davidson did not converge on the lagged preconditioner: the point factorizes its
            // own Hessian below, as on the dense route.
            Err(crate::Error::Numerical(_)) => {}
            Err(e) => return Err(e),
        }
    }
    let Ok(response) = LinearResponse::new(&s, ff) else { return Ok(None) };
    let mut mode = response.factor().lowest_modes(1, Some(&from.psi_min), 1e-10)?;
    let lambda_min = mode.values[0];
    if !(lambda_min > 0.0) {
        return Ok(None);
    }
    let psi_min = mode.vectors.remove(0);
    Ok(Some(Point::new(s, chord.evaluation, response, lambda_min, psi_min, chord.iterations)))
}

/// The affinely stepped state moved by the linear-response predictor (MODEL.md, "AQS") with
/// `factor`'s H⁺ (on `from`'s own factorization it is `LinearResponse::predict`), and the
/// accelerated chord iterations from there.
fn predict_and_chord(
    from: &Point,
    ff: &mut ForceField,
    control: Control,
    delta: f64,
    factor: &RestrictedFactor,
    tol: f64,
) -> Result<(State, crate::minimize::ChordReport)> {
    let mut s = from.state.clone();
    control.apply(&mut s, delta);
    let tangent = factor.solve(&control.force_derivative(&from.state, &from.response.xi));
    displace(&mut s, &tangent, delta);
    let chord = accelerated_chord(&mut s, ff, factor, tol, FAST_CHORD_ITERATIONS, false)?;
    Ok((s, chord))
}

/// A regular protocol step from `from`: the control changes by `delta`; the fast path
/// (predictor, accelerated chord, [`fast_step`]) finds the minimum on most steps; where it fails
/// or the step moved a particle by more than the criterion, the branch is followed by guarded
/// Newton from the affinely stepped state ([`branch_step`]); where that fails too, the affinely
/// stepped state is relaxed without predictor (the AQS path) and the step is an event if that
/// minimum lies farther than the criterion from the previous one (otherwise the branch simply
/// continued where guarded Newton could not follow it). `event_displacement` is the criterion
/// [d] (the run's `EventSettings::event_displacement`).
pub fn regular_step(
    from: &Point,
    ff: &mut ForceField,
    control: Control,
    delta: f64,
    opts: &RelaxOptions,
    event_displacement: f64,
) -> Result<Step> {
    if let Some(p) = fast_step(from, ff, control, delta, opts.tol)? {
        let max_nonaffine = max_particle_norm(&nonaffine_displacement(&from.state, &p.state, control, delta));
        if max_nonaffine <= event_displacement {
            return Ok(Step { max_nonaffine, point: p, event: false });
        }
    }
    if let Some(p) = branch_step(from, ff, control, delta, opts.tol, event_displacement)? {
        let max_nonaffine = max_particle_norm(&nonaffine_displacement(&from.state, &p.state, control, delta));
        return Ok(Step { max_nonaffine, point: p, event: false });
    }
    // The branch has ended: relax the affinely stepped state (no predictor) to the new minimum.
    let mut s = from.state.clone();
    control.apply(&mut s, delta);
    let relaxed = relax(&mut s, ff, opts, None)?;
    relaxed.report.ensure_converged()?;
    let iterations = relaxed.report.iterations;
    let mut p = Point::from_relaxed(s, relaxed, ff)?
        .ok_or_else(|| crate::Error::NotConverged("relaxation after a plastic event".into()))?;
    p.iterations = iterations;
    let max_nonaffine = max_particle_norm(&nonaffine_displacement(&from.state, &p.state, control, delta));
    Ok(Step { max_nonaffine, point: p, event: max_nonaffine > event_displacement })
}

/// The point at the relaxed state `s` with its factorized response: λ_min and Ψ_min by
/// Lanczos warm-started from `base`'s Ψ_min (λ_min may come out ≤ 0; the caller checks).
pub fn point_with(s: State, response: LinearResponse, base: &Point, ff: &mut ForceField) -> Result<Point> {
    let mut mode = response.factor().lowest_modes(1, Some(&base.psi_min), 1e-10)?;
    let evaluation = ff.evaluate(&s)?;
    let lambda_min = mode.values[0];
    Ok(Point::new(s, evaluation, response, lambda_min, mode.vectors.remove(0), 0))
}

/// The point at the relaxed state `s` (reached from `base`): factorization (None if not
/// positive definite, or λ_min ≤ 0), λ_min and Ψ_min warm-started from `base`'s.
pub fn point_at(s: State, base: &Point, ff: &mut ForceField) -> Result<Option<Point>> {
    let Ok(response) = LinearResponse::new(&s, ff) else { return Ok(None) };
    let p = point_with(s, response, base, ff)?;
    Ok((p.lambda_min > 0.0).then_some(p))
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
        Hessian::assemble(&s, &ff.potential, &ff.list).matvec(&p.psi_min, &mut hpsi);
        *q = dot(&p.psi_min, &hpsi);
    }
    Ok((quotient[0] - quotient[1]) / (2.0 * eps))
}

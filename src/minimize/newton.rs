//! Newton's method with the exact Hessian on the complement of the translations, guarded by a
//! backtracking line search: δr = H⁺ F, accepted when it lowers the energy (or, at the f64
//! floor where energy differences are round-off, when it lowers max|F|). Near a minimum it
//! converges quadratically, so a state within the basin reaches max|F| ~ 1e-13 in a few steps.
//! It requires H positive definite on the complement and reports an error otherwise; the
//! minimizer front end falls back to FIRE in that case.

use crate::flat::displace;
use crate::hessian::Hessian;
use crate::observables::{Evaluation, ForceField};
use crate::spectrum::{RestrictedFactor, Solver};
use crate::state::State;
use crate::{Error, Result};
use std::sync::Arc;

/// Settings of the Newton polish.
#[derive(Debug, Clone, Copy)]
pub struct NewtonOptions {
    /// Stop when max_i |F_i| ≤ tol [qÂ²/dÂ²].
    pub tol: f64,
    /// Iteration cap.
    pub max_iter: usize,
    /// After reaching `tol`, keep iterating while max|F| still falls by 2× (to the f64 floor).
    pub to_floor: bool,
    /// Where H is indefinite, take modified Newton steps (H' + μ1)⁻¹F with the smallest
    /// μ = μ₀·10ᵏ that makes the factorization succeed (Levenberg–Marquardt); μ adapts from
    /// step to step. Without it, an indefinite Hessian is an error.
    pub allow_indefinite: bool,
    /// With `to_floor`: end at the last factorized state when the step from it would not halve
    /// max|F| (instead of taking that round-off step), so that [`NewtonReport::final_factor`]
    /// is that state's factorization. Numerical derivatives keep it off: they want every last
    /// halving of the residual.
    pub end_at_factorized: bool,
    /// Where no step lowers max|F| any more above `tol` but max|F| is within the force floor
    /// of the positions' representation ([`super::force_floor`]), stop as converged at that
    /// floor instead of failing: `tol` lies below what f64 positions of this size can resolve.
    pub accept_force_floor: bool,
}

impl Default for NewtonOptions {
    fn default() -> Self {
        Self::to_tolerance(1e-10, 40)
    }
}

/// The polishes the code uses, by what they are for.
impl NewtonOptions {
    /// Stop as soon as max|F| ≤ `tol` (relaxation, branch steps that only need a minimum).
    pub fn to_tolerance(tol: f64, max_iter: usize) -> Self {
        Self {
            tol,
            max_iter,
            to_floor: false,
            allow_indefinite: false,
            end_at_factorized: false,
            accept_force_floor: false,
        }
    }

    /// Reach `tol`, then go on to the f64 floor and take every last halving of the residual:
    /// relaxed central differences (MODEL.md, numerical moduli) difference two such minima.
    pub fn to_floor(tol: f64, max_iter: usize) -> Self {
        Self { to_floor: true, ..Self::to_tolerance(tol, max_iter) }
    }

    /// To the floor, ending at the last factorized state so that
    /// [`NewtonReport::final_factor`] belongs to the minimum returned: event trials and the
    /// continuation check reuse it for λ_min and the next predictor.
    pub(crate) fn to_floor_factorized(tol: f64, max_iter: usize) -> Self {
        Self { end_at_factorized: true, ..Self::to_floor(tol, max_iter) }
    }

    /// The same options, with modified (Levenberg–Marquardt) steps where H is indefinite.
    pub fn allowing_indefinite(self, allow: bool) -> Self {
        Self { allow_indefinite: allow, ..self }
    }

    /// The same options, ending converged at the force floor where `tol` is below it.
    pub fn accepting_force_floor(self) -> Self {
        Self { accept_force_floor: true, ..self }
    }
}

/// What a Newton polish did.
#[derive(Clone)]
pub struct NewtonReport {
    /// Whether max|F| ≤ tol was reached (or, with `accept_force_floor`, the force floor).
    pub converged: bool,
    /// With `accept_force_floor`: the floor where the polish ended above `tol`, converged.
    pub force_floor: Option<f64>,
    /// Newton iterations (Hessian assemblies).
    pub iterations: usize,
    /// Cholesky factorizations (more than iterations where shifts were searched).
    pub factorizations: usize,
    /// Force evaluations.
    pub force_evaluations: usize,
    /// Final max_i |F_i|.
    pub max_force: f64,
    /// Final total energy U.
    pub energy: f64,
    /// Final evaluation.
    pub evaluation: Evaluation,
    /// max|F| before the first and after every accepted iteration.
    pub history: Vec<f64>,
    /// The Hessian and its (unshifted) factorization at the final state, where the last
    /// iteration factorized there and took no step after it (a polish to the floor ends that
    /// way): the caller's stability check and λ_min then need no second factorization.
    pub final_factor: Option<(Arc<Hessian>, RestrictedFactor)>,
}

/// Relax `state` in place by guarded Newton iterations. Errors if the Hessian is not positive
/// definite on the translation complement at some iterate (the state is left at the last
/// accepted iterate), or if a step cannot be accepted. `solver` factorizes every iterate's
/// Hessian.
pub fn newton_polish(
    state: &mut State,
    ff: &mut ForceField,
    solver: &Solver,
    opts: &NewtonOptions,
) -> Result<NewtonReport> {
    newton_polish_near(state, ff, solver, opts, None)
}

/// [`newton_polish`] from a state near one whose lowest mode is `start`: on the preconditioned
/// route every iterate's Davidson check of positive definiteness starts there
/// ([`Solver::factorize_near`]) instead of from a cold start. An event trial steps from a
/// stable point of the branch a short way along it, so the point's Ψ_min is close to the
/// iterates': at N = 10⁴ the check took 8–9 solves near an onset and up to 17 farther from
/// it, against 16–22 from a cold start.
pub(crate) fn newton_polish_near(
    state: &mut State,
    ff: &mut ForceField,
    solver: &Solver,
    opts: &NewtonOptions,
    start: Option<&[f64]>,
) -> Result<NewtonReport> {
    let mut ev = ff.evaluate(state)?;
    let mut evals = 1;
    let mut fmax = ev.max_force();
    let mut history = vec![fmax];
    let mut iterations = 0;
    let mut reached = fmax <= opts.tol;
    // Levenberg–Marquardt shift of the last step (0: plain Newton).
    let mut mu = 0.0f64;
    let mut factorizations = 0;
    let mut final_factor = None;
    // λ_min(H) and Ψ_min at the last shifted iteration (None after an unshifted one).
    let mut soft_mode: Option<(f64, Vec<f64>)> = None;
    let mut at_floor = None;
    while iterations < opts.max_iter && !(reached && !opts.to_floor) {
        let h = Arc::new(Hessian::assemble(state, &ff.potential, &ff.list));
        iterations += 1;
        let factor = if !opts.allow_indefinite {
            factorizations += 1;
            solver.factorize_near(&h, 0.0, &ff.list, start)?
        } else {
            let (factor, shift) =
                shifted_factor(&h, ff, solver, soft_mode.as_ref().map(|m| m.0), mu, &mut factorizations)?;
            mu = shift;
            factor
        };
        if let Some((trial, tev)) = descend_negative_curvature(state, ff, &ev, &factor, mu, &mut soft_mode, &mut evals)?
        {
            *state = trial;
            ev = tev;
            fmax = ev.max_force();
            history.push(fmax);
            continue;
        }
        let step = factor.solve(&ev.flat_forces());
        let unshifted = mu == 0.0;
        let attempts = line_search_attempts(opts, reached);
        let Some((trial, tev, tf)) = newton_line_search(state, ff, &ev, fmax, &step, attempts, &mut evals)? else {
            (at_floor, final_factor) =
                end_without_step(state, opts, (h, factor), fmax, reached, unshifted, iterations)?;
            break;
        };
        let improvement = fmax / tf;
        if opts.to_floor && opts.end_at_factorized && reached && improvement < 2.0 {
            // At the floor a step that does not halve max|F| is round-off: stay at the state
            // that was factorized.
            final_factor = unshifted.then_some((h, factor));
            break;
        }
        *state = trial;
        ev = tev;
        fmax = tf;
        history.push(fmax);
        if fmax <= opts.tol {
            if reached && improvement < 2.0 {
                break;
            }
            reached = true;
        }
    }
    Ok(NewtonReport {
        history,
        converged: fmax <= opts.tol || at_floor.is_some(),
        force_floor: at_floor,
        iterations,
        factorizations,
        force_evaluations: evals,
        max_force: fmax,
        energy: ev.energy_total(),
        evaluation: ev,
        final_factor,
    })
}

/// Where H is indefinite (a shifted iteration, `mu` > 0), follow its negative curvature: a step
/// along Ψ_min, signed downhill, with a backtracking line search on the energy. Shifted Newton
/// steps alone crawl where the gradient is tiny, e.g. at the ghost of a saddle-node just past a
/// plastic instability. `soft_mode` keeps λ_min(H) and Ψ_min of the last shifted iteration
/// (None after an unshifted one). The state it descended to, where it did.
fn descend_negative_curvature(
    state: &State,
    ff: &mut ForceField,
    ev: &Evaluation,
    factor: &RestrictedFactor,
    mu: f64,
    soft_mode: &mut Option<(f64, Vec<f64>)>,
    evals: &mut usize,
) -> Result<Option<(State, Evaluation)>> {
    if mu == 0.0 {
        *soft_mode = None;
        return Ok(None);
    }
    // Warm-started from the last iteration's soft mode: H changes little per iteration. Where
    // shift-invert Lanczos does not converge (a large shift: (H + μ1)⁻¹'s spectrum is then
    // clustered near 1/μ; at N = 10⁴ past an event, μ ≈ 200) the iteration goes on without this
    // descent, as where the mode has positive curvature: it is a shortcut, not a requirement.
    let mode = match factor.lowest_modes(1, soft_mode.as_ref().map(|m| m.1.as_slice()), 1e-8) {
        Ok(mode) => mode,
        Err(Error::Numerical(_)) => {
            *soft_mode = None;
            return Ok(None);
        }
        Err(e) => return Err(e),
    };
    let lambda_h = mode.values[0] - mu;
    *soft_mode = Some((lambda_h, mode.vectors[0].clone()));
    if lambda_h < 0.0 {
        return descend_along(state, ff, ev, &mode.vectors[0], evals);
    }
    Ok(None)
}

/// The end of a polish where no Newton step lowers max|F| (`fmax`) any more: at the floor once
/// `tol` was `reached`, or, with `accept_force_floor`, above `tol` but within the force floor
/// of the positions (then `Some(floor)`); else the error. With the final factorization where it
/// is the unshifted one of this state (`factor` of `h`).
fn end_without_step(
    state: &State,
    opts: &NewtonOptions,
    (h, factor): (Arc<Hessian>, RestrictedFactor),
    fmax: f64,
    reached: bool,
    unshifted: bool,
    iterations: usize,
) -> Result<(Option<f64>, Option<(Arc<Hessian>, RestrictedFactor)>)> {
    if reached {
        // At the floor: no step improves further; the factorization is of this state.
        return Ok((None, unshifted.then_some((h, factor))));
    }
    if opts.accept_force_floor && unshifted {
        let floor = super::force_floor(state, &h);
        if fmax <= floor {
            // Above tol, but no step improves and max|F| is within what the
            // positions' f64 representation can resolve: a minimum to the floor.
            return Ok((Some(floor), Some((h, factor))));
        }
    }
    Err(Error::NotConverged(format!("Newton line search failed at max|F| = {fmax:.3e} after {iterations} iterations")))
}

/// The Levenberg–Marquardt factorization of H' + μ1 for a modified Newton step, and its μ.
/// It starts from the shift that the last iteration's λ_min(H) calls for (twice its negative
/// part, none where it was positive), else from a 10× smaller shift than `last_shift`, and grows
/// μ until H' + μ1 > 0. A failed factorization costs as much as one that succeeds, so the guess
/// matters. `factorizations` counts the attempts.
fn shifted_factor(
    h: &Hessian,
    ff: &ForceField,
    solver: &Solver,
    last_lambda: Option<f64>,
    last_shift: f64,
    factorizations: &mut usize,
) -> Result<(RestrictedFactor, f64)> {
    let mut shift = match last_lambda {
        Some(lambda_h) if lambda_h < 0.0 => (-2.0 * lambda_h).max(1e-1),
        Some(_) => 0.0,
        None if last_shift < 1e-2 => 0.0,
        None => last_shift / 10.0,
    };
    loop {
        *factorizations += 1;
        match solver.factorize(h, shift, &ff.list) {
            Ok(f) => return Ok((f, shift)),
            Err(_) if shift < 1e8 => shift = if shift == 0.0 { 1e-1 } else { shift * 10.0 },
            Err(e) => return Err(e),
        }
    }
}

/// Where H is indefinite, a step along its negative curvature `psi`, signed downhill, with a
/// backtracking search (from 0.3, halving, 12 tries) for a lower energy: the state and its
/// evaluation, or None when no try lowers it.
fn descend_along(
    state: &State,
    ff: &mut ForceField,
    ev: &Evaluation,
    psi: &[f64],
    evals: &mut usize,
) -> Result<Option<(State, Evaluation)>> {
    let mut d = psi.to_vec();
    if crate::flat::dot(&ev.flat_forces(), &d) < 0.0 {
        d.iter_mut().for_each(|x| *x = -*x);
    }
    let e0 = ev.energy_total();
    let mut t = 0.3;
    for _ in 0..12 {
        let mut trial = state.clone();
        displace(&mut trial, &d, t);
        let tev = ff.evaluate(&trial)?;
        *evals += 1;
        if tev.energy_total() < e0 {
            return Ok(Some((trial, tev)));
        }
        t *= 0.5;
    }
    Ok(None)
}

/// Tries of the backtracking line search of a Newton step, halving from the full step.
const LINE_SEARCH_HALVINGS: usize = 30;

/// The tries of a guarded Newton iteration's line search. At the floor (`reached`), ending at
/// the factorized state, only the full step is tried: where it fails the residual is round-off,
/// a shorter step does not halve max|F| either and would be refused, and each halving is a
/// force evaluation (30 of them, ~0.25 s at N = 10⁴, in about half the polishes of an event's
/// trials).
fn line_search_attempts(opts: &NewtonOptions, reached: bool) -> usize {
    if opts.to_floor && opts.end_at_factorized && reached {
        1
    } else {
        LINE_SEARCH_HALVINGS
    }
}

/// The backtracking line search of a Newton step (from 1, halving, `attempts` tries): the first
/// trial with a lower energy, or, at the floor where the energy change is round-off, an equal
/// energy and a lower max|F| (`fmax` is the current one). Returns the state, its evaluation and
/// its max|F|, or None.
fn newton_line_search(
    state: &State,
    ff: &mut ForceField,
    ev: &Evaluation,
    fmax: f64,
    step: &[f64],
    attempts: usize,
    evals: &mut usize,
) -> Result<Option<(State, Evaluation, f64)>> {
    let e0 = ev.energy_total();
    let e_noise = energy_noise(ev);
    let mut alpha = 1.0;
    for _ in 0..attempts {
        let mut trial = state.clone();
        displace(&mut trial, step, alpha);
        let tev = ff.evaluate(&trial)?;
        *evals += 1;
        let tf = tev.max_force();
        if tev.energy_total() < e0 - e_noise || (tev.energy_total() <= e0 + e_noise && tf < fmax) {
            return Ok(Some((trial, tev, tf)));
        }
        alpha *= 0.5;
    }
    Ok(None)
}

/// What a chord polish did.
#[derive(Debug, Clone)]
pub struct ChordReport {
    /// max|F| ≤ tol reached.
    pub converged: bool,
    /// Iterations (one force evaluation and one solve each).
    pub iterations: usize,
    /// Final max|F|.
    pub max_force: f64,
    /// Final evaluation.
    pub evaluation: Evaluation,
    /// It ended because no step lowered the residual any more (not at `tol` or the cap).
    pub stalled: bool,
}

impl ChordReport {
    /// Converged, or stalled within the force floor of `state` (its end state) judged with the
    /// Hessian `h` of the factorized state ([`super::force_floor`]): a minimum either way.
    pub(crate) fn at_minimum(&self, state: &State, h: &Hessian) -> bool {
        self.converged || (self.stalled && self.max_force <= super::force_floor(state, h))
    }
}

/// The chord (simplified Newton) iteration δr = H₀⁺ F with a fixed factorization H₀ of a nearby
/// state: each iteration costs one force evaluation and one pair of triangular solves instead
/// of a factorization. It contracts like ‖1 − H₀⁺H‖, which is small for the small control
/// steps of AQS protocols and numerical derivatives. Stops at `tol` (or, with `to_floor`, when
/// max|F| stops halving below `tol`); returns `converged = false` as soon as an iteration fails
/// to reduce max|F| above `tol` (the caller then falls back to full Newton), restoring the best
/// iterate.
pub fn chord_polish(
    state: &mut State,
    ff: &mut ForceField,
    factor: &RestrictedFactor,
    tol: f64,
    max_iter: usize,
    to_floor: bool,
) -> Result<ChordReport> {
    let mut ev = ff.evaluate(state)?;
    let mut fmax = ev.max_force();
    let mut it = 0;
    let mut reached = fmax <= tol;
    let mut stalled = false;
    while it < max_iter && !(reached && !to_floor) {
        it += 1;
        let step = factor.solve(&ev.flat_forces());
        let mut trial = state.clone();
        displace(&mut trial, &step, 1.0);
        let tev = ff.evaluate(&trial)?;
        let tf = tev.max_force();
        if !(tf < fmax) {
            stalled = true;
            break;
        }
        let improvement = fmax / tf;
        *state = trial;
        ev = tev;
        fmax = tf;
        if fmax <= tol {
            if reached && improvement < 2.0 {
                break;
            }
            reached = true;
        }
    }
    Ok(ChordReport { converged: fmax <= tol, iterations: it, max_force: fmax, evaluation: ev, stalled })
}

/// Depth of the Anderson history in [`accelerated_chord`].
pub(crate) const ANDERSON_MEMORY: usize = 6;

/// The relative residual of a chord iteration's solve H₀⁺ F where it is iterative (the
/// preconditioned route; exact on the direct routes). A chord iteration contracts the error by
/// ‖1 − H₀⁺H‖, and a step off by 10⁻³ changes that by no more than 10⁻³; the iterations stop
/// on the true forces, so they end at the same minimum. Measured on one event analysis at
/// N = 10⁴: 186 chord iterations and 471 products of H, against 193 and 1544 with solves to
/// [`crate::spectrum::CG_TOLERANCE`] (2.5 CG iterations a solve instead of 8).
pub const CHORD_SOLVE_TOLERANCE: f64 = 1e-3;

/// Chord iterations accelerated by Anderson mixing (Anderson 1965; Walker & Ni 2011): the
/// fixed-point map r ↦ r + H₀⁺ F(r) of [`chord_polish`], with each step corrected by the
/// least-squares combination of the last `ANDERSON_MEMORY` steps that best cancels the
/// chord residual. Where H differs from H₀ in a few directions (contacts that stiffen or open
/// under the step, a softening mode), plain chord iterations contract slowly along them and
/// Anderson removes them in about as many extra iterations as there are such directions.
/// A step is accepted only if it lowers ‖F‖₂ (a contact that closes under the step can raise
/// one particle's force while the state as a whole improves); otherwise the history is dropped and a plain
/// chord step is tried, and the iteration stops unconverged when that fails too. Same contract
/// as [`chord_polish`], which stays the simple reference it is tested against.
pub fn accelerated_chord(
    state: &mut State,
    ff: &mut ForceField,
    factor: &RestrictedFactor,
    tol: f64,
    max_iter: usize,
    to_floor: bool,
) -> Result<ChordReport> {
    let mut ev = ff.evaluate(state)?;
    let mut fmax = ev.max_force();
    let mut fnorm = force_norm(&ev);
    let mut reached = fmax <= tol;
    // The first chord step, where an iteration is taken at all (a budget of 0 asks for the
    // evaluation alone; on the preconditioned route a solve is a whole CG run).
    let iterate = max_iter > 0 && !(reached && !to_floor);
    let mut g = if iterate { factor.solve_to(&ev.flat_forces(), CHORD_SOLVE_TOLERANCE) } else { Vec::new() };
    let mut history: std::collections::VecDeque<(Vec<f64>, Vec<f64>)> = std::collections::VecDeque::new();
    let mut it = 0;
    let mut stalled = false;
    while it < max_iter && !(reached && !to_floor) {
        it += 1;
        let step = anderson_step(&g, &history);
        let mut trial = state.clone();
        displace(&mut trial, &step, 1.0);
        let tev = ff.evaluate(&trial)?;
        let tf = tev.max_force();
        let tn = force_norm(&tev);
        if !(tn < fnorm) {
            if history.is_empty() {
                stalled = true;
                break;
            }
            history.clear();
            continue;
        }
        let g_new = factor.solve_to(&tev.flat_forces(), CHORD_SOLVE_TOLERANCE);
        let dg: Vec<f64> = g_new.iter().zip(&g).map(|(a, b)| a - b).collect();
        history.push_back((step, dg));
        if history.len() > ANDERSON_MEMORY {
            history.pop_front();
        }
        let improvement = fmax / tf;
        *state = trial;
        ev = tev;
        fmax = tf;
        fnorm = tn;
        g = g_new;
        if fmax <= tol {
            if reached && improvement < 2.0 {
                break;
            }
            reached = true;
        }
    }
    Ok(ChordReport { converged: fmax <= tol, iterations: it, max_force: fmax, evaluation: ev, stalled })
}

/// The Anderson (type II) step from the chord step `g` and the history of (Δr, Δg) pairs:
/// γ = argmin ‖g − ΔG γ‖ (normal equations, lightly regularized), step = g − (ΔR + ΔG) γ.
fn anderson_step(g: &[f64], history: &std::collections::VecDeque<(Vec<f64>, Vec<f64>)>) -> Vec<f64> {
    let m = history.len();
    if m == 0 {
        return g.to_vec();
    }
    let dot = crate::flat::dot;
    let mut a = vec![vec![0.0; m + 1]; m];
    for i in 0..m {
        for j in 0..=i {
            let v = dot(&history[i].1, &history[j].1);
            a[i][j] = v;
            a[j][i] = v;
        }
        a[i][m] = dot(&history[i].1, g);
    }
    let trace: f64 = (0..m).map(|i| a[i][i]).sum();
    for (i, row) in a.iter_mut().enumerate() {
        row[i] += 1e-12 * trace;
    }
    // Gaussian elimination with partial pivoting on the small system.
    for c in 0..m {
        let p = (c..m).max_by(|&x, &y| a[x][c].abs().total_cmp(&a[y][c].abs())).expect("non-empty");
        a.swap(c, p);
        if a[c][c] == 0.0 {
            return g.to_vec();
        }
        for r in c + 1..m {
            let f = a[r][c] / a[c][c];
            for k in c..=m {
                a[r][k] -= f * a[c][k];
            }
        }
    }
    let mut gamma = vec![0.0; m];
    for r in (0..m).rev() {
        let s: f64 = (r + 1..m).map(|k| a[r][k] * gamma[k]).sum();
        gamma[r] = (a[r][m] - s) / a[r][r];
    }
    if gamma.iter().any(|x| !x.is_finite()) {
        return g.to_vec();
    }
    let mut step = g.to_vec();
    for (gm, (dr, dg)) in gamma.iter().zip(history) {
        step.iter_mut().zip(dr.iter().zip(dg)).for_each(|(s, (x, y))| *s -= gm * (x + y));
    }
    step
}

/// ‖F‖₂ of an evaluation.
pub(super) fn force_norm(ev: &Evaluation) -> f64 {
    ev.forces.iter().map(|f| f[0] * f[0] + f[1] * f[1]).sum::<f64>().sqrt()
}

/// The round-off of the energy at `ev`: differences of U below it are not resolved (the line
/// searches and the trust region's ratio test compare energies against it).
pub(super) fn energy_noise(ev: &Evaluation) -> f64 {
    1e-13 * (ev.energy_elastic.abs() + ev.energy_electrostatic.abs() + ev.energy_field.abs())
}

/// The Eisenstat–Walker forcing term (1996, choice 2) after ‖F‖₂ went from `before` to `after`,
/// safeguarded: it does not tighten faster than the last term `forcing` allows.
pub(super) fn next_forcing(forcing: f64, before: f64, after: f64) -> f64 {
    let ratio = after / before;
    let safeguard = if 0.9 * forcing * forcing > 0.1 { 0.9 * forcing * forcing } else { 0.0 };
    (0.9 * ratio * ratio).max(safeguard).clamp(KRYLOV_FORCING_MIN, KRYLOV_FORCING_MAX)
}

/// Most Newton iterations of [`preconditioned_newton`].
pub(crate) const KRYLOV_NEWTON_ITERATIONS: usize = 8;

/// Bounds of the forcing term of [`preconditioned_newton`]: each Newton step's CG solve stops at
/// a residual between these fractions of ‖F‖₂.
pub(crate) const KRYLOV_FORCING_MAX: f64 = 0.1;
/// See [`KRYLOV_FORCING_MAX`].
pub(crate) const KRYLOV_FORCING_MIN: f64 = 1e-4;

/// Below this max|F| \[q²/d²\] a step of [`preconditioned_newton`] is solved on the Hessian of
/// the last iterate rather than on its own. That Hessian was assembled one Newton step back,
/// where the iterates were already in Newton's quadratic range, and it still contracts the
/// residual to the tolerance in one step (at N = 10⁴ from 4·10⁻¹⁰–9·10⁻⁹), where
/// an assembly costs about as much as the whole CG solve.
pub(crate) const KRYLOV_REUSE_FORCE: f64 = 1e-6;

/// Most conjugate-gradient iterations of one Newton step in [`preconditioned_newton`].
pub(crate) const KRYLOV_CG_ITERATIONS: usize = 60;

/// What [`preconditioned_newton`] did: its [`ChordReport`] (`iterations` counts Newton steps)
/// and the conjugate-gradient iterations of all of them (one matrix-vector product with H and
/// one pair of triangular solves with the preconditioner each).
#[derive(Debug, Clone)]
pub struct KrylovReport {
    /// Newton steps, end state and whether it is a minimum, as for the chord iterations.
    pub chord: ChordReport,
    /// Conjugate-gradient iterations in all.
    pub cg_iterations: usize,
}

/// Inexact Newton with preconditioned conjugate gradients (MODEL.md, "Lagged factorization"):
/// at each iterate the Hessian H is assembled (O(N)) and H δ = F is solved on the complement
/// of the translations by CG preconditioned with `factor` (the factorization of a nearby
/// state), to a residual of η ‖F‖₂ (η, the forcing term, from 0.1 down to 10⁻⁴ as ‖F‖ falls) or a
/// tenth of `tol` per component. Where H differs from
/// the factorized Hessian in a few directions (a contact that opened or closed, a mode that
/// softened), CG removes them in about as many extra iterations, where the chord iterations
/// contract only linearly along them and stall: this replaces a refactorization (seconds at
/// N = 10⁴) by a few cheap iterations. Each step has the backtracking line search of
/// [`newton_polish`] (lower energy, or at the floor lower max|F|). It stops unconverged,
/// `stalled`, when CG meets a direction of non-positive curvature (H is not positive definite
/// there: not a minimum's basin, guarded Newton decides) or does not converge, or the line
/// search fails; the end state is then the last accepted iterate.
pub fn preconditioned_newton(
    state: &mut State,
    ff: &mut ForceField,
    factor: &RestrictedFactor,
    tol: f64,
    max_iter: usize,
) -> Result<KrylovReport> {
    let mut ev = ff.evaluate(state)?;
    let mut fmax = ev.max_force();
    let (mut it, mut cg_iterations) = (0, 0);
    let mut stalled = false;
    // The forcing term of inexact Newton (Eisenstat & Walker 1996, choice 2): loose while the
    // iterates are far from the minimum, tightening as ‖F‖ falls quadratically.
    let mut forcing = KRYLOV_FORCING_MAX;
    let mut fnorm = force_norm(&ev);
    // The Hessian of the last iterate, and whether a step on it failed, so that the next step
    // assembles its own.
    let mut held: Option<Hessian> = None;
    let mut reuse_failed = false;
    while fmax > tol && it < max_iter {
        it += 1;
        let reuse = fmax <= KRYLOV_REUSE_FORCE && held.is_some() && !reuse_failed;
        if !reuse {
            ff.list.update(state)?;
            held = Some(Hessian::assemble(state, &ff.potential, &ff.list));
        }
        let h = held.as_ref().expect("a Hessian assembled or held");
        let mut f = ev.flat_forces();
        crate::flat::project_out_translations(&mut f);
        let solved = conjugate_gradient(h, factor, &f, forcing, 0.1 * tol, KRYLOV_CG_ITERATIONS);
        cg_iterations += solved.iterations;
        let mut evaluations = 0;
        let trial = match solved.solution {
            Some(step) => newton_line_search(state, ff, &ev, fmax, &step, LINE_SEARCH_HALVINGS, &mut evaluations)?,
            None => None,
        };
        let Some((trial, tev, tf)) = trial else {
            if reuse {
                reuse_failed = true;
                continue;
            }
            stalled = true;
            break;
        };
        // A step on a held Hessian that gained less than a factor of 100 (a contact near its
        // edge, where H changes fastest) hands the next step back to a fresh assembly.
        reuse_failed = reuse && tf > 1e-2 * fmax;
        *state = trial;
        fmax = tf;
        let fnorm_new = force_norm(&tev);
        forcing = next_forcing(forcing, fnorm, fnorm_new);
        fnorm = fnorm_new;
        ev = tev;
    }
    Ok(KrylovReport {
        chord: ChordReport { converged: fmax <= tol, iterations: it, max_force: fmax, evaluation: ev, stalled },
        cg_iterations,
    })
}

/// The result of [`conjugate_gradient`].
pub struct CgSolution {
    /// x ⟂ T with H x ≈ b, or None (non-positive curvature met, or not converged).
    pub solution: Option<Vec<f64>>,
    /// Iterations taken.
    pub iterations: usize,
}

/// Preconditioned conjugate gradients for H x = b on the complement of the translations (b ⟂ T),
/// preconditioned with `preconditioner`'s H₀⁺ (its `approximate_solve`: the contact network on the
/// preconditioned route; symmetric positive definite there): stops when
/// ‖r‖₂ ≤ `rtol` ‖b‖₂ or max|r_i| ≤ `atol`. Fails (None) at a direction p with pᵀ H p ≤ 0,
/// where H is not positive definite, or after `max_iter` iterations. The loop is the crate's one
/// (`spectrum::precondition::conjugate_gradients`), with this stopping test.
pub fn conjugate_gradient(
    h: &Hessian,
    preconditioner: &RestrictedFactor,
    b: &[f64],
    rtol: f64,
    atol: f64,
    max_iter: usize,
) -> CgSolution {
    use crate::flat::norm;
    use crate::spectrum::precondition::{conjugate_gradients, CgEnd};
    let bn = norm(b);
    let converged = |r: &[f64]| norm(r) <= rtol * bn || r.iter().all(|x| x.abs() <= atol);
    let run = conjugate_gradients(h, 0.0, &|r| preconditioner.approximate_solve(r), b.to_vec(), &converged, max_iter);
    CgSolution { solution: (run.end == CgEnd::Converged).then_some(run.x), iterations: run.iterations }
}

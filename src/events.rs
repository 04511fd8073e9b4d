//! Plastic events (MODEL.md, "Plastic events"): detection, bracketing of the onset, the λ_min
//! series on the approach with the saddle-node fit λ_min = A (c_P − c)^β, the non-affine
//! displacement against Ψ_min, and the drops across the event.
//!
//! **Criterion.** A step is an event when its relaxed state is not continuously connected to
//! the previous one. On a stable branch the non-affine response to a control step δc is
//! H⁺(∂F/∂c) δc; it grows like 1/λ_min ∝ (c_P − c)^{-1/2} near the onset, but the branch itself
//! ends at c_P with a finite slope in λ and a displacement that stays bounded by
//! ~ sqrt(δc) in the soft mode: for δc ≤ 10⁻⁴ the largest per-particle non-affine move on a stable
//! step is ≲ 10⁻², while an event moves the particles of its core by O(0.1 d) whatever δc.
//! So a step is stable when a relaxation from the previous state (a) converges to a minimum
//! (λ_min > 0) and (b) moves no particle non-affinely by more than [`EVENT_DISPLACEMENT`], or
//! when guarded Newton (energy line search, positive-definite Hessian required at every
//! iterate, so it cannot cross a saddle) follows the branch from the previous minimum: that
//! covers the steps just before c_P, where the soft mode makes the move large (MODEL.md's first
//! trap: a test against the linear prediction would call them events). Where the branch ends,
//! the affinely stepped state is relaxed (the AQS path) and the step is an event when that
//! minimum moved a particle by more than the criterion. The same test, with the same limit,
//! classifies the trial steps that bracket the onset.

use crate::hessian::Hessian;
use crate::minimize::{accelerated_chord, displace, newton_polish, relax, NewtonOptions, RelaxOptions, Relaxed};
use crate::moduli::{Control, LinearResponse};
use crate::observables::{polarization, Evaluation, ForceField};
use crate::spectrum::{dot, norm, project_out_translations};
use crate::state::State;
use crate::Result;
use serde::Serialize;

/// Largest per-particle non-affine displacement [d] of a step still on a stable branch.
pub const EVENT_DISPLACEMENT: f64 = 0.02;

/// Safety limit on the per-particle non-affine move of a guarded-Newton branch step [d]. The
/// guarded Newton iteration requires a positive-definite Hessian at every iterate, so it cannot
/// cross a saddle into another basin; this limit only catches a step that jumped anyway.
pub const BRANCH_DISPLACEMENT_LIMIT: f64 = 0.2;

/// Width to which the onset is bracketed.
pub const BRACKET_TOLERANCE: f64 = 1e-13;

/// Widest bracket the ghost resolution may impose (field events): half the 1e-9 to which an
/// onset is to be known.
pub const GHOST_LIMITED_BRACKET: f64 = 5e-10;

/// Number of points of the λ_min series on the approach.
pub const SERIES_POINTS: usize = 18;

/// Closest distance to the onset of the λ_min series.
pub const SERIES_CLOSEST: f64 = 1e-11;

/// The settings of event detection and analysis (recorded in a run's `run.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct EventSettings {
    /// Largest per-particle non-affine displacement of a stable step [d].
    pub event_displacement: f64,
    /// Width to which the onset is bracketed.
    pub bracket_tolerance: f64,
    /// Points of the λ_min series on the approach (at least 5).
    pub series_points: usize,
    /// Closest distance to the onset of the series.
    pub series_closest: f64,
}

impl Default for EventSettings {
    fn default() -> Self {
        Self {
            event_displacement: EVENT_DISPLACEMENT,
            bracket_tolerance: BRACKET_TOLERANCE,
            series_points: SERIES_POINTS,
            series_closest: SERIES_CLOSEST,
        }
    }
}

/// Accelerated chord iterations allowed on the previous step's factorization in a step's
/// fast path.
pub const FAST_CHORD_ITERATIONS: usize = 20;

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
}

impl Point {
    /// Build a point from a relaxation result at `state`.
    pub fn from_relaxed(state: State, relaxed: Relaxed, ff: &mut ForceField) -> Result<Option<Point>> {
        if !relaxed.report.converged {
            return Ok(None);
        }
        let (Some(response), Some(psi)) = (relaxed.response, relaxed.psi_min) else { return Ok(None) };
        let evaluation = ff.evaluate(&state)?;
        Ok(Some(Point {
            state,
            evaluation,
            response,
            lambda_min: relaxed.report.lambda_min,
            psi_min: psi,
            iterations: relaxed.report.iterations,
        }))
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

/// max_i |u_i| of a 2N vector (NaN if any entry is NaN).
pub fn max_particle_norm(u: &[f64]) -> f64 {
    crate::spectrum::max_particle_norm(u)
}

/// u / |u|.
pub fn normalized(u: &[f64]) -> Vec<f64> {
    let n = norm(u);
    if n > 0.0 {
        u.iter().map(|x| x / n).collect()
    } else {
        u.to_vec()
    }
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
) -> Result<Option<crate::state::State>> {
    let mut s = from.state.clone();
    control.apply(&mut s, delta);
    let start = s.clone();
    if predict {
        // Toward the onset the branch bends like sqrt(c_P − c), so its tangent undershoots:
        // the predicted state stays on the minimum's side of the saddle.
        let dfdc = control.force_derivative(&from.state, &from.response.xi);
        displace(&mut s, &from.response.factor.solve(&dfdc), delta);
    }
    let chord = accelerated_chord(&mut s, ff, &from.response.factor, tol, 12, false)?;
    // The chord iterations only ask for a lower max|F|, so they could cross a saddle: a result
    // that moved particles by more than `trust` is re-done by guarded Newton.
    let trusted =
        chord.converged && max_particle_norm(&nonaffine_displacement(&from.state, &s, control, delta)) <= trust;
    if !trusted {
        s = start;
        let opts =
            NewtonOptions { tol, max_iter: 60, to_floor: false, allow_indefinite: false, end_at_factorized: false };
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
/// `from`'s factorization, then the factorization, λ_min and Ψ_min at the new state. None when
/// the chord does not converge or the new state is not stable.
fn fast_step(from: &Point, ff: &mut ForceField, control: Control, delta: f64, tol: f64) -> Result<Option<Point>> {
    let mut s = from.state.clone();
    control.apply(&mut s, delta);
    let dfdc = control.force_derivative(&from.state, &from.response.xi);
    displace(&mut s, &from.response.factor.solve(&dfdc), delta);
    let mut chord = accelerated_chord(&mut s, ff, &from.response.factor, tol, FAST_CHORD_ITERATIONS, false)?;
    if !chord.converged {
        // The previous Hessian no longer describes the step (a contact closed or opened):
        // refactorize once where the chord stalled and continue (a Shamanskii-type update).
        ff.list.update(&s)?;
        let Ok(refreshed) =
            crate::spectrum::RestrictedFactor::new(&crate::hessian::Hessian::assemble(&s, &ff.potential, &ff.list))
        else {
            return Ok(None);
        };
        let more = accelerated_chord(&mut s, ff, &refreshed, tol, FAST_CHORD_ITERATIONS, false)?;
        chord = crate::minimize::ChordReport { iterations: chord.iterations + more.iterations, ..more };
        if !chord.converged {
            return Ok(None);
        }
    }
    let Ok(response) = LinearResponse::new(&s, ff) else { return Ok(None) };
    let mut mode = response.factor.lowest_modes(1, Some(&from.psi_min), 1e-10)?;
    let lambda_min = mode.values[0];
    if !(lambda_min > 0.0) {
        return Ok(None);
    }
    let psi_min = mode.vectors.remove(0);
    Ok(Some(Point {
        state: s,
        evaluation: chord.evaluation,
        response,
        lambda_min,
        psi_min,
        iterations: chord.iterations,
    }))
}

/// A regular protocol step from `from`: the control changes by `delta`; the fast path
/// (predictor, accelerated chord, [`fast_step`]) finds the minimum on most steps; where it fails
/// or the step moved a particle by more than the criterion, the branch is followed by guarded
/// Newton from the affinely stepped state ([`branch_step`]); where that fails too, the affinely
/// stepped state is relaxed without predictor (the AQS path) and the step is an event if that
/// minimum lies farther than the criterion from the previous one (otherwise the branch simply
/// continued where guarded Newton could not follow it).
pub fn regular_step(
    from: &Point,
    ff: &mut ForceField,
    control: Control,
    delta: f64,
    opts: &RelaxOptions,
    events: &EventSettings,
) -> Result<Step> {
    if let Some(p) = fast_step(from, ff, control, delta, opts.tol)? {
        let max_nonaffine = max_particle_norm(&nonaffine_displacement(&from.state, &p.state, control, delta));
        if max_nonaffine <= events.event_displacement {
            return Ok(Step { max_nonaffine, point: p, event: false });
        }
    }
    if let Some(p) = branch_step(from, ff, control, delta, opts.tol, events.event_displacement)? {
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
    Ok(Step { max_nonaffine, point: p, event: max_nonaffine > events.event_displacement })
}

/// The analysis of one plastic event (the `events.json` record, without file names).
#[derive(Debug, Clone, Serialize)]
pub struct EventAnalysis {
    /// Protocol step that ended at the event.
    pub step: usize,
    /// The control parameter.
    pub control: Control,
    /// Onset c_P: the midpoint of the final bracket.
    pub onset: f64,
    /// [last stable, first unstable] control values.
    pub bracket: [f64; 2],
    /// Fitted exponent β of λ_min = A (c_P − c)^β (1 + c′ (c_P − c)^{1/2}), see [`fit_saddle_node`].
    pub exponent: f64,
    /// Fitted prefactor A.
    pub prefactor: f64,
    /// Error of β: the least-squares standard error and, in quadrature, half the change of β
    /// when c_P is moved to either end of the bracket.
    pub exponent_error: f64,
    /// β of the plain power law ln λ = ln A + β ln D on the same points (no correction term).
    pub exponent_plain: f64,
    /// [closest, farthest] distance c_P − c of the points used in the fit.
    pub fit_range: [f64; 2],
    /// (c, λ_min) on the approach, ascending in c.
    pub lambda_series: Vec<[f64; 2]>,
    /// |u·Ψ_min| for the last stable step of the approach series (closest to the onset).
    pub overlap: f64,
    /// |u·Ψ_min| for the last regular protocol step before the event.
    pub overlap_regular_step: f64,
    /// |û·Ψ_min| for the displacement from the last stable state to the relaxed state after the
    /// event (at the same control, within the bracket).
    pub overlap_across_event: f64,
    /// σ^xy(before) − σ^xy(after) at the onset [q²/d³].
    pub stress_drop: f64,
    /// U(before) − U(after) at the onset [q²/d].
    pub energy_drop: f64,
    /// P(after) − P(before) [q/d].
    pub polarization_jump: [f64; 2],
    /// Trials (relaxations at a control value) used to bracket the onset.
    pub bracketing_trials: usize,
    /// max_i |u_i| of the non-affine displacement across the event (last stable state to the
    /// post-event minimum at the first unstable value) [d]: the size of the rearrangement, above
    /// the event criterion for a genuine event.
    pub displacement_across_event: f64,
    /// The non-affine displacement u of the overlap (normalized, 2N).
    #[serde(skip)]
    pub u: Vec<f64>,
    /// Ψ_min at the last stable state of the approach (2N).
    #[serde(skip)]
    pub psi: Vec<f64>,
    /// The last stable state of the approach.
    #[serde(skip)]
    pub state: Option<State>,
}

/// Least squares of ln λ = ln A + β ln D: (β, A, standard error of β).
pub fn fit_power_law(points: &[(f64, f64)]) -> (f64, f64, f64) {
    let n = points.len() as f64;
    let xs: Vec<f64> = points.iter().map(|p| p.0.ln()).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.1.ln()).collect();
    let mx = xs.iter().sum::<f64>() / n;
    let my = ys.iter().sum::<f64>() / n;
    let sxx: f64 = xs.iter().map(|x| (x - mx) * (x - mx)).sum();
    let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let beta = sxy / sxx;
    let a = (my - beta * mx).exp();
    let resid: f64 = xs.iter().zip(&ys).map(|(x, y)| (y - (my + beta * (x - mx))).powi(2)).sum();
    let se = if points.len() > 2 { (resid / (n - 2.0) / sxx).sqrt() } else { f64::NAN };
    (beta, a, se)
}

/// Least squares of ln λ = ln A + β ln D + c D^{1/2}: the saddle-node normal form
/// U = −b(D) x + a x³/3 + e x⁴/4 gives λ = 2 sqrt(ab) (1 + O(D^{1/2})), so the leading
/// correction to the √ law is this term. Returns (β, A, c, standard error of β).
pub fn fit_saddle_node(points: &[(f64, f64)]) -> (f64, f64, f64, f64) {
    let m = points.len();
    if m < 4 {
        let (b, a, se) = fit_power_law(points);
        return (b, a, 0.0, se);
    }
    // Normal equations of the 3-parameter linear model in (ln A, β, c).
    let rows: Vec<[f64; 3]> = points.iter().map(|p| [1.0, p.0.ln(), p.0.sqrt()]).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.1.ln()).collect();
    let mut ata = faer::Mat::<f64>::zeros(3, 3);
    let mut aty = faer::Mat::<f64>::zeros(3, 1);
    for (r, y) in rows.iter().zip(&ys) {
        for i in 0..3 {
            aty[(i, 0)] += r[i] * y;
            for j in 0..3 {
                ata[(i, j)] += r[i] * r[j];
            }
        }
    }
    use faer::linalg::solvers::{DenseSolveCore, Solve};
    let lu = ata.partial_piv_lu();
    let mut sol = aty.clone();
    lu.solve_in_place(&mut sol);
    let (ln_a, beta, c) = (sol[(0, 0)], sol[(1, 0)], sol[(2, 0)]);
    let resid: f64 = rows.iter().zip(&ys).map(|(r, y)| (y - ln_a - beta * r[1] - c * r[2]).powi(2)).sum();
    let sigma2 = resid / (m as f64 - 3.0);
    let inv = lu.inverse();
    let se = (sigma2 * inv[(1, 1)]).max(0.0).sqrt();
    (beta, ln_a.exp(), c, se)
}

/// A bracketing trial from the stable point `base` to the control value `c`: the branch is
/// followed with the predictor and, since just past the onset the ghost of the saddle-node has
/// forces ~ (c − c_P)|∂F/∂c| that can be below `tol` (for a field step |∂F/∂c| = |q_i| = 1),
/// the state counts as stable only if guarded Newton also polishes it to the f64 floor with a
/// positive-definite Hessian; then its factorization, λ_min and Ψ_min make it a point.
fn bracket_trial(
    base: &Point,
    ff: &mut ForceField,
    control: Control,
    c: f64,
    tol: f64,
    limit: f64,
) -> Result<Option<Point>> {
    let dc = c - control.value(&base.state);
    let Some(mut s) = follow_branch(base, ff, control, dc, tol, true, limit)? else { return Ok(None) };
    // The step criterion of the protocol: a trial that moved particles by more than `limit`
    // crossed the event (trial steps are never longer than the protocol's).
    if max_particle_norm(&nonaffine_displacement(&base.state, &s, control, dc)) > limit {
        return Ok(None);
    }
    let opts = NewtonOptions { tol, max_iter: 6, to_floor: true, allow_indefinite: false, end_at_factorized: true };
    let factorized = match newton_polish(&mut s, ff, &opts) {
        Ok(r) if r.converged => r.final_factor,
        _ => return Ok(None),
    };
    match factorized {
        // The polish ended at a state it had factorized (positive definite): reuse it.
        Some((h, f)) => {
            let response = LinearResponse::from_factorized(&s, ff, h, f)?;
            point_with(s, response, base, ff)
        }
        None => point_at(s, base, ff),
    }
}

/// The point at the relaxed state `s` (reached from `base`): factorization (None if not
/// positive definite), λ_min and Ψ_min warm-started from `base`'s.
fn point_at(s: State, base: &Point, ff: &mut ForceField) -> Result<Option<Point>> {
    let Ok(response) = LinearResponse::new(&s, ff) else { return Ok(None) };
    point_with(s, response, base, ff)
}

/// [`point_at`] with the factorized response at `s` already at hand.
fn point_with(s: State, response: LinearResponse, base: &Point, ff: &mut ForceField) -> Result<Option<Point>> {
    let mut mode = response.factor.lowest_modes(1, Some(&base.psi_min), 1e-10)?;
    if !(mode.values[0] > 0.0) {
        return Ok(None);
    }
    let evaluation = ff.evaluate(&s)?;
    Ok(Some(Point {
        state: s,
        evaluation,
        response,
        lambda_min: mode.values[0],
        psi_min: mode.vectors.remove(0),
        iterations: 0,
    }))
}

/// A point of the λ_min series at control value `c` (below the bracketed onset, where the
/// minimum exists): predictor and accelerated chord iterations on `base`'s factorization to the
/// f64 floor (close to the onset δr ~ F/λ_min, so the residual force matters), guarded Newton
/// where the chord stalls.
fn series_point(
    base: &Point,
    ff: &mut ForceField,
    control: Control,
    c: f64,
    tol: f64,
    limit: f64,
) -> Result<Option<Point>> {
    let dc = c - control.value(&base.state);
    for predict in [true, false] {
        let mut s = base.state.clone();
        control.apply(&mut s, dc);
        if predict {
            let dfdc = control.force_derivative(&base.state, &base.response.xi);
            displace(&mut s, &base.response.factor.solve(&dfdc), dc);
        }
        let chord = accelerated_chord(&mut s, ff, &base.response.factor, tol, 40, true)?;
        if !chord.converged {
            let opts =
                NewtonOptions { tol, max_iter: 30, to_floor: true, allow_indefinite: false, end_at_factorized: false };
            if !matches!(newton_polish(&mut s, ff, &opts), Ok(r) if r.converged) {
                continue;
            }
        }
        if max_particle_norm(&nonaffine_displacement(&base.state, &s, control, dc)) > limit {
            continue;
        }
        if let Some(p) = point_at(s, base, ff)? {
            return Ok(Some(p));
        }
    }
    Ok(None)
}

/// dλ_min/dc along the branch at the stable point `p`. By first-order perturbation theory
/// λ′ = Ψᵀ (dH/dc) Ψ, with dH/dc the total derivative along the branch's tangent
/// dr/dc = H⁺ ∂F/∂c (the predictor's direction). It is taken by central differences of the
/// Rayleigh quotient Ψᵀ H Ψ at (r ± ε dr/dc, c ± ε): H along that straight line is smooth
/// (the √ singularity is in the branch r(c), not in H), so ε only has to be small against the
/// scale of the contacts; it moves no particle by more than 1e-5 d.
pub fn lambda_slope(p: &Point, ff: &mut ForceField, control: Control) -> Result<f64> {
    let tangent = p.response.factor.solve(&control.force_derivative(&p.state, &p.response.xi));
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

/// The onset from one stable point of the branch, its λ_min and λ′ = dλ_min/dc: with
/// λ = A (c_P − c)^{1/2}, λ′ = −λ / (2 (c_P − c)), so c_P = c + λ / (2 |λ′|), with a relative
/// error O((c_P − c)^{1/2}) from the next term of the normal form. None where λ does not fall
/// toward larger c.
fn local_onset(c: f64, lambda: f64, slope: f64) -> Option<f64> {
    (slope < 0.0 && lambda > 0.0).then(|| c + lambda / (2.0 * -slope))
}

/// The onset c_P extrapolated from stable points (c, λ_min) of the branch, ascending in c.
/// Near a saddle-node the control is an analytic function of λ_min along the branch with no
/// linear term, c = c_P + c₂ λ² + c₃ λ³ + O(λ⁴) (the branch is a parabola in the soft-mode
/// amplitude, to which λ is proportional), so the polynomial through the points in the basis
/// {1, λ², λ³} gives c_P at λ = 0 with an error ~ (c_P − c)² for three points and
/// ~ (c_P − c)^{3/2} for two (then it is the secant of λ² ≈ A² (c_P − c)). Returns the
/// three-point estimate (the two-point one where there are only two points) and the two-point
/// estimate; None where λ does not decrease toward the onset.
fn extrapolate_onset(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    let n = points.len();
    if n < 2 {
        return None;
    }
    let (c1, l1) = points[n - 2];
    let (c2, l2) = points[n - 1];
    if !(c2 > c1 && l1 > l2 && l2 > 0.0) {
        return None;
    }
    let (q1, q2) = (l1 * l1, l2 * l2);
    let two = c2 + q2 * (c2 - c1) / (q1 - q2);
    let three = if n >= 3 && points[n - 3].0 < c1 && points[n - 3].1 > l1 {
        let (c0, l0) = points[n - 3];
        // Solve c_k − c2 = (c_P − c2) + a x_k² + b x_k³, x = λ/λ₀, by Cramer's rule.
        let det3 = |m: [[f64; 3]; 3]| {
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        };
        let rows = [(c0, l0), (c1, l1), (c2, l2)];
        let m = rows.map(|(_, l)| [1.0, (l / l0).powi(2), (l / l0).powi(3)]);
        let d = det3(m);
        let mut mc = m;
        for (row, (c, _)) in mc.iter_mut().zip(rows) {
            row[0] = c - c2;
        }
        let e = c2 + det3(mc) / d;
        (d != 0.0 && e.is_finite()).then_some(e)
    } else {
        None
    };
    Some((three.unwrap_or(two), two))
}

/// Analyse the event of a regular step from `last` (the last stable protocol state, reached
/// from `prev` by `delta`) to `after` (relaxed after the event at last + delta).
///
/// 1. The onset is bracketed to `bracket_tolerance` ([`BRACKET_TOLERANCE`]): each trial goes
///    from the highest stable point a few uncertainties short of the predicted c_P, and a
///    trial that fails becomes the new upper end. The prediction is [`local_onset`] from λ_min
///    and [`lambda_slope`] at that point (its error gauged from the previous point's
///    prediction), checked against the extrapolation of c(λ_min) through the last stable
///    points ([`extrapolate_onset`]); bisection where neither lies inside the bracket. Because
///    the prediction's relative error shrinks like (c_P − c)^{1/2}, the distance to the onset
///    shrinks superlinearly: a bracket of 1e-4 → 1e-13 typically takes 7–15 trials instead of
///    ~30 bisections.
/// 2. The λ_min series on the approach: the stable points of step 1 plus points at
///    geometrically spaced distances from c_P (from `prev` down to
///    max(`series_closest`, 20 × bracket)), each stepped from the closest stable point below.
/// 3. The saddle-node fit on the points closest to the onset, u of the last stable step against
///    Ψ_min, and the drops across the event.
#[allow(clippy::too_many_arguments)]
pub fn analyse_event(
    step: usize,
    prev: &Point,
    last: &Point,
    after: &Point,
    ff: &mut ForceField,
    control: Control,
    delta: f64,
    tol: f64,
    events: &EventSettings,
) -> Result<EventAnalysis> {
    let series_points = events.series_points.max(5);
    let bracket_tolerance = events.bracket_tolerance;
    let value = |p: &Point| control.value(&p.state);
    // Stable points known on the branch, each with the index of the point it was stepped from.
    let mut points: Vec<(Point, Option<usize>)> = Vec::new();
    if value(prev) < value(last) {
        points.push((prev.clone(), None));
    }
    points.push((last.clone(), points.len().checked_sub(1)));
    let mut lo_idx = points.len() - 1;
    // dλ_min/dc at the points, computed where a point becomes the lower end.
    let mut slopes: Vec<Option<f64>> = Vec::new();
    // The lower end and local onset estimate of the last trial that had one.
    let mut previous_local: Option<(f64, f64)> = None;
    let mut hi = value(last) + delta;
    let mut trials = 0;
    // Fraction of the extrapolated distance c_P − lo kept as a safety margin by two-point
    // extrapolations (doubled after a failed trial).
    let mut margin = 0.3f64;
    // How close to the onset a trial can still be told from the saddle-node's ghost. Past c_P by
    // μ the force along Ψ_min never falls below μ s, s = |Ψ_min · ∂F/∂c|: a ghost state has
    // max_i |F_i| ~ μ s max_i |Ψ_i|, and for a field control (∂F/∂E = q, |q_i| = 1) that stays
    // below `tol` over a few 1e-10, where trials were seen to pass for minima (λ_min frozen from
    // trial to trial). The bracket is not narrowed below that resolution for a field. Under
    // shear the ghost's Newton iterates turn indefinite and fail the trial, down to the requested
    // tolerance (the fitted exponents stay at ½ to 1e-3 with 1e-13 brackets, and drift when the
    // bracket is widened to this estimate), so the requested tolerance applies.
    let resolution = |p: &Point| -> f64 {
        if control == Control::StrainXy {
            return 0.0;
        }
        let dfdc = control.force_derivative(&p.state, &p.response.xi);
        let sensitivity = dot(&p.psi_min, &dfdc).abs() * max_particle_norm(&p.psi_min);
        if sensitivity > 0.0 {
            tol / sensitivity
        } else {
            f64::INFINITY
        }
    };
    // Judged at the current lower end, the stable point closest to the onset, where Ψ_min is the
    // mode that softens (farther back it can be another mode).
    let tolerance_at = |p: &Point| bracket_tolerance.max(resolution(p).min(GHOST_LIMITED_BRACKET));
    loop {
        let bracket_tolerance = tolerance_at(&points[lo_idx].0);
        if hi - value(&points[lo_idx].0) <= bracket_tolerance || trials >= 80 {
            break;
        }
        trials += 1;
        let lo = value(&points[lo_idx].0);
        let width = hi - lo;
        // The chain of stable points leading to lo (each stepped from the one before).
        let mut chain = vec![lo_idx];
        while chain.len() < 3 {
            match points[*chain.last().expect("non-empty")].1 {
                Some(i) => chain.push(i),
                None => break,
            }
        }
        let known: Vec<(f64, f64)> =
            chain.iter().rev().map(|&i| (value(&points[i].0), points[i].0.lambda_min)).collect();
        slopes.resize(points.len(), None);
        if slopes[lo_idx].is_none() {
            slopes[lo_idx] = Some(lambda_slope(&points[lo_idx].0, ff, control)?);
        }
        let inside = |e: f64| e > lo && e < hi;
        // The local estimate from λ_min and its slope at lo: it needs no earlier point, so it
        // holds where the chain's points lie outside the √ regime (or belong to another mode).
        let local =
            slopes[lo_idx].and_then(|slope| local_onset(lo, points[lo_idx].0.lambda_min, slope)).filter(|&e| inside(e));
        // The chain's extrapolation: three points where that falls inside the bracket, else the
        // secant of λ² (farther from the onset the cubic term is not yet small and the
        // three-point polynomial can run off).
        let chain_estimate = extrapolate_onset(&known).and_then(|(three, two)| {
            if inside(three) && known.len() >= 3 {
                Some(three)
            } else {
                Some(two).filter(|&e| inside(e))
            }
        });
        // The local estimate's relative error scales like (c_P − c)^{1/2}: gauge it by how far
        // the estimate from the previous lower end was from this one (the better of the two).
        let local_error = match (local, previous_local) {
            (Some(e), Some((lo0, e0))) if lo0 < lo && e0 > lo0 => {
                let r0 = (e0 - e).abs() / (e0 - lo0);
                Some(r0 * ((e - lo) / (e0 - lo0)).sqrt() * (e - lo))
            }
            _ => None,
        };
        if let Some(e) = local {
            previous_local = Some((lo, e));
        }
        let estimate = match (local, chain_estimate) {
            (Some(e), other) => Some((e, other, local_error)),
            (None, Some(e)) => Some((e, None, None)),
            (None, None) => None,
        };
        let target = match estimate {
            Some((e, other, local_error)) => {
                let d = e - lo;
                // Stay short of the estimate by a few times its uncertainty: its distance to
                // the chain's extrapolation or its own error scaled from the last lower end,
                // whichever is smaller, or a fixed fraction where there is neither.
                let spread = match (other, local_error) {
                    (Some(e2), Some(err)) => 3.0 * (e - e2).abs().min(err),
                    (Some(e2), None) => 3.0 * (e - e2).abs(),
                    (None, Some(err)) => 3.0 * err,
                    (None, None) => margin * d,
                };
                if d < 0.5 * bracket_tolerance {
                    lo + 0.9 * bracket_tolerance
                } else {
                    (e - spread.clamp(1e-3 * d, 0.5 * d)).max(lo + 0.5 * bracket_tolerance)
                }
            }
            None => lo + 0.5 * width,
        };
        // Never a trial at either end of the bracket (an estimate's target is already at least
        // half a tolerance above lo).
        let floor = if estimate.is_some() { 0.0 } else { 1e-3 * width };
        let target = target.clamp(lo + floor, hi - 1e-3 * width);
        let base = &points[lo_idx].0;
        let outcome = bracket_trial(base, ff, control, target, tol, events.event_displacement)?;
        match outcome {
            Some(p) => {
                points.push((p, Some(lo_idx)));
                lo_idx = points.len() - 1;
            }
            None => {
                hi = target;
                margin = (margin * 2.0).min(0.5);
            }
        }
    }
    let lo = value(&points[lo_idx].0);
    let onset = 0.5 * (lo + hi);
    // 2. The series: distances from the onset, geometrically spaced.
    let c_prev = value(prev);
    let d0 = onset - c_prev;
    let closest = events.series_closest.max(5.0 * (hi - lo)).min(0.5 * d0);
    let ratio = (closest / d0).powf(1.0 / (series_points - 1) as f64);
    for k in 1..series_points {
        let target = onset - d0 * ratio.powi(k as i32);
        // Skip a target that a known point already covers (within a third of the spacing).
        let covered = points.iter().any(|(p, _)| {
            let d = onset - value(p);
            d > 0.0 && (d.ln() - (onset - target).ln()).abs() < (1.0 / ratio).ln() / 3.0
        });
        if covered {
            continue;
        }
        let Some(base_idx) = (0..points.len())
            .filter(|&i| value(&points[i].0) < target)
            .max_by(|&a, &b| value(&points[a].0).total_cmp(&value(&points[b].0)))
        else {
            continue;
        };
        if let Some(p) = series_point(&points[base_idx].0, ff, control, target, tol, events.event_displacement)? {
            points.push((p, Some(base_idx)));
        }
    }
    let mut series: Vec<[f64; 2]> = points.iter().map(|(p, _)| [value(p), p.lambda_min]).collect();
    series.sort_by(|a, b| a[0].total_cmp(&b[0]));
    series.dedup_by(|a, b| a[0] == b[0]);
    // 3. Saddle-node fit on the points closest to the onset (the √ law is asymptotic).
    // Points closer to the onset than `closest` (5 bracket widths) are reported but not fitted:
    // there the bracket's width is a sizeable part of c_P − c.
    let dist: Vec<(f64, f64)> =
        series.iter().map(|p| (onset - p[0], p[1])).filter(|p| p.0 >= 0.999 * closest).collect();
    let near_limit = 1e-9f64.max(200.0 * (hi - lo));
    let mut near: Vec<(f64, f64)> = dist.iter().copied().filter(|p| p.0 <= near_limit).collect();
    if near.len() < 5 {
        let mut sorted = dist.clone();
        sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
        near = sorted.into_iter().take(5).collect();
    }
    let (exponent, prefactor, _correction, stat_error) = fit_saddle_node(&near);
    let (exponent_plain, _, _) = fit_power_law(&near);
    // The onset is known only within the bracket: refit with c_P at either end and add half the
    // spread of β (a systematic error) to the statistical one in quadrature.
    let shifted = |c_p: f64| -> Vec<(f64, f64)> { near.iter().map(|p| (p.0 + (c_p - onset), p.1)).collect() };
    let (b_lo, _, _, _) = fit_saddle_node(&shifted(lo));
    let (b_hi, _, _, _) = fit_saddle_node(&shifted(hi));
    let exponent_error = (stat_error.powi(2) + (0.5 * (b_hi - b_lo)).powi(2)).sqrt();
    let fit_range = [
        near.iter().map(|p| p.0).fold(f64::INFINITY, crate::spectrum::min_or_nan),
        crate::spectrum::max_propagating_nan(near.iter().map(|p| p.0)),
    ];
    // 4. u of the last stable step (into the point closest to the onset) against Ψ_min there.
    let (u, overlap, psi, closest_state) = {
        let (cur, from) = &points[lo_idx];
        match from {
            Some(b) => {
                let b = &points[*b].0;
                let dc = value(cur) - value(b);
                let u = normalized(&nonaffine_displacement(&b.state, &cur.state, control, dc));
                let o = dot(&u, &cur.psi_min).abs();
                (u, o, cur.psi_min.clone(), cur.state.clone())
            }
            None => (vec![0.0; 2 * cur.state.n()], f64::NAN, cur.psi_min.clone(), cur.state.clone()),
        }
    };
    let u_reg = normalized(&nonaffine_displacement(&prev.state, &last.state, control, delta));
    let overlap_regular_step = dot(&u_reg, &last.psi_min).abs();
    // 5. Across the event: the post-event minimum brought back to the first unstable value.
    let lo_point = &points[lo_idx].0;
    let back = hi - value(after);
    let after_hi = branch_step(after, ff, control, back, tol, events.event_displacement)?;
    let after_ref: &Point = after_hi.as_ref().unwrap_or(after);
    let dc = value(after_ref) - lo;
    let across_raw = nonaffine_displacement(&lo_point.state, &after_ref.state, control, dc);
    let displacement_across_event = max_particle_norm(&across_raw);
    let across = normalized(&across_raw);
    let overlap_across_event = dot(&across, &lo_point.psi_min).abs();
    let (p0, p1) = (polarization(&lo_point.state), polarization(&after_ref.state));
    Ok(EventAnalysis {
        step,
        control,
        onset,
        bracket: [lo, hi],
        exponent,
        prefactor,
        exponent_error,
        exponent_plain,
        fit_range,
        lambda_series: series,
        overlap,
        overlap_regular_step,
        overlap_across_event,
        stress_drop: lo_point.evaluation.stress()[1] - after_ref.evaluation.stress()[1],
        energy_drop: lo_point.evaluation.energy_total() - after_ref.evaluation.energy_total(),
        polarization_jump: [p1[0] - p0[0], p1[1] - p0[1]],
        bracketing_trials: trials,
        displacement_across_event,
        psi,
        state: Some(closest_state),
        u,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saddle_node_fit_recovers_exponent_with_correction() {
        let pts: Vec<(f64, f64)> = (0..8)
            .map(|k| {
                let d = 1e-11 * 3f64.powi(k);
                (d, 2.0 * d.sqrt() * (1.0 + 300.0 * d.sqrt()))
            })
            .collect();
        let (b, a, c, _) = fit_saddle_node(&pts);
        // ln(1 + x) ≈ x − x²/2: the model is exact to O(D), so β is recovered to ~1e-4.
        assert!(
            (b - 0.5).abs() < 1e-3 && (a / 2.0 - 1.0).abs() < 1e-2 && (c / 300.0 - 1.0).abs() < 0.05,
            "{b} {a} {c}"
        );
    }

    #[test]
    fn power_law_fit_recovers_exponent() {
        let pts: Vec<(f64, f64)> = (0..10)
            .map(|k| {
                let d = 1e-8 * 2f64.powi(k);
                (d, 3.0 * d.powf(0.5))
            })
            .collect();
        let (b, a, se) = fit_power_law(&pts);
        assert!((b - 0.5).abs() < 1e-12 && (a - 3.0).abs() < 1e-9 && se < 1e-10);
    }

    #[test]
    fn local_onset_is_exact_for_the_square_root_law() {
        // λ = A (c_P − c)^{1/2}: λ′ = −A / (2 (c_P − c)^{1/2}), and the estimate is c_P itself.
        let (c_p, a) = (0.0123, 7.5);
        for c in [0.0, 0.012, 0.0122999] {
            let d: f64 = c_p - c;
            let e = local_onset(c, a * d.sqrt(), -a / (2.0 * d.sqrt())).unwrap();
            assert!((e - c_p).abs() < 1e-15, "{e}");
        }
        // λ rising toward larger c: no onset ahead.
        assert!(local_onset(0.0, 1.0, 0.5).is_none());
    }

    #[test]
    fn onset_extrapolation_is_exact_for_the_normal_form_and_converges_for_two_points() {
        // c = c_P + a λ² + b λ³ exactly: three points give c_P to rounding.
        let (c_p, a, b) = (0.0123, -2e-5, 3e-6);
        let at = |l: f64| (c_p + a * l * l + b * l * l * l, l);
        let pts = [at(0.9), at(0.5), at(0.2)];
        let (three, two) = extrapolate_onset(&pts).unwrap();
        assert!((three - c_p).abs() < 1e-17, "{three}");
        // The two-point secant of λ² is off by ~ b λ³, which shrinks toward the onset.
        let err = |l1: f64, l2: f64| (extrapolate_onset(&[at(l1), at(l2)]).unwrap().0 - c_p).abs();
        assert!(err(0.4, 0.2) > 3.0 * err(0.04, 0.02) && err(0.04, 0.02) > 3.0 * err(0.004, 0.002));
        assert!((two - c_p).abs() > (three - c_p).abs());
        // λ rising toward larger c: no saddle-node ahead.
        assert!(extrapolate_onset(&[at(0.2), (c_p + 1e-6, 0.5)]).is_none());
    }
}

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
//! So a step is stable when the relaxation from the previous state (a) converges to a minimum
//! (λ_min > 0) and (b) no particle moves non-affinely by more than [`EVENT_DISPLACEMENT`];
//! a relaxation that went through the predictor and failed (b) is re-done from the previous
//! state without predictor by guarded Newton (energy line search, positive-definite Hessian
//! required), which follows the branch while it exists (MODEL.md's first trap: a test against
//! the linear prediction would call the steps just before c_P events). The same test classifies
//! the trial steps of the bisection.

use crate::minimize::{displace, newton_polish, relax, NewtonOptions, Relaxed, RelaxOptions, Warm};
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

/// Number of points of the λ_min series on the approach.
pub const SERIES_POINTS: usize = 18;

/// Closest distance to the onset of the λ_min series.
pub const SERIES_CLOSEST: f64 = 1e-11;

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

/// max_i |u_i| of a 2N vector.
pub fn max_particle_norm(u: &[f64]) -> f64 {
    u.chunks(2).map(|c| (c[0] * c[0] + c[1] * c[1]).sqrt()).fold(0.0, f64::max)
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

fn stable_point(ff: &mut ForceField, state: State, relaxed: Relaxed, from: &State, control: Control, delta: f64) -> Result<Option<Point>> {
    if !relaxed.report.converged {
        return Ok(None);
    }
    let u = nonaffine_displacement(from, &state, control, delta);
    if max_particle_norm(&u) > EVENT_DISPLACEMENT {
        return Ok(None);
    }
    Point::from_relaxed(state, relaxed, ff)
}

/// Follow the stable branch from `from` by `delta`: the relaxed state, or None when the branch
/// does not continue. Chord iterations on `from`'s factorization first (cheap, and safe because
/// they only accept steps that lower max|F|), then guarded Newton (energy line search,
/// positive-definite Hessian required at every iterate) from the affinely stepped state
/// without predictor, which follows the branch while it exists and fails when it has ended.
fn follow_branch(
    from: &Point,
    ff: &mut ForceField,
    control: Control,
    delta: f64,
    tol: f64,
    predict: bool,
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
    let chord = crate::minimize::chord_polish(&mut s, ff, &from.response.factor, tol, 12, false)?;
    if !chord.converged {
        s = start;
        let opts = NewtonOptions { tol, max_iter: 60, to_floor: false, allow_indefinite: false };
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
/// λ_min > 0 and Ψ_min (warm-started from `from`'s).
pub fn branch_step(from: &Point, ff: &mut ForceField, control: Control, delta: f64, tol: f64) -> Result<Option<Point>> {
    branch_step_with(from, ff, control, delta, tol, false, false)
}

/// [`branch_step`], optionally starting from the linear-response prediction (used on the
/// approach series, where λ_min > 0 is verified at every point).
/// With `to_floor`, the state is then polished by Newton to the f64 floor.
pub fn branch_step_with(
    from: &Point,
    ff: &mut ForceField,
    control: Control,
    delta: f64,
    tol: f64,
    predict: bool,
    to_floor: bool,
) -> Result<Option<Point>> {
    let Some(mut s) = follow_branch(from, ff, control, delta, tol, predict)? else { return Ok(None) };
    if to_floor {
        let mut polished = s.clone();
        let opts = NewtonOptions { tol, max_iter: 8, to_floor: true, allow_indefinite: false };
        if matches!(newton_polish(&mut polished, ff, &opts), Ok(r) if r.converged) {
            s = polished;
        }
    }
    let Ok(response) = LinearResponse::new(&s, ff) else { return Ok(None) };
    let mode = response.factor.lowest_modes(1, Some(&from.psi_min), 1e-10)?;
    if !(mode.values[0] > 0.0) {
        return Ok(None);
    }
    let evaluation = ff.evaluate(&s)?;
    let psi = mode.vectors.into_iter().next().expect("one mode");
    Ok(Some(Point { state: s, evaluation, response, lambda_min: mode.values[0], psi_min: psi, iterations: 0 }))
}

/// A regular protocol step from `from`: the control changes by `delta`, the linear-response
/// predictor moves the particles, the fast relaxation (chord on the previous factorization,
/// Newton, fallbacks) finds the minimum; classified by the criterion in the module doc.
/// At an event the returned point is the minimum reached by relaxing the affinely stepped
/// state without predictor (the AQS path).
pub fn regular_step(from: &Point, ff: &mut ForceField, control: Control, delta: f64, opts: &RelaxOptions) -> Result<Step> {
    let mut s = from.state.clone();
    control.apply(&mut s, delta);
    let affine = s.clone();
    let dfdc = control.force_derivative(&from.state, &from.response.xi);
    let pred = from.response.factor.solve(&dfdc);
    displace(&mut s, &pred, delta);
    let relaxed = relax(&mut s, ff, opts, Some(Warm { response: &from.response, psi_min: Some(&from.psi_min) }))?;
    let iterations = relaxed.report.iterations;
    if let Some(mut p) = stable_point(ff, s, relaxed, &from.state, control, delta)? {
        p.iterations = iterations;
        let u = nonaffine_displacement(&from.state, &p.state, control, delta);
        return Ok(Step { max_nonaffine: max_particle_norm(&u), point: p, event: false });
    }
    if let Some(p) = branch_step(from, ff, control, delta, opts.tol)? {
        let u = nonaffine_displacement(&from.state, &p.state, control, delta);
        return Ok(Step { max_nonaffine: max_particle_norm(&u), point: p, event: false });
    }
    // The branch has ended: relax the affinely stepped state (no predictor) to the new minimum.
    let mut s = affine;
    let relaxed = relax(&mut s, ff, opts, None)?;
    relaxed.report.ensure_converged()?;
    let iterations = relaxed.report.iterations;
    let mut p = Point::from_relaxed(s, relaxed, ff)?
        .ok_or_else(|| crate::Error::NotConverged("relaxation after a plastic event".into()))?;
    p.iterations = iterations;
    let u = nonaffine_displacement(&from.state, &p.state, control, delta);
    Ok(Step { max_nonaffine: max_particle_norm(&u), point: p, event: true })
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
    /// Bisection steps used.
    pub bisections: usize,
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

/// Analyse the event of a regular step from `last` (the last stable protocol state, reached
/// from `prev` by `delta`) to `after` (relaxed after the event at last + delta).
pub fn analyse_event(
    step: usize,
    prev: &Point,
    last: &Point,
    after: &Point,
    ff: &mut ForceField,
    control: Control,
    delta: f64,
    tol: f64,
) -> Result<EventAnalysis> {
    // 1. Bisection of the onset from the last stable state. A trial only needs to know whether
    //    the branch reaches `mid`; steps go from the last stable trial, whose factorization the
    //    chord iterations reuse (refreshed every few accepted trials).
    let c_last = control.value(&last.state);
    let (mut lo, mut hi) = (c_last, c_last + delta);
    let mut bisections = 0;
    let mut base = last.clone();
    let mut lo_state = last.state.clone();
    while (hi - lo).abs() > BRACKET_TOLERANCE {
        bisections += 1;
        let mid = 0.5 * (lo + hi);
        // Just past the onset the ghost of the saddle-node has forces ~ (c − c_P)|∂F/∂c|, which
        // can be below `tol` (for a field step |∂F/∂c| = |q_i| = 1): a trial counts as stable only
        // if guarded Newton also polishes it to the f64 floor with a positive-definite Hessian.
        let trial = follow_branch(&base, ff, control, mid - control.value(&base.state), tol, false)?.and_then(|mut s| {
            let opts = NewtonOptions { tol, max_iter: 6, to_floor: true, allow_indefinite: false };
            match newton_polish(&mut s, ff, &opts) {
                Ok(r) if r.converged => {
                    let h = crate::hessian::Hessian::assemble(&s, &ff.potential, &ff.list);
                    crate::spectrum::RestrictedFactor::new(&h).ok().map(|_| s)
                }
                _ => None,
            }
        });
        match trial {
            Some(s) => {
                lo = mid;
                lo_state = s;
                // Re-base on the new stable state when it has moved far along the control.
                if (mid - control.value(&base.state)).abs() > 4.0 * (hi - lo).abs() {
                    if let Ok(response) = LinearResponse::new(&lo_state, ff) {
                        let evaluation = ff.evaluate(&lo_state)?;
                        base = Point { state: lo_state.clone(), evaluation, response, lambda_min: f64::NAN, psi_min: base.psi_min.clone(), iterations: 0 };
                    }
                }
            }
            None => hi = mid,
        }
    }
    let onset = 0.5 * (lo + hi);
    let lo_point = match branch_step(&base, ff, control, lo - control.value(&base.state), tol)? {
        Some(p) => p,
        None => {
            // The last stable trial itself, made a point.
            let response = LinearResponse::new(&lo_state, ff)?;
            let mode = response.factor.lowest_modes(1, Some(&last.psi_min), 1e-10)?;
            let evaluation = ff.evaluate(&lo_state)?;
            Point { state: lo_state, evaluation, response, lambda_min: mode.values[0], psi_min: mode.vectors[0].clone(), iterations: 0 }
        }
    };
    // 2. λ_min series on the approach, geometrically closer to the onset, from `prev`.
    let d0 = onset - control.value(&prev.state);
    let closest = SERIES_CLOSEST.max(20.0 * (hi - lo).abs()).min(0.5 * d0);
    let ratio = (closest / d0).powf(1.0 / (SERIES_POINTS - 1) as f64);
    let mut series: Vec<[f64; 2]> = vec![[control.value(&prev.state), prev.lambda_min]];
    let mut cur = prev.clone();
    let mut before_cur: Option<Point> = None;
    for k in 1..SERIES_POINTS {
        let target = onset - d0 * ratio.powi(k as i32);
        let dc = target - control.value(&cur.state);
        // Close to the onset the soft mode makes positions (and λ_min) sensitive to the residual
        // force (δx ~ F/λ): polish those points to the f64 floor.
        let close = onset - target < 1e-7;
        // The predictor's undershoot is guaranteed only close to the onset; far from it (e.g.
        // right after a previous event) retry from the affinely stepped state.
        let next = match branch_step_with(&cur, ff, control, dc, tol, true, close)? {
            Some(p) => Some(p),
            None => branch_step_with(&cur, ff, control, dc, tol, false, close)?,
        };
        match next {
            Some(p) => {
                series.push([control.value(&p.state), p.lambda_min]);
                before_cur = Some(std::mem::replace(&mut cur, p));
            }
            None => break,
        }
    }
    // 3. Saddle-node fit on the points closest to the onset (the √ law is asymptotic).
    let dist: Vec<(f64, f64)> = series.iter().map(|p| (onset - p[0], p[1])).filter(|p| p.0 > 0.0).collect();
    let mut near: Vec<(f64, f64)> = dist.iter().copied().filter(|p| p.0 <= 1e-9).collect();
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
        near.iter().map(|p| p.0).fold(f64::INFINITY, f64::min),
        near.iter().map(|p| p.0).fold(0.0, f64::max),
    ];
    // 4. u of the last stable step of the approach against Ψ_min after that step.
    let (u, overlap) = match &before_cur {
        Some(b) => {
            let dc = control.value(&cur.state) - control.value(&b.state);
            let u = normalized(&nonaffine_displacement(&b.state, &cur.state, control, dc));
            let o = dot(&u, &cur.psi_min).abs();
            (u, o)
        }
        None => (vec![0.0; 2 * cur.state.n()], f64::NAN),
    };
    let u_reg = normalized(&nonaffine_displacement(&prev.state, &last.state, control, delta));
    let overlap_regular_step = dot(&u_reg, &last.psi_min).abs();
    // 5. Across the event: the post-event minimum brought back to the first unstable value.
    let back = hi - control.value(&after.state);
    let after_hi = branch_step(after, ff, control, back, tol)?;
    let after_ref: &Point = after_hi.as_ref().unwrap_or(after);
    let dc = control.value(&after_ref.state) - lo;
    let across = normalized(&nonaffine_displacement(&lo_point.state, &after_ref.state, control, dc));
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
        bisections,
        psi: cur.psi_min.clone(),
        state: Some(cur.state.clone()),
        u,
    })
}


#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saddle_node_fit_recovers_exponent_with_correction() {
        let pts: Vec<(f64, f64)> = (0..8).map(|k| {
            let d = 1e-11 * 3f64.powi(k);
            (d, 2.0 * d.sqrt() * (1.0 + 300.0 * d.sqrt()))
        }).collect();
        let (b, a, c, _) = fit_saddle_node(&pts);
        // ln(1 + x) ≈ x − x²/2: the model is exact to O(D), so β is recovered to ~1e-4.
        assert!((b - 0.5).abs() < 1e-3 && (a / 2.0 - 1.0).abs() < 1e-2 && (c / 300.0 - 1.0).abs() < 0.05, "{b} {a} {c}");
    }

    #[test]
    fn power_law_fit_recovers_exponent() {
        let pts: Vec<(f64, f64)> = (0..10).map(|k| {
            let d = 1e-8 * 2f64.powi(k);
            (d, 3.0 * d.powf(0.5))
        }).collect();
        let (b, a, se) = fit_power_law(&pts);
        assert!((b - 0.5).abs() < 1e-12 && (a - 3.0).abs() < 1e-9 && se < 1e-10);
    }
}

//! Trust-region Newton–CG (Steihaug–Toint) preconditioned by the contact network: a Newton
//! minimizer that needs no factor of H and no definite H (MODEL.md, "The preconditioned route").
//!
//! Past a plastic event the affinely stepped state sits where H has a negative direction (the
//! ghost of the vanished minimum), and shifted Newton (Levenberg–Marquardt) needs a definite
//! H + μ1: on the preconditioned route each shift is a Davidson check, and where that check does
//! not converge the direct sparse factor of H + μ1 stood in (a 179 s relaxation and a 1.4 GB peak
//! at N = 10⁴). Here each iteration minimizes the quadratic model
//! m(s) = −Fᵀs + ½ sᵀHs within ‖s‖_P ≤ Δ by conjugate gradients preconditioned with P = P_c + σ1
//! (`spectrum::precondition::truncated_conjugate_gradients`): a direction of negative curvature
//! takes the step to the region's boundary along it, which is the descent that the ghost needs.
//! The step is kept where the energy falls by at least a tenth of what the model predicts, and
//! Δ follows the ratio (Nocedal & Wright, *Numerical Optimization*, Alg. 4.1 and 7.2).

use super::force_floor;
use super::newton::{energy_noise, next_forcing};
use crate::flat::{displace, dot, max_particle_norm, norm, project_out_translations};
use crate::hessian::Hessian;
use crate::observables::{Evaluation, ForceField};
use crate::spectrum::precondition::{
    truncated_conjugate_gradients, CgEnd, ContactPreconditioner, EXTRA_SHIFT_GROWTH, FIRST_EXTRA_SHIFT,
};
use crate::state::State;
use crate::Result;
use serde::Serialize;

/// A step is kept where the actual decrease of U is at least this fraction of the model's.
const ACCEPT_RATIO: f64 = 0.1;

/// Below this ratio of actual to predicted decrease the radius shrinks to a quarter of the step.
const SHRINK_RATIO: f64 = 0.25;

/// Above this ratio, with the step on the boundary, the radius doubles.
const GROW_RATIO: f64 = 0.75;

/// Most conjugate-gradient iterations of one trust-region step. With P_c a solve to 10⁻¹⁰ takes
/// 6–15 iterations; more means the preconditioner misses H (a shift too large), and the step
/// is taken where CG stands (its model decrease is still a descent).
const CG_ITERATIONS: usize = 100;

/// Consecutive rejected steps after which the iteration stops: the radius is then 4⁻³⁰ of the
/// last accepted step's, below what the positions resolve.
const MAX_REJECTIONS: usize = 30;

/// The largest displacement of one particle in one step \[d\]: a trial that moves a particle
/// farther is scaled back to it. Far from a minimum (a freshly compressed packing) the first
/// models predict steps across several contacts; the radius would find this out only by
/// rejections.
const MAX_DISPLACEMENT: f64 = 0.2;

/// The largest shift of the contact network tried before the preconditioner is given up
/// [q²/d⁴] (the first and the growth are `ContactPreconditioner::definite`'s). A trust-region
/// step needs only a positive definite preconditioner, however poor: CG then takes more
/// iterations, and each step is still a descent.
const MAX_SHIFT: f64 = 1e8;

/// Settings of [`trust_region_newton`].
#[derive(Debug, Clone, Copy)]
pub struct TrustRegionOptions {
    /// Force tolerance: max_i |F_i| ≤ tol [q²/d²].
    pub tol: f64,
    /// Most trust-region iterations: trial steps, each one force evaluation (an accepted one
    /// also a Hessian assembly and a factor of P_c + σ1 at the new iterate).
    pub max_iter: usize,
    /// Accept a state above `tol` but within its force floor ([`force_floor`]) where no step
    /// improves any more.
    pub accept_force_floor: bool,
}

/// What [`trust_region_newton`] did.
#[derive(Debug, Clone, Serialize)]
pub struct TrustRegionReport {
    /// max|F| ≤ tol, or within the force floor (`force_floor`).
    pub converged: bool,
    /// Trust-region iterations (trial steps, each one force evaluation).
    pub iterations: usize,
    /// Hessian assemblies (one per accepted iterate; a rejected step keeps its model).
    pub assemblies: usize,
    /// Steps rejected by the ratio test.
    pub rejected: usize,
    /// Conjugate-gradient iterations in all (products with H).
    pub cg_iterations: usize,
    /// Steps that ended on the boundary along a direction of negative curvature.
    pub negative_curvature_steps: usize,
    /// The largest shift σ the contact network needed to be positive definite (0: none).
    pub largest_shift: f64,
    /// Force evaluations.
    pub force_evaluations: usize,
    /// Final max|F|.
    pub max_force: f64,
    /// Where the minimum was accepted above `tol` within the force floor: that floor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub force_floor: Option<f64>,
    /// The final evaluation.
    #[serde(skip)]
    pub evaluation: Option<Evaluation>,
}

/// The model's decrease −m(s) = Fᵀs − ½ sᵀHs for the step `s` (forces `f`, projected).
fn predicted_decrease(h: &Hessian, f: &[f64], s: &[f64]) -> f64 {
    let mut hs = vec![0.0; s.len()];
    h.matvec(s, &mut hs);
    project_out_translations(&mut hs);
    dot(f, s) - 0.5 * dot(s, &hs)
}

/// The decrease of U from `ev` to `tev` across the step `s`: the energies' difference where it
/// is resolved, else the trapezoidal ½ (F₀ + F₁)ᵀs, whose error is third order in s and free of
/// the cancellation of two nearly equal energies (near a minimum the decrease is ~‖F‖²/λ, far
/// below the energy's round-off).
fn actual_decrease(ev: &Evaluation, tev: &Evaluation, s: &[f64]) -> f64 {
    let difference = ev.energy_total() - tev.energy_total();
    if difference.abs() > 1e3 * energy_noise(ev) {
        return difference;
    }
    let (f0, f1) = (ev.flat_forces(), tev.flat_forces());
    0.5 * f0.iter().zip(&f1).zip(s).map(|((a, b), x)| (a + b) * x).sum::<f64>()
}

/// H at the current iterate and its preconditioner, kept across rejected steps (a rejection
/// changes only the radius).
struct Model {
    h: Hessian,
    p: ContactPreconditioner,
    /// The shift σ of P_c + σ1.
    shift: f64,
}

impl Model {
    /// H at `state` (the neighbour list brought up to date) and P_c + σ1 with the smallest
    /// shift σ from `hint` up that factorizes.
    fn at(state: &State, ff: &mut ForceField, hint: f64) -> Result<Self> {
        ff.list.update(state)?;
        let h = Hessian::assemble(state, &ff.potential, &ff.list);
        h.ensure_finite()?;
        let (p, shift) = ContactPreconditioner::definite(&h, 0.0, hint, MAX_SHIFT)?;
        Ok(Model { h, p, shift })
    }

    /// The same H with the next larger shift (its factor was not positive definite in floating
    /// point: CG met rᵀz ≤ 0).
    fn reshifted(self) -> Result<Self> {
        let hint = if self.shift == 0.0 { FIRST_EXTRA_SHIFT } else { self.shift * EXTRA_SHIFT_GROWTH };
        let (p, shift) = ContactPreconditioner::definite(&self.h, 0.0, hint, MAX_SHIFT)?;
        Ok(Model { h: self.h, p, shift })
    }
}

/// A Steihaug–Toint step of the model.
struct Step {
    /// The displacement (flat, projected).
    s: Vec<f64>,
    /// Its P-norm.
    norm: f64,
    /// The model's decrease along it.
    predicted: f64,
    /// Whether it ended on the region's boundary, and along negative curvature.
    on_boundary: bool,
    negative_curvature: bool,
    /// Its CG iterations.
    cg_iterations: usize,
}

/// The step of `model` for the projected forces `f` within the radius `delta`, its CG solve
/// stopped at a residual of `forcing` ‖f‖ or `atol` per component; None where CG found the
/// preconditioner not positive definite (rᵀz ≤ 0). A step that moves a particle farther than
/// [`MAX_DISPLACEMENT`] is scaled back to it.
fn steihaug_step(model: &Model, f: &[f64], forcing: f64, atol: f64, delta: f64) -> Option<Step> {
    let f_norm = norm(f);
    let converged = |r: &[f64]| norm(r) <= forcing * f_norm || r.iter().all(|x| x.abs() <= atol);
    let p = &model.p;
    let run = truncated_conjugate_gradients(
        &model.h,
        0.0,
        &|r| p.apply(r),
        f.to_vec(),
        &converged,
        CG_ITERATIONS,
        Some(delta),
    );
    let (on_boundary, negative_curvature) = match run.end {
        CgEnd::NonPositiveCurvature(_) => return None,
        CgEnd::Boundary { negative_curvature } => (true, negative_curvature),
        CgEnd::Converged | CgEnd::OutOfIterations => (false, false),
    };
    let mut s = run.x;
    project_out_translations(&mut s);
    let mut step_norm = run.m_norm;
    let moved = max_particle_norm(&s);
    if moved > MAX_DISPLACEMENT {
        let scale = MAX_DISPLACEMENT / moved;
        s.iter_mut().for_each(|x| *x *= scale);
        step_norm *= scale;
    }
    let predicted = predicted_decrease(&model.h, f, &s);
    Some(Step { s, norm: step_norm, predicted, on_boundary, negative_curvature, cg_iterations: run.iterations })
}

/// The radius after a step with decrease ratio `ratio` (actual over predicted) in the region
/// of radius `delta`: a quarter of the step where the model was poor, twice `delta` where it was
/// good and the step was cut by the boundary.
fn next_radius(ratio: f64, step: &Step, delta: f64) -> f64 {
    if !(ratio >= SHRINK_RATIO) {
        SHRINK_RATIO * step.norm.min(delta)
    } else if ratio > GROW_RATIO && step.on_boundary {
        2.0 * delta
    } else {
        delta
    }
}

/// Minimize U from `state` by trust-region Newton–CG preconditioned with the contact network
/// (see the module's comment). Each accepted iterate assembles H and factorizes P_c + σ1 (σ = 0
/// where P_c is positive definite); each trial is a Steihaug–Toint step within ‖s‖_P ≤ Δ, solved
/// to a relative residual set by the Eisenstat–Walker forcing term, and a rejected trial keeps
/// the model and shrinks Δ. Not converging is not an `Err`: the report says so, and `state` is
/// the last accepted iterate.
pub fn trust_region_newton(
    state: &mut State,
    ff: &mut ForceField,
    opts: &TrustRegionOptions,
) -> Result<TrustRegionReport> {
    let evaluations = ff.evaluations;
    let mut ev = ff.evaluate(state)?;
    let mut report = TrustRegionReport::start(ev.max_force());
    let mut radius: Option<f64> = None;
    let mut model: Option<Model> = None;
    let (mut hint, mut rejections) = (0.0f64, 0usize);
    let mut forcing = super::newton::KRYLOV_FORCING_MAX;
    while report.max_force > opts.tol && report.iterations < opts.max_iter {
        report.iterations += 1;
        let m = match model.take() {
            Some(m) => m,
            None => {
                report.assemblies += 1;
                let m = Model::at(state, ff, hint)?;
                report.largest_shift = report.largest_shift.max(m.shift);
                // The next iterate tries a tenth of this shift first: the network stiffens back.
                hint =
                    if m.shift >= FIRST_EXTRA_SHIFT * EXTRA_SHIFT_GROWTH { m.shift / EXTRA_SHIFT_GROWTH } else { 0.0 };
                m
            }
        };
        let mut f = ev.flat_forces();
        project_out_translations(&mut f);
        // The first radius admits the preconditioner's own Newton step, ‖P⁺F‖_P = (Fᵀ P⁺ F)^½.
        let delta = *radius.get_or_insert_with(|| dot(&f, &m.p.apply(&f)).sqrt());
        let Some(step) = steihaug_step(&m, &f, forcing, 0.1 * opts.tol, delta) else {
            model = Some(m.reshifted()?);
            continue;
        };
        report.cg_iterations += step.cg_iterations;
        let mut trial = state.clone();
        displace(&mut trial, &step.s, 1.0);
        let tev = ff.evaluate(&trial)?;
        let tf = tev.max_force();
        let ratio =
            if step.predicted > 0.0 { actual_decrease(&ev, &tev, &step.s) / step.predicted } else { f64::NEG_INFINITY };
        radius = Some(next_radius(ratio, &step, delta));
        // At the force floor a step that does not halve max|F| is round-off of the positions:
        // the state is a minimum as well as f64 can tell (MODEL.md, "The force floor").
        let floor = force_floor(state, &m.h);
        if opts.accept_force_floor && report.max_force <= floor && !(tf < 0.5 * report.max_force) {
            report.force_floor = Some(floor);
            break;
        }
        // Within the energy's round-off a step that lowers max|F| is kept too (the polish to
        // the floor, where the ratio is noise).
        let within_noise = (ev.energy_total() - tev.energy_total()).abs() <= energy_noise(&ev) && tf < report.max_force;
        if tf.is_finite() && (ratio >= ACCEPT_RATIO || within_noise) {
            report.negative_curvature_steps += usize::from(step.negative_curvature);
            forcing = next_forcing(forcing, norm(&f), norm(&tev.flat_forces()));
            (*state, ev, report.max_force, rejections) = (trial, tev, tf, 0);
            continue;
        }
        model = Some(m);
        report.rejected += 1;
        rejections += 1;
        if rejections >= MAX_REJECTIONS {
            break;
        }
    }
    report.converged = report.max_force <= opts.tol || report.force_floor.is_some();
    report.force_evaluations = ff.evaluations - evaluations;
    report.evaluation = Some(ev);
    Ok(report)
}

impl TrustRegionReport {
    /// The report before the first iteration, at max|F| = `max_force`.
    fn start(max_force: f64) -> Self {
        TrustRegionReport {
            converged: false,
            iterations: 0,
            assemblies: 0,
            rejected: 0,
            cg_iterations: 0,
            negative_curvature_steps: 0,
            largest_shift: 0.0,
            force_evaluations: 0,
            max_force,
            force_floor: None,
            evaluation: None,
        }
    }
}

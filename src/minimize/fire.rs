//! FIRE 2.0: the Fast Inertial Relaxation Engine of Bitzek, Koskinen, Gähler, Moseler, Gumbsch,
//! Phys. Rev. Lett. 97, 170201 (2006), in the revised form of Guénolé, Nöhring, Vaid, Houllé,
//! Xie, Prakash, Bitzek, Comput. Mater. Sci. 175, 109584 (2020), Algorithm 2 with the
//! semi-implicit Euler integrator, unit masses:
//!
//! - P = F·v. If P > 0 for more than N_delay steps in a row: dt ← min(f_inc dt, dt_max), α ← f_α α.
//! - If P ≤ 0: (after the first N_delay steps) dt ← max(f_dec dt, dt_min), α ← α_start;
//!   x ← x − dt v/2 (undo half the last move); v ← 0. Stop after N_P≤0,max such steps in a row.
//! - v ← v + dt F; v ← (1 − α) v + α |v| F/|F|; x ← x + dt v.
//!
//! Parameters (Guénolé et al.'s recommended set; dt in the model's time unit
//! sqrt(m d³/q²) with m = 1): dt_start = 2×10⁻³, dt_max = 10 dt_start, dt_min = 0.02 dt_start,
//! N_delay = 5, f_inc = 1.1, f_dec = 0.5, α_start = 0.25, f_α = 0.99, N_P≤0,max = 2000.
//! The scale of dt is set by the stiffest modes: at K_n = 2×10⁴ and φ = 0.9 the largest Hessian
//! eigenvalue is of order 10⁴, so the explicit integrator is stable for dt ≲ 2/sqrt(λ_max) ~ 0.02;
//! FIRE halves dt whenever the power F·v turns negative. Convergence: max_i |F_i| ≤ tol.

use crate::flat::max_particle_norm;
use crate::observables::{Evaluation, ForceField};
use crate::state::State;
use crate::Result;
use std::ops::ControlFlow;

/// Iterations between two calls of FIRE's monitor.
pub(crate) const MONITOR_EVERY: usize = 100;

/// FIRE 2.0 parameters.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct FireParams {
    /// Initial time step.
    pub dt_start: f64,
    /// Largest time step.
    pub dt_max: f64,
    /// Smallest time step.
    pub dt_min: f64,
    /// Steps with P > 0 before dt grows (and, initially, before it may shrink).
    pub n_delay: usize,
    /// Time-step growth factor.
    pub f_inc: f64,
    /// Time-step decrease factor.
    pub f_dec: f64,
    /// Initial mixing parameter.
    pub alpha_start: f64,
    /// Mixing decay factor.
    pub f_alpha: f64,
    /// Stop after this many consecutive uphill (P ≤ 0) steps.
    pub max_uphill: usize,
}

impl Default for FireParams {
    fn default() -> Self {
        Self {
            dt_start: 2e-3,
            dt_max: 2e-2,
            dt_min: 4e-5,
            n_delay: 5,
            f_inc: 1.1,
            f_dec: 0.5,
            alpha_start: 0.25,
            f_alpha: 0.99,
            max_uphill: 2000,
        }
    }
}

/// What a FIRE run did.
#[derive(Debug, Clone)]
pub struct FireReport {
    /// max|F| ≤ tol reached.
    pub converged: bool,
    /// Iterations (= force evaluations after the first).
    pub iterations: usize,
    /// Final max|F|.
    pub max_force: f64,
    /// Final evaluation.
    pub evaluation: Evaluation,
    /// The monitor stopped the run before convergence.
    pub stopped: bool,
}

/// What the generic FIRE core did.
#[derive(Debug, Clone)]
pub struct FireTrace {
    /// Iterations.
    pub iterations: usize,
    /// Whether the force criterion was met.
    pub converged: bool,
    /// Whether the monitor stopped the run.
    pub stopped: bool,
    /// Potential energy at each uphill restart (P ≤ 0, velocities zeroed): with the kinetic
    /// energy removed there, the sequence must not increase (beyond integration error).
    pub restart_energies: Vec<f64>,
}

/// FIRE 2.0 on a flat coordinate vector: `eval(x)` returns (energy, force = −∇energy),
/// `converged(force)` the stopping rule; `monitor(iteration, x, force)`, called every
/// `MONITOR_EVERY` iterations, may stop the run (`ControlFlow::Break`). The reference
/// implementation shared by [`fire`] and the tests on closed-form objectives.
pub fn fire_core(
    x: &mut [f64],
    mut eval: impl FnMut(&[f64]) -> Result<(f64, Vec<f64>)>,
    converged: impl Fn(&[f64]) -> bool,
    params: &FireParams,
    max_iter: usize,
    mut monitor: impl FnMut(usize, &[f64], &[f64]) -> ControlFlow<()>,
) -> Result<FireTrace> {
    let n = x.len();
    let mut v = vec![0.0; n];
    let mut dt = params.dt_start;
    let mut alpha = params.alpha_start;
    let (mut n_pos, mut n_neg) = (0usize, 0usize);
    let (mut energy, mut f) = eval(x)?;
    let mut it = 0;
    let mut restart_energies = Vec::new();
    let mut stopped = false;
    while !converged(&f) && it < max_iter {
        it += 1;
        let p: f64 = f.iter().zip(&v).map(|(a, b)| a * b).sum();
        if p > 0.0 {
            n_pos += 1;
            n_neg = 0;
            if n_pos > params.n_delay {
                dt = (dt * params.f_inc).min(params.dt_max);
                alpha *= params.f_alpha;
            }
        } else {
            n_pos = 0;
            n_neg += 1;
            if n_neg > params.max_uphill {
                break;
            }
            if it >= params.n_delay {
                dt = (dt * params.f_dec).max(params.dt_min);
                alpha = params.alpha_start;
            }
            for k in 0..n {
                x[k] -= 0.5 * dt * v[k];
            }
            v.iter_mut().for_each(|e| *e = 0.0);
            restart_energies.push(energy);
        }
        // Semi-implicit Euler with FIRE mixing.
        for k in 0..n {
            v[k] += dt * f[k];
        }
        let vnorm = v.iter().map(|e| e * e).sum::<f64>().sqrt();
        let fnorm = f.iter().map(|e| e * e).sum::<f64>().sqrt();
        if fnorm > 0.0 {
            let c = alpha * vnorm / fnorm;
            for k in 0..n {
                v[k] = (1.0 - alpha) * v[k] + c * f[k];
            }
        }
        for k in 0..n {
            x[k] += dt * v[k];
        }
        (energy, f) = eval(x)?;
        if it % MONITOR_EVERY == 0 && monitor(it, x, &f).is_break() {
            stopped = !converged(&f);
            break;
        }
    }
    Ok(FireTrace { iterations: it, converged: converged(&f), stopped, restart_energies })
}

/// Minimize with FIRE 2.0 until max|F| ≤ tol or `max_iter` iterations, or until
/// `stop(positions)` (asked every `MONITOR_EVERY` iterations with the flat positions) is true.
pub fn fire(
    state: &mut State,
    ff: &mut ForceField,
    params: &FireParams,
    tol: f64,
    max_iter: usize,
    mut stop: impl FnMut(&[f64]) -> bool,
) -> Result<FireReport> {
    let mut x = state.flat_positions();
    let template = state.clone();
    let trace = fire_core(
        &mut x,
        |x| {
            let mut s = template.clone();
            for (i, p) in s.positions.iter_mut().enumerate() {
                *p = [x[2 * i], x[2 * i + 1]];
            }
            let ev = ff.evaluate(&s)?;
            Ok((ev.energy_total(), ev.flat_forces()))
        },
        |f| max_particle_norm(f) <= tol,
        params,
        max_iter,
        |_, x, _| if stop(x) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) },
    )?;
    for (i, p) in state.positions.iter_mut().enumerate() {
        *p = [x[2 * i], x[2 * i + 1]];
    }
    let ev = ff.evaluate(state)?;
    Ok(FireReport {
        converged: ev.max_force() <= tol,
        iterations: trace.iterations,
        max_force: ev.max_force(),
        evaluation: ev,
        stopped: trace.stopped,
    })
}

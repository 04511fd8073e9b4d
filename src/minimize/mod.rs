//! Energy minimizers: the guarded Newton iteration with the exact Hessian (fast path and
//! polish to the f64 floor).

pub mod newton;

pub use newton::{newton_polish, NewtonOptions, NewtonReport};

/// The 2N vector of total forces of an evaluation, flattened (index 2i + α).
pub fn flat_forces(ev: &crate::observables::Evaluation) -> Vec<f64> {
    ev.forces.iter().flat_map(|f| [f[0], f[1]]).collect()
}

/// Add a 2N displacement to the tracked positions.
pub fn displace(state: &mut crate::state::State, dx: &[f64], scale: f64) {
    for (i, p) in state.positions.iter_mut().enumerate() {
        p[0] += scale * dx[2 * i];
        p[1] += scale * dx[2 * i + 1];
    }
}

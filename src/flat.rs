//! The flat 2N-vector convention (MODEL.md, "Hessian"): a vector over the particles' coordinates
//! is a `[f64]` of length 2N indexed 2i + α (α = 0 for x, 1 for y), as the Hessian's rows and
//! columns are. Displacements, forces, Ξ, the charge vectors, Ψ_min and u all live in it. The
//! two uniform translations are zero modes of H; [`project_out_translations`] removes them.
//! Every reduction propagates NaN (`max_or_nan`), so a non-finite entry is never reported as
//! a small one.

use crate::state::State;

/// Remove the uniform-translation part of a 2N vector: v −= Σ_α (v·t_α) t_α.
pub fn project_out_translations(v: &mut [f64]) {
    let n = v.len() / 2;
    let (mut sx, mut sy) = (0.0, 0.0);
    for i in 0..n {
        sx += v[2 * i];
        sy += v[2 * i + 1];
    }
    let (mx, my) = (sx / n as f64, sy / n as f64);
    for i in 0..n {
        v[2 * i] -= mx;
        v[2 * i + 1] -= my;
    }
}

/// Euclidean dot product.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Euclidean norm.
pub fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// The larger of `a` and `b`, NaN if either is NaN. `f64::max` returns the other operand when
/// one is NaN, so a fold with it reports max|F| = 0 for forces that are all NaN; every
/// reduction of the crate folds with this instead.
#[inline]
pub(crate) fn max_or_nan(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// The smaller of `a` and `b`, NaN if either is NaN (see [`max_or_nan`]).
#[inline]
pub(crate) fn min_or_nan(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.min(b)
    }
}

/// The largest of `values` (0 for none), NaN if any is NaN: see `max_or_nan`.
pub fn max_propagating_nan(values: impl IntoIterator<Item = f64>) -> f64 {
    values.into_iter().fold(0.0, max_or_nan)
}

/// max_i |v_i| over the particles of a flat 2N vector (index 2i + α), NaN if any entry is NaN.
pub fn max_particle_norm(v: &[f64]) -> f64 {
    max_propagating_nan(v.chunks(2).map(|c| (c[0] * c[0] + c[1] * c[1]).sqrt()))
}

/// Add `scale` times a 2N displacement to the tracked positions.
pub fn displace(state: &mut State, dx: &[f64], scale: f64) {
    for (i, p) in state.positions.iter_mut().enumerate() {
        p[0] += scale * dx[2 * i];
        p[1] += scale * dx[2 * i + 1];
    }
}

/// The charge vectors q_x (q_i at 2i) and q_y (q_i at 2i + 1).
pub fn charge_vectors(state: &State) -> (Vec<f64>, Vec<f64>) {
    let n = state.n();
    let (mut qx, mut qy) = (vec![0.0; 2 * n], vec![0.0; 2 * n]);
    for i in 0..n {
        qx[2 * i] = state.charges[i];
        qy[2 * i + 1] = state.charges[i];
    }
    (qx, qy)
}

/// u / |u|.
pub(crate) fn normalized(u: &[f64]) -> Vec<f64> {
    let n = norm(u);
    if n > 0.0 {
        u.iter().map(|x| x / n).collect()
    } else {
        u.to_vec()
    }
}

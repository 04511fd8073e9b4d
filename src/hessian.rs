//! The Hessian H = ∂²U/∂r∂r, the non-affine force Ξ and the Born shear modulus (MODEL.md,
//! "Hessian" and "Non-affine force and moduli"; paper Sect. "Theory").
//!
//! For a pair with d = r_j − r_i, n = d/r, the off-diagonal block is
//! H_ij^{αβ} = −[(Φ'' − Φ'/r) n^α n^β + δ^{αβ} Φ'/r] and H_ii = −Σ_{j≠i} H_ij. The field is
//! linear in positions and does not enter H. The Hessian is kept as its list of pair blocks
//! (one symmetric 2×2 block per interacting pair, plus the diagonal blocks): from it a dense
//! matrix, a sparse CSR matrix or a matrix-free product are each a few lines.
//!
//! Every function here is written once over [`PairTerm`]: the paper's potential (with either
//! Coulomb kernel) and every potential of the registry ([`crate::potential::REGISTRY`]) run
//! the same loop, with static dispatch.

use crate::neighbor::NeighborList;
use crate::potential::{Hertz, Pair, PairTerm, PairTerms};
use crate::state::State;

/// A symmetric 2×2 block [xx, xy, yy].
pub(crate) type Block = [f64; 3];

/// The Hessian as pair blocks: `pairs[k] = (i, j, H_ij)` for i < j, `diagonal[i] = H_ii`.
#[derive(Debug, Clone)]
pub struct Hessian {
    /// Number of particles.
    pub n: usize,
    /// Off-diagonal blocks H_ij (i < j) of interacting pairs.
    pub pairs: Vec<(u32, u32, Block)>,
    /// Diagonal blocks H_ii = −Σ_j H_ij.
    pub diagonal: Vec<Block>,
    /// The indices into `pairs` of the Hertz contacts, r < (d_i + d_j)/2, ascending: the
    /// pairs the contact-network preconditioner keeps (`spectrum::precondition`).
    pub contacts: Vec<u32>,
}

/// Φ, Φ', Φ'' of a pair potential at minimum-image separation d, or None at and beyond the
/// pair's cutoff (where every term vanishes).
#[inline(always)]
pub(crate) fn pair_terms<P: PairTerm + ?Sized>(pot: &P, dx: f64, dy: f64, pair: &Pair) -> Option<(f64, PairTerms)> {
    let r2 = dx * dx + dy * dy;
    let cutoff = pot.cutoff(pair);
    if r2 >= cutoff * cutoff {
        return None;
    }
    let r = r2.sqrt();
    Some((r, pot.terms(r, pair)))
}

/// Visit every pair of the list within range with its separation, distance and Φ terms.
pub fn for_each_pair<P: PairTerm + ?Sized>(
    state: &State,
    pot: &P,
    list: &NeighborList,
    mut f: impl FnMut(usize, usize, f64, f64, f64, PairTerms),
) {
    for i in 0..state.n() {
        let pi = state.positions[i];
        for &j in list.row(i) {
            let j = j as usize;
            let pj = state.positions[j];
            let (dx, dy) = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
            if let Some((r, t)) = pair_terms(pot, dx, dy, &Pair::of(&state.diameters, &state.charges, i, j)) {
                f(i, j, dx, dy, r, t);
            }
        }
    }
}

/// The off-diagonal block H_ij = −[(Φ'' − Φ'/r) n nᵀ + Φ'/r 1].
#[inline(always)]
pub(crate) fn pair_block(dx: f64, dy: f64, r: f64, t: PairTerms) -> Block {
    let a = t.d1 / r;
    let b = (t.d2 - a) / (r * r);
    [-(b * dx * dx + a), -(b * dx * dy), -(b * dy * dy + a)]
}

impl Hessian {
    /// Assemble the exact Hessian over the neighbour list (valid for `state`).
    pub fn assemble<P: PairTerm + ?Sized>(state: &State, pot: &P, list: &NeighborList) -> Self {
        let n = state.n();
        let mut pairs = Vec::with_capacity(list.n_pairs());
        let mut diagonal = vec![[0.0; 3]; n];
        let mut contacts = Vec::new();
        for_each_pair(state, pot, list, |i, j, dx, dy, r, t| {
            let b = pair_block(dx, dy, r, t);
            if r < Hertz::contact(state.diameters[i], state.diameters[j]) {
                contacts.push(pairs.len() as u32);
            }
            pairs.push((i as u32, j as u32, b));
            for k in 0..3 {
                diagonal[i][k] -= b[k];
                diagonal[j][k] -= b[k];
            }
        });
        Self { n, pairs, diagonal, contacts }
    }

    /// Dimension 2N.
    pub fn dim(&self) -> usize {
        2 * self.n
    }

    /// Refuse a Hessian with a NaN or infinite entry ([`Error::Numerical`] naming the first
    /// one): factorizations and eigensolvers need finite matrices (the dense eigensolver's
    /// iterations need not even terminate otherwise).
    pub(crate) fn ensure_finite(&self) -> crate::Result<()> {
        let bad = |b: &Block| !b.iter().all(|v| v.is_finite());
        if let Some(i) = self.diagonal.iter().position(bad) {
            return Err(crate::Error::Numerical(format!(
                "the Hessian's diagonal block of particle {i} is not finite ({:?})",
                self.diagonal[i]
            )));
        }
        if let Some(&(i, j, b)) = self.pairs.iter().find(|p| bad(&p.2)) {
            return Err(crate::Error::Numerical(format!("the Hessian block of pair ({i}, {j}) is not finite ({b:?})")));
        }
        Ok(())
    }

    /// The dense 2N × 2N matrix (index 2i + α).
    pub fn to_dense(&self) -> faer::Mat<f64> {
        let mut m = faer::Mat::<f64>::zeros(self.dim(), self.dim());
        let mut put = |i: usize, j: usize, b: &Block| {
            m[(2 * i, 2 * j)] = b[0];
            m[(2 * i, 2 * j + 1)] = b[1];
            m[(2 * i + 1, 2 * j)] = b[1];
            m[(2 * i + 1, 2 * j + 1)] = b[2];
        };
        for (i, b) in self.diagonal.iter().enumerate() {
            put(i, i, b);
        }
        for (i, j, b) in &self.pairs {
            put(*i as usize, *j as usize, b);
            put(*j as usize, *i as usize, b);
        }
        m
    }

    /// The matrix in compressed sparse rows: (row_start, columns, values), rows 2i + α,
    /// columns ascending within a row. For systems too large for dense storage.
    pub fn to_csr(&self) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
        let dim = self.dim();
        let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); dim];
        let mut put = |i: usize, j: usize, b: &Block| {
            rows[2 * i].push((2 * j, b[0]));
            rows[2 * i].push((2 * j + 1, b[1]));
            rows[2 * i + 1].push((2 * j, b[1]));
            rows[2 * i + 1].push((2 * j + 1, b[2]));
        };
        for (i, b) in self.diagonal.iter().enumerate() {
            put(i, i, b);
        }
        for (i, j, b) in &self.pairs {
            put(*i as usize, *j as usize, b);
            put(*j as usize, *i as usize, b);
        }
        let mut start = vec![0];
        let (mut cols, mut vals) = (Vec::new(), Vec::new());
        for mut r in rows {
            r.sort_unstable_by_key(|e| e.0);
            for (c, v) in r {
                cols.push(c);
                vals.push(v);
            }
            start.push(cols.len());
        }
        (start, cols, vals)
    }

    /// y = H x, matrix-free from the blocks.
    pub fn matvec(&self, x: &[f64], y: &mut [f64]) {
        for (i, b) in self.diagonal.iter().enumerate() {
            y[2 * i] = b[0] * x[2 * i] + b[1] * x[2 * i + 1];
            y[2 * i + 1] = b[1] * x[2 * i] + b[2] * x[2 * i + 1];
        }
        for &(i, j, b) in &self.pairs {
            let (i, j) = (i as usize, j as usize);
            y[2 * i] += b[0] * x[2 * j] + b[1] * x[2 * j + 1];
            y[2 * i + 1] += b[1] * x[2 * j] + b[2] * x[2 * j + 1];
            y[2 * j] += b[0] * x[2 * i] + b[1] * x[2 * i + 1];
            y[2 * j + 1] += b[1] * x[2 * i] + b[2] * x[2 * i + 1];
        }
    }
}

/// The non-affine force Ξ_i^α = ∂/∂γ (∂U_pair/∂r_i^α) under the affine shear at fixed reduced
/// coordinates (MODEL.md): Ξ_i^α = −Σ_j [(Φ'' − Φ'/r) d^x d^y d^α / r² + Φ' δ^{αx} d^y / r].
pub fn non_affine_force<P: PairTerm + ?Sized>(state: &State, pot: &P, list: &NeighborList) -> Vec<f64> {
    let mut xi = vec![0.0; 2 * state.n()];
    for_each_pair(state, pot, list, |i, j, dx, dy, r, t| {
        let a = t.d1 / r;
        let b = (t.d2 - a) / (r * r);
        let cx = b * dx * dy * dx + a * dy;
        let cy = b * dx * dy * dy;
        xi[2 * i] -= cx;
        xi[2 * i + 1] -= cy;
        xi[2 * j] += cx;
        xi[2 * j + 1] += cy;
    });
    xi
}

/// μ_Born = (1/L²) ∂²U_pair/∂γ² at fixed reduced coordinates
/// = (1/L²) Σ_{i<j} [(Φ'' − Φ'/r) (d^x d^y)²/r² + Φ' (d^y)²/r].
pub fn born_shear_modulus<P: PairTerm + ?Sized>(state: &State, pot: &P, list: &NeighborList) -> f64 {
    let mut mu = 0.0;
    for_each_pair(state, pot, list, |_, _, dx, dy, r, t| {
        let a = t.d1 / r;
        let b = (t.d2 - a) / (r * r);
        mu += b * (dx * dy) * (dx * dy) + a * dy * dy;
    });
    mu / state.cell.area()
}

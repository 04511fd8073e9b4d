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
use rayon::prelude::*;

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

/// The distance r of separation d where it is below the pair's cutoff, else None.
#[inline(always)]
fn within_cutoff<P: PairTerm + ?Sized>(pot: &P, dx: f64, dy: f64, pair: &Pair) -> Option<f64> {
    let r2 = dx * dx + dy * dy;
    let cutoff = pot.cutoff(pair);
    (r2 < cutoff * cutoff).then(|| r2.sqrt())
}

/// Visit every pair of the list within range with its separation, distance and Φ terms.
pub fn for_each_pair<P: PairTerm + ?Sized>(
    state: &State,
    pot: &P,
    list: &NeighborList,
    mut f: impl FnMut(usize, usize, f64, f64, f64, PairTerms),
) {
    for_each_pair_in_range(state, pot, list, 0, state.n(), |i, j, dx, dy, r, pair| {
        f(i, j, dx, dy, r, pot.terms(r, &pair))
    });
}

/// The pairs of the list's rows `begin..end` within their cutoff, with separation, distance and
/// the pair's parameters, the terms not yet computed.
#[inline(always)]
fn for_each_pair_in_range<P: PairTerm + ?Sized>(
    state: &State,
    pot: &P,
    list: &NeighborList,
    begin: usize,
    end: usize,
    mut f: impl FnMut(usize, usize, f64, f64, f64, Pair),
) {
    for i in begin..end {
        let pi = state.positions[i];
        for &j in list.row(i) {
            let j = j as usize;
            let pj = state.positions[j];
            let (dx, dy) = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
            let pair = Pair::of(&state.diameters, &state.charges, i, j);
            if let Some(r) = within_cutoff(pot, dx, dy, &pair) {
                f(i, j, dx, dy, r, pair);
            }
        }
    }
}

/// H_ii = −Σ_j H_ij, each sum taken in the order of `pairs`.
fn summed_diagonal(n: usize, pairs: &[(u32, u32, Block)]) -> Vec<Block> {
    let mut diagonal = vec![[0.0; 3]; n];
    for &(i, j, b) in pairs {
        for k in 0..3 {
            diagonal[i as usize][k] -= b[k];
            diagonal[j as usize][k] -= b[k];
        }
    }
    diagonal
}

/// The number of pieces the pair blocks of [`Hessian::matvec`] are split into: fixed (not the
/// thread count), so that its sums are taken in the same order on any number of threads.
const MATVEC_CHUNKS: usize = 16;

/// The off-diagonal block H_ij = −[(Φ'' − Φ'/r) n nᵀ + Φ'/r 1].
#[inline(always)]
pub(crate) fn pair_block(dx: f64, dy: f64, r: f64, t: PairTerms) -> Block {
    let a = t.d1 / r;
    let b = (t.d2 - a) / (r * r);
    [-(b * dx * dx + a), -(b * dx * dy), -(b * dy * dy + a)]
}

impl Hessian {
    /// Assemble the exact Hessian over the neighbour list (valid for `state`).
    ///
    /// The pair blocks of the list's fixed row blocks are computed in parallel and joined in
    /// row order; the diagonal is then summed serially in that order. The result is the serial
    /// loop's ([`Hessian::assemble_serial`]) bit for bit, whatever the number of threads.
    pub fn assemble<P: PairTerm + Sync + ?Sized>(state: &State, pot: &P, list: &NeighborList) -> Self {
        // Two passes over the blocks: the pairs within range each block holds, then its blocks
        // written in place into one vector. A vector joined from per-block ones costs a copy
        // and, at N = 10⁴, ~30 ms of page faults on its 60 MB, a third of the assembly.
        let counts: Vec<usize> = list
            .blocks
            .par_iter()
            .map(|&(begin, end)| {
                let mut count = 0;
                for_each_pair_in_range(state, pot, list, begin, end, |_, _, _, _, _, _| count += 1);
                count
            })
            .collect();
        let total: usize = counts.iter().sum();
        let mut pairs: Vec<(u32, u32, Block)> = Vec::with_capacity(total);
        let mut slots: Vec<&mut [std::mem::MaybeUninit<(u32, u32, Block)>]> = Vec::with_capacity(counts.len());
        let mut rest = &mut pairs.spare_capacity_mut()[..total];
        for &c in &counts {
            let (head, tail) = rest.split_at_mut(c);
            slots.push(head);
            rest = tail;
        }
        let contacts: Vec<Vec<u32>> = list
            .blocks
            .par_iter()
            .zip(slots)
            .map(|(&(begin, end), slot)| {
                let mut contacts = Vec::new();
                let mut k = 0;
                for_each_pair_in_range(state, pot, list, begin, end, |i, j, dx, dy, r, pair| {
                    if r < Hertz::contact(state.diameters[i], state.diameters[j]) {
                        contacts.push(k as u32);
                    }
                    slot[k].write((i as u32, j as u32, pair_block(dx, dy, r, pot.terms(r, &pair))));
                    k += 1;
                });
                assert_eq!(k, slot.len(), "the two passes of the Hessian assembly counted different pairs");
                contacts
            })
            .collect();
        // SAFETY: the slots partition the first `total` elements of the capacity, and every
        // slot was written in full (the assertion above).
        unsafe { pairs.set_len(total) };
        let mut offset = 0u32;
        let contacts = contacts
            .into_iter()
            .zip(&counts)
            .flat_map(|(block, &count)| {
                let base = offset;
                offset += count as u32;
                block.into_iter().map(move |c| c + base)
            })
            .collect();
        let diagonal = summed_diagonal(state.n(), &pairs);
        Self { n: state.n(), pairs, diagonal, contacts }
    }

    /// [`Hessian::assemble`] by one serial loop over the list's rows: its reference.
    pub fn assemble_serial<P: PairTerm + ?Sized>(state: &State, pot: &P, list: &NeighborList) -> Self {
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

    /// y = H x from the blocks, in parallel: the pair blocks are split into a fixed number of
    /// pieces of equal length, each piece's products summed into a vector of its own, and
    /// those added in piece order to the diagonal's, so the result is the same bits on any
    /// number of threads. (It is not [`Hessian::matvec_serial`]'s bit for bit: the order of
    /// the sums differs.)
    pub fn matvec(&self, x: &[f64], y: &mut [f64]) {
        let dim = self.dim();
        assert!(
            x.len() == dim && y.len() == dim,
            "matvec: vectors of length {} and {} for dimension {dim}",
            x.len(),
            y.len()
        );
        let piece = self.pairs.len().div_ceil(MATVEC_CHUNKS).max(1);
        let partials: Vec<Vec<f64>> = self
            .pairs
            .par_chunks(piece)
            .map(|pairs| {
                let mut part = vec![0.0; dim];
                add_pair_products(pairs, x, &mut part);
                part
            })
            .collect();
        const ROWS: usize = 4096;
        y.par_chunks_mut(2 * ROWS).enumerate().for_each(|(c, yc)| {
            let first = c * ROWS;
            for (k, yi) in yc.chunks_exact_mut(2).enumerate() {
                let i = first + k;
                let b = self.diagonal[i];
                let (x0, x1) = (x[2 * i], x[2 * i + 1]);
                yi[0] = b[0] * x0 + b[1] * x1;
                yi[1] = b[1] * x0 + b[2] * x1;
            }
            for part in &partials {
                let pc = &part[2 * first..2 * first + yc.len()];
                yc.iter_mut().zip(pc).for_each(|(a, p)| *a += p);
            }
        });
    }

    /// y = H x by one serial loop over the blocks: the reference of [`Hessian::matvec`].
    pub fn matvec_serial(&self, x: &[f64], y: &mut [f64]) {
        for (i, b) in self.diagonal.iter().enumerate() {
            y[2 * i] = b[0] * x[2 * i] + b[1] * x[2 * i + 1];
            y[2 * i + 1] = b[1] * x[2 * i] + b[2] * x[2 * i + 1];
        }
        // The per-term loop: the reference, and the bits λ's slope has always had
        // (`branch::lambda_slope`).
        for &(i, j, b) in &self.pairs {
            let (i, j) = (i as usize, j as usize);
            let (xi0, xi1, xj0, xj1) = (x[2 * i], x[2 * i + 1], x[2 * j], x[2 * j + 1]);
            y[2 * i] += b[0] * xj0 + b[1] * xj1;
            y[2 * i + 1] += b[1] * xj0 + b[2] * xj1;
            y[2 * j] += b[0] * xi0 + b[1] * xi1;
            y[2 * j + 1] += b[1] * xi0 + b[2] * xi1;
        }
    }
}

/// y += Σ over `pairs` of H_ij x_j (in row i) and H_ij x_i (in row j).
///
/// The pairs come in runs of one i (the neighbour list's rows, ~190 pairs each at N = 10⁴), so
/// row i's sum is kept in registers over its run and added to y_i once: adding each term to y_i
/// in memory made every pair wait for the previous one's store. At N = 10⁴ (2 cores, three
/// interleaved runs) the parallel product took 4.4–6.0 ms this way against 5.2–7.5 ms, and one
/// thread 7.8–11.0 ms against 10.1–12.6 ms. Whole regular steps did not show it, but an event
/// analysis at N = 10⁴ (~40 % of its time in products) took 0.90 of the time in the median of
/// four paired runs (0.82–1.01). The sums are grouped differently from
/// [`Hessian::matvec_serial`]'s, which keeps the per-term loop.
#[inline]
fn add_pair_products(pairs: &[(u32, u32, Block)], x: &[f64], y: &mut [f64]) {
    // As particles' [x, y] pairs: one bounds check per particle rather than per component.
    let (x, _) = x.as_chunks::<2>();
    let (y, _) = y.as_chunks_mut::<2>();
    let Some(&(first, _, _)) = pairs.first() else { return };
    let mut row = first as usize;
    let mut sum = [0.0f64; 2];
    let mut xi = x[row];
    for &(i, j, b) in pairs {
        let (i, j) = (i as usize, j as usize);
        if i != row {
            y[row][0] += sum[0];
            y[row][1] += sum[1];
            (row, sum, xi) = (i, [0.0; 2], x[i]);
        }
        let [xj0, xj1] = x[j];
        sum[0] += b[0] * xj0 + b[1] * xj1;
        sum[1] += b[1] * xj0 + b[2] * xj1;
        let yj = &mut y[j];
        yj[0] += b[0] * xi[0] + b[1] * xi[1];
        yj[1] += b[1] * xi[0] + b[2] * xi[1];
    }
    y[row][0] += sum[0];
    y[row][1] += sum[1];
}

/// The non-affine force Ξ_i^α = ∂/∂γ (∂U_pair/∂r_i^α) under the affine shear at fixed reduced
/// coordinates (MODEL.md): Ξ_i^α = −Σ_j [(Φ'' − Φ'/r) d^x d^y d^α / r² + Φ' δ^{αx} d^y / r].
pub fn non_affine_force<P: PairTerm + ?Sized>(state: &State, pot: &P, list: &NeighborList) -> Vec<f64> {
    shear_response(state, pot, list).0
}

/// μ_Born = (1/L²) ∂²U_pair/∂γ² at fixed reduced coordinates
/// = (1/L²) Σ_{i<j} [(Φ'' − Φ'/r) (d^x d^y)²/r² + Φ' (d^y)²/r].
pub fn born_shear_modulus<P: PairTerm + ?Sized>(state: &State, pot: &P, list: &NeighborList) -> f64 {
    shear_response(state, pot, list).1
}

/// Ξ and μ_Born in one pass over the pairs: each of them summed in the same order as alone, so
/// with the same bits, for one evaluation of the pair terms instead of two.
pub fn shear_response<P: PairTerm + ?Sized>(state: &State, pot: &P, list: &NeighborList) -> (Vec<f64>, f64) {
    let mut xi = vec![0.0; 2 * state.n()];
    let mut mu = 0.0;
    for_each_pair(state, pot, list, |i, j, dx, dy, r, t| {
        let a = t.d1 / r;
        let b = (t.d2 - a) / (r * r);
        let cx = b * dx * dy * dx + a * dy;
        let cy = b * dx * dy * dy;
        xi[2 * i] -= cx;
        xi[2 * i + 1] -= cy;
        xi[2 * j] += cx;
        xi[2 * j + 1] += cy;
        mu += b * (dx * dy) * (dx * dy) + a * dy * dy;
    });
    (xi, mu / state.cell.area())
}

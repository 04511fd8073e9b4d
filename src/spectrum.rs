//! The spectrum of the Hessian on the complement of the two uniform translations, and H⁺ there
//! (MODEL.md, "Hessian": λ_min and Ψ_min are those of H restricted to the subspace orthogonal to
//! the translations; H⁺ is the inverse of H on that subspace).
//!
//! Both use one device: H' = H + c (t_x t_xᵀ + t_y t_yᵀ) with the unit translation vectors t and
//! c above the whole spectrum (a Gershgorin bound). Since H t = 0, H' has H's eigenpairs on the
//! complement and moves the two zero modes to c, so H' is positive definite exactly when the
//! state is mechanically stable, and H'^{-1} v = H⁺ v for v ⟂ t.
//!
//! Two routes to the lowest modes, tested against each other: the dense symmetric
//! eigendecomposition of H' (faer), and shift-invert Lanczos on the Cholesky factor of H'
//! (the path the protocols call every step; it needs only a few triangular solves).
//!
//! A third route factorizes no part of H at all ([`precondition`]): H⁺ by conjugate gradients
//! preconditioned with the Cholesky factor of H's contact network P, whose spectrum P⁻¹H lies
//! within a few per cent of 1 at the paper's parameters, and λ_min by Davidson's method on the
//! same preconditioner. It is [`LinearAlgebra::Preconditioned`], tested against the others.

use crate::flat::dot;
use crate::flat::max_propagating_nan;
use crate::flat::norm;
use crate::flat::project_out_translations;
use crate::hessian::Hessian;
use crate::neighbor::NeighborList;
use crate::sparse::{BlockPattern, LinearAlgebra, SparseAnalysis, SymbolicCache};
use crate::{Error, Result};
use faer::Mat;
use std::sync::{Arc, Mutex, OnceLock};

pub mod precondition;
use precondition::{shifted_cg, ContactPreconditioner};

/// The parallel split of every dense factorization, triangular solve and eigendecomposition
/// here: two ways, whatever the size of the rayon pool. faer's default split follows the pool's
/// thread count, and a different split sums in a different order, so results would change in
/// the last bits with `--threads`. Fixed at the call, it holds for every caller of the library
/// (the program, the tests, bindings), with no process-wide setting.
pub(crate) fn dense_parallelism() -> faer::Par {
    faer::Par::rayon(2)
}

/// Eigenvalues (ascending) and eigenvectors (columns) of the symmetric matrix whose lower
/// triangle is `m`'s, with the split of [`dense_parallelism`].
fn symmetric_eigen(m: faer::MatRef<'_, f64>) -> std::result::Result<(Vec<f64>, Mat<f64>), faer::linalg::evd::EvdError> {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::evd;
    let n = m.nrows();
    let par = dense_parallelism();
    let mut u = Mat::<f64>::zeros(n, n);
    let mut s = faer::diag::Diag::<f64>::zeros(n);
    let mut buf =
        MemBuffer::new(evd::self_adjoint_evd_scratch::<f64>(n, evd::ComputeEigenvectors::Yes, par, Default::default()));
    evd::self_adjoint_evd(m, s.as_mut(), Some(u.as_mut()), par, MemStack::new(&mut buf), Default::default())?;
    Ok((s.column_vector().iter().copied().collect(), u))
}

/// A Gershgorin upper bound on the Hessian's spectrum: max_row Σ_col |H_row,col|.
pub(crate) fn gershgorin_bound(h: &Hessian) -> f64 {
    let mut rows = vec![0.0f64; h.dim()];
    for (i, b) in h.diagonal.iter().enumerate() {
        rows[2 * i] += b[0].abs() + b[1].abs();
        rows[2 * i + 1] += b[1].abs() + b[2].abs();
    }
    for &(i, j, b) in &h.pairs {
        let (i, j) = (i as usize, j as usize);
        for k in [i, j] {
            rows[2 * k] += b[0].abs() + b[1].abs();
            rows[2 * k + 1] += b[1].abs() + b[2].abs();
        }
    }
    max_propagating_nan(rows)
}

/// The shift c of H' = H + c T Tᵀ: above the whole spectrum of H (twice a Gershgorin bound, + 1).
fn translation_shift(h: &Hessian) -> f64 {
    2.0 * gershgorin_bound(h) + 1.0
}

/// H' = H + c T Tᵀ as a dense matrix, with the shift c it used.
pub(crate) fn shifted_dense(h: &Hessian) -> (Mat<f64>, f64) {
    let mut m = h.to_dense();
    let c = translation_shift(h);
    let n = h.n;
    // t_x = (1, 0, 1, 0, …)/√N: c t_x t_xᵀ adds c/N to every (x, x) entry, likewise for y.
    let add = c / n as f64;
    for i in 0..n {
        for j in 0..n {
            m[(2 * i, 2 * j)] += add;
            m[(2 * i + 1, 2 * j + 1)] += add;
        }
    }
    (m, c)
}

/// Eigenpairs of the restricted Hessian, ascending.
#[derive(Debug, Clone)]
pub struct Modes {
    /// Eigenvalues λ_1 ≤ λ_2 ≤ … [q²/d³].
    pub values: Vec<f64>,
    /// Unit eigenvectors (2N each), sign fixed so the largest-magnitude component is positive.
    pub vectors: Vec<Vec<f64>>,
}

fn fix_sign(v: &mut [f64]) {
    let k = (0..v.len()).max_by(|&a, &b| v[a].abs().total_cmp(&v[b].abs())).unwrap_or(0);
    if v[k] < 0.0 {
        v.iter_mut().for_each(|x| *x = -*x);
    }
}

/// All eigenpairs of H on the translation complement by the dense eigensolver (the reference).
/// Returns the `k` lowest (all 2N − 2 if `k` is larger).
pub fn dense_modes(h: &Hessian, k: usize) -> Result<Modes> {
    // The dense eigensolver's QR iterations need not terminate on NaN or infinite entries.
    h.ensure_finite()?;
    let (m, _) = shifted_dense(h);
    let (s, u) = symmetric_eigen(m.as_ref()).map_err(|e| Error::Numerical(format!("dense eigensolver: {e:?}")))?;
    let dim = h.dim();
    // The two translations sit at c, above the spectrum: the lowest 2N − 2 are the complement's.
    let k = k.min(dim - 2);
    let mut values = Vec::with_capacity(k);
    let mut vectors = Vec::with_capacity(k);
    for col in 0..k {
        values.push(s[col]);
        let mut v: Vec<f64> = (0..dim).map(|r| u[(r, col)]).collect();
        fix_sign(&mut v);
        vectors.push(v);
    }
    Ok(Modes { values, vectors })
}

/// The most vectors shift-invert Lanczos ([`RestrictedFactor::lowest_modes`]) builds for the
/// `k` lowest modes of a restricted H of dimension `dim` (2N): 8k + 120, at most 2N − 2.
pub(crate) fn lanczos_basis(k: usize, dim: usize) -> usize {
    (dim - 2).min(k.saturating_mul(8).saturating_add(120))
}

/// Whether the `k` lowest modes of a restricted H of dimension `dim` (2N) are better taken
/// from the dense eigendecomposition ([`dense_modes`]) than by Lanczos: where `k` is at least a
/// sixteenth of the 2N − 2 modes. Measured on one thread (`inspect --modes K`, the whole dense
/// decomposition against Lanczos): at N = 1000 the decomposition takes 0.96 s, Lanczos 0.78 s
/// for K = 100 and 1.17 s for K = 130 (the share 1/16 is K = 125); at N = 200 it takes 14 ms,
/// Lanczos about as much near K = 20 (1/16: K = 25). Lanczos's basis of 8K + 120 vectors
/// ([`lanczos_basis`]) then spans half the space or more, and where it nears the whole space
/// its residual test no longer converges (N = 100: K ≥ 130 of 198 failed), while the dense
/// decomposition gives every mode. K = 1, λ_min as the protocols take it, stays on Lanczos
/// from N = 9 on.
pub(crate) fn dense_modes_preferred(k: usize, dim: usize) -> bool {
    k.saturating_mul(16) >= dim.saturating_sub(2)
}

/// The tolerance of every eigensolve of the restricted H (shift-invert Lanczos,
/// [`RestrictedFactor::lowest_modes`], and preconditioned Davidson,
/// [`lowest_mode_preconditioned`]): the bound on the Ritz residual relative to θ. The eigenvalue
/// error goes as tol² (1e-20 relative, far below rounding), so λ_min is as exact as double
/// precision allows; the vector error goes as tol over the relative gap, so Ψ_min, which warm-starts
/// the next step's eigensolve and enters dλ_min/dc as Ψᵀ (dH/dc) Ψ, is accurate to ~1e-10 where
/// the gap is of order λ_min, the level of the default force tolerance of every minimization.
pub(crate) const EIGEN_TOLERANCE: f64 = 1e-10;

/// How the restricted Hessian is factorized and its lowest modes taken: the linear-algebra
/// route, the sparse route's cache of symbolic analyses, and the eigensolver tolerance. Passed
/// to everything that factorizes or takes modes (minimizers, linear responses, branch
/// following, the event analysis, moduli); the physics (potential and neighbour list) is the
/// [`crate::observables::ForceField`]'s. Clones share the cache.
///
/// The choice of route is dispatched here alone ([`Solver::factorize`],
/// `Solver::recipe`, [`Solver::restricted_modes`]), so that another route is one more arm
/// of `Solver::route_at`'s match.
#[derive(Debug, Clone)]
pub struct Solver {
    /// The linear algebra that factorizes the restricted Hessian (`auto` by default).
    pub route: LinearAlgebra,
    /// The tolerance of every eigensolve (`EIGEN_TOLERANCE` by default).
    pub eigen_tolerance: f64,
    /// Symbolic analyses of the sparse route, keyed on the neighbour list's pattern.
    pub symbolic: SymbolicCache,
}

impl Default for Solver {
    fn default() -> Self {
        Self::new(LinearAlgebra::default())
    }
}

/// The route a factorization takes at a given N ([`Solver::route_at`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Route {
    /// The dense Cholesky of H' + μ1.
    Dense,
    /// The sparse Cholesky of the pinned or shifted operator.
    Sparse,
    /// Conjugate gradients on H + μ1 preconditioned by the contact network's factor.
    Preconditioned,
}

impl Solver {
    /// A solver on `route`, with the default eigensolver tolerance and an empty cache.
    pub fn new(route: LinearAlgebra) -> Self {
        Self { route, eigen_tolerance: EIGEN_TOLERANCE, symbolic: SymbolicCache::default() }
    }

    /// The route at N particles: `auto` resolved by [`LinearAlgebra::resolved`].
    fn route_at(&self, n: usize) -> Route {
        match self.route.resolved(n) {
            LinearAlgebra::Sparse => Route::Sparse,
            LinearAlgebra::Preconditioned => Route::Preconditioned,
            // `resolved` never gives `auto`.
            LinearAlgebra::Dense | LinearAlgebra::Auto => Route::Dense,
        }
    }

    /// Whether N particles are factorized on the sparse route (its costs set the minimizers'
    /// policy).
    pub(crate) fn uses_sparse(&self, n: usize) -> bool {
        self.route_at(n) == Route::Sparse
    }

    /// Whether N particles take the preconditioned route (no factor of H: relaxations through
    /// indefinite states go by trust-region Newton–CG there).
    pub(crate) fn uses_preconditioned(&self, n: usize) -> bool {
        self.route_at(n) == Route::Preconditioned
    }

    /// The factorization of H + μ1 on this solver's route for N, the sparse one reusing the
    /// symbolic analysis of `list`'s pattern from the cache. `h` is normally assembled over
    /// `list`; where it is not (the list was rebuilt since), the sparse route analyses `h`'s
    /// own pattern, uncached.
    pub fn factorize(&self, h: &Hessian, mu: f64, list: &NeighborList) -> Result<RestrictedFactor> {
        match self.route_at(h.n) {
            Route::Preconditioned => {
                RestrictedFactor::preconditioned(Arc::new(h.clone()), mu, self.eigen_tolerance, None)
            }
            Route::Dense | Route::Sparse => self.factorize_direct(h, mu, list),
        }
    }

    /// The direct routes' factorization of H + μ1 (the dense one below the sparse route's N).
    fn factorize_direct(&self, h: &Hessian, mu: f64, list: &NeighborList) -> Result<RestrictedFactor> {
        match self.route_at(h.n) {
            Route::Sparse => RestrictedFactor::sparse(h, mu, Some((list, &self.symbolic))),
            Route::Dense | Route::Preconditioned => RestrictedFactor::with_diagonal_shift(h, mu),
        }
    }

    /// [`Solver::factorize`] of a shared Hessian at a state near one whose lowest mode is
    /// `start` (where one is known): on the preconditioned route its Davidson check starts there
    /// (the same bits for the same start), and its operator shares `h` rather than copying it
    /// (60 MB at N = 10⁴); the direct routes need neither.
    pub fn factorize_near(
        &self,
        h: &Arc<Hessian>,
        mu: f64,
        list: &NeighborList,
        start: Option<&[f64]>,
    ) -> Result<RestrictedFactor> {
        match self.route_at(h.n) {
            Route::Preconditioned => RestrictedFactor::preconditioned(Arc::clone(h), mu, self.eigen_tolerance, start),
            Route::Dense | Route::Sparse => self.factorize_direct(h, mu, list),
        }
    }

    /// The recipe [`Solver::factorize`] would follow for `h` (its route, shift and, on the
    /// sparse route, symbolic analysis), without factorizing: a response whose factorization may
    /// never be needed keeps the recipe and factorizes on demand, with the same bits as an
    /// eager factorization.
    pub(crate) fn recipe(&self, h: &Hessian, mu: f64, list: &NeighborList) -> Result<FactorRecipe> {
        match self.route_at(h.n) {
            Route::Sparse if mu.is_finite() && mu >= 0.0 => {
                let analysis = sparse_analysis(h, mu == 0.0, Some((list, &self.symbolic)))?;
                Ok(FactorRecipe { mu, analysis: Some(analysis), iterative: None })
            }
            Route::Preconditioned => {
                Ok(FactorRecipe { mu, analysis: None, iterative: Some((self.eigen_tolerance, None)) })
            }
            Route::Dense | Route::Sparse => Ok(FactorRecipe { mu, analysis: None, iterative: None }),
        }
    }

    /// The `k` lowest eigenpairs of the restricted H, stable or not: the dense eigensolver
    /// ([`dense_modes`]) on the dense route; on the sparse route shift-invert Lanczos on
    /// H + μ1 with the smallest μ ≥ 0 found to make it positive definite (0, then 0.1 · 10ᵏ,
    /// then four bisections between the last shift refused and the first accepted, so that
    /// λ_min + μ is small beside the gap to the next mode and Lanczos converges). The values
    /// returned are those of H (μ subtracted). `list` is the one `h` was assembled over. On the
    /// preconditioned route the lowest mode alone is Davidson's on H itself, preconditioned by
    /// the contact network, shifted where it is not positive definite (a Rayleigh–Ritz step
    /// needs no definite H); more modes take the sparse route's way.
    pub fn restricted_modes(&self, h: &Hessian, k: usize, list: &NeighborList) -> Result<Modes> {
        if dense_modes_preferred(k, h.dim()) {
            return dense_modes(h, k);
        }
        match self.route_at(h.n) {
            Route::Dense => dense_modes(h, k),
            Route::Preconditioned if k == 1 => {
                match ContactPreconditioner::definite(h, 0.0, 0.0, MAX_PRECONDITIONER_SHIFT) {
                    Ok((p, _)) => Ok(lowest_mode_preconditioned(h, &p, &vec![0.0; h.dim()], self.eigen_tolerance)?.0),
                    Err(Error::InvalidState(_)) => self.shifted_sparse_modes(h, k, list),
                    Err(e) => Err(e),
                }
            }
            Route::Sparse | Route::Preconditioned => self.shifted_sparse_modes(h, k, list),
        }
    }

    /// [`Solver::restricted_modes`] on the sparse route.
    fn shifted_sparse_modes(&self, h: &Hessian, k: usize, list: &NeighborList) -> Result<Modes> {
        let source = Some((list, &self.symbolic));
        let mut refused = None;
        let mut shift = 0.0f64;
        let mut factor = loop {
            match RestrictedFactor::sparse(h, shift, source) {
                Ok(f) => break f,
                Err(Error::InvalidState(_)) if shift < 1e8 => {
                    refused = Some(shift);
                    shift = if shift == 0.0 { 1e-1 } else { shift * 10.0 };
                }
                Err(e) => return Err(e),
            }
        };
        if let Some(mut lo) = refused {
            for _ in 0..4 {
                let mid = 0.5 * (lo + shift);
                match RestrictedFactor::sparse(h, mid, source) {
                    Ok(f) => {
                        factor = f;
                        shift = mid;
                    }
                    Err(Error::InvalidState(_)) => lo = mid,
                    Err(e) => return Err(e),
                }
            }
        }
        let mut modes = factor.lowest_modes(k, None, self.eigen_tolerance)?;
        modes.values.iter_mut().for_each(|v| *v -= shift);
        Ok(modes)
    }
}

/// The lower triangle (diagonal included) of H' + μ 1 as a dense column-major matrix; the strict
/// upper triangle is zero. Written straight from the blocks (each pair block once, at (max, min))
/// so that the Cholesky factorization can run in place on it.
fn shifted_lower(h: &Hessian, mu: f64) -> Mat<f64> {
    let dim = h.dim();
    let add = translation_shift(h) / h.n as f64;
    // c t tᵀ puts c/N on every entry whose row and column have the same parity (x–x, y–y).
    let mut m = Mat::<f64>::from_fn(dim, dim, |r, c| if r >= c && (r - c) % 2 == 0 { add } else { 0.0 });
    for (i, b) in h.diagonal.iter().enumerate() {
        m[(2 * i, 2 * i)] += b[0] + mu;
        m[(2 * i + 1, 2 * i)] += b[1];
        m[(2 * i + 1, 2 * i + 1)] += b[2] + mu;
    }
    for &(i, j, b) in &h.pairs {
        // The block of a pair is symmetric and the same at (i, j) and (j, i).
        let (p, q) = if i > j { (i as usize, j as usize) } else { (j as usize, i as usize) };
        let mut col = m.col_mut(2 * q);
        col[2 * p] += b[0];
        col[2 * p + 1] += b[1];
        let mut col = m.col_mut(2 * q + 1);
        col[2 * p] += b[1];
        col[2 * p + 1] += b[2];
    }
    m
}

/// The values of the lower triangle of H + μ1 in the layout of `analysis` (pinned: without the
/// last particle's rows and columns), or None when `h` holds a pair outside the analysed
/// pattern. Listed pairs outside the cutoff are explicit zeros. `h.pairs` are visited in the
/// order [`Hessian::assemble`] writes them (the list's rows, each ascending); any other order
/// counts as outside. Every entry is one block entry (plus μ on the diagonal), so the values do
/// not depend on any thread count.
fn sparse_values(analysis: &SparseAnalysis, h: &Hessian, mu: f64) -> Option<Vec<f64>> {
    let pattern = &analysis.pattern;
    if pattern.n != h.n {
        return None;
    }
    let kept = analysis.dim / 2;
    let mut values = vec![0.0f64; analysis.nnz_lower()];
    let mut k = 0;
    let mut row_blocks: Vec<[f64; 3]> = Vec::new();
    for q in 0..h.n {
        row_blocks.clear();
        for &p in pattern.row(q) {
            match h.pairs.get(k) {
                Some(&(i, j, b)) if i as usize == q && j == p => {
                    k += 1;
                    row_blocks.push(b);
                }
                _ => row_blocks.push([0.0; 3]),
            }
        }
        if h.pairs.get(k).is_some_and(|&(i, _, _)| i as usize <= q) {
            return None;
        }
        if q >= kept {
            continue;
        }
        let d = h.diagonal[q];
        let row = pattern.row(q);
        let mut at = analysis.col_ptr[2 * q];
        values[at] = d[0] + mu;
        values[at + 1] = d[1];
        at += 2;
        for (&p, b) in row.iter().zip(&row_blocks) {
            if (p as usize) < kept {
                values[at] = b[0];
                values[at + 1] = b[1];
                at += 2;
            }
        }
        let mut at = analysis.col_ptr[2 * q + 1];
        values[at] = d[2] + mu;
        at += 1;
        for (&p, b) in row.iter().zip(&row_blocks) {
            if (p as usize) < kept {
                values[at] = b[1];
                values[at + 1] = b[2];
                at += 2;
            }
        }
    }
    (k == h.pairs.len()).then_some(values)
}

/// Does `pattern` hold every pair of `h`, in the order [`Hessian::assemble`] writes them?
fn holds_pairs(pattern: &BlockPattern, h: &Hessian) -> bool {
    if pattern.n != h.n {
        return false;
    }
    let mut k = 0;
    for q in 0..h.n {
        for &p in pattern.row(q) {
            if h.pairs.get(k).is_some_and(|&(i, j, _)| i as usize == q && j == p) {
                k += 1;
            }
        }
        if h.pairs.get(k).is_some_and(|&(i, _, _)| i as usize <= q) {
            return false;
        }
    }
    k == h.pairs.len()
}

/// A factorization of the restricted Hessian (shifted by μ ≥ 0) for applying H⁺ and for
/// shift-invert Lanczos, on one of two routes with the same operator semantics (MODEL.md,
/// "Hessian"): for v ⟂ T, [`RestrictedFactor::solve`] returns the solution x ⟂ T of
/// (H + μ1) x = v.
#[derive(Clone)]
pub struct RestrictedFactor {
    dim: usize,
    /// The diagonal shift μ it factorizes H + μ1 with.
    mu: f64,
    backend: Backend,
    /// Where the preconditioned route was asked for and this is the direct sparse factor
    /// instead: why.
    fallback: Option<&'static str>,
}

/// How a factorization was computed (its shift and, on the sparse route, its symbolic
/// analysis): [`RestrictedFactor::from_recipe`] computes it again from the same Hessian with
/// the same bits, so a factor that is no longer needed can be dropped and rebuilt on demand.
#[derive(Clone)]
pub(crate) struct FactorRecipe {
    mu: f64,
    analysis: Option<Arc<SparseAnalysis>>,
    /// The preconditioned route: its eigensolver tolerance and the start of its Davidson check.
    iterative: Option<(f64, Option<Arc<[f64]>>)>,
}

#[derive(Clone)]
enum Backend {
    /// The Cholesky factor L of H' + μ1 = L Lᵀ (lower triangle; the strict upper triangle is
    /// unused).
    Dense { lower: Mat<f64> },
    /// The sparse Cholesky factor of the pinned (μ = 0) or shifted (μ > 0) operator: the values
    /// of L in the layout of `analysis.symbolic`.
    Sparse { analysis: Arc<SparseAnalysis>, values: Vec<f64> },
    /// No factor of H: solves by conjugate gradients preconditioned with the contact network.
    Preconditioned(Arc<Iterative>),
}

/// The relative residual ‖b − (H + μ1) x‖ / ‖b‖ every solve of the preconditioned route reaches.
/// The recurrence's residual goes below the true one's floor, ε κ(H) ≈ 10⁻¹¹ at the paper's
/// parameters (κ ≈ 5·10⁴), which is also the accuracy of a Cholesky solve; at κ(P⁻¹H) ≈ 1.07
/// each iteration gains a factor ~50, so 10⁻¹³ costs two iterations more than 10⁻¹⁰.
pub const CG_TOLERANCE: f64 = 1e-13;

/// The iterations a solve of the preconditioned route may take before it falls back to the
/// direct sparse factor: 6–15 are needed where P captures H (the paper's parameters, near an
/// event included), so 200 means P does not describe H there.
pub const CG_MAX_ITERATIONS: usize = 200;

/// The largest extra shift σ of the contact network the preconditioned route takes
/// ([`ContactPreconditioner::definite`]) [q²/d⁴]: beyond the contact stiffnesses (10²–10³ at the
/// paper's K_n) P_c + σ1 no longer describes H's soft directions, and the direct factor decides.
pub const MAX_PRECONDITIONER_SHIFT: f64 = 1e2;

/// [`RestrictedFactor::fallback`] where P_c + (μ + σ)1 is not positive definite for any extra
/// shift σ up to [`MAX_PRECONDITIONER_SHIFT`].
pub const CONTACTS_NOT_DEFINITE: &str =
    "the contact network is not positive definite on its own, nor shifted by up to 100 (particles held by Coulomb forces alone): the direct sparse factor instead";

/// [`RestrictedFactor::fallback`] where the Davidson check of positive definiteness did not
/// converge.
pub const CHECK_NOT_CONVERGED: &str =
    "the lowest mode preconditioned by the contact network did not converge: the direct sparse factor instead";

/// [`RestrictedFactor::fallback`] where a solve did not converge.
pub const CG_STALLED: &str =
    "a preconditioned CG solve did not converge in its iterations (P does not describe H here): the direct sparse factor for it";

/// The preconditioned route's operator: H (kept for products), its shift μ, the factor of
/// P_c + μ1, the lowest mode of H + μ1 found when it was checked positive definite, and the
/// direct sparse factor, computed only where a solve does not converge.
pub struct Iterative {
    hessian: Arc<Hessian>,
    mu: f64,
    preconditioner: ContactPreconditioner,
    mode: Modes,
    eigen_tolerance: f64,
    /// The Davidson check's start (a nearby state's Ψ_min), kept so that the factorization can
    /// be computed again with the same bits.
    start: Option<Arc<[f64]>>,
    /// CG's iteration budget per solve ([`CG_MAX_ITERATIONS`]).
    max_iterations: usize,
    direct: OnceLock<Result<RestrictedFactor>>,
    statistics: Mutex<IterativeStatistics>,
}

/// What the solves of one preconditioned factorization cost.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct IterativeStatistics {
    /// Block solves by P in the Davidson check of positive definiteness.
    pub check_solves: usize,
    /// Right-hand sides solved by conjugate gradients.
    pub solves: usize,
    /// Their conjugate-gradient iterations in all.
    pub iterations: usize,
    /// Right-hand sides that did not converge in [`CG_MAX_ITERATIONS`] and were solved by the
    /// direct sparse factor instead.
    pub fallbacks: usize,
    /// The extra shift σ the contact network needed to be positive definite: the preconditioner
    /// is the factor of P_c + (μ + σ)1 ([`ContactPreconditioner::definite`]; 0 where P_c + μ1
    /// factorized as it is).
    pub preconditioner_shift: f64,
}

impl Iterative {
    /// x ⟂ T with (H + μ1) x = v for v ⟂ T, by PCG; the direct factor where it does not converge.
    fn solve(&self, v: &[f64]) -> Vec<f64> {
        self.solve_to(v, CG_TOLERANCE)
    }

    /// [`Iterative::solve`] to the relative residual `tol` (at most [`CG_TOLERANCE`]'s
    /// accuracy is asked for: `tol` below it is raised to it).
    fn solve_to(&self, v: &[f64], tol: f64) -> Vec<f64> {
        let cg =
            shifted_cg(&self.hessian, self.mu, &self.preconditioner, v, tol.max(CG_TOLERANCE), self.max_iterations);
        let mut stats = self.statistics.lock().expect("statistics lock");
        stats.solves += 1;
        match cg {
            Ok(solution) => {
                stats.iterations += solution.iterations;
                solution.x
            }
            Err(_) => {
                stats.iterations += self.max_iterations;
                stats.fallbacks += 1;
                drop(stats);
                let direct = self.direct.get_or_init(|| RestrictedFactor::sparse(&self.hessian, self.mu, None));
                match direct {
                    Ok(factor) => factor.solve(v),
                    // Checked positive definite by Davidson, refused by Cholesky: the state sits
                    // on its stability limit to rounding, and there is no solution to give. NaN,
                    // which every caller's finiteness check turns into an error.
                    Err(_) => vec![f64::NAN; v.len()],
                }
            }
        }
    }
}

/// The symbolic analysis for `h` on the sparse route: the cached one of the list's pattern where
/// it holds `h`'s pairs, else one of `h`'s own pattern, uncached.
fn sparse_analysis(
    h: &Hessian,
    pinned: bool,
    source: Option<(&NeighborList, &SymbolicCache)>,
) -> Result<Arc<SparseAnalysis>> {
    if let Some((list, cache)) = source {
        if list.row_start.len() == h.n + 1 {
            let analysis = cache.for_list(list, pinned)?;
            if holds_pairs(&analysis.pattern, h) {
                return Ok(analysis);
            }
        }
    }
    let pattern = BlockPattern::of_pairs(h.n, h.pairs.iter().map(|p| (p.0, p.1)));
    Ok(Arc::new(SparseAnalysis::new(pattern, pinned)?))
}

fn not_positive_definite() -> Error {
    Error::InvalidState(
        "the Hessian is not positive definite on the complement of the translations (an unstable state or a saddle)"
            .into(),
    )
}

impl RestrictedFactor {
    /// Cholesky of H'. Fails (with [`Error::InvalidState`]) when H is not positive definite on
    /// the complement of the translations, i.e. at or beyond an instability.
    pub fn new(h: &Hessian) -> Result<Self> {
        Self::with_diagonal_shift(h, 0.0)
    }

    /// Cholesky of H' + μ1: positive definite for μ > −λ_min. With μ > 0 it is the
    /// Levenberg–Marquardt-regularized Hessian of modified Newton steps away from a minimum.
    pub fn with_diagonal_shift(h: &Hessian, mu: f64) -> Result<Self> {
        use faer::dyn_stack::{MemBuffer, MemStack};
        use faer::linalg::cholesky::llt::factor;
        h.ensure_finite()?;
        if !mu.is_finite() {
            return Err(Error::Numerical(format!("diagonal shift {mu} of the Hessian is not finite")));
        }
        let mut lower = shifted_lower(h, mu);
        let par = dense_parallelism();
        let mut buf = MemBuffer::new(factor::cholesky_in_place_scratch::<f64>(h.dim(), par, Default::default()));
        factor::cholesky_in_place(lower.as_mut(), Default::default(), par, MemStack::new(&mut buf), Default::default())
            .map_err(|_| not_positive_definite())?;
        Ok(Self { dim: h.dim(), mu, backend: Backend::Dense { lower }, fallback: None })
    }

    /// The sparse Cholesky of the restricted H + μ1 (MODEL.md, "The translation zero modes on
    /// the sparse route"): for μ = 0 the last particle is pinned (its rows and columns
    /// dropped), for μ > 0 the shifted matrix is factorized whole. `source` gives the list `h`
    /// was assembled over and the cache of analyses of its pattern; without it (or where `h`
    /// holds a pair the list does not) the pattern of `h`'s pairs is analysed afresh.
    /// μ < 0 is refused: H + μ1 is then indefinite on the translations.
    pub fn sparse(h: &Hessian, mu: f64, source: Option<(&NeighborList, &SymbolicCache)>) -> Result<Self> {
        h.ensure_finite()?;
        if !(mu.is_finite() && mu >= 0.0) {
            return Err(Error::InvalidArgument(format!(
                "diagonal shift {mu} of the Hessian: the sparse route takes finite shifts μ ≥ 0"
            )));
        }
        let analysis = sparse_analysis(h, mu == 0.0, source)?;
        Self::sparse_with(h, mu, analysis)
    }

    /// The sparse Cholesky of the restricted H + μ1 (μ ≥ 0) on a given symbolic analysis
    /// (pinned exactly when μ = 0); [`Error::InvalidArgument`] when its pattern does not hold
    /// `h`'s pairs.
    pub(crate) fn sparse_with(h: &Hessian, mu: f64, analysis: Arc<SparseAnalysis>) -> Result<Self> {
        use faer::dyn_stack::{MemBuffer, MemStack};
        use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
        h.ensure_finite()?;
        if !(mu.is_finite() && mu >= 0.0) || analysis.pinned != (mu == 0.0) {
            return Err(Error::InvalidArgument(format!(
                "diagonal shift {mu} of the Hessian: the sparse route takes finite shifts μ ≥ 0, pinned exactly at 0"
            )));
        }
        let a_values = sparse_values(&analysis, h, mu).ok_or_else(|| {
            Error::InvalidArgument("the sparse analysis's pattern does not hold the Hessian's pairs".into())
        })?;
        let par = dense_parallelism();
        let dim = analysis.dim;
        let structure = SymbolicSparseColMatRef::new_checked(dim, dim, &analysis.col_ptr, None, &analysis.row_idx);
        let a = SparseColMatRef::new(structure, &a_values);
        let symbolic = &analysis.symbolic;
        let mut values = vec![0.0f64; symbolic.len_val()];
        let mut buf = MemBuffer::new(symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()));
        symbolic
            .factorize_numeric_llt(
                &mut values,
                a,
                faer::Side::Lower,
                Default::default(),
                par,
                MemStack::new(&mut buf),
                Default::default(),
            )
            .map_err(|_| not_positive_definite())?;
        Ok(Self { dim: h.dim(), mu, backend: Backend::Sparse { analysis, values }, fallback: None })
    }

    /// The preconditioned route's H + μ1 (μ ≥ 0): the factor of its contact network P_c + μ1
    /// (shifted further where it is not positive definite, the shift recorded in
    /// [`IterativeStatistics::preconditioner_shift`]),
    /// and the check that H + μ1 is positive definite on the complement of the translations,
    /// by its lowest mode (Davidson on H, preconditioned by P_c + μ1, to `eigen_tolerance`),
    /// which [`RestrictedFactor::lowest_modes`] then returns without another solve. Where P_c + μ1
    /// itself is not positive definite (a contact network that does not hold the packing on its
    /// own, nor shifted by up to [`MAX_PRECONDITIONER_SHIFT`]) the factorization is the direct
    /// sparse one.
    ///
    /// `start` (a nearby state's Ψ_min) starts Davidson there: a step's check then takes fewer
    /// solves than a cold one.
    pub fn preconditioned(h: Arc<Hessian>, mu: f64, eigen_tolerance: f64, start: Option<&[f64]>) -> Result<Self> {
        h.ensure_finite()?;
        if !(mu.is_finite() && mu >= 0.0) {
            return Err(Error::InvalidArgument(format!(
                "diagonal shift {mu} of the Hessian: the preconditioned route takes finite shifts μ ≥ 0"
            )));
        }
        // The direct sparse factor in its place, saying why.
        let direct_instead = |why: &'static str| -> Result<Self> {
            let mut direct = Self::sparse(&h, mu, None)?;
            direct.fallback = Some(why);
            Ok(direct)
        };
        let (preconditioner, preconditioner_shift) =
            match ContactPreconditioner::definite(&h, mu, 0.0, MAX_PRECONDITIONER_SHIFT) {
                Ok(found) => found,
                Err(Error::InvalidState(_)) => return direct_instead(CONTACTS_NOT_DEFINITE),
                Err(e) => return Err(e),
            };
        let start: Option<Arc<[f64]>> = start.filter(|s| s.len() == h.dim()).map(Arc::from);
        let cold = vec![0.0; h.dim()];
        let (mut mode, check_solves) =
            match lowest_mode_preconditioned(&h, &preconditioner, start.as_deref().unwrap_or(&cold), eigen_tolerance) {
                Ok(found) => found,
                // Davidson did not converge in its solves: P_c does not describe H well enough to
                // decide, and the direct factorization decides instead.
                Err(Error::Numerical(_)) => return direct_instead(CHECK_NOT_CONVERGED),
                Err(e) => return Err(e),
            };
        mode.values[0] += mu;
        if !(mode.values[0] > 0.0) {
            return Err(not_positive_definite());
        }
        let iterative = Iterative {
            hessian: Arc::clone(&h),
            mu,
            preconditioner,
            mode,
            eigen_tolerance,
            start,
            max_iterations: CG_MAX_ITERATIONS,
            direct: OnceLock::new(),
            statistics: Mutex::new(IterativeStatistics { check_solves, preconditioner_shift, ..Default::default() }),
        };
        Ok(Self { dim: h.dim(), mu, backend: Backend::Preconditioned(Arc::new(iterative)), fallback: None })
    }

    /// Whether this factorization is the preconditioned route's (no factor of H).
    pub fn is_preconditioned(&self) -> bool {
        matches!(self.backend, Backend::Preconditioned(_))
    }

    /// An approximation of H⁺ v for preconditioning: the solve itself on the direct routes, one
    /// application of the contact network's (P_c + μ1)⁺ on the preconditioned route, where a
    /// solve is itself a CG run. Both projected onto the complement of the translations.
    pub fn approximate_solve(&self, v: &[f64]) -> Vec<f64> {
        match &self.backend {
            Backend::Preconditioned(it) => it.preconditioner.apply(v),
            Backend::Dense { .. } | Backend::Sparse { .. } => self.solve(v),
        }
    }

    /// Where the preconditioned route was asked for and the direct sparse factor was taken
    /// instead, why; on the preconditioned route itself, whether some solve fell back to it
    /// (its [`IterativeStatistics::fallbacks`]).
    pub fn fallback(&self) -> Option<&'static str> {
        match &self.backend {
            Backend::Preconditioned(it) if it.statistics.lock().expect("statistics lock").fallbacks > 0 => {
                Some(CG_STALLED)
            }
            _ => self.fallback,
        }
    }

    /// On the preconditioned route, what its solves have cost so far.
    pub fn iterative_statistics(&self) -> Option<IterativeStatistics> {
        match &self.backend {
            Backend::Preconditioned(it) => Some(*it.statistics.lock().expect("statistics lock")),
            Backend::Dense { .. } | Backend::Sparse { .. } => None,
        }
    }

    /// What [`RestrictedFactor::from_recipe`] needs to compute this factorization again.
    pub(crate) fn recipe(&self) -> FactorRecipe {
        match &self.backend {
            Backend::Dense { .. } => FactorRecipe { mu: self.mu, analysis: None, iterative: None },
            Backend::Sparse { analysis, .. } => {
                FactorRecipe { mu: self.mu, analysis: Some(Arc::clone(analysis)), iterative: None }
            }
            Backend::Preconditioned(it) => {
                FactorRecipe { mu: self.mu, analysis: None, iterative: Some((it.eigen_tolerance, it.start.clone())) }
            }
        }
    }

    /// The factorization of `h` as `recipe` says: the same route, shift and symbolic analysis,
    /// hence the same bits as the factorization the recipe was taken from, for the same `h`.
    pub(crate) fn from_recipe(h: &Arc<Hessian>, recipe: &FactorRecipe) -> Result<Self> {
        match (&recipe.analysis, &recipe.iterative) {
            (_, Some((tolerance, start))) => {
                Self::preconditioned(Arc::clone(h), recipe.mu, *tolerance, start.as_deref())
            }
            (None, None) => Self::with_diagonal_shift(h, recipe.mu),
            (Some(analysis), None) => Self::sparse_with(h, recipe.mu, Arc::clone(analysis)),
        }
    }

    /// Whether this factorization is on the sparse route.
    pub fn is_sparse(&self) -> bool {
        matches!(self.backend, Backend::Sparse { .. })
    }

    /// Stored entries of the factorized operator's lower triangle and of its Cholesky factor.
    pub fn nnz(&self) -> (usize, usize) {
        match &self.backend {
            Backend::Dense { .. } => {
                let lower = self.dim * (self.dim + 1) / 2;
                (lower, lower)
            }
            Backend::Sparse { analysis, values } => (analysis.nnz_lower(), values.len()),
            Backend::Preconditioned(it) => it.preconditioner.nnz(),
        }
    }

    /// Solve the factorized system for the columns of `rhs` (2N rows) in place.
    fn solve_columns(&self, rhs: faer::MatMut<'_, f64>) {
        let par = dense_parallelism();
        let mut rhs = rhs;
        match &self.backend {
            Backend::Dense { lower } => {
                use faer::linalg::triangular_solve as tri;
                tri::solve_lower_triangular_in_place(lower.as_ref(), rhs.as_mut(), par);
                tri::solve_upper_triangular_in_place(lower.transpose(), rhs.as_mut(), par);
            }
            Backend::Sparse { analysis, values } => {
                use faer::dyn_stack::{MemBuffer, MemStack};
                use faer::sparse::linalg::cholesky::LltRef;
                let k = rhs.ncols();
                let llt = LltRef::new(&analysis.symbolic, values);
                let mut buf = MemBuffer::new(analysis.symbolic.solve_in_place_scratch::<f64>(k, par));
                let stack = MemStack::new(&mut buf);
                if analysis.dim == self.dim {
                    llt.solve_in_place_with_conj(faer::Conj::No, rhs.as_mut(), par, stack);
                } else {
                    // Pinned: solve the reduced system; the pinned particle does not move.
                    let mut reduced = rhs.as_ref().subrows(0, analysis.dim).to_owned();
                    llt.solve_in_place_with_conj(faer::Conj::No, reduced.as_mut(), par, stack);
                    rhs.as_mut().subrows_mut(0, analysis.dim).copy_from(&reduced);
                    rhs.as_mut().subrows_mut(analysis.dim, self.dim - analysis.dim).fill(0.0);
                }
            }
            Backend::Preconditioned(it) => {
                for j in 0..rhs.ncols() {
                    let x = it.solve(&rhs.as_ref().col(j).iter().copied().collect::<Vec<f64>>());
                    rhs.as_mut().col_mut(j).iter_mut().zip(&x).for_each(|(r, x)| *r = *x);
                }
            }
        }
    }

    /// H⁺ v: v is projected onto the complement first, and so is the result.
    pub fn solve(&self, v: &[f64]) -> Vec<f64> {
        let mut x = v.to_vec();
        self.solve_in_place(&mut x);
        x
    }

    /// H⁺ v to the relative residual `tol` where the solve is iterative (the preconditioned
    /// route: ‖v − (H + μ1) x‖ ≤ tol ‖v‖ after projection), exact on the direct routes. For
    /// iterations that only need a step a fixed fraction better than their last, such as the
    /// chord iterations ([`crate::minimize::accelerated_chord`]).
    pub fn solve_to(&self, v: &[f64], tol: f64) -> Vec<f64> {
        match &self.backend {
            Backend::Preconditioned(it) => {
                let mut x = v.to_vec();
                project_out_translations(&mut x);
                let mut x = it.solve_to(&x, tol);
                project_out_translations(&mut x);
                x
            }
            Backend::Dense { .. } | Backend::Sparse { .. } => self.solve(v),
        }
    }

    /// In-place H⁺ v.
    pub(crate) fn solve_in_place(&self, v: &mut [f64]) {
        assert_eq!(v.len(), self.dim);
        project_out_translations(v);
        let mut rhs = Mat::<f64>::from_fn(self.dim, 1, |i, _| v[i]);
        self.solve_columns(rhs.as_mut());
        v.copy_from_slice(rhs.col_as_slice(0));
        project_out_translations(v);
    }

    /// Several right-hand sides at once (columns), each projected.
    pub fn solve_many(&self, vs: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let mut rhs = Mat::<f64>::from_fn(self.dim, vs.len(), |i, j| vs[j][i]);
        for j in 0..vs.len() {
            project_out_translations(rhs.col_as_slice_mut(j));
        }
        self.solve_columns(rhs.as_mut());
        (0..vs.len())
            .map(|j| {
                let mut x = rhs.col_as_slice(j).to_vec();
                project_out_translations(&mut x);
                x
            })
            .collect()
    }

    /// The `k` lowest eigenpairs of the restricted H by shift-invert Lanczos (full
    /// reorthogonalization) on H'^{-1}: its largest eigenvalues θ are 1/λ of H's lowest.
    /// `start` (e.g. the previous step's Ψ_min) speeds convergence; `tol` bounds the Ritz
    /// residual ‖H'^{-1} y − θ y‖ relative to θ (eigenvalue error ~ tol², vector error ~ tol
    /// over the relative gap).
    ///
    /// On the preconditioned route the lowest mode (k = 1) is the one its positive-definiteness
    /// check found, where that was converged at least as tightly as `tol`.
    pub fn lowest_modes(&self, k: usize, start: Option<&[f64]>, tol: f64) -> Result<Modes> {
        if let Backend::Preconditioned(it) = &self.backend {
            if k == 1 && it.eigen_tolerance <= tol {
                return Ok(it.mode.clone());
            }
        }
        let dim = self.dim;
        let k = k.max(1).min(dim - 2);
        let max_m = lanczos_basis(k, dim);
        let mut q: Vec<Vec<f64>> = Vec::with_capacity(max_m + 1);
        let mut v0 = match start {
            Some(s) => s.to_vec(),
            None => vec![0.0; dim],
        };
        add_fixed_noise(&mut v0, if start.is_some() { 1e-3 } else { 1.0 });
        project_out_translations(&mut v0);
        let n0 = norm(&v0);
        v0.iter_mut().for_each(|x| *x /= n0);
        q.push(v0);
        let mut alpha: Vec<f64> = Vec::new();
        let mut beta: Vec<f64> = Vec::new();
        for m in 0..max_m {
            let mut w = self.solve(&q[m]);
            let a = dot(&w, &q[m]);
            alpha.push(a);
            reorthogonalize(&mut w, &q);
            let b = norm(&w);
            if !(a.is_finite() && b.is_finite()) {
                return Err(Error::Numerical(format!(
                    "shift-invert Lanczos: non-finite Lanczos coefficient at step {} (α = {a}, β = {b})",
                    m + 1
                )));
            }
            let steps = m + 1;
            let check = steps >= k;
            if check {
                let (theta, s) = tridiagonal_eigen(&alpha, &beta);
                // Largest θ first.
                let mut converged = true;
                for idx in 0..k {
                    let col = steps - 1 - idx;
                    let resid = b * s[(steps - 1, col)].abs();
                    if resid > tol * theta[col].abs() {
                        converged = false;
                        break;
                    }
                }
                if converged || b < 1e-300 || steps == max_m {
                    if !converged && b >= 1e-300 {
                        return Err(Error::Numerical(format!(
                            "shift-invert Lanczos: {k} lowest modes not converged in {steps} steps"
                        )));
                    }
                    let mut values = Vec::with_capacity(k);
                    let mut vectors = Vec::with_capacity(k);
                    for idx in 0..k {
                        let col = steps - 1 - idx;
                        let mut y = ritz_vector(&q[..steps], s.as_ref(), col);
                        project_out_translations(&mut y);
                        let ny = norm(&y);
                        y.iter_mut().for_each(|x| *x /= ny);
                        fix_sign(&mut y);
                        values.push(1.0 / theta[col]);
                        vectors.push(y);
                    }
                    return Ok(Modes { values, vectors });
                }
            }
            beta.push(b);
            w.iter_mut().for_each(|x| *x /= b);
            q.push(w);
        }
        unreachable!("the loop returns at steps == max_m")
    }
}

/// An approximation T ≈ H⁺ on the complement of the translations, applied to several vectors
/// at once: what [`lowest_mode_preconditioned`] extends its search space with. The factor of a
/// nearby Hessian is one ([`RestrictedFactor`]), the factor of H's contact network another
/// (`precondition::ContactPreconditioner`).
pub trait ApproximateInverse {
    /// Dimension 2N of the vectors it takes.
    fn dim(&self) -> usize;
    /// T v for each v, projected onto the complement of the translations.
    fn solve_many(&self, vs: &[Vec<f64>]) -> Vec<Vec<f64>>;
    /// How many Ritz pairs [`lowest_mode_preconditioned`] corrects at each iteration: 2 where a
    /// solve of two right-hand sides costs little more than one (a factor of H, whose passes
    /// are bound by memory traffic); 1 where each costs its own (the contact network's small
    /// factor: at N = 10⁴ two corrections an iteration took 15 iterations and 0.40–0.44 s, one
    /// 19–21 iterations and 0.27–0.31 s).
    fn block(&self) -> usize {
        2
    }
}

impl ApproximateInverse for RestrictedFactor {
    fn dim(&self) -> usize {
        self.dim
    }
    fn solve_many(&self, vs: &[Vec<f64>]) -> Vec<Vec<f64>> {
        RestrictedFactor::solve_many(self, vs)
    }
}

/// The lowest eigenpair of the restricted H by Davidson's method preconditioned with the
/// factorization of a nearby Hessian (MODEL.md, "Lagged factorization"): the search space
/// starts from `start` (with the small fixed pseudo-random component of
/// [`RestrictedFactor::lowest_modes`]) and grows by T r, where r = H u − θ u is the Ritz
/// residual and T = `preconditioner`'s H₀⁺ (or any [`ApproximateInverse`]). With H₀ = H this spans the Krylov space of
/// shift-invert Lanczos; with H₀ a few AQS steps old it stays close to it, and the Ritz pair
/// is always one of H itself (the Rayleigh–Ritz step uses H, never H₀).
///
/// Converged when ‖T r‖ ≤ tol: for T = H⁺ this is Lanczos' own test
/// ‖H⁺ y − y/θ‖ ≤ tol/θ, so both routes stop at the same accuracy. Each iteration extends the
/// space by the corrections of the lowest Ritz pairs (`preconditioner.block()` of them),
/// solved together. Returns the mode and the number of (block) solves.
pub fn lowest_mode_preconditioned(
    h: &Hessian,
    preconditioner: &dyn ApproximateInverse,
    start: &[f64],
    tol: f64,
) -> Result<(Modes, usize)> {
    // The search space's size before a restart, the Ritz vectors kept then, and the Ritz pairs
    // whose corrections extend it at each iteration.
    const MAX_BASIS: usize = 30;
    const RESTART: usize = 6;
    const MAX_SOLVES: usize = 200;
    let dim = h.dim();
    if preconditioner.dim() != dim || start.len() != dim {
        return Err(Error::InvalidArgument(format!(
            "preconditioned eigensolver: dimensions differ (H {dim}, preconditioner {}, start {})",
            preconditioner.dim(),
            start.len()
        )));
    }
    let mut v0 = start.to_vec();
    add_fixed_noise(&mut v0, 1e-3);
    // The basis V (orthonormal, ⟂ translations) and W = H V.
    let mut basis: Vec<Vec<f64>> = Vec::with_capacity(MAX_BASIS + 1);
    let mut images: Vec<Vec<f64>> = Vec::with_capacity(MAX_BASIS + 1);
    let mut candidates = vec![v0];
    let mut solves = 0;
    // G = Vᵀ H V, kept between iterations: the basis only grows until a restart, so each
    // iteration computes the rows of its new vectors alone, with the same bits.
    let mut gram: Vec<Vec<f64>> = Vec::with_capacity(MAX_BASIS + 1);
    loop {
        extend_search_space(h, candidates, &mut basis, &mut images, solves)?;
        if basis.is_empty() {
            return Err(Error::Numerical("preconditioned eigensolver: the start vector vanished".into()));
        }
        let m = basis.len();
        let (theta, s) = rayleigh_ritz(&basis, &images, &mut gram)?;
        let combine = |vs: &[Vec<f64>], col: usize| ritz_vector(vs, s.as_ref(), col);
        // The residuals of the lowest Ritz pairs, corrected together: one pass over the factor
        // serves several right-hand sides at little more than the cost of one.
        let expand = preconditioner.block().min(m);
        let ritz: Vec<Vec<f64>> = (0..expand).map(|c| combine(&basis, c)).collect();
        let residuals: Vec<Vec<f64>> = (0..expand)
            .map(|c| {
                let hu = combine(&images, c);
                let mut r: Vec<f64> = hu.iter().zip(&ritz[c]).map(|(a, b)| a - theta[c] * b).collect();
                project_out_translations(&mut r);
                r
            })
            .collect();
        let corrections = preconditioner.solve_many(&residuals);
        solves += 1;
        let size = norm(&corrections[0]);
        if !(size.is_finite() && theta[0].is_finite()) {
            return Err(Error::Numerical(format!(
                "preconditioned eigensolver: non-finite Ritz value or correction (θ = {}, ‖T r‖ = {size})",
                theta[0]
            )));
        }
        if size <= tol {
            let y = converged_mode(ritz.into_iter().next().expect("one Ritz vector at least"));
            return Ok((Modes { values: vec![theta[0]], vectors: vec![y] }, solves));
        }
        if solves >= MAX_SOLVES {
            return Err(Error::Numerical(format!(
                "preconditioned eigensolver: λ_min not converged in {solves} solves (‖T r‖ = {size:.3e} > {tol:.1e})"
            )));
        }
        if m + expand > MAX_BASIS {
            // Restart on the lowest Ritz vectors (orthonormal, with their images).
            let keep = RESTART.min(m);
            let new_basis: Vec<Vec<f64>> = (0..keep).map(|c| combine(&basis, c)).collect();
            let new_images: Vec<Vec<f64>> = (0..keep).map(|c| combine(&images, c)).collect();
            basis = new_basis;
            images = new_images;
            gram.clear();
        }
        candidates = corrections;
    }
}

/// Rayleigh–Ritz on span(V) for [`lowest_mode_preconditioned`]: the eigenpairs of
/// G = Vᵀ H V (`images` = H V), symmetrized. `gram` holds G's lower rows for the vectors seen
/// before and gains the rows of the new ones.
fn rayleigh_ritz(basis: &[Vec<f64>], images: &[Vec<f64>], gram: &mut Vec<Vec<f64>>) -> Result<(Vec<f64>, Mat<f64>)> {
    let m = basis.len();
    for i in gram.len()..m {
        let row = (0..=i).map(|j| 0.5 * (dot(&basis[i], &images[j]) + dot(&basis[j], &images[i]))).collect();
        gram.push(row);
    }
    let g = Mat::<f64>::from_fn(m, m, |i, j| if j <= i { gram[i][j] } else { gram[j][i] });
    symmetric_eigen(g.as_ref())
        .map_err(|e| Error::Numerical(format!("preconditioned eigensolver: Rayleigh–Ritz failed ({e:?})")))
}

/// The search space of [`lowest_mode_preconditioned`] extended by `candidates`: each one
/// orthonormalized against the basis V (off the translations; twice is enough) and added with
/// its image H v to `images`; a candidate that lies in the basis already is dropped. A
/// non-finite one is an error (after `solves` solves).
fn extend_search_space(
    h: &Hessian,
    candidates: Vec<Vec<f64>>,
    basis: &mut Vec<Vec<f64>>,
    images: &mut Vec<Vec<f64>>,
    solves: usize,
) -> Result<()> {
    let dim = h.dim();
    // Orthonormalize the candidates against the basis (twice is enough) and add them; a
    // candidate that lies in the basis already is dropped.
    for mut candidate in candidates {
        project_out_translations(&mut candidate);
        let before = norm(&candidate);
        reorthogonalize(&mut candidate, basis);
        let nc = norm(&candidate);
        if !(nc.is_finite() && before.is_finite()) {
            return Err(Error::Numerical(format!(
                "preconditioned eigensolver: a search direction is not finite after {solves} solves"
            )));
        }
        if !(nc > 1e-12 * before) {
            continue;
        }
        candidate.iter_mut().for_each(|x| *x /= nc);
        let mut image = vec![0.0; dim];
        h.matvec(&candidate, &mut image);
        project_out_translations(&mut image);
        basis.push(candidate);
        images.push(image);
    }
    Ok(())
}

/// The converged Ritz vector `y` as the mode returned: off the translations, normalized, with
/// the sign convention of every mode ([`fix_sign`]).
fn converged_mode(mut y: Vec<f64>) -> Vec<f64> {
    project_out_translations(&mut y);
    let ny = norm(&y);
    y.iter_mut().for_each(|x| *x /= ny);
    fix_sign(&mut y);
    y
}

/// Σ_row coefficients[row, col] · basis[row]: a Ritz vector from the basis of the search space
/// and the eigenvectors (columns) of the projected matrix.
fn ritz_vector(basis: &[Vec<f64>], coefficients: faer::MatRef<'_, f64>, col: usize) -> Vec<f64> {
    let mut y = vec![0.0; basis.first().map_or(0, Vec::len)];
    for (row, v) in basis.iter().enumerate() {
        let c = coefficients[(row, col)];
        y.iter_mut().zip(v).for_each(|(x, v)| *x += c * v);
    }
    y
}

/// Add a fixed pseudo-random component of amplitude `weight` (xorshift64, the same for every
/// call) so that a start vector never misses a mode.
fn add_fixed_noise(v: &mut [f64], weight: f64) {
    let mut seed = 0x2545F4914F6CDD1Du64;
    for x in v.iter_mut() {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        *x += weight * ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
    }
}

/// Remove from `v` its components along the orthonormal `basis`, twice (Kahan's "twice is
/// enough" for full reorthogonalization).
fn reorthogonalize(v: &mut [f64], basis: &[Vec<f64>]) {
    for _ in 0..2 {
        for q in basis {
            let c = dot(v, q);
            v.iter_mut().zip(q).for_each(|(x, y)| *x -= c * y);
        }
    }
}

/// Eigen-decomposition of the symmetric tridiagonal matrix (alpha on the diagonal, beta off),
/// ascending eigenvalues and eigenvectors as columns.
fn tridiagonal_eigen(alpha: &[f64], beta: &[f64]) -> (Vec<f64>, Mat<f64>) {
    let m = alpha.len();
    let t = Mat::<f64>::from_fn(m, m, |i, j| {
        if i == j {
            alpha[i]
        } else if i == j + 1 {
            beta[j]
        } else if j == i + 1 {
            beta[i]
        } else {
            0.0
        }
    });
    symmetric_eigen(t.as_ref()).expect("small tridiagonal eigenproblem")
}

/// H⁺ v from an eigenbasis of the restricted Hessian (all 2N − 2 modes): Σ_k ψ_k (ψ_k·v)/λ_k.
/// The reference against which the factorization route is tested.
pub fn pseudo_inverse_by_modes(modes: &Modes, v: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; v.len()];
    for (lam, psi) in modes.values.iter().zip(&modes.vectors) {
        let c = dot(psi, v) / lam;
        out.iter_mut().zip(psi).for_each(|(o, p)| *o += c * p);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observables::ForceField;

    fn small_packing() -> (crate::state::State, Hessian) {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/small_packing_n200_rc6.xyz");
        let s = crate::io::read_extxyz(std::path::Path::new(path)).unwrap();
        let ff = ForceField::new(&s).unwrap();
        let h = Hessian::assemble(&s, &ff.potential, &ff.list);
        (s, h)
    }

    /// A solve that does not converge in its budget is the direct factor's, and the factor says
    /// so; with the budget of the route it converges in a few iterations to the same solution.
    #[test]
    fn a_stalled_solve_falls_back_to_the_direct_factor_and_says_so() {
        let (_, h) = small_packing();
        let direct = RestrictedFactor::sparse(&h, 0.0, None).unwrap();
        let b: Vec<f64> = (0..h.dim()).map(|k| ((k * 7919) % 101) as f64 / 101.0 - 0.5).collect();
        let want = direct.solve(&b);
        let scale = want.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        for budget in [1, CG_MAX_ITERATIONS] {
            let mut factor = RestrictedFactor::preconditioned(Arc::new(h.clone()), 0.0, EIGEN_TOLERANCE, None).unwrap();
            let Backend::Preconditioned(it) = &mut factor.backend else { panic!("the preconditioned route") };
            Arc::get_mut(it).unwrap().max_iterations = budget;
            let x = factor.solve(&b);
            let worst = x.iter().zip(&want).fold(0.0f64, |m, (a, b)| m.max((a - b).abs())) / scale;
            let stats = factor.iterative_statistics().unwrap();
            assert!(worst <= 1e-10, "budget {budget}: max relative difference {worst:e}");
            if budget == 1 {
                assert_eq!(stats.fallbacks, 1);
                assert_eq!(factor.fallback(), Some(CG_STALLED));
            } else {
                assert_eq!(stats.fallbacks, 0);
                assert!(stats.iterations <= 20, "{} iterations", stats.iterations);
                assert_eq!(factor.fallback(), None);
            }
        }
    }

    /// A Davidson check that cannot converge (a tolerance of zero) gives the direct sparse factor,
    /// which says why.
    /// An inexact solve reaches the relative residual it asks for and costs fewer CG iterations;
    /// asked for less than [`CG_TOLERANCE`] it is the exact solve, bit for bit; on the direct
    /// routes it is the exact solve whatever it asks.
    #[test]
    fn an_inexact_solve_stops_at_its_residual() {
        let (_, h) = small_packing();
        let b: Vec<f64> = (0..h.dim()).map(|k| ((k * 7919) % 101) as f64 / 101.0 - 0.5).collect();
        let mut bt = b.clone();
        project_out_translations(&mut bt);
        let b_norm = crate::flat::dot(&bt, &bt).sqrt();
        let factor = RestrictedFactor::preconditioned(Arc::new(h.clone()), 0.0, EIGEN_TOLERANCE, None).unwrap();
        let iterations = |f: &RestrictedFactor| f.iterative_statistics().unwrap().iterations;
        let exact = factor.solve(&b);
        let exact_iterations = iterations(&factor);
        let loose = factor.solve_to(&b, 1e-3);
        let loose_iterations = iterations(&factor) - exact_iterations;
        assert!(loose_iterations < exact_iterations, "{loose_iterations} against {exact_iterations}");
        let mut r = vec![0.0; h.dim()];
        h.matvec_serial(&loose, &mut r);
        r.iter_mut().zip(&bt).for_each(|(r, b)| *r = b - *r);
        project_out_translations(&mut r);
        let residual = crate::flat::dot(&r, &r).sqrt() / b_norm;
        assert!(residual <= 1.1e-3 && residual > 1e-10, "relative residual {residual:e}");
        assert_eq!(factor.solve_to(&b, 1e-20), exact);
        let dense = RestrictedFactor::with_diagonal_shift(&h, 0.0).unwrap();
        assert_eq!(dense.solve_to(&b, 1e-3), dense.solve(&b));
    }

    #[test]
    fn a_check_that_does_not_converge_gives_the_direct_factor() {
        let (_, h) = small_packing();
        let factor = RestrictedFactor::preconditioned(Arc::new(h.clone()), 0.0, 0.0, None).unwrap();
        assert!(factor.is_sparse() && factor.iterative_statistics().is_none());
        assert_eq!(factor.fallback(), Some(CHECK_NOT_CONVERGED));
    }

    /// A contact network that is not positive definite is shifted until it factorizes, up to
    /// the cap: with no contacts kept at all (P_c = 0) the first shift, 0.1, and with a cap of 0
    /// none. At the small packing sheared affinely by 0.01 (λ_min < 0, P_c not positive
    /// definite) the preconditioned route's lowest mode, by Davidson on the shifted network, is
    /// the dense eigensolver's, and the state is refused as not positive definite.
    #[test]
    fn a_contact_network_that_does_not_hold_is_shifted() {
        let (_, mut cleared) = small_packing();
        cleared.contacts.clear();
        let (_, shift) = ContactPreconditioner::definite(&cleared, 0.0, 0.0, MAX_PRECONDITIONER_SHIFT).unwrap();
        assert_eq!(shift, precondition::FIRST_EXTRA_SHIFT);
        assert!(matches!(ContactPreconditioner::definite(&cleared, 0.0, 0.0, 0.0), Err(Error::InvalidState(_))));

        let (mut s, _) = small_packing();
        s.cell.shear_affinely(&mut s.positions, 0.01);
        let ff = ForceField::new(&s).unwrap();
        let h = Hessian::assemble(&s, &ff.potential, &ff.list);
        assert!(matches!(ContactPreconditioner::shifted(&h, 0.0), Err(Error::InvalidState(_))));
        let dense = dense_modes(&h, 1).unwrap();
        assert!(dense.values[0] < 0.0);
        let pre = Solver::new(LinearAlgebra::Preconditioned).restricted_modes(&h, 1, &ff.list).unwrap();
        let r = ((pre.values[0] - dense.values[0]) / dense.values[0]).abs();
        assert!(r <= 1e-10, "λ_min {} against {}", pre.values[0], dense.values[0]);
        let refused = RestrictedFactor::preconditioned(Arc::new(h), 0.0, EIGEN_TOLERANCE, None);
        assert!(matches!(refused, Err(Error::InvalidState(_))));
    }
}

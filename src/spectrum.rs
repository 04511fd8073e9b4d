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

use crate::flat::dot;
use crate::flat::max_propagating_nan;
use crate::flat::norm;
use crate::flat::project_out_translations;
use crate::hessian::Hessian;
use crate::{Error, Result};
use faer::Mat;

/// The parallel split of every dense factorization, triangular solve and eigendecomposition
/// here: two ways, whatever the size of the rayon pool. faer's default split follows the pool's
/// thread count, and a different split sums in a different order, so results would change in
/// the last bits with `--threads`. Fixed at the call, it holds for every caller of the library
/// (the program, the tests, bindings), with no process-wide setting.
pub fn dense_parallelism() -> faer::Par {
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
pub fn gershgorin_bound(h: &Hessian) -> f64 {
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
pub fn shifted_dense(h: &Hessian) -> (Mat<f64>, f64) {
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
    /// Eigenvalues λ_1 ≤ λ_2 ≤ … [energy/length²].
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

/// A factorization of H' for applying H⁺ and for shift-invert Lanczos.
#[derive(Clone)]
pub struct RestrictedFactor {
    dim: usize,
    /// The Cholesky factor L of H' = L Lᵀ (lower triangle; the strict upper triangle is unused).
    lower: Mat<f64>,
}

impl RestrictedFactor {
    /// Cholesky of H'. Fails (with [`Error::InvalidState`]) when H is not positive definite on
    /// the complement of the translations, i.e. at or beyond an instability.
    pub fn new(h: &Hessian) -> Result<Self> {
        Self::with_diagonal_shift(h, 0.0)
    }

    /// Cholesky of H' + μ 1: positive definite for μ > −λ_min. With μ > 0 it is the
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
            .map_err(|_| {
                Error::InvalidState("the Hessian is not positive definite on the complement of the translations (an unstable state or a saddle)".into())
            })?;
        Ok(Self { dim: h.dim(), lower })
    }

    fn solve_columns(&self, rhs: faer::MatMut<'_, f64>) {
        use faer::linalg::triangular_solve as tri;
        let par = dense_parallelism();
        let mut rhs = rhs;
        tri::solve_lower_triangular_in_place(self.lower.as_ref(), rhs.as_mut(), par);
        tri::solve_upper_triangular_in_place(self.lower.transpose(), rhs.as_mut(), par);
    }

    /// H⁺ v: v is projected onto the complement first, and so is the result.
    pub fn solve(&self, v: &[f64]) -> Vec<f64> {
        let mut x = v.to_vec();
        self.solve_in_place(&mut x);
        x
    }

    /// In-place H⁺ v.
    pub fn solve_in_place(&self, v: &mut [f64]) {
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
    pub fn lowest_modes(&self, k: usize, start: Option<&[f64]>, tol: f64) -> Result<Modes> {
        let dim = self.dim;
        let k = k.max(1).min(dim - 2);
        let max_m = (dim - 2).min(k * 8 + 120);
        let mut q: Vec<Vec<f64>> = Vec::with_capacity(max_m + 1);
        let mut v0 = match start {
            Some(s) => s.to_vec(),
            None => vec![0.0; dim],
        };
        // Add a fixed pseudo-random component so a start vector never misses a mode.
        let mut seed = 0x2545F4914F6CDD1Du64;
        let weight = if start.is_some() { 1e-3 } else { 1.0 };
        for x in v0.iter_mut() {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            *x += weight * ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
        }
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
            // Full reorthogonalization, twice (Kahan's "twice is enough").
            for _ in 0..2 {
                for qi in &q {
                    let c = dot(&w, qi);
                    w.iter_mut().zip(qi).for_each(|(x, y)| *x -= c * y);
                }
            }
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
                        let mut y = vec![0.0; dim];
                        for (row, qi) in q.iter().enumerate().take(steps) {
                            let c = s[(row, col)];
                            y.iter_mut().zip(qi).for_each(|(x, v)| *x += c * v);
                        }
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

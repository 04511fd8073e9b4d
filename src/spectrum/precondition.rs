//! The contact-network preconditioner of the restricted Hessian, and conjugate gradients on it.
//!
//! At the paper's parameters (K_n = 2·10⁴, α = 0.1, φ = 0.9) the Coulomb part of H is a few per
//! cent of its Hertz part, and the Hertz part lives on the contact network: ~6 contacts per
//! particle against the ~380 neighbours within R_c = 12.5. So H restricted to the contact pairs
//! (r < (d_i + d_j)/2) — each diagonal block set again to minus the sum of its row's kept
//! off-diagonal blocks, so that P shares H's translation invariance — is a sparse matrix close to
//! H whose Cholesky factor is ~80× smaller than H's at N = 10⁴. The spectrum of P⁻¹H on the
//! complement of the translations lies in [0.96, 1.03] there, so conjugate gradients
//! preconditioned by P solve H x = b to 10⁻¹⁰ in a handful of iterations without any factor
//! of H.
//!
//! [`ContactPreconditioner`] is P's factor; [`preconditioned_cg`] the solve (the crate's one
//! conjugate-gradient loop, which the inexact Newton steps of `minimize` share), which also
//! returns the extreme Ritz values of P⁻¹H from its own coefficients (the Lanczos tridiagonal
//! hidden in CG), so every solve measures the quality of its preconditioner. P is not guaranteed to be
//! positive definite at every parameter (small K_n, strong fields) or to precondition well: the
//! factorization then fails with [`Error::InvalidState`], and a solve that does not converge in its
//! budget says so ([`Error::NotConverged`]), so that a caller can fall back to the direct route.

use super::{ApproximateInverse, RestrictedFactor};
use crate::error::{Error, Result};
use crate::flat::{dot, project_out_translations};
use crate::hessian::{Block, Hessian};
use crate::state::State;

/// Which pairs of H the preconditioner keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PreconditionerPairs {
    /// The Hertz contacts, r < (d_i + d_j)/2.
    Contacts,
    /// Every pair closer than this distance \[d\] (contacts and their first Coulomb shell at
    /// ~2 d: a better preconditioner, with ~1.6× the factor's fill at N = 10⁴).
    Within(f64),
}

/// The kept pairs' blocks of `h` with the diagonal re-summed: P_ii = −Σ_j P_ij. The contacts
/// are those `h` was assembled with ([`Hessian::contacts`]); pairs within a distance are
/// measured at `state`.
pub fn restricted_to_pairs(h: &Hessian, state: &State, pairs: PreconditionerPairs) -> Hessian {
    match pairs {
        PreconditionerPairs::Contacts => contact_network(h),
        PreconditionerPairs::Within(reach) => {
            let within = |i: usize, j: usize| {
                let (pi, pj) = (state.positions[i], state.positions[j]);
                let (dx, dy) = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
                (dx * dx + dy * dy).sqrt() < reach
            };
            let kept = (0..h.pairs.len()).filter(|&k| within(h.pairs[k].0 as usize, h.pairs[k].1 as usize));
            resummed(h, kept)
        }
    }
}

/// P_c: the contact blocks of `h` with the diagonal re-summed.
pub fn contact_network(h: &Hessian) -> Hessian {
    resummed(h, h.contacts.iter().map(|&k| k as usize))
}

/// The blocks `kept` (indices into `h.pairs`, ascending) with each diagonal block minus the sum
/// of its row's kept blocks, so that P shares H's translation invariance.
fn resummed(h: &Hessian, kept: impl Iterator<Item = usize>) -> Hessian {
    let mut blocks: Vec<(u32, u32, Block)> = Vec::new();
    let mut contacts = Vec::new();
    let mut is_contact = h.contacts.iter().peekable();
    for k in kept {
        while is_contact.next_if(|&&c| (c as usize) < k).is_some() {}
        if is_contact.next_if(|&&c| c as usize == k).is_some() {
            contacts.push(blocks.len() as u32);
        }
        blocks.push(h.pairs[k]);
    }
    let mut diagonal = vec![[0.0; 3]; h.n];
    for &(i, j, b) in &blocks {
        for k in [i as usize, j as usize] {
            for (d, e) in diagonal[k].iter_mut().zip(b) {
                *d -= e;
            }
        }
    }
    Hessian { n: h.n, pairs: blocks, diagonal, contacts }
}

/// The first extra shift of a contact network that is not positive definite
/// ([`ContactPreconditioner::definite`]) [q²/d⁴]: contact stiffnesses are 10²–10³ at the paper's
/// K_n and the Coulomb terms 10⁻³–1, so 0.1 costs CG and Davidson a few outlying eigenvalues.
pub const FIRST_EXTRA_SHIFT: f64 = 0.1;

/// The factor by which that shift grows until the network factorizes.
pub const EXTRA_SHIFT_GROWTH: f64 = 10.0;

/// The sparse Cholesky of the restricted P (the last particle pinned, MODEL.md "The translation
/// zero modes on the sparse route"), or of P + μ1 whole for a shift μ > 0: P⁺ applied to a
/// vector of the complement.
pub struct ContactPreconditioner {
    factor: RestrictedFactor,
    /// Off-diagonal blocks kept.
    pub pairs: usize,
}

impl ContactPreconditioner {
    /// Factorize P of `h` at `state`. [`Error::InvalidState`] where P is not positive definite
    /// on the complement of the translations.
    pub fn new(h: &Hessian, state: &State, pairs: PreconditionerPairs) -> Result<Self> {
        Self::of(&restricted_to_pairs(h, state, pairs), 0.0)
    }

    /// Factorize P_c + μ1 of `h`'s contact network (μ ≥ 0), the preconditioner of H + μ1.
    pub fn shifted(h: &Hessian, mu: f64) -> Result<Self> {
        Self::of(&contact_network(h), mu)
    }

    /// The factor of P_c + (μ + σ)1 with the smallest extra shift σ of `first_extra`, then
    /// (from 0.1, or from `first_extra`) ten times larger, up to `max_extra`, that factorizes,
    /// and σ. A contact network that is not positive definite on its own (a particle held by
    /// Coulomb forces alone, or an affinely stepped state whose compressed contacts' negative
    /// tangential stiffness wins) still preconditions H + μ1 once shifted: CG and Davidson work
    /// on H + μ1 itself and need only a positive definite preconditioner. [`Error::InvalidState`]
    /// where no shift up to `max_extra` factorizes.
    pub fn definite(h: &Hessian, mu: f64, first_extra: f64, max_extra: f64) -> Result<(Self, f64)> {
        let network = contact_network(h);
        let mut extra = first_extra;
        loop {
            match Self::of(&network, mu + extra) {
                Ok(p) => return Ok((p, extra)),
                Err(Error::InvalidState(m)) => {
                    extra = if extra == 0.0 { FIRST_EXTRA_SHIFT } else { extra * EXTRA_SHIFT_GROWTH };
                    if extra > max_extra {
                        return Err(Error::InvalidState(m));
                    }
                }
                Err(e) => return Err(e),
            }
        }
    }

    fn of(p: &Hessian, mu: f64) -> Result<Self> {
        let factor = RestrictedFactor::sparse(p, mu, None).map_err(|e| match e {
            Error::InvalidState(m) => Error::InvalidState(format!("the contact preconditioner: {m}")),
            other => other,
        })?;
        Ok(Self { factor, pairs: p.pairs.len() })
    }

    /// Stored entries of P's lower triangle (pinned) and of its Cholesky factor.
    pub fn nnz(&self) -> (usize, usize) {
        self.factor.nnz()
    }

    /// z = P⁺ r (projected onto the complement of the translations).
    pub(crate) fn apply(&self, r: &[f64]) -> Vec<f64> {
        self.factor.solve(r)
    }
}

impl ApproximateInverse for ContactPreconditioner {
    fn dim(&self) -> usize {
        ApproximateInverse::dim(&self.factor)
    }
    /// One right-hand side at a time: with P's small factor a solve is bound by its passes over
    /// the factor, and faer's blocked solve of two columns took 4× one column's time at
    /// N = 10⁴ (7.6 ms against 1.8 ms).
    fn solve_many(&self, vs: &[Vec<f64>]) -> Vec<Vec<f64>> {
        vs.iter().map(|v| self.factor.solve(v)).collect()
    }
    fn block(&self) -> usize {
        1
    }
}

/// A solve by [`preconditioned_cg`].
#[derive(Debug, Clone)]
pub struct CgSolution {
    /// x with H x = b on the complement of the translations.
    pub x: Vec<f64>,
    /// Iterations taken (products with H).
    pub iterations: usize,
    /// ‖b − H x‖ / ‖b‖ at the end, from the recurrence.
    pub relative_residual: f64,
    /// The smallest and the largest Ritz value of P⁻¹H after the last iteration (the extreme
    /// eigenvalues of the CG-Lanczos tridiagonal): bounds from inside on its spectrum, whose
    /// ratio estimates the condition number the preconditioner leaves.
    pub ritz_range: [f64; 2],
}

/// Solve H x = b on the complement of the translations (b is projected onto it) by conjugate
/// gradients preconditioned with P, to ‖b − H x‖ ≤ `tol` ‖b‖, in at most `max_iterations`.
pub fn preconditioned_cg(
    h: &Hessian,
    p: &ContactPreconditioner,
    b: &[f64],
    tol: f64,
    max_iterations: usize,
) -> Result<CgSolution> {
    shifted_cg(h, 0.0, p, b, tol, max_iterations)
}

/// [`preconditioned_cg`] for (H + μ1) x = b, μ ≥ 0, with `p` normally the factor of P + μ1
/// ([`ContactPreconditioner::shifted`]).
pub fn shifted_cg(
    h: &Hessian,
    mu: f64,
    p: &ContactPreconditioner,
    b: &[f64],
    tol: f64,
    max_iterations: usize,
) -> Result<CgSolution> {
    let dim = h.dim();
    if b.len() != dim {
        return Err(Error::InvalidArgument(format!("right-hand side of length {} for a {dim}-dimensional H", b.len())));
    }
    let mut r = b.to_vec();
    project_out_translations(&mut r);
    let b_norm = dot(&r, &r).sqrt();
    if b_norm == 0.0 {
        return Ok(CgSolution { x: vec![0.0; dim], iterations: 0, relative_residual: 0.0, ritz_range: [f64::NAN; 2] });
    }
    let run = conjugate_gradients(h, mu, &|r| p.apply(r), r, &|r| dot(r, r).sqrt() / b_norm <= tol, max_iterations);
    let relative = dot(&run.residual, &run.residual).sqrt() / b_norm;
    match run.end {
        CgEnd::Converged => Ok(CgSolution {
            x: run.x,
            iterations: run.iterations,
            relative_residual: relative,
            ritz_range: ritz_range(&run.alphas, &run.betas),
        }),
        CgEnd::NonPositiveCurvature(curvature) => Err(Error::InvalidState(format!(
            "preconditioned CG: H is not positive definite along its search direction (dᵀHd = {curvature:e} at iteration {})",
            run.iterations
        ))),
        // Without a trust radius the loop never ends on a boundary.
        CgEnd::OutOfIterations | CgEnd::Boundary { .. } => Err(Error::NotConverged(format!(
            "preconditioned CG: ‖b − Hx‖/‖b‖ = {relative:.2e} after {max_iterations} iterations (tolerance {tol:e}); the preconditioner does not capture H here"
        ))),
    }
}

/// How a run of [`conjugate_gradients`] ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum CgEnd {
    /// The residual met the caller's test.
    Converged,
    /// A search direction d with dᵀ(H + μ1)d ≤ 0 (that value), or a preconditioned residual
    /// with rᵀz ≤ 0: H + μ1 is not positive definite, or the preconditioner not.
    NonPositiveCurvature(f64),
    /// The iterations ran out first.
    OutOfIterations,
    /// With a trust radius: the iterate reached its boundary, along a direction of non-positive
    /// curvature (`negative_curvature`) or before the residual met the test (Steihaug–Toint).
    Boundary {
        /// Whether the direction had non-positive curvature.
        negative_curvature: bool,
    },
}

/// A run of [`conjugate_gradients`].
pub(crate) struct CgRun {
    /// The iterate (projected off the translations where it converged).
    pub x: Vec<f64>,
    /// The recurrence's residual b − (H + μ1) x.
    pub residual: Vec<f64>,
    /// Products with H taken.
    pub iterations: usize,
    pub end: CgEnd,
    /// ‖x‖_M from the recurrences (Δ on the boundary), where a trust radius was given.
    pub m_norm: f64,
    /// CG's step lengths α_k and ratios β_k, from which the Lanczos tridiagonal of the
    /// preconditioned operator follows ([`ritz_range`]).
    pub alphas: Vec<f64>,
    pub betas: Vec<f64>,
}

/// The one conjugate-gradient loop of the crate: (H + μ1) x = b on the complement of the
/// translations (`b` on it already), preconditioned by `precondition` (an approximation of the
/// inverse, symmetric positive definite: the contact network's factor, or a lagged factor of H),
/// from x = 0 until `converged(r)` holds for the residual r (tested before the first iteration
/// too), a direction of non-positive curvature, or `max_iterations` products with H. Every
/// solve by conjugate gradients ([`shifted_cg`], and the inexact Newton steps of
/// `minimize::conjugate_gradient`) is this loop with its own stopping test.
pub(crate) fn conjugate_gradients(
    h: &Hessian,
    mu: f64,
    precondition: &dyn Fn(&[f64]) -> Vec<f64>,
    b: Vec<f64>,
    converged: &dyn Fn(&[f64]) -> bool,
    max_iterations: usize,
) -> CgRun {
    truncated_conjugate_gradients(h, mu, precondition, b, converged, max_iterations, None)
}

/// [`conjugate_gradients`] with an optional trust radius Δ in the preconditioner's norm
/// ‖x‖_M = (xᵀ M x)^{1/2}, M the inverse of `precondition` (Steihaug 1983; Conn, Gould & Toint,
/// *Trust-Region Methods*, Alg. 7.5.1): the iterates minimize the quadratic model
/// ½ xᵀ(H + μ1)x − bᵀx, their M-norms grow monotonically, and where a direction of non-positive
/// curvature is met or the next iterate would leave the region, the run ends on the boundary
/// along that direction ([`CgEnd::Boundary`]). The M-norms follow from CG's own scalars, with no
/// product with M: xᵀMd and dᵀMd are updated by the recurrences of Alg. 7.5.1. Without a radius
/// the iterates are those of the plain loop, bit for bit.
pub(crate) fn truncated_conjugate_gradients(
    h: &Hessian,
    mu: f64,
    precondition: &dyn Fn(&[f64]) -> Vec<f64>,
    b: Vec<f64>,
    converged: &dyn Fn(&[f64]) -> bool,
    max_iterations: usize,
    radius: Option<f64>,
) -> CgRun {
    let dim = b.len();
    let mut run = CgRun {
        x: vec![0.0; dim],
        residual: b,
        iterations: 0,
        end: CgEnd::OutOfIterations,
        m_norm: 0.0,
        alphas: Vec::new(),
        betas: Vec::new(),
    };
    if converged(&run.residual) {
        run.end = CgEnd::Converged;
        return run;
    }
    let (x, r) = (&mut run.x, &mut run.residual);
    let mut z = precondition(r);
    let mut d = z.clone();
    let mut rz = dot(r, &z);
    let mut hd = vec![0.0; dim];
    // ‖x‖²_M, xᵀMd and ‖d‖²_M (x = 0 and d = z at the start, so dᵀMd = rᵀz).
    let (mut xmx, mut xmd, mut dmd) = (0.0, 0.0, rz);
    for k in 1..=max_iterations {
        run.iterations = k;
        h.matvec(&d, &mut hd);
        if mu != 0.0 {
            hd.iter_mut().zip(&d).for_each(|(y, x)| *y += mu * x);
        }
        project_out_translations(&mut hd);
        let curvature = dot(&d, &hd);
        if !(rz > 0.0) || (!(curvature > 0.0) && radius.is_none()) {
            run.end = CgEnd::NonPositiveCurvature(curvature);
            return run;
        }
        if let Some(delta) = radius {
            let alpha = rz / curvature;
            let beyond = xmx + 2.0 * alpha * xmd + alpha * alpha * dmd >= delta * delta;
            if !(curvature > 0.0) || beyond {
                to_boundary(x, &d, [xmx, xmd, dmd], delta);
                run.end = CgEnd::Boundary { negative_curvature: !(curvature > 0.0) };
                run.m_norm = delta;
                return run;
            }
            xmx += 2.0 * alpha * xmd + alpha * alpha * dmd;
            run.m_norm = xmx.sqrt();
        }
        let alpha = rz / curvature;
        for i in 0..dim {
            x[i] += alpha * d[i];
            r[i] -= alpha * hd[i];
        }
        run.alphas.push(alpha);
        if converged(r) {
            project_out_translations(x);
            run.end = CgEnd::Converged;
            return run;
        }
        z = precondition(r);
        let rz_next = dot(r, &z);
        let beta = rz_next / rz;
        run.betas.push(beta);
        xmd = beta * (xmd + alpha * dmd);
        dmd = rz_next + beta * beta * dmd;
        rz = rz_next;
        for i in 0..dim {
            d[i] = z[i] + beta * d[i];
        }
    }
    run
}

/// x moved along d to the trust region's boundary, ‖x + τd‖_M = Δ with τ ≥ 0 (the positive root
/// of xᵀMx + 2τ xᵀMd + τ² dᵀMd = Δ², `m_products` = [xᵀMx, xᵀMd, dᵀMd]), then projected.
fn to_boundary(x: &mut [f64], d: &[f64], m_products: [f64; 3], delta: f64) {
    let [xmx, xmd, dmd] = m_products;
    let tau = (-xmd + (xmd * xmd + dmd * (delta * delta - xmx)).max(0.0).sqrt()) / dmd;
    x.iter_mut().zip(d).for_each(|(xi, di)| *xi += tau * di);
    project_out_translations(x);
}

/// The extreme eigenvalues of the CG-Lanczos tridiagonal of `alphas` (k of them) and `betas`
/// (at least k − 1).
fn ritz_range(alphas: &[f64], betas: &[f64]) -> [f64; 2] {
    let k = alphas.len();
    let t = faer::Mat::<f64>::from_fn(k, k, |i, j| {
        if i == j {
            1.0 / alphas[i] + if i > 0 { betas[i - 1] / alphas[i - 1] } else { 0.0 }
        } else if j == i + 1 {
            betas[i].sqrt() / alphas[i]
        } else if i == j + 1 {
            betas[j].sqrt() / alphas[j]
        } else {
            0.0
        }
    });
    match t.self_adjoint_eigenvalues(faer::Side::Lower) {
        Ok(values) => [values[0], values[k - 1]],
        Err(_) => [f64::NAN; 2],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The small fixture (N = 200) sheared affinely by `strain`: its H, the contact network's
    /// P_c + μ1 and the projected forces.
    fn sheared_fixture(strain: f64, mu: f64) -> (Hessian, Hessian, ContactPreconditioner, Vec<f64>) {
        let (h, pc, p, f, _) = sheared_fixture_shifted(strain, &[mu]);
        (h, pc, p, f)
    }

    /// [`sheared_fixture`] with the first of `shifts` that factorizes, and that shift.
    fn sheared_fixture_shifted(
        strain: f64,
        shifts: &[f64],
    ) -> (Hessian, Hessian, ContactPreconditioner, Vec<f64>, f64) {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/small_packing_n200_rc6.xyz");
        let mut state = crate::io::read_extxyz(std::path::Path::new(path)).unwrap();
        state.cell.shear_affinely(&mut state.positions, strain);
        let mut ff = crate::observables::ForceField::new(&state).unwrap();
        let mut f = ff.evaluate(&state).unwrap().flat_forces();
        project_out_translations(&mut f);
        let h = Hessian::assemble(&state, &ff.potential, &ff.list);
        let (p, mu) = shifts
            .iter()
            .find_map(|&mu| ContactPreconditioner::shifted(&h, mu).ok().map(|p| (p, mu)))
            .expect("a shift that factorizes");
        let network = contact_network(&h);
        (h, network, p, f, mu)
    }

    /// xᵀ(P + μ1)x by products with P itself (not the recurrences).
    fn m_norm_squared(p: &Hessian, mu: f64, x: &[f64]) -> f64 {
        let mut px = vec![0.0; x.len()];
        p.matvec(x, &mut px);
        dot(x, &px) + mu * dot(x, x)
    }

    /// With a radius the run never reaches, the truncated loop is the plain one, bit for bit.
    #[test]
    fn a_radius_not_reached_changes_no_bit_of_the_solve() {
        let (h, _, p, f) = sheared_fixture(1e-4, 0.0);
        let fnorm = dot(&f, &f).sqrt();
        let test = |r: &[f64]| dot(r, r).sqrt() <= 1e-10 * fnorm;
        let plain = conjugate_gradients(&h, 0.0, &|r| p.apply(r), f.clone(), &test, 200);
        let wide = truncated_conjugate_gradients(&h, 0.0, &|r| p.apply(r), f, &test, 200, Some(1e6));
        assert_eq!(plain.end, CgEnd::Converged);
        assert_eq!(wide.end, CgEnd::Converged);
        assert_eq!(plain.x, wide.x);
        assert_eq!(plain.iterations, wide.iterations);
    }

    /// A radius inside the Newton step ends the run on the boundary: ‖x‖_P computed from P
    /// itself equals Δ, and the recurrences' ‖x‖_P of the last interior iterate is that of the
    /// iterate (checked by stopping there with a radius just beyond it).
    #[test]
    fn a_radius_inside_the_newton_step_ends_on_the_boundary() {
        let mu = 0.1;
        let (h, pc, p, f) = sheared_fixture(1e-4, mu);
        let fnorm = dot(&f, &f).sqrt();
        let test = |r: &[f64]| dot(r, r).sqrt() <= 1e-10 * fnorm;
        let newton = conjugate_gradients(&h, 0.0, &|r| p.apply(r), f.clone(), &test, 200);
        let full = m_norm_squared(&pc, mu, &newton.x).sqrt();
        for share in [0.9, 0.5, 0.1, 1e-3] {
            let delta = share * full;
            let run = truncated_conjugate_gradients(&h, 0.0, &|r| p.apply(r), f.clone(), &test, 200, Some(delta));
            assert_eq!(run.end, CgEnd::Boundary { negative_curvature: false }, "Δ = {share} of the Newton step");
            let measured = m_norm_squared(&pc, mu, &run.x).sqrt();
            assert!(((measured - delta) / delta).abs() <= 1e-9, "‖x‖_P = {measured:e} against Δ = {delta:e}");
            assert_eq!(run.m_norm, delta);
            // The model decreases: m(x) = ½ xᵀHx − fᵀx < 0.
            let mut hx = vec![0.0; run.x.len()];
            h.matvec(&run.x, &mut hx);
            assert!(0.5 * dot(&run.x, &hx) - dot(&f, &run.x) < 0.0);
        }
        // An interior end: the recurrences' norm is the iterate's own.
        let loose = |r: &[f64]| dot(r, r).sqrt() <= 1e-2 * fnorm;
        let run = truncated_conjugate_gradients(&h, 0.0, &|r| p.apply(r), f, &loose, 200, Some(2.0 * full));
        assert_eq!(run.end, CgEnd::Converged);
        let measured = m_norm_squared(&pc, mu, &run.x).sqrt();
        assert!(((measured - run.m_norm) / measured).abs() <= 1e-9, "{measured:e} against {:e}", run.m_norm);
    }

    /// Where H has a negative direction (an unstable state: a strong affine shear), the run meets
    /// it and ends on the boundary along it, the model decreasing.
    #[test]
    fn negative_curvature_ends_on_the_boundary() {
        let (h, pc, p, f, mu) = sheared_fixture_shifted(0.05, &[1.0, 10.0, 100.0, 1e3, 1e4]);
        let fnorm = dot(&f, &f).sqrt();
        let test = |r: &[f64]| dot(r, r).sqrt() <= 1e-12 * fnorm;
        let plain = conjugate_gradients(&h, 0.0, &|r| p.apply(r), f.clone(), &test, 500);
        if !matches!(plain.end, CgEnd::NonPositiveCurvature(_)) {
            panic!("the sheared fixture is expected to be unstable: {:?}", plain.end);
        }
        // A radius far beyond the iterates before the negative direction.
        let delta = 1e8;
        let run = truncated_conjugate_gradients(&h, 0.0, &|r| p.apply(r), f.clone(), &test, 500, Some(delta));
        assert_eq!(run.end, CgEnd::Boundary { negative_curvature: true });
        assert_eq!(run.iterations, plain.iterations);
        let measured = m_norm_squared(&pc, mu, &run.x).sqrt();
        assert!(((measured - delta) / delta).abs() <= 1e-9, "‖x‖_P = {measured:e}");
        let mut hx = vec![0.0; run.x.len()];
        h.matvec(&run.x, &mut hx);
        assert!(0.5 * dot(&run.x, &hx) - dot(&f, &run.x) < 0.0);
    }

    #[test]
    fn the_ritz_range_of_a_one_step_solve_is_the_rayleigh_quotient() {
        // One CG step with α = 1/θ: the tridiagonal is [θ].
        assert_eq!(ritz_range(&[0.5], &[]), [2.0, 2.0]);
    }
}

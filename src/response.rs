//! The linear response of a stable state: its Hessian H, the factorization of H restricted to
//! the complement of the translations (H⁺, MODEL.md "Hessian"), the non-affine force Ξ and
//! the Born shear modulus (MODEL.md, "Non-affine force and moduli"). The minimizers use its
//! factorization for chord iterations and predictors; the moduli and the event analysis read
//! H⁺ Ξ and H⁺ q from it.

use crate::control::Control;
use crate::flat::displace;
use crate::hessian::{shear_response, Hessian};
use crate::observables::ForceField;
use crate::spectrum::{FactorRecipe, RestrictedFactor, Solver};
use crate::state::State;
use crate::Result;
use std::sync::{Arc, OnceLock};

/// The non-affine force, Born modulus, Hessian and factorized restricted Hessian of a state.
#[derive(Clone)]
pub struct LinearResponse {
    /// Ξ (2N).
    pub xi: Vec<f64>,
    /// μ_Born.
    pub born_shear: f64,
    /// The factorization giving H⁺ (shared: protocol points are cloned while bracketing);
    /// empty once released ([`LinearResponse::release_factor`]) until it is needed again.
    factor: OnceLock<Arc<RestrictedFactor>>,
    /// How to compute that factorization again from `hessian`, with the same bits.
    recipe: FactorRecipe,
    /// The Hessian blocks of this state.
    pub hessian: Arc<Hessian>,
    /// The tolerance of its eigensolves (that of the solver it was built with).
    eigen_tolerance: f64,
    /// dr/dc = H⁺ ∂F/∂c on its own factorization, for each control ([`Control::index`]), once
    /// computed: an event analysis asks for a point's tangent in λ's slope and again in the
    /// predictor of every trial stepped from it, and on the preconditioned route each is a
    /// whole CG solve. The factorization computed again after a release has the same bits,
    /// so the tangent stays valid.
    tangents: [OnceLock<Arc<[f64]>>; 3],
}

impl LinearResponse {
    /// Assemble and factorize at `state` on `solver`'s route.
    pub fn new(state: &State, ff: &mut ForceField, solver: &Solver) -> Result<Self> {
        Self::assembled(state, ff, solver, None)
    }

    /// [`LinearResponse::new`] at a state near one whose lowest mode is `start` (the previous
    /// point of a branch): [`Solver::factorize_near`].
    pub fn near(state: &State, ff: &mut ForceField, solver: &Solver, start: &[f64]) -> Result<Self> {
        Self::assembled(state, ff, solver, Some(start))
    }

    fn assembled(state: &State, ff: &mut ForceField, solver: &Solver, start: Option<&[f64]>) -> Result<Self> {
        ff.list.update(state)?;
        let hessian = Arc::new(Hessian::assemble(state, &ff.potential, &ff.list));
        let factor = solver.factorize_near(&hessian, 0.0, &ff.list, start)?;
        Ok(Self::with_parts(state, ff, solver, hessian, factor))
    }

    /// The response at `state` with its factorization deferred: assembled, Ξ and μ_Born
    /// computed, and the recipe of the factorization taken (on the sparse route the symbolic
    /// analysis of the list's pattern), but nothing factorized until [`LinearResponse::factor`]
    /// is called. That factorization has the bits of [`LinearResponse::new`]'s at this state.
    /// A point whose steps use an earlier factorization (MODEL.md, "Lagged factorization")
    /// never pays for its own unless an analysis asks for it.
    pub(crate) fn deferred(state: &State, ff: &mut ForceField, solver: &Solver) -> Result<Self> {
        ff.list.update(state)?;
        let hessian = Arc::new(Hessian::assemble(state, &ff.potential, &ff.list));
        hessian.ensure_finite()?;
        let recipe = solver.recipe(&hessian, 0.0, &ff.list)?;
        Ok(Self::with_recipe(state, ff, solver, hessian, recipe, OnceLock::new()))
    }

    /// The response at `state` from its Hessian and that Hessian's factorization, computed
    /// elsewhere (e.g. by the last iteration of a Newton polish at this state, on `solver`).
    pub(crate) fn from_factorized(
        state: &State,
        ff: &mut ForceField,
        solver: &Solver,
        hessian: Arc<Hessian>,
        factor: RestrictedFactor,
    ) -> Result<Self> {
        ff.list.update(state)?;
        Ok(Self::with_parts(state, ff, solver, hessian, factor))
    }

    /// Ξ and μ_Born beside the given Hessian and factorization (the list valid for `state`).
    fn with_parts(
        state: &State,
        ff: &ForceField,
        solver: &Solver,
        hessian: Arc<Hessian>,
        factor: RestrictedFactor,
    ) -> Self {
        let recipe = factor.recipe();
        Self::with_recipe(state, ff, solver, hessian, recipe, OnceLock::from(Arc::new(factor)))
    }

    /// Ξ and μ_Born beside the Hessian, the factorization's recipe and the factorization where
    /// it is computed already.
    fn with_recipe(
        state: &State,
        ff: &ForceField,
        solver: &Solver,
        hessian: Arc<Hessian>,
        recipe: FactorRecipe,
        factor: OnceLock<Arc<RestrictedFactor>>,
    ) -> Self {
        let (xi, born_shear) = shear_response(state, &ff.potential, &ff.list);
        let tangents = Default::default();
        Self { eigen_tolerance: solver.eigen_tolerance, xi, born_shear, recipe, factor, hessian, tangents }
    }

    /// The factorization giving H⁺, computed again from the Hessian where it was released.
    pub fn factor(&self) -> &RestrictedFactor {
        self.factor.get_or_init(|| {
            // The same entries, route, shift and symbolic analysis as the factorization that
            // succeeded when this response was built: the same arithmetic, the same result.
            Arc::new(
                RestrictedFactor::from_recipe(&self.hessian, &self.recipe)
                    .expect("the Hessian of a stable point (factorized once, or λ_min > 0) factorizes with its recipe"),
            )
        })
    }

    /// The factorization giving H⁺, shared (computed first where it is not held).
    pub fn shared_factor(&self) -> Arc<RestrictedFactor> {
        self.factor();
        Arc::clone(self.factor.get().expect("just computed"))
    }

    /// Drop this response's share of the factorization (a dense factor is 32 MB at N = 1000):
    /// a point kept only for its data, not as the base of further steps, needs none. A later
    /// [`LinearResponse::factor`] computes it again, bit for bit.
    pub fn release_factor(&mut self) {
        self.factor = OnceLock::new();
    }

    /// Whether the factorization is held now (not released, or computed again since).
    pub fn holds_factor(&self) -> bool {
        self.factor.get().is_some()
    }

    /// λ_min and Ψ_min of the restricted H by shift-invert Lanczos on the factorization,
    /// warm-started from `start` (a nearby state's Ψ_min), whatever the size of the system.
    pub(crate) fn softest_mode(&self, start: Option<&[f64]>) -> Result<(f64, Vec<f64>)> {
        let mut mode = self.factor().lowest_modes(1, start, self.eigen_tolerance)?;
        Ok((mode.values[0], mode.vectors.remove(0)))
    }

    /// The `k` lowest modes of the restricted H (at most 2N − 2): shift-invert Lanczos on the
    /// factorization, or the dense eigendecomposition where `k` is a large share of 2N
    /// (`crate::spectrum::dense_modes_preferred`).
    pub fn lowest_modes(&self, k: usize) -> Result<crate::spectrum::Modes> {
        if crate::spectrum::dense_modes_preferred(k, self.hessian.dim()) {
            crate::spectrum::dense_modes(&self.hessian, k)
        } else {
            self.factor().lowest_modes(k, None, self.eigen_tolerance)
        }
    }
}

/// The branch's tangent and the linear-response predictor (MODEL.md, "AQS"): along a branch of
/// minima r(c), H dr/dc = ∂F/∂c, so dr/dc = H⁺ ∂F/∂c on the complement of the translations.
impl LinearResponse {
    /// dr/dc = H⁺ ∂F/∂c at `state`, the state this response belongs to (2N, non-affine part);
    /// computed once per control and kept.
    pub(crate) fn tangent(&self, state: &State, control: Control) -> Vec<f64> {
        self.own_tangent(state, control).to_vec()
    }

    fn own_tangent(&self, state: &State, control: Control) -> &[f64] {
        self.tangents[control.index()]
            .get_or_init(|| self.factor().solve(&control.force_derivative(state, &self.xi)).into())
    }

    /// dr/dc with the H⁺ of `factor` in place of this response's own where it is another: the
    /// factorization of a nearby state on the branch, lagged behind it (MODEL.md, "Lagged
    /// factorization"). `state` is the state this response belongs to.
    pub(crate) fn tangent_on(&self, factor: &RestrictedFactor, state: &State, control: Control) -> Vec<f64> {
        match self.factor.get() {
            Some(own) if std::ptr::eq(Arc::as_ptr(own), factor) => self.tangent(state, control),
            _ => factor.solve(&control.force_derivative(state, &self.xi)),
        }
    }

    /// The predictor of a control step: `stepped`, which is `base` with the control applied to
    /// c + dc, moves by H⁺ (∂F/∂c) dc. Toward an onset the branch bends like √(c_P − c), so the
    /// tangent undershoots the soft mode's move and the predicted state stays on the minimum's
    /// side of the saddle.
    pub fn predict(&self, base: &State, control: Control, dc: f64, stepped: &mut State) {
        self.predict_on(self.factor(), base, control, dc, stepped);
    }

    /// The predictor with the H⁺ of `factor` ([`LinearResponse::tangent_on`]).
    pub(crate) fn predict_on(
        &self,
        factor: &RestrictedFactor,
        base: &State,
        control: Control,
        dc: f64,
        stepped: &mut State,
    ) {
        displace(stepped, &self.tangent_on(factor, base, control), dc);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tangent kept is the solve on the response's own factorization, bit for bit, before
    /// and after the factorization is released; on another factorization (a lagged one) it is
    /// that factorization's solve, not the kept one.
    #[test]
    fn the_kept_tangent_is_the_own_factorizations_solve() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/small_packing_n200_rc6.xyz");
        let s = crate::io::read_extxyz(std::path::Path::new(path)).unwrap();
        let mut ff = ForceField::new(&s).unwrap();
        let solver = Solver::default();
        let mut response = LinearResponse::new(&s, &mut ff, &solver).unwrap();
        for control in [Control::StrainXy, Control::FieldX, Control::FieldY] {
            let want = response.factor().solve(&control.force_derivative(&s, &response.xi));
            assert_eq!(response.tangent(&s, control), want);
            assert_eq!(response.tangent_on(response.factor(), &s, control), want);
        }
        response.release_factor();
        let want = response.factor().solve(&Control::StrainXy.force_derivative(&s, &response.xi));
        assert_eq!(response.tangent(&s, Control::StrainXy), want);
        let mut sheared = s.clone();
        Control::StrainXy.apply(&mut sheared, 1e-3);
        let other = LinearResponse::new(&sheared, &mut ff, &solver).unwrap();
        let on_other = other.factor().solve(&Control::StrainXy.force_derivative(&s, &response.xi));
        assert_eq!(response.tangent_on(other.factor(), &s, Control::StrainXy), on_other);
        assert_ne!(on_other, want);
    }
}

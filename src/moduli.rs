//! The moduli of MODEL.md's table from H⁺, and the same moduli measured numerically by central
//! differences of fully relaxed states (paper Sect. "Theory of moduli", Eqs. chi and Sigma).
//!
//! | modulus | definition | Hessian formula |
//! |---|---|---|
//! | χ^{αβ} | dP^α/dE^β | (1/L²) q_α · H⁺ q_β |
//! | Σ | dP^x/dγ | A + B, A = P^y, B = −(1/L²) q_x · H⁺ Ξ |
//! | dP^y/dγ | | −(1/L²) q_y · H⁺ Ξ |
//! | e | dσ^xy/dE^x | (1/L²) (Ξ + E^x q_y) · H⁺ q_x |
//! | μ | dσ^xy/dγ | μ_Born − (1/L²) Ξ · H⁺ Ξ + E^x dP^y/dγ |
//!
//! The two field terms come from the gradient of σ^xy = (1/L²) ∂U_pair/∂γ|_reduced with respect
//! to the actual positions: it is (1/L²)(Ξ + ĝ), where ĝ_i^y = ∂U_pair/∂r_i^x, which at
//! mechanical equilibrium under a field equals q_i E^x. The Maxwell relation follows from
//! F(γ, E) = U_min/L² with dF/dγ = σ^xy − E^x P^y and dF/dE^x = −P^x:
//! e = P^y + E^x χ^{yx} − Σ.

use crate::flat::charge_vectors;
use crate::flat::displace;
use crate::flat::dot;
use crate::hessian::{born_shear_modulus, non_affine_force, Hessian};
use crate::minimize::{accelerated_chord, newton_polish, NewtonOptions};
use crate::observables::{polarization, ForceField};
use crate::spectrum::RestrictedFactor;
use crate::state::State;
use crate::Result;
use serde::Serialize;
use std::sync::Arc;

/// χ components [q²/energy] (per unit area).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Polarizability {
    /// χ^{xx}.
    pub xx: f64,
    /// χ^{xy} (= χ^{yx} by symmetry of H⁺).
    pub xy: f64,
    /// χ^{yy}.
    pub yy: f64,
}

/// The piezoelectric coefficient Σ = dP^x/dγ and its parts.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Piezo {
    /// Σ = A + B.
    pub total: f64,
    /// A = P^y.
    pub affine: f64,
    /// B = −(1/L²) q_x · H⁺ Ξ.
    pub nonaffine: f64,
}

/// All moduli of a state, by the Hessian formulas.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Moduli {
    /// Polarizability χ.
    pub chi: Polarizability,
    /// Piezoelectric coefficient Σ.
    pub piezo: Piezo,
    /// dP^y/dγ.
    #[serde(rename = "dPy_dgamma")]
    pub dpy_dgamma: f64,
    /// Electrostriction e = dσ^xy/dE^x.
    pub electrostriction: f64,
    /// Shear modulus μ = dσ^xy/dγ.
    pub shear_modulus: f64,
    /// μ_Born.
    pub born_shear: f64,
    /// λ_min of the restricted Hessian.
    pub lambda_min: f64,
}

/// The non-affine force, Born modulus, Hessian and factorized restricted Hessian of a state.
#[derive(Clone)]
pub struct LinearResponse {
    /// Ξ (2N).
    pub xi: Vec<f64>,
    /// μ_Born.
    pub born_shear: f64,
    /// The factorization giving H⁺ (shared: protocol points are cloned while bracketing).
    pub factor: Arc<RestrictedFactor>,
    /// The Hessian blocks of this state.
    pub hessian: Hessian,
}

impl LinearResponse {
    /// Assemble and factorize at `state` (the force field's list must be valid for it).
    pub fn new(state: &State, ff: &mut ForceField) -> Result<Self> {
        ff.list.update(state)?;
        let hessian = Hessian::assemble(state, &ff.potential, &ff.list);
        let factor = RestrictedFactor::new(&hessian)?;
        Ok(Self::with_parts(state, ff, hessian, factor))
    }

    /// The response at `state` from its Hessian and that Hessian's factorization, computed
    /// elsewhere (e.g. by the last iteration of a Newton polish at this state).
    pub fn from_factorized(
        state: &State,
        ff: &mut ForceField,
        hessian: Hessian,
        factor: RestrictedFactor,
    ) -> Result<Self> {
        ff.list.update(state)?;
        Ok(Self::with_parts(state, ff, hessian, factor))
    }

    /// Ξ and μ_Born beside the given Hessian and factorization (the list valid for `state`).
    fn with_parts(state: &State, ff: &ForceField, hessian: Hessian, factor: RestrictedFactor) -> Self {
        Self {
            xi: non_affine_force(state, &ff.potential, &ff.list),
            born_shear: born_shear_modulus(state, &ff.potential, &ff.list),
            factor: Arc::new(factor),
            hessian,
        }
    }

    /// The moduli at `state` by the table's formulas; `lambda_min` is passed in (it comes from
    /// the spectrum, computed by the caller).
    pub fn moduli(&self, state: &State, lambda_min: f64) -> Moduli {
        let area = state.cell.area();
        let (qx, qy) = charge_vectors(state);
        let sol = self.factor.solve_many(&[qx.clone(), qy.clone(), self.xi.clone()]);
        let (hqx, hqy, hxi) = (&sol[0], &sol[1], &sol[2]);
        let chi = Polarizability { xx: dot(&qx, hqx) / area, xy: dot(&qx, hqy) / area, yy: dot(&qy, hqy) / area };
        let p = polarization(state);
        let nonaffine = -dot(&qx, hxi) / area;
        let dpy_dgamma = -dot(&qy, hxi) / area;
        let ex = state.field[0];
        let electrostriction = (dot(&self.xi, hqx) + ex * dot(&qy, hqx)) / area;
        let shear_modulus = self.born_shear - dot(&self.xi, hxi) / area + ex * dpy_dgamma;
        Moduli {
            chi,
            piezo: Piezo { total: p[1] + nonaffine, affine: p[1], nonaffine },
            dpy_dgamma,
            electrostriction,
            shear_modulus,
            born_shear: self.born_shear,
            lambda_min,
        }
    }
}

/// A numeric derivative with its error estimate.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Derivative {
    /// Richardson-extrapolated central difference (4 D(δ) − D(2δ))/3 at the chosen step.
    pub value: f64,
    /// |R(δ) − R(4δ)|: the change of the extrapolated value between successive steps.
    pub error: f64,
}

/// Moduli measured by central differences of relaxed states, with error estimates.
#[derive(Debug, Clone, Serialize)]
pub struct NumericModuli {
    /// χ^{xx} = dP^x/dE^x.
    pub chi_xx: Derivative,
    /// χ^{yx} = dP^y/dE^x.
    pub chi_yx: Derivative,
    /// χ^{xy} = dP^x/dE^y.
    pub chi_xy: Derivative,
    /// χ^{yy} = dP^y/dE^y.
    pub chi_yy: Derivative,
    /// Σ = dP^x/dγ.
    pub piezo: Derivative,
    /// dP^y/dγ.
    #[serde(rename = "dPy_dgamma")]
    pub dpy_dgamma: Derivative,
    /// e = dσ^xy/dE^x.
    pub electrostriction: Derivative,
    /// μ = dσ^xy/dγ.
    pub shear_modulus: Derivative,
    /// μ_Born by central differences of σ^xy under the affine shear (no relaxation).
    pub born_shear: Derivative,
    /// Largest field step δE₀ tried.
    pub field_step: f64,
    /// Largest strain step δγ₀ tried.
    pub strain_step: f64,
}

/// A control parameter of the protocols and numeric derivatives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Control {
    /// γ, by an affine shear of the tracked positions and the box.
    StrainXy,
    /// E^x.
    FieldX,
    /// E^y.
    FieldY,
}

impl Control {
    /// The name used in files: "strain_xy", "field_x", "field_y".
    pub fn name(self) -> &'static str {
        match self {
            Control::StrainXy => "strain_xy",
            Control::FieldX => "field_x",
            Control::FieldY => "field_y",
        }
    }

    /// The control's current value in a state.
    pub fn value(self, state: &State) -> f64 {
        match self {
            Control::StrainXy => state.cell.strain_xy,
            Control::FieldX => state.field[0],
            Control::FieldY => state.field[1],
        }
    }

    /// Change the control by `delta`: an affine shear step of tracked positions and box, or a
    /// change of the field (no displacement).
    pub fn apply(self, state: &mut State, delta: f64) {
        match self {
            Control::StrainXy => state.cell.shear_affinely(&mut state.positions, delta),
            Control::FieldX => state.field[0] += delta,
            Control::FieldY => state.field[1] += delta,
        }
    }

    /// ∂F/∂c at fixed reduced coordinates: −Ξ for the strain, q_α for a field component. The
    /// linear-response displacement per unit control is H⁺ ∂F/∂c.
    pub fn force_derivative(self, state: &State, xi: &[f64]) -> Vec<f64> {
        let (qx, qy) = charge_vectors(state);
        match self {
            Control::StrainXy => xi.iter().map(|x| -x).collect(),
            Control::FieldX => qx,
            Control::FieldY => qy,
        }
    }
}

/// Observables recorded at each perturbed relaxed state: [P^x, P^y, σ^xy].
fn relaxed_observables(
    base: &State,
    ff: &mut ForceField,
    lr: &LinearResponse,
    control: Control,
    delta: f64,
    relax: bool,
) -> Result<[f64; 3]> {
    let mut s = base.clone();
    control.apply(&mut s, delta);
    if relax {
        // Linear-response predictor δr = H⁺ (∂F/∂c) δ, then chord/Newton to the f64 floor.
        let d = lr.factor.solve(&control.force_derivative(base, &lr.xi));
        displace(&mut s, &d, delta);
    }
    let ev = if relax {
        // Chord iterations on the base factorization reach the f64 floor in a few cheap steps
        // for these tiny perturbations; full Newton is the fallback.
        let chord = accelerated_chord(&mut s, ff, &lr.factor, 1e-10, 60, true)?;
        if chord.converged {
            chord.evaluation
        } else {
            newton_polish(
                &mut s,
                ff,
                &NewtonOptions {
                    tol: 1e-10,
                    max_iter: 30,
                    to_floor: true,
                    allow_indefinite: false,
                    end_at_factorized: false,
                },
            )?
            .evaluation
        }
    } else {
        ff.evaluate(&s)?
    };
    let p = polarization(&s);
    Ok([p[0], p[1], ev.stress()[1]])
}

/// Richardson-extrapolated central differences (4 D(δ) − D(2δ))/3 of each observable, from
/// relaxed states at ±δ and ±2δ.
fn richardson(
    base: &State,
    ff: &mut ForceField,
    lr: &LinearResponse,
    control: Control,
    delta: f64,
    relax: bool,
) -> Result<[f64; 3]> {
    let mut vals = [[0.0; 3]; 4];
    for (k, m) in [-2.0, -1.0, 1.0, 2.0].iter().enumerate() {
        vals[k] = relaxed_observables(base, ff, lr, control, m * delta, relax)?;
    }
    let mut out = [0.0; 3];
    for o in 0..3 {
        let d1 = (vals[2][o] - vals[1][o]) / (2.0 * delta);
        let d2 = (vals[3][o] - vals[0][o]) / (4.0 * delta);
        out[o] = (4.0 * d1 - d2) / 3.0;
    }
    Ok(out)
}

/// d[P^x, P^y, σ^xy]/dc by relaxed central differences: Richardson estimates R(δ_k) at
/// δ_k = δ₀/4^k, k < [`STEP_LEVELS`], and for each observable the
/// R(δ_k), k ≥ 1, that agrees best with its predecessor; the error estimate is that
/// disagreement |R(δ_k) − R(δ_{k−1})|. Two effects bound the usable δ from both sides: round-off
/// of the relaxed state (~1e-15 in P) grows like 1/δ, and contacts that open or close within
/// ±2δ (the Hertz Φ'' ∝ (R_ij − r)^{1/2} is not smooth at contact) make the response non-analytic,
/// an error that shrinks like δ^{3/2}. The sequence finds the step between them.
pub fn derivatives(
    base: &State,
    ff: &mut ForceField,
    lr: &LinearResponse,
    control: Control,
    delta0: f64,
    relax: bool,
) -> Result<[Derivative; 3]> {
    let r: Vec<[f64; 3]> = (0..STEP_LEVELS)
        .map(|k| richardson(base, ff, lr, control, delta0 / 4f64.powi(k as i32), relax))
        .collect::<Result<_>>()?;
    let mut out = [Derivative { value: 0.0, error: f64::INFINITY }; 3];
    for o in 0..3 {
        for k in 1..STEP_LEVELS {
            let e = (r[k][o] - r[k - 1][o]).abs();
            if e < out[o].error {
                out[o] = Derivative { value: r[k][o], error: e };
            }
        }
    }
    Ok(out)
}

/// Richardson estimates per derivative, at steps δ₀/4^k, k = 0 … STEP_LEVELS − 1. Four levels
/// reach δ₀/64: a state with a contact that opens within ±2δ₀/16 needs the smaller steps.
pub const STEP_LEVELS: usize = 4;

/// Largest field step δE₀ of the numeric moduli (steps δE₀/4^k are tried).
pub const FIELD_STEP: f64 = 4e-3;
/// Largest strain step δγ₀ of the numeric moduli (steps δγ₀/4^k are tried).
pub const STRAIN_STEP: f64 = 1.6e-5;

/// Measure every modulus numerically around a relaxed `state` (48 relaxations + 16 affine states).
pub fn numeric_moduli(state: &State, ff: &mut ForceField, lr: &LinearResponse) -> Result<NumericModuli> {
    numeric_moduli_with_steps(state, ff, lr, FIELD_STEP, STRAIN_STEP)
}

/// [`numeric_moduli`] with chosen steps.
pub fn numeric_moduli_with_steps(
    state: &State,
    ff: &mut ForceField,
    lr: &LinearResponse,
    field_step: f64,
    strain_step: f64,
) -> Result<NumericModuli> {
    let [pxx, pyx, ex] = derivatives(state, ff, lr, Control::FieldX, field_step, true)?;
    let [pxy, pyy, _] = derivatives(state, ff, lr, Control::FieldY, field_step, true)?;
    let [sig, dpy, mu] = derivatives(state, ff, lr, Control::StrainXy, strain_step, true)?;
    let [_, _, born] = derivatives(state, ff, lr, Control::StrainXy, strain_step, false)?;
    Ok(NumericModuli {
        chi_xx: pxx,
        chi_yx: pyx,
        chi_xy: pxy,
        chi_yy: pyy,
        piezo: sig,
        dpy_dgamma: dpy,
        electrostriction: ex,
        shear_modulus: mu,
        born_shear: born,
        field_step,
        strain_step,
    })
}

/// The Maxwell relation e = P^y + E^x χ^{yx} − Σ: lhs, rhs and the residual
/// |lhs − rhs| / max(|e|, |P^y|, |Σ|).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Maxwell {
    /// e.
    pub lhs: f64,
    /// P^y + E^x χ^{yx} − Σ.
    pub rhs: f64,
    /// Relative residual.
    pub residual: f64,
}

impl Maxwell {
    /// Evaluate the relation from its ingredients.
    pub fn new(e: f64, py: f64, ex: f64, chi_yx: f64, sigma: f64) -> Self {
        let rhs = py + ex * chi_yx - sigma;
        let scale = e.abs().max(py.abs()).max(sigma.abs());
        Self { lhs: e, rhs, residual: (e - rhs).abs() / scale }
    }
}

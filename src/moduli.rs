//! The moduli of MODEL.md's table from H⁺ (paper Sect. "Theory of moduli", Eqs. chi and Sigma);
//! the `numerical` module measures the same moduli by central differences of relaxed states.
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

use crate::flat::{charge_vectors, dot};
use crate::observables::polarization;
use crate::response::LinearResponse;
use crate::state::State;
use serde::{Deserialize, Serialize};

/// χ components \[d\].
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Polarizability {
    /// χ^{xx}.
    pub xx: f64,
    /// χ^{xy} (= χ^{yx} by symmetry of H⁺).
    pub xy: f64,
    /// χ^{yy}.
    pub yy: f64,
}

/// The piezoelectric coefficient Σ = dP^x/dγ and its parts.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Piezo {
    /// Σ = A + B.
    pub total: f64,
    /// A = P^y.
    pub affine: f64,
    /// B = −(1/L²) q_x · H⁺ Ξ.
    pub nonaffine: f64,
}

/// All moduli of a state, by the Hessian formulas.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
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

impl LinearResponse {
    /// The moduli at `state` by the table's formulas; `lambda_min` is passed in (it comes from
    /// the spectrum, computed by the caller).
    pub fn moduli(&self, state: &State, lambda_min: f64) -> Moduli {
        let area = state.cell.area();
        let (qx, qy) = charge_vectors(state);
        let sol = self.factor().solve_many(&[qx.clone(), qy.clone(), self.xi.clone()]);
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

//! The control parameters of the protocols, the numeric moduli and the event analysis: the
//! shear strain γ (an affine step of tracked positions and box, MODEL.md "Box") and the field
//! components E^x, E^y (MODEL.md "Energy"), with ∂F/∂c at fixed reduced coordinates.

use crate::flat::charge_vectors;
use crate::state::State;
use serde::Serialize;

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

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
    /// Its index in tables kept per control: γ 0, E^x 1, E^y 2.
    pub(crate) fn index(self) -> usize {
        match self {
            Control::StrainXy => 0,
            Control::FieldX => 1,
            Control::FieldY => 2,
        }
    }

    /// The name used in files: "strain_xy", "field_x", "field_y".
    pub(crate) fn name(self) -> &'static str {
        match self {
            Control::StrainXy => "strain_xy",
            Control::FieldX => "field_x",
            Control::FieldY => "field_y",
        }
    }

    /// The protocol that ramps this control.
    pub fn protocol(self) -> Protocol {
        match self {
            Control::StrainXy => Protocol::Shear,
            Control::FieldX | Control::FieldY => Protocol::Field,
        }
    }

    /// The control a protocol ramps: γ for a shear, the field component `direction` for a
    /// field ramp (a shear has no direction of its own).
    pub(crate) fn of(protocol: Protocol, direction: Direction) -> Control {
        match (protocol, direction) {
            (Protocol::Shear, _) => Control::StrainXy,
            (Protocol::Field, Direction::X) => Control::FieldX,
            (Protocol::Field, Direction::Y) => Control::FieldY,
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
    pub(crate) fn force_derivative(self, state: &State, xi: &[f64]) -> Vec<f64> {
        let (qx, qy) = charge_vectors(state);
        match self {
            Control::StrainXy => xi.iter().map(|x| -x).collect(),
            Control::FieldX => qx,
            Control::FieldY => qy,
        }
    }
}

/// The two AQS protocols of the paper (MODEL.md, "Protocols"): a shear ramps γ, a field ramp
/// one component of E. Written by name in run.toml, unit.toml and study.resolved.toml.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// Affine steps Δγ, then minimization.
    Shear,
    /// Steps ΔE of one field component, then minimization.
    Field,
}

impl Protocol {
    /// The name used in files and commands: "shear", "field".
    pub(crate) fn name(self) -> &'static str {
        match self {
            Protocol::Shear => "shear",
            Protocol::Field => "field",
        }
    }
}

impl std::fmt::Display for Protocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A field component: the one a field ramp raises, or the one a shear at a set field sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// E^x.
    X,
    /// E^y.
    Y,
}

impl Direction {
    /// The name used in files and commands: "x", "y".
    pub(crate) fn name(self) -> &'static str {
        match self {
            Direction::X => "x",
            Direction::Y => "y",
        }
    }

    /// The index of the component in `State::field`.
    pub(crate) fn component(self) -> usize {
        match self {
            Direction::X => 0,
            Direction::Y => 1,
        }
    }
}

impl std::fmt::Display for Direction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

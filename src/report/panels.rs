//! The panels of the figures of `steps.csv`, each defined once: the paper's Figs. 2–5
//! ([`super::figures`]) and the figures of any run directory ([`super::run_figures`]) are
//! stacks of these, drawn by [`fig_observables_vs_control`](super::plot::fig_observables_vs_control)
//! against the run's control. Each names its lines by the columns of `steps.csv`
//! ([`StepColumn`]) or the quantities derived from them ([`StepQuantity`]).

use super::plot::Panel;
use crate::control::Control;
use crate::rundir::{StepColumn, StepQuantity};

use StepQuantity::{Column, EnergyPair, PolarizationMagnitude};

/// Axis label of U_elas + U_elec.
pub(crate) const ENERGY_LABEL: &str = "U_elas + U_elec [q²/d]";

/// σ^xy, the stress a shear drives; events marked, and jumps without an event.
pub(crate) const STRESS_XY: Panel<'static> = Panel {
    series: &[(Column(StepColumn::StressXy), "σˣʸ")],
    y_label: "stress σˣʸ [q²/d³]",
    mark_events: true,
    from_start: false,
    mark_jumps: true,
};

/// σ^xx, the stress a field E^x drives; events marked, and jumps without an event.
pub(crate) const STRESS_XX: Panel<'static> = Panel {
    series: &[(Column(StepColumn::StressXx), "σˣˣ")],
    y_label: "stress σˣˣ [q²/d³]",
    mark_events: true,
    from_start: false,
    mark_jumps: true,
};

/// σ^yy, the stress a field E^y drives; events marked, and jumps without an event.
pub(crate) const STRESS_YY: Panel<'static> = Panel {
    series: &[(Column(StepColumn::StressYy), "σʸʸ")],
    y_label: "stress σʸʸ [q²/d³]",
    mark_events: true,
    from_start: false,
    mark_jumps: true,
};

/// U = U_elas + U_elec, the energy the paper plots.
pub(crate) const ENERGY: Panel<'static> = Panel {
    series: &[(EnergyPair, "U")],
    y_label: ENERGY_LABEL,
    mark_events: false,
    from_start: false,
    mark_jumps: false,
};

/// The changes of |P|, P^x and P^y from the first row (three lines with a legend that gives
/// the start values): under shear they change by ~1e-3 of values ~0.3.
pub(crate) const POLARIZATION: Panel<'static> = Panel {
    series: &[
        (PolarizationMagnitude, "|P|"),
        (Column(StepColumn::PolarizationX), "Pˣ"),
        (Column(StepColumn::PolarizationY), "Pʸ"),
    ],
    y_label: "ΔP [q/d]",
    mark_events: false,
    from_start: true,
    mark_jumps: false,
};

/// P^x alone (the component along a field E^x).
pub(crate) const POLARIZATION_X: Panel<'static> = Panel {
    series: &[(Column(StepColumn::PolarizationX), "Pˣ")],
    y_label: "polarization Pˣ [q/d]",
    mark_events: false,
    from_start: false,
    mark_jumps: false,
};

/// U_elas; events marked.
pub(crate) const ENERGY_ELASTIC: Panel<'static> = Panel {
    series: &[(Column(StepColumn::EnergyElastic), "U_elas")],
    y_label: "U_elas [q²/d]",
    mark_events: true,
    from_start: false,
    mark_jumps: false,
};

/// U_elec; events marked.
pub(crate) const ENERGY_ELECTROSTATIC: Panel<'static> = Panel {
    series: &[(Column(StepColumn::EnergyElectrostatic), "U_elec")],
    y_label: "U_elec [q²/d]",
    mark_events: true,
    from_start: false,
    mark_jumps: false,
};

/// U_field = −E·P; events marked.
pub(crate) const ENERGY_FIELD: Panel<'static> = Panel {
    series: &[(Column(StepColumn::EnergyField), "U_field")],
    y_label: "U_field = −E·P [q²/d]",
    mark_events: true,
    from_start: false,
    mark_jumps: false,
};

/// λ_min of every step; events marked.
pub(crate) const LAMBDA_MIN: Panel<'static> = Panel {
    series: &[(Column(StepColumn::LambdaMin), "λ_min")],
    y_label: "λ_min [q²/d³]",
    mark_events: true,
    from_start: false,
    mark_jumps: false,
};

/// The stress a control drives: σ^xy under shear, σ^xx for E^x, σ^yy for E^y.
pub(crate) fn stress(control: Control) -> Panel<'static> {
    match control {
        Control::StrainXy => STRESS_XY,
        Control::FieldX => STRESS_XX,
        Control::FieldY => STRESS_YY,
    }
}

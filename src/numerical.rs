//! The moduli measured numerically: central differences of fully relaxed states at ±δ in the
//! control parameter, Richardson-extrapolated over a sequence of steps (MODEL.md, "Non-affine
//! force and moduli": "Every modulus is also measured numerically"), and the Maxwell relation
//! e = P^y + E^x χ^{yx} − Σ between them. They stand beside the H⁺ formulas of
//! the `moduli` module as their independent check.

use crate::branch::{Budgets, ControlStep};
use crate::control::Control;
use crate::minimize::{newton_polish, NewtonOptions};
use crate::moduli::Moduli;
use crate::observables::{polarization, ForceField};
use crate::response::LinearResponse;
use crate::spectrum::Solver;
use crate::state::State;
use crate::Result;
use serde::{Deserialize, Serialize};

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

/// Force tolerance of the relaxed states of a central difference, which then go on to the f64
/// floor ([`Budgets::CENTRAL_DIFFERENCE`]).
pub(crate) const RELAXED_TOLERANCE: f64 = 1e-10;

/// Observables recorded at the state `step` reaches from the base (relaxed where `relax`, with
/// `lr` the base's linear response): [P^x, P^y, σ^xy].
fn relaxed_observables(
    step: &ControlStep,
    ff: &mut ForceField,
    solver: &Solver,
    lr: &LinearResponse,
    relax: bool,
) -> Result<[f64; 3]> {
    let (s, ev) = if relax {
        // Linear-response predictor δr = H⁺ (∂F/∂c) δ, then chord/Newton to the f64 floor:
        // chord iterations on the base factorization reach it in a few cheap steps for these
        // tiny perturbations; full Newton is the fallback. Where the tolerance lies below the
        // force floor of the positions (N ≳ 3200), the floor is as far as either gets
        // (MODEL.md, "The force floor").
        let budgets = Budgets::CENTRAL_DIFFERENCE;
        let mut s = step.predicted(lr, lr.factor());
        let chord = step.chord(&mut s, ff, lr.factor(), &budgets)?;
        let ev = if chord.at_minimum(&s, &lr.hessian) {
            chord.evaluation
        } else {
            let opts = NewtonOptions::to_floor(step.tol, budgets.polish).accepting_force_floor();
            newton_polish(&mut s, ff, solver, &opts)?.evaluation
        };
        (s, ev)
    } else {
        let s = step.affine();
        let ev = ff.evaluate(&s)?;
        (s, ev)
    };
    let p = polarization(&s);
    Ok([p[0], p[1], ev.stress()[1]])
}

/// Richardson-extrapolated central differences (4 D(δ) − D(2δ))/3 of each observable, from
/// relaxed states at ±δ and ±2δ.
fn richardson(
    base: &State,
    ff: &mut ForceField,
    solver: &Solver,
    lr: &LinearResponse,
    control: Control,
    delta: f64,
    relax: bool,
) -> Result<[f64; 3]> {
    let mut vals = [[0.0; 3]; 4];
    for (k, m) in [-2.0, -1.0, 1.0, 2.0].iter().enumerate() {
        let step = ControlStep::new(base, control, m * delta, RELAXED_TOLERANCE);
        vals[k] = relaxed_observables(&step, ff, solver, lr, relax)?;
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
pub(crate) fn derivatives(
    base: &State,
    ff: &mut ForceField,
    solver: &Solver,
    lr: &LinearResponse,
    control: Control,
    delta0: f64,
    relax: bool,
) -> Result<[Derivative; 3]> {
    let r: Vec<[f64; 3]> = (0..STEP_LEVELS)
        .map(|k| richardson(base, ff, solver, lr, control, delta0 / 4f64.powi(k as i32), relax))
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
pub(crate) const STEP_LEVELS: usize = 4;

/// Largest field step δE₀ of the numeric moduli (steps δE₀/4^k are tried).
pub(crate) const FIELD_STEP: f64 = 4e-3;
/// Largest strain step δγ₀ of the numeric moduli (steps δγ₀/4^k are tried).
pub(crate) const STRAIN_STEP: f64 = 1.6e-5;

/// Measure every modulus numerically around a relaxed `state` (48 relaxations + 16 affine states).
pub fn numeric_moduli(
    state: &State,
    ff: &mut ForceField,
    solver: &Solver,
    lr: &LinearResponse,
) -> Result<NumericModuli> {
    numeric_moduli_with_steps(state, ff, solver, lr, FIELD_STEP, STRAIN_STEP)
}

/// [`numeric_moduli`] with chosen steps.
pub(crate) fn numeric_moduli_with_steps(
    state: &State,
    ff: &mut ForceField,
    solver: &Solver,
    lr: &LinearResponse,
    field_step: f64,
    strain_step: f64,
) -> Result<NumericModuli> {
    let [pxx, pyx, ex] = derivatives(state, ff, solver, lr, Control::FieldX, field_step, true)?;
    let [pxy, pyy, _] = derivatives(state, ff, solver, lr, Control::FieldY, field_step, true)?;
    let [sig, dpy, mu] = derivatives(state, ff, solver, lr, Control::StrainXy, strain_step, true)?;
    let [_, _, born] = derivatives(state, ff, solver, lr, Control::StrainXy, strain_step, false)?;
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

/// The numeric moduli of `inspect --numeric`: the relaxed-slope values, their errors, their
/// relative differences from the Hessian formulas and the Maxwell relation both ways.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NumericReport {
    /// χ from relaxed central differences (χ^{yx} measured apart from χ^{xy}).
    pub chi: ChiComponents,
    /// Σ.
    pub piezo: PiezoTotal,
    /// dP^y/dγ.
    #[serde(rename = "dPy_dgamma")]
    pub dpy_dgamma: f64,
    /// e.
    pub electrostriction: f64,
    /// μ.
    pub shear_modulus: f64,
    /// μ_Born.
    pub born_shear: f64,
    /// Richardson error estimates of each slope.
    pub error: ByModulus,
    /// Relative difference theory vs numeric, by modulus (the scales of MODEL.md).
    pub rel_diff: ByModulus,
    /// Maxwell relation from the numeric moduli.
    pub maxwell: Maxwell,
    /// Maxwell relation from the Hessian formulas.
    pub maxwell_theory: Maxwell,
    /// The central-difference steps used.
    pub steps: NumericSteps,
}

/// The four components of a measured χ. Fields in lexicographic order, as the JSON files write
/// every object's keys.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct ChiComponents {
    /// χ^{xx}.
    pub xx: f64,
    /// χ^{xy} = ∂P^x/∂E^y.
    pub xy: f64,
    /// χ^{yx} = ∂P^y/∂E^x.
    pub yx: f64,
    /// χ^{yy}.
    pub yy: f64,
}

/// The measured Σ (its affine and non-affine parts exist only in the H⁺ formulas).
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct PiezoTotal {
    /// Σ = ∂P^y/∂γ along the relaxed branch.
    pub total: f64,
}

/// One number per measured modulus (an error estimate or a relative difference). Fields in
/// lexicographic order of their keys.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct ByModulus {
    /// μ_Born.
    pub born_shear: f64,
    /// χ's components.
    pub chi: ChiComponents,
    /// dP^y/dγ.
    #[serde(rename = "dPy_dgamma")]
    pub dpy_dgamma: f64,
    /// e.
    pub electrostriction: f64,
    /// Σ.
    pub piezo: f64,
    /// μ.
    pub shear_modulus: f64,
}

impl ByModulus {
    /// Every number, χ's components included.
    fn values(&self) -> [f64; 9] {
        let c = &self.chi;
        [
            self.born_shear,
            c.xx,
            c.xy,
            c.yx,
            c.yy,
            self.dpy_dgamma,
            self.electrostriction,
            self.piezo,
            self.shear_modulus,
        ]
    }
}

/// The steps of the central differences.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct NumericSteps {
    /// δE.
    pub field: f64,
    /// δγ.
    pub strain: f64,
}

impl NumericReport {
    /// Measure the moduli of `state` by relaxed central differences and compare them with
    /// their Hessian formulas `m` (what `chargran inspect --numeric` reports).
    pub fn new(state: &State, ff: &mut ForceField, solver: &Solver, lr: &LinearResponse, m: &Moduli) -> Result<Self> {
        let nm = numeric_moduli(state, ff, solver, lr)?;
        let p = polarization(state);
        let ex = state.field[0];
        let chi_scale = [m.chi.xx, m.chi.xy, m.chi.yy];
        let piezo_scale = [m.piezo.affine, m.piezo.nonaffine, m.piezo.total];
        let r = relative_difference;
        Ok(NumericReport {
            chi: ChiComponents { xx: nm.chi_xx.value, xy: nm.chi_xy.value, yx: nm.chi_yx.value, yy: nm.chi_yy.value },
            piezo: PiezoTotal { total: nm.piezo.value },
            dpy_dgamma: nm.dpy_dgamma.value,
            electrostriction: nm.electrostriction.value,
            shear_modulus: nm.shear_modulus.value,
            born_shear: nm.born_shear.value,
            error: ByModulus {
                born_shear: nm.born_shear.error,
                chi: ChiComponents {
                    xx: nm.chi_xx.error,
                    xy: nm.chi_xy.error,
                    yx: nm.chi_yx.error,
                    yy: nm.chi_yy.error,
                },
                dpy_dgamma: nm.dpy_dgamma.error,
                electrostriction: nm.electrostriction.error,
                piezo: nm.piezo.error,
                shear_modulus: nm.shear_modulus.error,
            },
            rel_diff: ByModulus {
                born_shear: r(nm.born_shear.value, m.born_shear, &[m.born_shear]),
                chi: ChiComponents {
                    xx: r(nm.chi_xx.value, m.chi.xx, &chi_scale),
                    xy: r(nm.chi_xy.value, m.chi.xy, &chi_scale),
                    yx: r(nm.chi_yx.value, m.chi.xy, &chi_scale),
                    yy: r(nm.chi_yy.value, m.chi.yy, &chi_scale),
                },
                dpy_dgamma: r(nm.dpy_dgamma.value, m.dpy_dgamma, &[m.dpy_dgamma]),
                electrostriction: r(nm.electrostriction.value, m.electrostriction, &[m.electrostriction]),
                piezo: r(nm.piezo.value, m.piezo.total, &piezo_scale),
                shear_modulus: r(nm.shear_modulus.value, m.shear_modulus, &[m.shear_modulus]),
            },
            maxwell: Maxwell::new(nm.electrostriction.value, p[1], ex, nm.chi_yx.value, nm.piezo.value),
            maxwell_theory: Maxwell::new(m.electrostriction, p[1], ex, m.chi.xy, m.piezo.total),
            steps: NumericSteps { field: nm.field_step, strain: nm.strain_step },
        })
    }
}

impl NumericReport {
    /// The largest relative difference of `rel_diff` (every key, χ's components included);
    /// NaN where one is NaN (a zero scale).
    pub(crate) fn worst_rel_diff(&self) -> f64 {
        let all = self.rel_diff.values();
        all.into_iter().fold(f64::NEG_INFINITY, |a, b| if a.is_nan() || b.is_nan() { f64::NAN } else { a.max(b) })
    }
}

/// The Maxwell relation e = P^y + E^x χ^{yx} − Σ: lhs, rhs and the residual
/// |lhs − rhs| / max(|e|, |P^y|, |Σ|).
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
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
        Self { lhs: e, rhs, residual: relative_difference(e, rhs, &[e, py, sigma]) }
    }
}

/// The relative difference of a numeric measurement and its theory value:
/// |numeric − theory| / max_k |scale_k|. The scale is the largest magnitude among the
/// quantities the two are compared with (e.g. every component of χ, or A, B and A + B), so
/// that a value near zero is not compared with itself alone. A NaN in `scale` is passed over
/// where another entry is a number.
///
/// Panics if `scale` is empty.
pub(crate) fn relative_difference(numeric: f64, theory: f64, scale: &[f64]) -> f64 {
    let largest = scale.iter().map(|v| v.abs()).reduce(f64::max).expect("a scale");
    (numeric - theory).abs() / largest
}

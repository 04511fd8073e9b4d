//! The verdict on an event: is it a saddle-node bifurcation on the resolved scale (MODEL.md,
//! "Plastic events": λ_min → 0 as (c_P − c)^{1/2}), and if not, why not.
//!
//! An event is a saddle-node when
//! - no Hertz contact crosses zero within [`CONTACT_REACH_WIDTHS`] bracket widths of the lower
//!   end (below: a contact that does is decisive, whatever λ_min is at the lower end);
//! - its bracket is self-consistent: λ_min at the lower end predicts the onset within
//!   [`CONSISTENCY_LIMIT`] bracket widths (λ_min vanishes at the bracket);
//! - the λ_min series was fitted on enough points, all on one mode (Ψ_min at every fitted point
//!   overlaps Ψ_min at the lower end by at least [`MODE_OVERLAP_LIMIT`]), and
//! - the fit is good: the rms residual of ln λ is at most [`FIT_RMS_LIMIT`].
//!
//! Where λ_min stays finite up to the bracket, the branch ended for another reason. The common
//! one is a Hertz contact that closes (or opens) at the onset: Φ_elas'' ∝ (R − r)^{1/2} is not
//! smooth at contact, and the tangential term Φ'/r of a freshly compressed contact is
//! destabilising, so λ_min can drop by O(10⁻²) within 10⁻¹³ of strain, faster than the
//! perturbation-theory slope at the lower end (taken over a 1e-5 d move, which smooths over the
//! contact) predicts. The contacts within 1e-6 d of contact at the lower end are followed along
//! the branch's tangent, and those whose gap crosses zero within reach of the onset are
//! reported with the gap they have after the event.
//!
//! **What decides, and why it does not flip.** A contact whose gap, followed along the tangent,
//! crosses zero within [`CONTACT_REACH_WIDTHS`] bracket widths of the lower end decides the
//! verdict by itself. Such a contact changes the Hessian with infinite slope inside (or at
//! the edge of) the bracket, so λ_min at the lower end depends on how close to the contact the
//! bracket happens to land: 7·10⁻¹⁴ of strain moved λ_min from 0.014 (inconsistent, judged a
//! contact) to 2.2·10⁻⁴ (consistent, judged a saddle-node with β = 0.38) at one event of the
//! seed-21 packing. The contact's crossing does not move that way: it is where it is, and the
//! bracket holds it either way. The test uses the gaps and the branch tangent at the lower end
//! only, none of the λ_min series or its fit, so it is not circular in β. Farther contacts,
//! within twice the onset distance λ_min predicts, explain an inconsistent bracket (λ_min
//! finite at the onset) but do not overrule a consistent one: a genuine saddle-node's tangent
//! diverges like λ_min⁻¹, and a contact a few 10⁻⁷ d from closing can then seem to cross within
//! that distance to first order.

use super::bracket::CONSISTENCY_LIMIT;
use crate::branch::Point;
use crate::control::Control;
use crate::flat::dot;
use crate::neighbor::NeighborList;
use crate::potential::Hertz;
use crate::state::State;
use serde::{Deserialize, Serialize};

/// A Hertz contact whose gap crosses zero within this many bracket widths of the lower end
/// decides the verdict (module documentation): the bracket holds it, or lands within a few
/// of its own widths of it.
pub(crate) const CONTACT_REACH_WIDTHS: f64 = 4.0;

/// Least |Ψ_min · Ψ_min(lower end)| over the fitted points of a single-mode approach.
pub(crate) const MODE_OVERLAP_LIMIT: f64 = 0.9;

/// Largest rms residual of ln λ_min of a good saddle-node fit.
pub(crate) const FIT_RMS_LIMIT: f64 = 0.01;

/// Fewest points of a saddle-node fit.
pub(crate) const MIN_FIT_POINTS: usize = 5;

/// Largest error of β of a resolved saddle-node.
pub(crate) const RESOLVED_EXPONENT_ERROR: f64 = 0.02;

/// Why an event is not a saddle-node on the resolved scale.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VerdictCode {
    /// λ_min is finite at the onset and a Hertz contact closes there.
    ContactClosing,
    /// λ_min is finite at the onset and a Hertz contact opens there.
    ContactOpening,
    /// λ_min is finite at the onset, with no contact change to explain it.
    FiniteLambdaAtOnset,
    /// Another mode becomes the lowest within the fit range.
    ModeCrossing,
    /// Fewer than `MIN_FIT_POINTS` series points to fit.
    TooFewPoints,
    /// The saddle-node form does not fit the series.
    PoorFit,
    /// The √ regime is not resolved above the ghost resolution of a field control: the
    /// exponent's error exceeds `RESOLVED_EXPONENT_ERROR`.
    GhostResolution,
    /// The √ regime is not resolved within the fit window: the exponent's error exceeds
    /// `RESOLVED_EXPONENT_ERROR`.
    Unresolved,
}

/// A Hertz contact that closes or opens just ahead of the lower end.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct ContactChange {
    /// The pair (i < j), 0-based indices of the configuration.
    pub pair: [usize; 2],
    /// r − (d_i + d_j)/2 at the lower end \[d\] (negative: in contact).
    pub gap_at_lower_end: f64,
    /// d(gap)/dc along the branch's tangent at the lower end [d per control unit].
    pub gap_rate: f64,
    /// −gap / (s·rate), s the sign of the ramp's step: how far ahead of the lower end, in the
    /// ramp's direction, the gap crosses zero, to first order [control units].
    pub crossing_distance: f64,
    /// |(Ψ_j − Ψ_i) · n| / max_k |Ψ_k|: how much the pair takes part in the softening mode.
    pub soft_mode_participation: f64,
    /// The gap in the relaxed state after the event (at the upper end) \[d\].
    pub gap_after_event: f64,
}

/// The verdict of an event. Its keys are those of `events.json` (an event's record holds them
/// beside its other keys, see [`super::EventAnalysis`]); a key missing in a file reads as
/// `None`, empty or NaN.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Verdict {
    /// A saddle-node on the resolved scale. An analysis always judges; `None` is a record of a
    /// file written before verdicts existed.
    #[serde(default)]
    pub saddle_node: Option<bool>,
    /// Why not (None for a saddle-node).
    #[serde(rename = "verdict_code", default)]
    pub code: Option<VerdictCode>,
    /// The reason in words, with the numbers behind it.
    #[serde(rename = "verdict_reason", default)]
    pub reason: Option<String>,
    /// Contacts that change across the onset.
    #[serde(default)]
    pub contact_changes: Vec<ContactChange>,
    /// Least |Ψ_min · Ψ_min(lower end)| over the fitted points.
    #[serde(default = "super::nan")]
    pub mode_overlap: f64,
}

impl Verdict {
    /// The verdict code as written in the file (`contact_opening`, …).
    pub(crate) fn code_name(&self) -> Option<String> {
        self.code.map(|c| serde_json::to_value(c).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default())
    }
}

/// The separation of a pair by the minimum image, and r − (d_i + d_j)/2.
fn separation(state: &State, i: usize, j: usize) -> ((f64, f64), f64) {
    let (pi, pj) = (state.positions[i], state.positions[j]);
    let d = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
    let gap = (d.0 * d.0 + d.1 * d.1).sqrt() - Hertz::contact(state.diameters[i], state.diameters[j]);
    (d, gap)
}

/// The contacts within `1e-6 d` of closing or opening at the lower end `lo` whose gap, moving
/// along the branch's tangent in the ramp's `direction` (+1 raising the control, −1 lowering
/// it), crosses zero within `reach` of it (nearest first). `after` is the relaxed state past
/// the event, where each such pair's gap is reported too. `list` must serve `lo`'s state.
pub(crate) fn contact_changes(
    lo: &Point,
    after: &State,
    control: Control,
    direction: f64,
    reach: f64,
    list: &NeighborList,
) -> Vec<ContactChange> {
    // The non-affine tangent H⁺ ∂F/∂c; a shear adds the affine rate d^y to d^x of every pair.
    let tangent = lo.response.tangent(&lo.state, control);
    let psi = &lo.psi_min;
    let psi_max = crate::flat::max_particle_norm(psi);
    let mut changes = Vec::new();
    for (i, j) in list.pairs() {
        let ((dx, dy), gap) = separation(&lo.state, i, j);
        if gap.abs() >= 1e-6 {
            continue;
        }
        let r = dx.hypot(dy);
        let (nx, ny) = (dx / r, dy / r);
        let affine = if control == Control::StrainXy { dy * nx } else { 0.0 };
        let rate = (tangent[2 * j] - tangent[2 * i]) * nx + (tangent[2 * j + 1] - tangent[2 * i + 1]) * ny + affine;
        let crossing_distance = -gap / (direction * rate);
        if !(crossing_distance > 0.0 && crossing_distance <= reach) {
            continue;
        }
        let participation = ((psi[2 * j] - psi[2 * i]) * nx + (psi[2 * j + 1] - psi[2 * i + 1]) * ny).abs() / psi_max;
        changes.push(ContactChange {
            pair: [i, j],
            gap_at_lower_end: gap,
            gap_rate: rate,
            crossing_distance,
            soft_mode_participation: participation,
            gap_after_event: separation(after, i, j).1,
        });
    }
    changes.sort_by(|a, b| a.crossing_distance.total_cmp(&b.crossing_distance));
    changes
}

/// What the verdict is judged from.
pub(crate) struct VerdictInput<'a> {
    /// λ/(2|λ′|) at the lower end over the bracket width.
    pub onset_consistency: f64,
    /// λ_min at the lower end.
    pub lambda_at_lower_end: f64,
    /// The bracket width.
    pub width: f64,
    /// Contacts that change across the onset.
    pub contact_changes: Vec<ContactChange>,
    /// Points fitted (0 without a fit).
    pub fit_points: usize,
    /// Rms residual of the fit.
    pub fit_rms: f64,
    /// The error of β.
    pub exponent_error: f64,
    /// Whether the bracket is as wide as the ghost resolution (a field control).
    pub ghost_limited: bool,
    /// Ψ_min at the lower end and at the fitted points.
    pub psi_lower: &'a [f64],
    /// Ψ_min at every fitted point.
    pub psi_fitted: Vec<&'a [f64]>,
}

/// The verdict on an event whose branch ends at the contact `c`, the reason starting with `base`.
fn contact_verdict(c: &ContactChange, base: String) -> (VerdictCode, String) {
    let (code, verb) = if c.gap_at_lower_end >= 0.0 {
        (VerdictCode::ContactClosing, "closes")
    } else {
        (VerdictCode::ContactOpening, "opens")
    };
    (
        code,
        format!(
            "{base}: the Hertz contact {}–{} {verb} {:.2e} ahead of the lower end (gap {:.3e} d there, {:.3e} d after the event; soft-mode participation {:.2}), and Φ_elas'' ∝ (overlap)^{{1/2}} is not smooth at contact",
            c.pair[0], c.pair[1], c.crossing_distance, c.gap_at_lower_end, c.gap_after_event, c.soft_mode_participation
        ),
    )
}

/// The verdict (module documentation).
pub(crate) fn judge(input: VerdictInput) -> Verdict {
    let mode_overlap =
        input.psi_fitted.iter().map(|p| dot(p, input.psi_lower).abs()).fold(1.0, crate::flat::min_or_nan);
    let decisive = input.contact_changes.first().filter(|c| c.crossing_distance <= CONTACT_REACH_WIDTHS * input.width);
    let (code, reason) = if let Some(c) = decisive {
        contact_verdict(
            c,
            format!(
                "λ_min = {:.3e} at the lower end, and a Hertz contact crosses within {CONTACT_REACH_WIDTHS} bracket widths ({:.2e}) of it, which decides whatever λ_min is",
                input.lambda_at_lower_end, CONTACT_REACH_WIDTHS * input.width
            ),
        )
    } else if !(input.onset_consistency <= CONSISTENCY_LIMIT) {
        let predicted = input.onset_consistency * input.width;
        let base = format!(
            "λ_min = {:.3e} at the lower end predicts the onset {:.2e} ahead, {:.3e} bracket widths (limit {CONSISTENCY_LIMIT}), and continuation found no minimum beyond the bracket",
            input.lambda_at_lower_end, predicted, input.onset_consistency
        );
        match input.contact_changes.first() {
            Some(c) => contact_verdict(c, base),
            None => {
                (VerdictCode::FiniteLambdaAtOnset, format!("{base}; no Hertz contact closes or opens within reach"))
            }
        }
    } else if input.fit_points < MIN_FIT_POINTS {
        (
            VerdictCode::TooFewPoints,
            format!("{} series points to fit (at least {MIN_FIT_POINTS} needed)", input.fit_points),
        )
    } else if mode_overlap < MODE_OVERLAP_LIMIT {
        (
            VerdictCode::ModeCrossing,
            format!("another mode crosses within the fit range: |Ψ_min · Ψ_min(lower end)| falls to {mode_overlap:.3} (limit {MODE_OVERLAP_LIMIT})"),
        )
    } else if !(input.fit_rms <= FIT_RMS_LIMIT) {
        (
            VerdictCode::PoorFit,
            format!(
                "the saddle-node form does not fit: rms residual of ln λ_min {:.3e} (limit {FIT_RMS_LIMIT})",
                input.fit_rms
            ),
        )
    } else if !(input.exponent_error <= RESOLVED_EXPONENT_ERROR) {
        let (code, what) = if input.ghost_limited {
            (VerdictCode::GhostResolution, "above the ghost resolution of the field (the bracket's width)")
        } else {
            (VerdictCode::Unresolved, "within the fit window")
        };
        (
            code,
            format!(
                "the √ regime is not resolved {what}: β's error {:.3} exceeds {RESOLVED_EXPONENT_ERROR}",
                input.exponent_error
            ),
        )
    } else {
        return Verdict {
            saddle_node: Some(true),
            code: None,
            reason: None,
            contact_changes: input.contact_changes,
            mode_overlap,
        };
    };
    Verdict {
        saddle_node: Some(false),
        code: Some(code),
        reason: Some(reason),
        contact_changes: input.contact_changes,
        mode_overlap,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opening_contact(crossing_distance: f64) -> ContactChange {
        ContactChange {
            pair: [677, 695],
            gap_at_lower_end: -1.4e-9,
            gap_rate: 1.4e-9 / crossing_distance,
            crossing_distance,
            soft_mode_participation: 0.79,
            gap_after_event: 0.0999,
        }
    }

    /// A consistent bracket with a good fit: a saddle-node, unless a contact crosses.
    fn judged(consistency: f64, lambda: f64, changes: Vec<ContactChange>) -> Verdict {
        let psi = [0.6, 0.8, 0.0, 0.0];
        judge(VerdictInput {
            onset_consistency: consistency,
            lambda_at_lower_end: lambda,
            width: 9e-14,
            contact_changes: changes,
            fit_points: 12,
            fit_rms: 1e-3,
            exponent_error: 0.016,
            ghost_limited: false,
            psi_lower: &psi,
            psi_fitted: vec![&psi; 12],
        })
    }

    /// The seed-21 event at step 404, as two brackets 7e-14 apart saw it: λ_min = 2.2e-4 at the
    /// lower end (consistent) and 0.014 (inconsistent). The contact that opens within the
    /// bracket decides both the same way.
    #[test]
    fn a_contact_crossing_within_the_bracket_decides_whatever_lambda_is() {
        for (consistency, lambda) in [(0.008, 2.2e-4), (25.0, 0.014)] {
            let v = judged(consistency, lambda, vec![opening_contact(2.3e-15)]);
            assert_eq!(v.saddle_node, Some(false), "consistency {consistency}: {v:?}");
            assert_eq!(v.code, Some(VerdictCode::ContactOpening), "{:?}", v.reason);
        }
        // Within a few widths ahead of the bracket: still decisive.
        let v = judged(0.008, 2.2e-4, vec![opening_contact(3.9 * 9e-14)]);
        assert_eq!(v.code, Some(VerdictCode::ContactOpening), "{:?}", v.reason);
    }

    /// Farther out, a contact explains an inconsistent bracket but does not overrule a
    /// consistent one (the tangent of a genuine saddle-node diverges, and first-order crossings
    /// come close); without any, a consistent bracket with a good fit is a saddle-node.
    #[test]
    fn a_farther_contact_explains_only_an_inconsistent_bracket() {
        let far = opening_contact(5.0 * 9e-14);
        assert_eq!(judged(0.008, 2.2e-4, vec![far]).saddle_node, Some(true));
        assert_eq!(judged(25.0, 0.014, vec![far]).code, Some(VerdictCode::ContactOpening));
        assert_eq!(judged(0.008, 2.2e-4, Vec::new()).saddle_node, Some(true));
        assert_eq!(judged(25.0, 0.014, Vec::new()).code, Some(VerdictCode::FiniteLambdaAtOnset));
    }
}

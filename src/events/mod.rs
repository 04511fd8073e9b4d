//! Plastic events (MODEL.md, "Plastic events"): detection, bracketing of the onset, the λ_min
//! series on the approach with the saddle-node fit λ_min = A (c_P − c)^β, the non-affine
//! displacement against Ψ_min, and the drops across the event.
//!
//! **Criterion.** A step is an event when its relaxed state is not continuously connected to
//! the previous one. On a stable branch the non-affine response to a control step δc is
//! H⁺(∂F/∂c) δc; it grows like 1/λ_min ∝ (c_P − c)^{-1/2} near the onset, but the branch itself
//! ends at c_P with a finite slope in λ and a displacement that stays bounded by
//! ~ sqrt(δc) in the soft mode: for δc ≤ 10⁻⁴ the largest per-particle non-affine move on a stable
//! step is ≲ 10⁻², while an event moves the particles of its core by O(0.1 d) whatever δc.
//! So a step is stable when a relaxation from the previous state (a) converges to a minimum
//! (λ_min > 0) and (b) moves no particle non-affinely by more than [`EVENT_DISPLACEMENT`], or
//! when guarded Newton (energy line search, positive-definite Hessian required at every
//! iterate, so it cannot cross a saddle) follows the branch from the previous minimum: that
//! covers the steps just before c_P, where the soft mode makes the move large (MODEL.md's first
//! trap: a test against the linear prediction would call them events). Where the branch ends,
//! the affinely stepped state is relaxed (the AQS path) and the step is an event when that
//! minimum moved a particle by more than the criterion. The same test, with the same limit,
//! classifies the trial steps that bracket the onset.

pub(crate) mod bracket;
pub(crate) mod fit;
pub(crate) mod trial;
pub(crate) mod trial_record;
pub(crate) mod verdict;
pub mod verify;

pub use bracket::BracketSummary;
pub(crate) use bracket::{bracket_onset, Bracketing, Branch};
pub use fit::SaddleNodeFit;
pub(crate) use fit::{fit_event, OnsetSpread};
pub(crate) use trial::{ForceBranch, TrialProgress};
pub use trial_record::{TrialOutcome, TrialPath, TrialRecord, TrialStage};
pub use verdict::{ContactChange, Verdict, VerdictCode};

use crate::branch::{branch_step, nonaffine_displacement, regular_step, Point};
use crate::control::Control;
use crate::flat::{dot, max_particle_norm, normalized};
use crate::minimize::RelaxOptions;
use crate::observables::{polarization, ForceField};
use crate::spectrum::Solver;
use crate::state::State;
use crate::Result;
use serde::Serialize;

/// Largest per-particle non-affine displacement \[d\] of a step still on a stable branch.
pub const EVENT_DISPLACEMENT: f64 = 0.02;

/// A detection is retracted when its analysis finds no rearrangement: the relaxed state after
/// the event, brought back to the bracket's upper end, lies within this fraction of the event
/// criterion of the lower end (max_i |u_i| ≤ 2·10⁻⁵ d at the default [`EVENT_DISPLACEMENT`]).
/// Along one branch the two ends of a bracket differ by the tangent times its width (≲ 10⁻⁸ d
/// at 10⁻¹³, or a ghost-limited 5·10⁻¹⁰ with λ_min ≳ 10⁻³); the smallest rearrangement of a
/// saddle-node seen at N = 200 and 1000 moved a particle by 8·10⁻³ d. Such a detection is a
/// soft but continuous branch whose relaxation moved a particle past the criterion (a
/// loosely caged particle whose contact closes under the step), not an event.
pub(crate) const REARRANGEMENT_FRACTION: f64 = 1e-3;

/// Width to which the onset is bracketed.
pub(crate) const BRACKET_TOLERANCE: f64 = 1e-13;

/// Widest bracket the ghost resolution may impose (field events): half the 1e-9 to which an
/// onset is to be known.
pub const GHOST_LIMITED_BRACKET: f64 = 5e-10;

/// Number of points of the λ_min series on the approach.
pub(crate) const SERIES_POINTS: usize = 18;

/// Closest distance to the onset of the λ_min series.
pub(crate) const SERIES_CLOSEST: f64 = 1e-11;

/// The closest fitted point lies this many requested bracket widths below the lower end (1e-11
/// at the default tolerance): closer, the bracket's width is more than 1 % of the distance.
pub(crate) const FIT_CLOSEST_WIDTHS: f64 = 100.0;

/// Where the bracket is limited by the ghost resolution (under a field), the closest fitted
/// point lies this many bracket widths below the lower end.
pub(crate) const GHOST_CLOSEST_WIDTHS: f64 = 10.0;

/// Points of the sub-series across the fit window of a ghost-limited or floor-limited event.
pub(crate) const WINDOW_SERIES_POINTS: usize = 9;

/// The closest fitted point lies at least this many floor resolutions below the onset
/// ([`ForceBranch::floor_resolution`]): a stable state at the force floor sits off its minimum
/// along Ψ_min by as much as the minimum one resolution μ away, so λ_min at D from the onset is
/// off by ~μ/(2D), at most 1 % from 50 μ on.
pub(crate) const FLOOR_CLOSEST_RESOLUTIONS: f64 = 50.0;

/// The settings of event detection and analysis (recorded in a run's `run.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct EventSettings {
    /// Largest per-particle non-affine displacement of a stable step \[d\].
    pub event_displacement: f64,
    /// Width to which the onset is bracketed.
    pub bracket_tolerance: f64,
    /// Points of the λ_min series on the approach (at least 5).
    pub series_points: usize,
    /// Closest distance to the onset of the series.
    pub series_closest: f64,
}

impl Default for EventSettings {
    fn default() -> Self {
        Self {
            event_displacement: EVENT_DISPLACEMENT,
            bracket_tolerance: BRACKET_TOLERANCE,
            series_points: SERIES_POINTS,
            series_closest: SERIES_CLOSEST,
        }
    }
}

/// NaN: a value a file does not hold (the `serde` default of the record's parts).
fn nan() -> f64 {
    f64::NAN
}

/// [NaN, NaN].
fn nan_pair() -> [f64; 2] {
    [f64::NAN; 2]
}

/// The analysis of one plastic event (the `events.json` record, without file names).
///
/// A ramp that lowers the control (shear reversal, a falling field) is analysed in the ramp's
/// direction, x = −c, exactly as a raising one in c; the record gives control values c as they
/// are. So on a lowering ramp the bracket's first unstable value lies below its last stable one,
/// the series descends in c, dλ_min/dc is positive, and distances to the onset are |c_P − c|.
///
/// Its parts ([`BracketSummary`], [`SaddleNodeFit`], [`Verdict`], [`Rearrangement`]) are
/// written flat, their keys beside the analysis's own in one object of `events.json`; where no
/// fit was made its keys are written as null (`fit_points` 0).
#[derive(Debug, Clone, Serialize)]
pub struct EventAnalysis {
    /// Protocol step that ended at the event.
    pub step: usize,
    /// The control parameter.
    pub control: Control,
    /// The onset's bracket and what its lower end says about it.
    #[serde(flatten)]
    pub bracketing: BracketSummary,
    /// (c, λ_min) on the approach, in its order: ascending in c on a raising ramp, descending
    /// on a lowering one.
    pub lambda_series: Vec<[f64; 2]>,
    /// The saddle-node fit λ_min = A D^β (1 + c′ D^{1/2}), D = |c_P − c| of the series (see
    /// `fit_event`), with c_P and its profile interval as control values; `None` where too
    /// few points lie in the fit window.
    #[serde(flatten, serialize_with = "fit::serialize_or_absent")]
    pub fit: Option<SaddleNodeFit>,
    /// Whether the event is a saddle-node bifurcation on the resolved scale, and if not, why
    /// not (see `verdict`).
    #[serde(flatten)]
    pub verdict: Verdict,
    /// The displacements against Ψ_min and the drops across the event.
    #[serde(flatten)]
    pub rearrangement: Rearrangement,
    /// Every trial of the analysis (bracketing, retries, continuations, series points), in
    /// order, with its outcome.
    pub trials: Vec<TrialRecord>,
    /// The non-affine displacement u of the overlap (normalized, 2N).
    #[serde(skip)]
    pub u: Vec<f64>,
    /// Ψ_min at the last stable state of the approach (2N).
    #[serde(skip)]
    pub psi: Vec<f64>,
    /// The last stable state of the approach.
    #[serde(skip)]
    pub state: Option<State>,
}

/// How an event moves the packing: the overlaps of the non-affine displacements with Ψ_min on
/// the approach and across the event, and what the event releases. Its keys are those of
/// `events.json`; a key missing in a file reads as NaN.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct Rearrangement {
    /// |u·Ψ_min| for the last stable step of the approach series (closest to the onset).
    #[serde(default = "nan")]
    pub overlap: f64,
    /// |u·Ψ_min| for the last regular protocol step before the event.
    #[serde(default = "nan")]
    pub overlap_regular_step: f64,
    /// |û·Ψ_min| for the displacement from the last stable state to the relaxed state after the
    /// event (at the same control, within the bracket).
    #[serde(default = "nan")]
    pub overlap_across_event: f64,
    /// max_i |u_i| of the non-affine displacement across the event (last stable state to the
    /// post-event minimum at the first unstable value) \[d\]: the size of the rearrangement, above
    /// the event criterion for a genuine event.
    #[serde(default = "nan")]
    pub displacement_across_event: f64,
    /// The drop of σ^xy at the onset in the sense of the ramp, s·(σ^xy(before) − σ^xy(after))
    /// with s the sign of the ramp's step [q²/d³]: positive where the event releases the stress
    /// the ramp built up, whichever way it drives (a mirror x → −x maps a lowering ramp on a
    /// raising one and σ^xy on −σ^xy).
    #[serde(default = "nan")]
    pub stress_drop: f64,
    /// U(before) − U(after) at the onset [q²/d].
    #[serde(default = "nan")]
    pub energy_drop: f64,
    /// P(after) − P(before) [q/d].
    #[serde(default = "nan_pair")]
    pub polarization_jump: [f64; 2],
    /// The control value of the post-event state these compare with: the bracket's upper end
    /// where the post-event minimum was brought back to it, else the step's own (the drops then
    /// hold the branch's change over the rest of the step too).
    #[serde(default = "nan")]
    pub post_event_control: f64,
}

impl EventAnalysis {
    /// Whether the analysis found a rearrangement across the bracket (see
    /// [`REARRANGEMENT_FRACTION`]); a detection without one is not an event. A displacement
    /// that is not a number counts as one: the detection stays.
    pub(crate) fn rearranged(&self, events: &EventSettings) -> bool {
        !(self.rearrangement.displacement_across_event <= REARRANGEMENT_FRACTION * events.event_displacement)
    }
}

/// Step 2 of [`analyse_event`]: the λ_min series on the approach. Points at geometrically
/// spaced distances d below the lower end `lo`, from lo − c(prev) down to `closest`, each
/// stepped from the closest stable point below it; targets that a known point already covers
/// (within a third of the spacing) are skipped. Control values are in the ramp's direction
/// ([`ForceBranch::progress`]: `lo`, `c_prev` and "below" are in that coordinate).
fn approach_series(
    branch: &mut ForceBranch,
    points: &mut Vec<(Point, Option<usize>)>,
    trials: &mut Vec<TrialRecord>,
    lo: f64,
    c_prev: f64,
    closest: f64,
    series_points: usize,
) -> Result<()> {
    let (control, direction) = (branch.control, branch.direction);
    let value = |p: &Point| direction * control.value(&p.state);
    let d0 = lo - c_prev;
    if !(d0 > 0.0) {
        return Ok(());
    }
    let closest = closest.min(0.5 * d0);
    let ratio = (closest / d0).powf(1.0 / (series_points - 1) as f64);
    let target_at = |k: usize| lo - d0 * ratio.powi(k as i32);
    // The base of a trial to `target`: the closest stable point below it.
    let base_below = |points: &[(Point, Option<usize>)], target: f64| {
        (0..points.len())
            .filter(|&i| value(&points[i].0) < target)
            .max_by(|&a, &b| value(&points[a].0).total_cmp(&value(&points[b].0)))
    };
    for k in 1..series_points {
        let d = d0 * ratio.powi(k as i32);
        let target = target_at(k);
        let covered = points.iter().any(|(p, _)| {
            let dp = lo - value(p);
            dp > 0.0 && (dp.ln() - d.ln()).abs() < (1.0 / ratio).ln() / 3.0
        });
        if covered {
            continue;
        }
        let Some(base_idx) = base_below(points, target) else {
            continue;
        };
        let (point, records) = branch.series_trial(&points[base_idx].0, direction * target)?;
        trials.extend(records);
        if let Some(p) = point {
            points.push((p, Some(base_idx)));
        }
        // Only the base of the next trial keeps its factorization: the others are computed
        // again should they be needed (bit for bit). Without this, points that end up no
        // trial's base kept theirs to the end of the analysis: 13 dense factors of 32 MB at
        // N = 1000 were alive at once.
        let next_base = (k + 1 < series_points).then(|| base_below(points, target_at(k + 1))).flatten();
        for (i, (q, _)) in points.iter_mut().enumerate() {
            if Some(i) != next_base {
                branch.set_aside(q);
            }
        }
    }
    Ok(())
}

/// The geometry of the fit (step 3 of [`analyse_event`]) for a bracket [lo, hi].
struct FitWindow {
    /// The bracket is wider than requested: the ghost resolution limits it (under a field).
    ghost_limited: bool,
    /// The floor resolution keeps the fit farther from the onset than the bracket would.
    floor_limited: bool,
    /// The closest fitted point lies this far below the lower end.
    closest_fit: f64,
    /// The fit window reaches this far from the onset.
    near_limit: f64,
}

impl FitWindow {
    /// `floor_resolution`: [`ForceBranch::floor_resolution`] near the lower end.
    fn new(lo: f64, hi: f64, events: &EventSettings, floor_resolution: f64) -> Self {
        // Under a field the bracket can be as wide as the ghost resolution μ: a state within tol
        // of a minimum at c_P − D is then off along Ψ_min by as much as the minimum at
        // c_P − D ± μ, so points closer than ~10 μ carry D errors above 10 % and are not fitted.
        let ghost_limited = hi - lo > 2.0 * events.bracket_tolerance;
        let bracket_closest = if ghost_limited {
            GHOST_CLOSEST_WIDTHS * (hi - lo)
        } else {
            FIT_CLOSEST_WIDTHS * events.bracket_tolerance
        };
        // The same at the force floor where the bracket is as narrow as requested (a mode on
        // one particle whose residual force along Ψ_min is as large as the floor, and a small
        // |Ψ_min · ∂F/∂c|). A ghost-limited bracket is already as wide as the tolerance's
        // resolution, which bounds the floor's (the residual is below tol).
        let floor_closest =
            if floor_resolution.is_finite() { FLOOR_CLOSEST_RESOLUTIONS * floor_resolution } else { 0.0 };
        let floor_limited = !ghost_limited && floor_closest > bracket_closest;
        let closest_fit = if floor_limited { floor_closest } else { bracket_closest };
        // The fit window reaches 1e-9 from the onset (or 200 bracket widths, or 20 times its
        // closest point).
        let near_limit = 1e-9f64.max(200.0 * (hi - lo)).max(20.0 * closest_fit);
        Self { ghost_limited, floor_limited, closest_fit, near_limit }
    }

    /// The saddle-node fit of `series` on the points closest to the onset (the √ law is
    /// asymptotic), from `closest_fit` below the lower end to `near_limit` from the onset.
    /// Where the bracket is as narrow as requested it bounds c_P; where the ghost resolution
    /// keeps it wider, the series locates c_P better (the profile interval).
    fn fit(&self, series: &[[f64; 2]], lo: f64, hi: f64) -> Option<SaddleNodeFit> {
        let spread = if self.ghost_limited { OnsetSpread::Profile } else { OnsetSpread::Bracket };
        fit_event(series, lo, hi, self.closest_fit, self.near_limit, spread)
    }
}

/// Step 2 of [`analyse_event`]: the series down to `series_closest` below the lower end (not
/// closer than 5 requested bracket widths, where the bracket is a sizeable part of the
/// distance), and where the bracket is ghost-limited a denser sub-series across the fit
/// window, which is then narrow. Returns (x, λ_min) of every point, x = direction·c the
/// coordinate of [`ForceBranch::progress`], ascending in x (the order of the approach) and
/// deduplicated.
fn lambda_series(
    branch: &mut ForceBranch,
    points: &mut Vec<(Point, Option<usize>)>,
    trials: &mut Vec<TrialRecord>,
    lo: f64,
    c_prev: f64,
    window: &FitWindow,
    events: &EventSettings,
) -> Result<Vec<[f64; 2]>> {
    let series_points = events.series_points.max(5);
    let closest = events.series_closest.max(5.0 * events.bracket_tolerance).max(if window.ghost_limited {
        window.closest_fit
    } else {
        0.0
    });
    approach_series(branch, points, trials, lo, c_prev, closest, series_points)?;
    if window.ghost_limited || window.floor_limited {
        let window_start = lo - window.near_limit;
        approach_series(branch, points, trials, lo, window_start, window.closest_fit, WINDOW_SERIES_POINTS)?;
    }
    let mut series: Vec<[f64; 2]> = points.iter().map(|(p, _)| [branch.progress(p), p.lambda_min]).collect();
    series.sort_by(|a, b| a[0].total_cmp(&b[0]));
    series.dedup_by(|a, b| a[0] == b[0]);
    Ok(series)
}

/// Step 4 of [`analyse_event`]: u of the last stable step (into the point `points[lo_idx]`
/// closest to the onset) normalized, and |u·Ψ_min| there (NaN when that point was not stepped
/// to from another).
fn last_step_overlap(points: &[(Point, Option<usize>)], lo_idx: usize, control: Control) -> (Vec<f64>, f64) {
    let (cur, from) = &points[lo_idx];
    match from {
        Some(b) => {
            let b = &points[*b].0;
            let dc = control.value(&cur.state) - control.value(&b.state);
            let u = normalized(&nonaffine_displacement(&b.state, &cur.state, control, dc));
            let o = dot(&u, &cur.psi_min).abs();
            (u, o)
        }
        None => (vec![0.0; 2 * cur.state.n()], f64::NAN),
    }
}

/// Step 5 of [`analyse_event`]: the post-event minimum `after`, brought back to the first
/// unstable control value `hi` (as it is, not in the ramp's direction) along its own branch
/// (itself where that branch does not reach back).
///
/// First by guarded Newton from the affinely stepped state ([`branch_step`]); where that start
/// is not positive definite (the affine part of a step back of ~10⁻⁴ can make it so at
/// N = 10⁴), by a regular protocol step back ([`regular_step`]: predictor and chord, guarded
/// Newton, else the relaxation of the affinely stepped state), kept where it is no event.
/// Without the second a post-event state left at the step's control gave drops that held the
/// branch's own change over the rest of the step: at N = 10⁴ an energy "drop" of −0.118 q²/d.
fn post_event_reference(
    branch: &mut ForceBranch,
    after: &Point,
    hi: f64,
    tol: f64,
    events: &EventSettings,
) -> Result<Option<Point>> {
    let back = hi - branch.control.value(&after.state);
    let guarded = branch_step(after, branch.ff, branch.solver, branch.control, back, tol, events.event_displacement)?;
    if guarded.is_some() {
        return Ok(guarded);
    }
    let opts = RelaxOptions { tol, ..RelaxOptions::default() };
    match regular_step(after, branch.ff, branch.solver, branch.control, back, &opts, events.event_displacement) {
        Ok(step) => Ok((!step.event).then_some(step.point)),
        Err(crate::Error::NotConverged(_)) => Ok(None),
        Err(e) => Err(e),
    }
}

/// The Ψ_min of the points inside the fitted range (for the mode-crossing test of the verdict;
/// the fit is in the coordinate of [`ForceBranch::progress`]).
fn fitted_modes<'a>(
    points: &'a [(Point, Option<usize>)],
    fit: Option<&SaddleNodeFit>,
    branch: &ForceBranch,
) -> Vec<&'a [f64]> {
    let Some(f) = fit else { return Vec::new() };
    let (near, far) = (f.onset - f.range[0], f.onset - f.range[1]);
    points
        .iter()
        .filter(|(p, _)| {
            let c = branch.progress(p);
            c >= far - 1e-3 * f.range[1] && c <= near + 1e-3 * f.range[0]
        })
        .map(|(p, _)| p.psi_min.as_slice())
        .collect()
}

/// The floor resolution of an event's bracket: one sample of a residual at the force floor, the
/// largest over the stable `points` within 1e-9 of the lower end `lo` (the last few of the
/// narrowing, on one mode); 0 where none is finite.
fn floor_resolution_at_lower_end(
    branch: &ForceBranch,
    points: &[(Point, Option<usize>)],
    lo: f64,
    value: &dyn Fn(&Point) -> f64,
) -> f64 {
    points
        .iter()
        .filter(|(p, _)| lo - value(p) <= 1e-9)
        .map(|(p, _)| branch.floor_resolution(p))
        .filter(|mu| mu.is_finite())
        .fold(0.0, f64::max)
}

/// Step 6 of [`analyse_event`]: the verdict ([`verdict::judge`]) on the bracket `[lo, hi]` with
/// its lower end `points[lo_idx]`, from the contacts that change between it and the post-event
/// reference `after_ref` within reach of the bracket, the fit, and the modes of the fitted
/// points.
#[allow(clippy::too_many_arguments)]
fn event_verdict(
    branch: &mut ForceBranch,
    points: &[(Point, Option<usize>)],
    lo_idx: usize,
    after_ref: &Point,
    [lo, hi]: [f64; 2],
    onset_consistency: f64,
    window: &FitWindow,
    fit: Option<SaddleNodeFit>,
) -> Result<Verdict> {
    let lo_point = &points[lo_idx].0;
    // Contacts that cross within the larger of CONTACT_REACH_WIDTHS bracket widths (decisive)
    // and twice the onset distance λ_min predicts (explaining an inconsistent bracket;
    // verdict.rs).
    let reach = (verdict::CONTACT_REACH_WIDTHS * (hi - lo)).max(2.0 * onset_consistency * (hi - lo));
    branch.ff.list.update(&lo_point.state)?;
    let contact_changes =
        verdict::contact_changes(lo_point, &after_ref.state, branch.control, branch.direction, reach, &branch.ff.list);
    Ok(verdict::judge(verdict::VerdictInput {
        onset_consistency,
        lambda_at_lower_end: lo_point.lambda_min,
        width: hi - lo,
        contact_changes,
        fit_points: fit.map_or(0, |f| f.points),
        fit_rms: fit.map_or(f64::NAN, |f| f.rms_residual),
        exponent_error: fit.map_or(f64::NAN, |f| f.exponent_error),
        ghost_limited: window.ghost_limited,
        psi_lower: &lo_point.psi_min,
        psi_fitted: fitted_modes(points, fit.as_ref(), branch),
    }))
}

/// Step 5 of [`analyse_event`], what changed across the event from the bracket's lower end
/// `lo_point` (at x = `lo` in the ramp's `direction`) to the post-event reference `after_ref`:
/// the overlap of their non-affine displacement with Ψ_min and its largest particle
/// displacement, the drops of σ^xy (in the ramp's direction) and of the energy, the
/// polarization jump; with the `[overlap, overlap_regular_step]` of step 4.
fn rearrangement(
    lo_point: &Point,
    after_ref: &Point,
    control: Control,
    direction: f64,
    lo: f64,
    [overlap, overlap_regular_step]: [f64; 2],
) -> Rearrangement {
    let across_raw = nonaffine_displacement(
        &lo_point.state,
        &after_ref.state,
        control,
        control.value(&after_ref.state) - direction * lo,
    );
    let (p0, p1) = (polarization(&lo_point.state), polarization(&after_ref.state));
    Rearrangement {
        overlap,
        overlap_regular_step,
        overlap_across_event: dot(&normalized(&across_raw), &lo_point.psi_min).abs(),
        displacement_across_event: max_particle_norm(&across_raw),
        stress_drop: direction * (lo_point.evaluation.stress()[1] - after_ref.evaluation.stress()[1]),
        energy_drop: lo_point.evaluation.energy_total() - after_ref.evaluation.energy_total(),
        polarization_jump: [p1[0] - p0[0], p1[1] - p0[1]],
        post_event_control: control.value(&after_ref.state),
    }
}

/// Analyse the event of a regular step from `last` (the last stable protocol state, reached
/// from `prev` by `delta`) to `after` (relaxed after the event at last + delta), as a
/// composition (in the ramp's direction, the sign of `delta`: a negative `delta` is a ramp
/// that lowers the control, analysed in x = −c, see [`EventAnalysis`]):
///
/// 1. the onset bracket (`bracket_onset`: narrowing by the predicted onset, guarded retries
///    of numerically rejected trials, the consistency check at the lower end and its
///    re-examination by continuation);
/// 2. the λ_min series on the approach (`lambda_series`): the stable points of step 1
///    plus points at geometrically spaced distances below the lower end;
/// 3. the saddle-node fit with c_P profiled over the bracket (`fit_event`);
/// 4. u of the last stable step against Ψ_min (`last_step_overlap`), and of the last
///    regular step;
/// 5. across the event: the post-event minimum brought back to the upper end
///    (`post_event_reference`), its overlap and the drops;
/// 6. the verdict (`verdict::judge`): saddle-node, or why not.
#[allow(clippy::too_many_arguments)]
pub fn analyse_event(
    step: usize,
    prev: &Point,
    last: &Point,
    after: &Point,
    ff: &mut ForceField,
    solver: &Solver,
    control: Control,
    delta: f64,
    tol: f64,
    events: &EventSettings,
) -> Result<EventAnalysis> {
    let progress = TrialProgress::new(&crate::observe::Silent, String::new());
    analyse_event_reported(step, prev, last, after, ff, solver, control, delta, tol, events, progress)
}

/// [`analyse_event`], each trial reported to `progress` as it begins (the sub-stages of a
/// ramp's progress).
#[allow(clippy::too_many_arguments)]
pub(crate) fn analyse_event_reported(
    step: usize,
    prev: &Point,
    last: &Point,
    after: &Point,
    ff: &mut ForceField,
    solver: &Solver,
    control: Control,
    delta: f64,
    tol: f64,
    events: &EventSettings,
    progress: TrialProgress,
) -> Result<EventAnalysis> {
    // The analysis runs in the ramp's direction, x = direction·c (see [`ForceBranch`]): the
    // onset lies above the last stable state in x whether the ramp raises or lowers c.
    let direction = if delta < 0.0 { -1.0 } else { 1.0 };
    let value = |p: &Point| direction * control.value(&p.state);
    // Where tol lies below the force floor of the positions (N ≳ 3200; MODEL.md, "The force
    // floor"), a trial's minimum can only be told to the floor: the analysis works to it, and
    // its ghost resolution widens by as much. At the paper's N = 1000 the floor is below tol.
    let tol = tol.max(crate::minimize::force_floor(&last.state, &last.response.hessian));
    let mut branch = ForceBranch { ff, solver, control, tol, limit: events.event_displacement, direction, progress };
    // 1. The bracket.
    let mut start = Vec::new();
    if value(prev) < value(last) {
        start.push(prev.clone());
    }
    start.push(last.clone());
    let bracketing = bracket_onset(&mut branch, start, value(last) + direction * delta, events.bracket_tolerance)?;
    let Bracketing { mut points, lo: lo_idx, hi, mut trials, .. } = bracketing;
    let lo = value(&points[lo_idx].0);
    let floor_resolution = floor_resolution_at_lower_end(&branch, &points, lo, &value);
    let window = FitWindow::new(lo, hi, events, floor_resolution);
    // 2. The series.
    let series = lambda_series(&mut branch, &mut points, &mut trials, lo, value(prev), &window, events)?;
    // 3. The fit on the points closest to the onset.
    let fit = window.fit(&series, lo, hi);
    // 4. Overlaps of the last stable step and of the last regular step.
    let (u, overlap) = last_step_overlap(&points, lo_idx, control);
    let u_reg = normalized(&nonaffine_displacement(&prev.state, &last.state, control, delta));
    let overlap_regular_step = dot(&u_reg, &last.psi_min).abs();
    // 5. Across the event.
    let after_hi = post_event_reference(&mut branch, after, direction * hi, tol, events)?;
    let lo_point = &points[lo_idx].0;
    let after_ref: &Point = after_hi.as_ref().unwrap_or(after);
    // 6. The verdict.
    let onset_consistency = bracketing.onset_consistency;
    let verdict = event_verdict(&mut branch, &points, lo_idx, after_ref, [lo, hi], onset_consistency, &window, fit)?;
    // Back from the ramp's direction x to the control c = direction·x (exact: ±1); distances
    // to the onset (`fit_range`) and ratios stay as they are.
    let c = |x: f64| direction * x;
    Ok(EventAnalysis {
        step,
        control,
        bracketing: BracketSummary {
            onset: c(0.5 * (lo + hi)),
            bracket: [c(lo), c(hi)],
            bracket_resolution: bracketing.tolerance,
            floor_resolution,
            lambda_at_lower_end: lo_point.lambda_min,
            lambda_slope_at_lower_end: direction * bracketing.slope_at_lower_end,
            onset_consistency: bracketing.onset_consistency,
            reexaminations: bracketing.reexaminations,
            corrected_upper_ends: bracketing.corrected_upper_ends,
            bracketing_trials: bracketing.narrowing_trials,
        },
        lambda_series: series.iter().map(|&[x, l]| [c(x), l]).collect(),
        fit: fit.map(|f| f.in_control_values(direction)),
        verdict,
        rearrangement: rearrangement(lo_point, after_ref, control, direction, lo, [overlap, overlap_regular_step]),
        trials,
        psi: lo_point.psi_min.clone(),
        state: Some(lo_point.state.clone()),
        u,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An event's bracket, floor resolution and λ_min series, as a run wrote them.
    fn recorded_event(json: &str) -> (f64, f64, f64, Vec<[f64; 2]>) {
        let v: serde_json::Value = serde_json::from_str(json).expect("fixture parses");
        let bracket: [f64; 2] = serde_json::from_value(v["bracket"].clone()).expect("bracket");
        let series: Vec<[f64; 2]> = serde_json::from_value(v["lambda_series"].clone()).expect("series");
        (bracket[0], bracket[1], v["floor_resolution"].as_f64().expect("floor resolution"), series)
    }

    /// A field event of `reproduce` at N = 1000 (ghost-limited bracket of 4.3·10⁻¹⁰): its
    /// closest fitted point, 4.3·10⁻⁹ below the lower end, lies 0.3 % above its neighbours'
    /// √ law (the floor resolution μ = 3.2·10⁻¹¹ allows ~μ/(2D) = 0.35 %) and pulls the profiled
    /// c_P to the bracket's upper end. β's error must cover that pull: with c_P held at the full
    /// fit's best, the jackknife saw none of it (β = 0.5086 ± 0.0025, 3.4 σ from ½).
    #[test]
    fn the_error_of_a_ghost_limited_fit_covers_the_pull_of_its_closest_point() {
        let (lo, hi, mu, series) =
            recorded_event(include_str!("../../tests/fixtures/events/field_step1055_series.json"));
        let window = FitWindow::new(lo, hi, &EventSettings::default(), mu);
        assert!(window.ghost_limited && !window.floor_limited);
        let fit = window.fit(&series, lo, hi).expect("enough points");
        // Without its closest point the same estimate lands near ½.
        let closest =
            series.iter().filter(|p| lo - p[0] >= 0.999 * window.closest_fit).map(|p| p[0]).fold(f64::MIN, f64::max);
        let rest: Vec<[f64; 2]> = series.iter().copied().filter(|p| p[0] != closest).collect();
        let without = window.fit(&rest, lo, hi).expect("enough points");
        assert!((fit.exponent - without.exponent).abs() > 0.005, "{fit:?} {without:?}");
        assert!(fit.exponent_error >= 0.5 * (fit.exponent - without.exponent).abs(), "{fit:?} {without:?}");
        assert!((fit.exponent - 0.5).abs() <= 3.0 * fit.exponent_error, "{fit:?}");
    }
}

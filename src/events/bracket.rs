//! Bracketing the onset c_P of a plastic event from the last stable state of a protocol.
//!
//! 1. **Narrowing.** Each trial goes from the highest stable point a few uncertainties short of
//!    the predicted c_P; a trial that fails becomes the new upper end. The prediction is
//!    [`local_onset`] from λ_min and dλ_min/dc at that point (its error gauged from the previous
//!    point's prediction), checked against the extrapolation of c(λ_min) through the last stable
//!    points ([`extrapolate_onset`]); bisection where neither lies inside the bracket. Because the
//!    prediction's relative error shrinks like (c_P − c)^{1/2}, a bracket of 1e-4 → 1e-13
//!    typically takes 7–15 trials instead of ~30 bisections.
//! 2. **No numerical rejection ends the branch.** A fast trial (predictor and chord) that fails
//!    is retried by guarded Newton from the same stable point before its control value becomes
//!    the upper end: the chord can end on the saddle next to the minimum (see
//!    [`super::trial`]).
//! 3. **Self-consistency.** At the final lower end, λ_min and its slope predict the distance to
//!    the onset, λ/(2|λ′|). For a saddle-node that distance is at most the bracket's width; the
//!    ratio of the two is the `onset_consistency`. Where it exceeds [`CONSISTENCY_LIMIT`] the
//!    upper end is suspect, and it is re-examined by continuation: guarded Newton steps from
//!    the lower end, growing geometrically toward the predicted onset, then bisection of the
//!    first failed step. Where the continuation finds minima beyond the old upper end, the
//!    bracket is narrowed again from there. Where it does not, the branch really ends while
//!    λ_min is finite (e.g. a Hertz contact that closes), and the verdict says so.
//!
//! The algorithm runs over the [`Branch`] trait, so that it is tested on a model branch with
//! known onset and injected numerical failures as well as on packings.

use super::trial_record::{TrialRecord, TrialStage};
use crate::Result;
use serde::{Deserialize, Serialize};

/// Largest accepted ratio of the onset distance predicted at the lower end, λ/(2|λ′|), to the
/// bracket's width.
pub(crate) const CONSISTENCY_LIMIT: f64 = 10.0;

/// Continuations that re-examine an inconsistent bracket, at most.
pub(crate) const MAX_REEXAMINATIONS: usize = 3;

/// Failed steps after which a continuation stops.
pub(crate) const MAX_CONTINUATION_FAILURES: usize = 6;

/// Trials (control values tried) of the narrowing, at most.
pub(crate) const MAX_TRIALS: usize = 80;

/// A trial's result over a generic branch.
pub(crate) struct BranchTrial<P> {
    /// The stable point found (outcome `stable`).
    pub point: Option<P>,
    /// The record of the attempt.
    pub record: TrialRecord,
}

/// A branch of stable states parametrized by the control, as the bracketing sees it.
pub(crate) trait Branch {
    /// A stable state with what a trial from it needs.
    type Point: Clone;
    /// The control value of a point.
    fn control(&self, p: &Self::Point) -> f64;
    /// λ_min at a point.
    fn lambda_min(&self, p: &Self::Point) -> f64;
    /// dλ_min/dc along the branch at a point.
    fn lambda_slope(&mut self, p: &Self::Point) -> Result<f64>;
    /// The smallest bracket width that can be resolved with `p` as the lower end (0: none).
    fn resolution(&self, p: &Self::Point) -> f64;
    /// The fast trial (predictor and chord) from `base` to `c`.
    fn fast_trial(&mut self, base: &Self::Point, c: f64) -> Result<BranchTrial<Self::Point>>;
    /// The guarded-Newton trial from `base` to `c`, without predictor.
    fn guarded_trial(&mut self, base: &Self::Point, c: f64, stage: TrialStage) -> Result<BranchTrial<Self::Point>>;
    /// `p` is kept for its data but is not the base of the next trial: drop what can be
    /// recomputed exactly when it is needed again (the factorization of its Hessian). Every
    /// stable point of an analysis is kept, so without this the memory of an analysis grows
    /// with its trials (tens of dense factors of 32 MB at N = 1000).
    fn set_aside(&self, _p: &mut Self::Point) {}
}

/// The bracketed onset.
pub(crate) struct Bracketing<P> {
    /// Every stable point found, each with the index of the point it was stepped from.
    pub points: Vec<(P, Option<usize>)>,
    /// Index of the lower end (the stable point closest to the onset).
    pub lo: usize,
    /// The upper end: the lowest control value where no minimum on the branch was found.
    pub hi: f64,
    /// Every trial, in order.
    pub trials: Vec<TrialRecord>,
    /// Control values tried while narrowing (a fast trial and its retry count once).
    pub narrowing_trials: usize,
    /// dλ_min/dc at the lower end.
    pub slope_at_lower_end: f64,
    /// λ/(2|λ′|) at the lower end over the bracket width (∞ where λ does not fall).
    pub onset_consistency: f64,
    /// Continuations run to re-examine the bracket.
    pub reexaminations: usize,
    /// Continuations that found minima beyond the upper end they re-examined.
    pub corrected_upper_ends: usize,
    /// The width the bracket was narrowed to (the requested tolerance or, where larger, the
    /// resolution at the lower end).
    pub tolerance: f64,
}

/// The bracket of an event's onset as an analysis records it, in control values c as they are
/// (see [`super::EventAnalysis`]): on a ramp that lowers the control the bracket descends and
/// dλ_min/dc at its lower end is positive. Its keys are those of `events.json`; a key missing
/// in a file reads as NaN (counts as 0), all but `onset`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BracketSummary {
    /// Onset c_P: the midpoint of the final bracket.
    pub onset: f64,
    /// [last stable, first unstable] control values (descending on a lowering ramp).
    #[serde(default = "super::nan_pair")]
    pub bracket: [f64; 2],
    /// The width the bracket was narrowed to: the requested tolerance or, under a field, the
    /// ghost resolution at the lower end where that is larger.
    #[serde(default = "super::nan")]
    pub bracket_resolution: f64,
    /// How closely the force floor resolves the onset (see
    /// `super::ForceBranch::floor_resolution`): the largest |Ψ_min · F| / |Ψ_min · ∂F/∂c|
    /// over the stable points within 1e-9 of the lower end [control units]. Where it is large
    /// against the bracket (a mode on one particle), onsets found from perturbed starts scatter
    /// by about as much, and the fit starts at `super::FLOOR_CLOSEST_RESOLUTIONS` of it.
    #[serde(default = "super::nan")]
    pub floor_resolution: f64,
    /// λ_min at the lower end of the bracket.
    #[serde(default = "super::nan")]
    pub lambda_at_lower_end: f64,
    /// dλ_min/dc at the lower end (perturbation theory along the branch tangent): negative on
    /// a raising ramp, positive on a lowering one, where λ_min falls toward the onset.
    #[serde(default = "super::nan")]
    pub lambda_slope_at_lower_end: f64,
    /// λ/(2|λ′|) at the lower end, the distance to the onset it predicts, over the bracket
    /// width: at most ~1 for a saddle-node whose bracket is right.
    #[serde(default = "super::nan")]
    pub onset_consistency: f64,
    /// Continuations run to re-examine an inconsistent bracket.
    #[serde(default)]
    pub reexaminations: usize,
    /// Re-examinations that found minima beyond the upper end then held (the bracket was
    /// narrowed again from there).
    #[serde(default)]
    pub corrected_upper_ends: usize,
    /// Control values tried to bracket the onset (a fast trial and its retry count once).
    #[serde(default)]
    pub bracketing_trials: usize,
}

/// The onset from one stable point of the branch, its λ_min and λ′ = dλ_min/dc: with
/// λ = A (c_P − c)^{1/2}, λ′ = −λ / (2 (c_P − c)), so c_P = c + λ / (2 |λ′|), with a relative
/// error O((c_P − c)^{1/2}) from the next term of the normal form. None where λ does not fall
/// toward larger c.
pub(crate) fn local_onset(c: f64, lambda: f64, slope: f64) -> Option<f64> {
    (slope < 0.0 && lambda > 0.0).then(|| c + lambda / (2.0 * -slope))
}

/// The onset c_P extrapolated from stable points (c, λ_min) of the branch, ascending in c.
/// Near a saddle-node the control is an analytic function of λ_min along the branch with no
/// linear term, c = c_P + c₂ λ² + c₃ λ³ + O(λ⁴) (the branch is a parabola in the soft-mode
/// amplitude, to which λ is proportional), so the polynomial through the points in the basis
/// {1, λ², λ³} gives c_P at λ = 0 with an error ~ (c_P − c)² for three points and
/// ~ (c_P − c)^{3/2} for two (then it is the secant of λ² ≈ A² (c_P − c)). Returns the
/// three-point estimate (the two-point one where there are only two points) and the two-point
/// estimate; None where λ does not decrease toward the onset.
pub(crate) fn extrapolate_onset(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    let n = points.len();
    if n < 2 {
        return None;
    }
    let (c1, l1) = points[n - 2];
    let (c2, l2) = points[n - 1];
    if !(c2 > c1 && l1 > l2 && l2 > 0.0) {
        return None;
    }
    let (q1, q2) = (l1 * l1, l2 * l2);
    let two = c2 + q2 * (c2 - c1) / (q1 - q2);
    let three = if n >= 3 && points[n - 3].0 < c1 && points[n - 3].1 > l1 {
        let (c0, l0) = points[n - 3];
        // Solve c_k − c2 = (c_P − c2) + a x_k² + b x_k³, x = λ/λ₀, by Cramer's rule.
        let det3 = |m: [[f64; 3]; 3]| {
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        };
        let rows = [(c0, l0), (c1, l1), (c2, l2)];
        let m = rows.map(|(_, l)| [1.0, (l / l0).powi(2), (l / l0).powi(3)]);
        let d = det3(m);
        let mut mc = m;
        for (row, (c, _)) in mc.iter_mut().zip(rows) {
            row[0] = c - c2;
        }
        let e = c2 + det3(mc) / d;
        (d != 0.0 && e.is_finite()).then_some(e)
    } else {
        None
    };
    Some((three.unwrap_or(two), two))
}

/// The onset extrapolated along the chain `known` of [`Search::chain_to_lower_end`]: from three
/// points where that falls `inside` the bracket, else the secant of λ² (farther from the onset
/// the cubic term is not yet small and the three-point polynomial can run off), else none.
fn chain_onset_estimate(known: &[(f64, f64)], inside: impl Fn(f64) -> bool) -> Option<f64> {
    extrapolate_onset(known).and_then(|(three, two)| {
        if inside(three) && known.len() >= 3 {
            Some(three)
        } else {
            Some(two).filter(|&e| inside(e))
        }
    })
}

/// The error of the local onset estimate `local` at the lower end `lo`, scaled from the
/// estimate `previous_local` made at an earlier lower end: the relative error scales like
/// (c_P − c)^{1/2}. None without both estimates.
fn local_onset_error(local: Option<f64>, previous_local: Option<(f64, f64)>, lo: f64) -> Option<f64> {
    match (local, previous_local) {
        (Some(e), Some((lo0, e0))) if lo0 < lo && e0 > lo0 => {
            let r0 = (e0 - e).abs() / (e0 - lo0);
            Some(r0 * ((e - lo) / (e0 - lo0)).sqrt() * (e - lo))
        }
        _ => None,
    }
}

/// The control value of the next narrowing trial in [lo, hi]: short of the onset `estimate`
/// (the estimate, another one, the local error) by a few times its uncertainty, or the middle
/// of the bracket without an estimate; never at either end.
fn narrowing_target(
    estimate: Option<(f64, Option<f64>, Option<f64>)>,
    lo: f64,
    hi: f64,
    tolerance: f64,
    margin: f64,
) -> f64 {
    let width = hi - lo;
    let target = match estimate {
        Some((e, other, local_error)) => {
            let d = e - lo;
            // Stay short of the estimate by a few times its uncertainty: its distance to
            // the chain's extrapolation or its own error scaled from the last lower end,
            // whichever is smaller, or a fixed fraction where there is neither.
            let spread = match (other, local_error) {
                (Some(e2), Some(err)) => 3.0 * (e - e2).abs().min(err),
                (Some(e2), None) => 3.0 * (e - e2).abs(),
                (None, Some(err)) => 3.0 * err,
                (None, None) => margin * d,
            };
            if d < 0.5 * tolerance {
                lo + 0.9 * tolerance
            } else {
                (e - spread.clamp(1e-3 * d, 0.5 * d)).max(lo + 0.5 * tolerance)
            }
        }
        None => lo + 0.5 * width,
    };
    // Never a trial at either end of the bracket (an estimate's target is already at
    // least half a tolerance above lo).
    let floor = if estimate.is_some() { 0.0 } else { 1e-3 * width };
    target.clamp(lo + floor, hi - 1e-3 * width)
}

/// The bracketing in progress.
struct Search<'b, B: Branch> {
    branch: &'b mut B,
    points: Vec<(B::Point, Option<usize>)>,
    lo: usize,
    hi: f64,
    /// The upper end the protocol step found (the branch has certainly ended there).
    hi_step: f64,
    slopes: Vec<Option<f64>>,
    trials: Vec<TrialRecord>,
    narrowing_trials: usize,
    requested: f64,
}

impl<B: Branch> Search<'_, B> {
    fn value(&self, i: usize) -> f64 {
        self.branch.control(&self.points[i].0)
    }

    fn slope(&mut self, i: usize) -> Result<f64> {
        self.slopes.resize(self.points.len(), None);
        if let Some(s) = self.slopes[i] {
            return Ok(s);
        }
        let s = self.branch.lambda_slope(&self.points[i].0)?;
        self.slopes[i] = Some(s);
        Ok(s)
    }

    fn tolerance(&self) -> f64 {
        self.requested.max(self.branch.resolution(&self.points[self.lo].0))
    }

    fn add(&mut self, p: B::Point, base: usize) -> usize {
        self.points.push((p, Some(base)));
        let new = self.points.len() - 1;
        // Trials start from the lower end, which is `base` or becomes the new point.
        for (i, (q, _)) in self.points.iter_mut().enumerate() {
            if i != new && i != base && i != self.lo {
                self.branch.set_aside(q);
            }
        }
        new
    }

    /// A bracketing trial from the lower end to `c`: the fast trial, and the guarded one where
    /// that fails. The new point's index, or None.
    fn trial(&mut self, c: f64) -> Result<Option<usize>> {
        let base = self.lo;
        let fast = self.branch.fast_trial(&self.points[base].0, c)?;
        self.trials.push(fast.record);
        if let Some(p) = fast.point {
            return Ok(Some(self.add(p, base)));
        }
        let retry = self.branch.guarded_trial(&self.points[base].0, c, TrialStage::Retry)?;
        self.trials.push(retry.record);
        Ok(retry.point.map(|p| self.add(p, base)))
    }

    /// A guarded step of the continuation from the lower end to `c`; moves the lower end there
    /// where it finds a minimum.
    fn continue_to(&mut self, c: f64) -> Result<bool> {
        let base = self.lo;
        let t = self.branch.guarded_trial(&self.points[base].0, c, TrialStage::Continuation)?;
        self.trials.push(t.record);
        Ok(match t.point {
            Some(p) => {
                self.lo = self.add(p, base);
                true
            }
            None => false,
        })
    }

    /// Step 1 of the module documentation: narrow [lo, hi] to the tolerance.
    fn narrow(&mut self) -> Result<()> {
        // The lower end and local onset estimate of the last trial that had one.
        let mut previous_local: Option<(f64, f64)> = None;
        // Fraction of the extrapolated distance c_P − lo kept as a safety margin by two-point
        // extrapolations (doubled after a failed trial).
        let mut margin = 0.3f64;
        loop {
            let tolerance = self.tolerance();
            let lo = self.value(self.lo);
            if self.hi - lo <= tolerance || self.narrowing_trials >= MAX_TRIALS {
                return Ok(());
            }
            self.narrowing_trials += 1;
            let hi = self.hi;
            let known = self.chain_to_lower_end();
            let slope = self.slope(self.lo)?;
            let inside = |e: f64| e > lo && e < hi;
            // The local estimate from λ_min and its slope at lo: it needs no earlier point, so
            // it holds where the chain's points lie outside the √ regime (or belong to another
            // mode).
            let local = local_onset(lo, self.branch.lambda_min(&self.points[self.lo].0), slope).filter(|&e| inside(e));
            let chain_estimate = chain_onset_estimate(&known, inside);
            let local_error = local_onset_error(local, previous_local, lo);
            if let Some(e) = local {
                previous_local = Some((lo, e));
            }
            let estimate = match (local, chain_estimate) {
                (Some(e), other) => Some((e, other, local_error)),
                (None, Some(e)) => Some((e, None, None)),
                (None, None) => None,
            };
            let target = narrowing_target(estimate, lo, hi, tolerance, margin);
            match self.trial(target)? {
                Some(i) => self.lo = i,
                None => {
                    self.hi = target;
                    margin = (margin * 2.0).min(0.5);
                }
            }
        }
    }

    /// (c, λ_min) along the chain of stable points leading to the lower end (each stepped from
    /// the one before), at most three, the earliest first.
    fn chain_to_lower_end(&self) -> Vec<(f64, f64)> {
        let mut chain = vec![self.lo];
        while chain.len() < 3 {
            match self.points[*chain.last().expect("non-empty")].1 {
                Some(i) => chain.push(i),
                None => break,
            }
        }
        chain.iter().rev().map(|&i| (self.value(i), self.branch.lambda_min(&self.points[i].0))).collect()
    }

    /// λ/(2|λ′|) at the lower end: the distance to the onset it predicts (∞ where λ does not
    /// fall toward larger c).
    fn predicted_distance(&mut self) -> Result<f64> {
        let lo = self.value(self.lo);
        let slope = self.slope(self.lo)?;
        Ok(local_onset(lo, self.branch.lambda_min(&self.points[self.lo].0), slope).map_or(f64::INFINITY, |e| e - lo))
    }

    /// Step 3 of the module documentation: continuation from the lower end toward the onset it
    /// predicts, `distance` ahead. The step starts at 4 bracket widths (the narrowing already
    /// tried the bracket), doubles after a success and shrinks 4× after a failure; the
    /// continuation ends at the predicted onset's double, after [`MAX_CONTINUATION_FAILURES`]
    /// failures, or when the step falls below the old width. The new upper end is the lowest
    /// failure above the new lower end. Returns whether a minimum was found beyond the old
    /// upper end.
    fn reexamine(&mut self, distance: f64) -> Result<bool> {
        let old_hi = self.hi;
        let width = old_hi - self.value(self.lo);
        // Never as far as the protocol step's own upper end, where the event was found.
        let lo0 = self.value(self.lo);
        let short_of_step = lo0 + 0.999 * (self.hi_step - lo0);
        let reach = if distance.is_finite() { (lo0 + 2.0 * distance).min(short_of_step) } else { short_of_step };
        let mut h = 4.0 * width;
        let mut failures: Vec<f64> = Vec::new();
        while failures.len() < MAX_CONTINUATION_FAILURES && h >= width {
            let lo = self.value(self.lo);
            if lo >= reach {
                break;
            }
            let target = (lo + h).min(reach);
            if self.continue_to(target)? {
                h *= 2.0;
            } else {
                failures.push(target);
                h *= 0.25;
            }
        }
        let lo = self.value(self.lo);
        let new_hi = failures.iter().copied().filter(|&f| f > lo).fold(self.hi_step, f64::min);
        let beyond = lo >= old_hi;
        self.hi = if beyond { new_hi } else { old_hi.min(new_hi) };
        Ok(beyond)
    }
}

/// Bracket the onset (module documentation) from the stable `points` (ascending in c, each
/// stepped from the one before; the last is the protocol's last stable state) and `hi`, where
/// the protocol step found the event, to the width `tolerance` (or, where larger, the branch's
/// resolution at the lower end).
pub(crate) fn bracket_onset<B: Branch>(
    branch: &mut B,
    points: Vec<B::Point>,
    hi: f64,
    tolerance: f64,
) -> Result<Bracketing<B::Point>> {
    assert!(!points.is_empty(), "bracketing needs a stable point");
    let n = points.len();
    let points: Vec<(B::Point, Option<usize>)> =
        points.into_iter().enumerate().map(|(i, p)| (p, i.checked_sub(1))).collect();
    let mut search = Search {
        branch,
        points,
        lo: n - 1,
        hi,
        hi_step: hi,
        slopes: Vec::new(),
        trials: Vec::new(),
        narrowing_trials: 0,
        requested: tolerance,
    };
    let mut reexaminations = 0;
    let mut corrected = 0;
    loop {
        search.narrow()?;
        let width = search.hi - search.value(search.lo);
        let consistency = search.predicted_distance()? / width;
        if consistency <= CONSISTENCY_LIMIT || reexaminations >= MAX_REEXAMINATIONS {
            break;
        }
        reexaminations += 1;
        let distance = search.predicted_distance()?;
        if search.reexamine(distance)? {
            corrected += 1;
        } else if search.hi - search.value(search.lo) <= search.tolerance() {
            // The continuation confirmed the upper end: the branch ends with λ_min finite.
            break;
        }
    }
    let width = search.hi - search.value(search.lo);
    let distance = search.predicted_distance()?;
    let slope = search.slope(search.lo)?;
    let tolerance = search.tolerance();
    Ok(Bracketing {
        lo: search.lo,
        hi: search.hi,
        trials: search.trials,
        narrowing_trials: search.narrowing_trials,
        slope_at_lower_end: slope,
        onset_consistency: distance / width,
        reexaminations,
        corrected_upper_ends: corrected,
        tolerance,
        points: search.points,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::trial_record::{TrialOutcome, TrialPath};

    #[test]
    fn local_onset_is_exact_for_the_square_root_law() {
        // λ = A (c_P − c)^{1/2}: λ′ = −A / (2 (c_P − c)^{1/2}), and the estimate is c_P itself.
        let (c_p, a) = (0.0123, 7.5);
        for c in [0.0, 0.012, 0.0122999] {
            let d: f64 = c_p - c;
            let e = local_onset(c, a * d.sqrt(), -a / (2.0 * d.sqrt())).unwrap();
            assert!((e - c_p).abs() < 1e-15, "{e}");
        }
        // λ rising toward larger c: no onset ahead.
        assert!(local_onset(0.0, 1.0, 0.5).is_none());
    }

    #[test]
    fn onset_extrapolation_is_exact_for_the_normal_form_and_converges_for_two_points() {
        // c = c_P + a λ² + b λ³ exactly: three points give c_P to rounding.
        let (c_p, a, b) = (0.0123, -2e-5, 3e-6);
        let at = |l: f64| (c_p + a * l * l + b * l * l * l, l);
        let pts = [at(0.9), at(0.5), at(0.2)];
        let (three, two) = extrapolate_onset(&pts).unwrap();
        assert!((three - c_p).abs() < 1e-17, "{three}");
        // The two-point secant of λ² is off by ~ b λ³, which shrinks toward the onset.
        let err = |l1: f64, l2: f64| (extrapolate_onset(&[at(l1), at(l2)]).unwrap().0 - c_p).abs();
        assert!(err(0.4, 0.2) > 3.0 * err(0.04, 0.02) && err(0.04, 0.02) > 3.0 * err(0.004, 0.002));
        assert!((two - c_p).abs() > (three - c_p).abs());
        // λ rising toward larger c: no saddle-node ahead.
        assert!(extrapolate_onset(&[at(0.2), (c_p + 1e-6, 0.5)]).is_none());
    }

    /// A model branch: minima exist for c < c_P with λ = A (c_P − c)^{1/2} (a saddle-node), or
    /// up to `ends_at` < c_P where the branch ends while λ is finite (a contact closing). Fast
    /// trials to control values in `numerical_failures` fail as `indefinite` (a chord that
    /// converged onto the saddle); guarded trials longer than `guarded_reach` fail too (a
    /// guarded Newton run that cannot follow a long step).
    struct Model {
        c_p: f64,
        a: f64,
        ends_at: f64,
        numerical_failures: (f64, f64),
        guarded_reach: f64,
        resolution: f64,
        fast_calls: usize,
        guarded_calls: usize,
    }

    impl Model {
        fn saddle_node(c_p: f64) -> Self {
            Model {
                c_p,
                a: 5.0,
                ends_at: f64::INFINITY,
                numerical_failures: (0.0, 0.0),
                guarded_reach: f64::INFINITY,
                resolution: 0.0,
                fast_calls: 0,
                guarded_calls: 0,
            }
        }
        fn exists(&self, c: f64) -> bool {
            c < self.c_p && c < self.ends_at
        }
        fn point(&self, c: f64) -> f64 {
            c
        }
        fn record(&self, stage: TrialStage, path: TrialPath, base: f64, c: f64, outcome: TrialOutcome) -> TrialRecord {
            TrialRecord {
                stage,
                path,
                control: c,
                base,
                outcome,
                lambda_min: if outcome == TrialOutcome::Stable { self.lambda(c) } else { f64::NAN },
                max_force: 0.0,
                max_nonaffine: 0.0,
                newton_iterations: 0,
                chord_iterations: 0,
            }
        }
        fn lambda(&self, c: f64) -> f64 {
            self.a * (self.c_p - c).sqrt()
        }
    }

    impl Branch for Model {
        type Point = f64;
        fn control(&self, p: &f64) -> f64 {
            *p
        }
        fn lambda_min(&self, p: &f64) -> f64 {
            self.lambda(*p)
        }
        fn lambda_slope(&mut self, p: &f64) -> Result<f64> {
            Ok(-self.a / (2.0 * (self.c_p - p).sqrt()))
        }
        fn resolution(&self, _: &f64) -> f64 {
            self.resolution
        }
        fn fast_trial(&mut self, base: &f64, c: f64) -> Result<BranchTrial<f64>> {
            self.fast_calls += 1;
            let (a, b) = self.numerical_failures;
            let outcome = if c >= a && c <= b && self.exists(c) {
                TrialOutcome::Indefinite
            } else if self.exists(c) {
                TrialOutcome::Stable
            } else {
                TrialOutcome::NotConverged
            };
            let point = (outcome == TrialOutcome::Stable).then(|| self.point(c));
            Ok(BranchTrial { point, record: self.record(TrialStage::Bracket, TrialPath::Chord, *base, c, outcome) })
        }
        fn guarded_trial(&mut self, base: &f64, c: f64, stage: TrialStage) -> Result<BranchTrial<f64>> {
            self.guarded_calls += 1;
            let outcome = if self.exists(c) && c - base <= self.guarded_reach {
                TrialOutcome::Stable
            } else {
                TrialOutcome::Indefinite
            };
            let point = (outcome == TrialOutcome::Stable).then(|| self.point(c));
            Ok(BranchTrial { point, record: self.record(stage, TrialPath::GuardedNewton, *base, c, outcome) })
        }
    }

    #[test]
    fn a_clean_saddle_node_is_bracketed_around_its_onset() {
        let c_p = 3.0439500282e-4 + 9e-11;
        let mut m = Model::saddle_node(c_p);
        let b = bracket_onset(&mut m, vec![2e-4, 3e-4], 4e-4, 1e-13).unwrap();
        let lo = b.points[b.lo].0;
        assert!(lo < c_p && b.hi >= c_p && b.hi - lo <= 1e-13, "[{lo}, {}] vs {c_p}", b.hi);
        assert!(b.onset_consistency <= 1.0 + 1e-6, "{}", b.onset_consistency);
        assert_eq!(b.reexaminations, 0);
        assert_eq!(b.trials.iter().filter(|t| t.outcome == TrialOutcome::Stable).count(), b.points.len() - 2);
    }

    /// Fast trials within 1e-10 below the onset fail for a numerical reason (the chord ends on
    /// the saddle): the guarded retry finds the minima, and the bracket does not close there.
    #[test]
    fn a_numerically_rejected_trial_does_not_close_the_bracket() {
        let c_p = 3.0439500282e-4 + 9e-11;
        let mut m = Model::saddle_node(c_p);
        m.numerical_failures = (c_p - 1e-10, c_p);
        let b = bracket_onset(&mut m, vec![2e-4, 3e-4], 4e-4, 1e-13).unwrap();
        let lo = b.points[b.lo].0;
        assert!(lo < c_p && b.hi >= c_p && b.hi - lo <= 1e-13, "[{lo}, {}] vs {c_p}", b.hi);
        assert!(b.trials.iter().any(|t| t.stage == TrialStage::Retry && t.outcome == TrialOutcome::Stable));
        assert!(b.onset_consistency <= CONSISTENCY_LIMIT);
    }

    /// Both the fast trials and the guarded retries fail near the onset (the retry's steps are
    /// too long for guarded Newton): the bracket first closes ~1e-10 short of the onset, the
    /// consistency check catches it, and the continuation in small steps finds the onset.
    #[test]
    fn an_inconsistent_bracket_is_reexamined_by_continuation() {
        let c_p = 3.0439500282e-4 + 9e-11;
        let mut m = Model::saddle_node(c_p);
        m.numerical_failures = (c_p - 1e-10, c_p);
        m.guarded_reach = 5e-11;
        let b = bracket_onset(&mut m, vec![2e-4, 3e-4], 4e-4, 1e-13).unwrap();
        let lo = b.points[b.lo].0;
        assert!(b.reexaminations >= 1 && b.corrected_upper_ends >= 1);
        assert!(lo < c_p && b.hi >= c_p && b.hi - lo <= 1e-13, "[{lo}, {}] vs {c_p}", b.hi);
        assert!(b.onset_consistency <= CONSISTENCY_LIMIT, "{}", b.onset_consistency);
        assert!(b.trials.iter().any(|t| t.stage == TrialStage::Continuation && t.outcome == TrialOutcome::Stable));
    }

    /// A branch that ends while λ_min is finite (a contact closing at c = ends_at): the
    /// continuation confirms the upper end, and the consistency stays large for the verdict.
    #[test]
    fn a_branch_ending_at_finite_lambda_keeps_its_bracket() {
        let ends_at = 0.0403464126;
        let mut m = Model::saddle_node(0.05);
        m.ends_at = ends_at;
        let b = bracket_onset(&mut m, vec![0.0402, 0.0403], 0.0404, 1e-13).unwrap();
        let lo = b.points[b.lo].0;
        assert!(lo < ends_at && b.hi >= ends_at && b.hi - lo <= 1e-13, "[{lo}, {}]", b.hi);
        assert!(b.onset_consistency > CONSISTENCY_LIMIT);
        assert_eq!(b.corrected_upper_ends, 0);
        assert!(b.reexaminations >= 1);
    }

    /// Under a field the bracket is not narrowed below the ghost resolution.
    #[test]
    fn the_bracket_stops_at_the_resolution() {
        let c_p = 1.2345;
        let mut m = Model::saddle_node(c_p);
        m.resolution = 2e-10;
        let b = bracket_onset(&mut m, vec![1.2, 1.23], 1.24, 1e-13).unwrap();
        let lo = b.points[b.lo].0;
        assert!(lo < c_p && b.hi >= c_p && b.hi - lo <= 2e-10 && b.hi - lo > 1e-13, "[{lo}, {}]", b.hi);
        assert!((b.tolerance - 2e-10).abs() < 1e-25);
    }
}

//! The saddle-node fit of the λ_min series on the approach to an onset (MODEL.md, "Plastic
//! events": λ_min ∝ (c_P − c)^{1/2}, asymptotically).
//!
//! The model is ln λ = ln A + β ln D + c′ D^{1/2} with D = c_P − c: the saddle-node normal form
//! U = −b(D) x + a x³/3 + e x⁴/4 gives λ = 2 sqrt(ab) (1 + O(D^{1/2})), so the leading
//! correction to the √ law is the c′ term. The onset c_P is known only within its bracket
//! [lo, hi]; under a field that bracket is as wide as the ghost resolution (a few 1e-10), which
//! is a sizeable part of the distances fitted. So c_P is not taken as the bracket's midpoint but
//! profiled over the bracket: for each c_P the model is linear in (ln A, β, c′); the best c_P
//! minimizes the residual, and the values of c_P whose residual is within one σ² of the best
//! (the profile-likelihood interval, σ² = RSS/(m − 4)) carry β's systematic error.

use serde::{Deserialize, Serialize, Serializer};

/// Least squares of ln λ = ln A + β ln D: (β, A, standard error of β).
pub(crate) fn fit_power_law(points: &[(f64, f64)]) -> (f64, f64, f64) {
    let n = points.len() as f64;
    let xs: Vec<f64> = points.iter().map(|p| p.0.ln()).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.1.ln()).collect();
    let mx = xs.iter().sum::<f64>() / n;
    let my = ys.iter().sum::<f64>() / n;
    let sxx: f64 = xs.iter().map(|x| (x - mx) * (x - mx)).sum();
    let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let beta = sxy / sxx;
    let a = (my - beta * mx).exp();
    let resid: f64 = xs.iter().zip(&ys).map(|(x, y)| (y - (my + beta * (x - mx))).powi(2)).sum();
    let se = if points.len() > 2 { (resid / (n - 2.0) / sxx).sqrt() } else { f64::NAN };
    (beta, a, se)
}

/// One least-squares solution of the saddle-node model at a fixed c_P.
#[derive(Debug, Clone, Copy)]
struct LinearFit {
    beta: f64,
    ln_a: f64,
    correction: f64,
    /// Standard error of β (NaN with fewer than 4 points).
    se: f64,
    /// Residual sum of squares in ln λ.
    rss: f64,
}

/// Least squares of ln λ = ln A + β ln D + c D^{1/2} (+ c₂ D with `second_order`) on (D, λ)
/// points, by the normal equations (the power law alone where there are fewer points than
/// parameters + 1).
fn linear_fit_order(points: &[(f64, f64)], second_order: bool) -> LinearFit {
    let m = points.len();
    let k = if second_order { 4 } else { 3 };
    if m <= k {
        let (beta, a, se) = fit_power_law(points);
        let rss = points.iter().map(|p| (p.1.ln() - a.ln() - beta * p.0.ln()).powi(2)).sum();
        return LinearFit { beta, ln_a: a.ln(), correction: 0.0, se, rss };
    }
    let rows: Vec<[f64; 4]> = points.iter().map(|p| [1.0, p.0.ln(), p.0.sqrt(), p.0]).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.1.ln()).collect();
    let mut ata = faer::Mat::<f64>::zeros(k, k);
    let mut aty = faer::Mat::<f64>::zeros(k, 1);
    for (r, y) in rows.iter().zip(&ys) {
        for i in 0..k {
            aty[(i, 0)] += r[i] * y;
            for j in 0..k {
                ata[(i, j)] += r[i] * r[j];
            }
        }
    }
    use faer::linalg::solvers::{DenseSolveCore, Solve};
    let lu = ata.partial_piv_lu();
    let mut sol = aty.clone();
    lu.solve_in_place(&mut sol);
    let coef: Vec<f64> = (0..k).map(|i| sol[(i, 0)]).collect();
    let rss: f64 = rows.iter().zip(&ys).map(|(r, y)| (y - (0..k).map(|i| coef[i] * r[i]).sum::<f64>()).powi(2)).sum();
    let sigma2 = rss / (m - k) as f64;
    let inv = lu.inverse();
    let se = (sigma2 * inv[(1, 1)]).max(0.0).sqrt();
    LinearFit { beta: coef[1], ln_a: coef[0], correction: coef[2], se, rss }
}

/// The saddle-node model of the module documentation at a fixed c_P.
fn linear_fit(points: &[(f64, f64)]) -> LinearFit {
    linear_fit_order(points, false)
}

/// Least squares of ln λ = ln A + β ln D + c D^{1/2} at a fixed onset: (β, A, c, standard
/// error of β).
// Used by the unit tests alone.
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) fn fit_saddle_node(points: &[(f64, f64)]) -> (f64, f64, f64, f64) {
    let f = linear_fit(points);
    (f.beta, f.ln_a.exp(), f.correction, f.se)
}

/// The saddle-node fit of an event's series. Its keys are those of `events.json` (an event's
/// record holds them beside its other keys, see [`super::EventAnalysis`]); a key missing in a
/// file reads as NaN (`fit_points` as 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SaddleNodeFit {
    /// β.
    #[serde(default = "super::nan")]
    pub exponent: f64,
    /// A.
    #[serde(default = "super::nan")]
    pub prefactor: f64,
    /// c′, the coefficient of the D^{1/2} correction.
    #[serde(rename = "fit_correction", default = "super::nan")]
    pub correction: f64,
    /// Error of β, in quadrature: the statistical error (least squares at the best c_P, or the
    /// jackknife of the whole estimate, c_P re-profiled without each point, where larger), half the spread of β over the bracket or the profile interval
    /// of c_P (`OnsetSpread`), and the truncation error of the model (the change of β when the
    /// next term of the expansion, c₂ D, is fitted too).
    #[serde(default = "super::nan")]
    pub exponent_error: f64,
    /// The truncation part of the error: |β(with c₂ D) − β|.
    #[serde(rename = "exponent_truncation_error", default = "super::nan")]
    pub truncation_error: f64,
    /// β of the plain power law on the same points (no correction term).
    #[serde(default = "super::nan")]
    pub exponent_plain: f64,
    /// The best c_P within the bracket.
    #[serde(rename = "onset_fit", default = "super::nan")]
    pub onset: f64,
    /// The values of c_P within the bracket whose residual is within σ² of the best.
    #[serde(rename = "onset_fit_interval", default = "super::nan_pair")]
    pub onset_interval: [f64; 2],
    /// [closest, farthest] distance c_P − c of the points fitted.
    #[serde(rename = "fit_range", default = "super::nan_pair")]
    pub range: [f64; 2],
    /// Points fitted.
    #[serde(rename = "fit_points", default)]
    pub points: usize,
    /// Root-mean-square residual of ln λ.
    #[serde(rename = "fit_rms", default = "super::nan")]
    pub rms_residual: f64,
}

impl SaddleNodeFit {
    /// What a record holds where no fit was made: every value NaN (`null` in the file), no
    /// points.
    pub(crate) const ABSENT: SaddleNodeFit = SaddleNodeFit {
        exponent: f64::NAN,
        prefactor: f64::NAN,
        correction: f64::NAN,
        exponent_error: f64::NAN,
        truncation_error: f64::NAN,
        exponent_plain: f64::NAN,
        onset: f64::NAN,
        onset_interval: [f64::NAN; 2],
        range: [f64::NAN; 2],
        points: 0,
        rms_residual: f64::NAN,
    };

    /// Whether this is [`SaddleNodeFit::ABSENT`]: no points and no value.
    pub(crate) fn is_absent(&self) -> bool {
        let values = [
            self.exponent,
            self.prefactor,
            self.correction,
            self.exponent_error,
            self.truncation_error,
            self.exponent_plain,
            self.onset,
            self.onset_interval[0],
            self.onset_interval[1],
            self.range[0],
            self.range[1],
            self.rms_residual,
        ];
        self.points == 0 && values.iter().all(|v| v.is_nan())
    }

    /// The fit as a record read it: `None` where it holds no fit ([`SaddleNodeFit::is_absent`]).
    /// A fit of no points with some value stays, so that the record's check finds it.
    pub(crate) fn recorded(fit: SaddleNodeFit) -> Option<SaddleNodeFit> {
        (!fit.is_absent()).then_some(fit)
    }

    /// The fit of an analysis in the ramp's direction x = `direction`·c, with its c_P and
    /// profile interval as control values c (exact: `direction` is ±1); distances to the onset
    /// (`range`) and the other values stay as they are.
    pub(crate) fn in_control_values(self, direction: f64) -> SaddleNodeFit {
        SaddleNodeFit {
            onset: direction * self.onset,
            onset_interval: self.onset_interval.map(|x| direction * x),
            ..self
        }
    }
}

/// `serialize_with` of an optional fit beside the other keys of a record: its keys, with the
/// values of [`SaddleNodeFit::ABSENT`] where there is none.
pub(crate) fn serialize_or_absent<S: Serializer>(
    fit: &Option<SaddleNodeFit>,
    serializer: S,
) -> Result<S::Ok, S::Error> {
    fit.as_ref().unwrap_or(&SaddleNodeFit::ABSENT).serialize(serializer)
}

/// Over which values of c_P the spread of β counts as its systematic error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum OnsetSpread {
    /// The whole bracket: where the bracket is as narrow as requested, it bounds c_P without
    /// any model.
    Bracket,
    /// The profile interval (the values of c_P whose residual is within σ² of the best): where
    /// the bracket is as wide as the ghost resolution, the series itself locates c_P better.
    Profile,
}

/// Largest first correction |c′| D^{1/2} of the expansion at the farthest fitted point: where a
/// fit exceeds it, the window is narrowed to where the correction is that small (keeping at
/// least five points), so that the fit stays in the asymptotic regime.
pub(crate) const CORRECTION_LIMIT: f64 = 0.05;

/// Fit the series `(c, λ)` (any order) of an event bracketed in [lo, hi] with c_P profiled
/// over the bracket ([`fit_window`]), on the points from `closest` below lo to `near_limit`
/// below the bracket's midpoint, the window narrowed toward the onset until the first
/// correction |c′| D^{1/2} is at most [`CORRECTION_LIMIT`] over it (or five points are left).
pub(crate) fn fit_event(
    series: &[[f64; 2]],
    lo: f64,
    hi: f64,
    closest: f64,
    near_limit: f64,
    spread: OnsetSpread,
) -> Option<SaddleNodeFit> {
    let mut fit = fit_window(series, lo, hi, closest, near_limit, spread)?;
    for _ in 0..4 {
        let correction = fit.correction.abs() * fit.range[1].sqrt();
        if !(correction > CORRECTION_LIMIT) {
            break;
        }
        let narrower = (CORRECTION_LIMIT / fit.correction.abs()).powi(2);
        match fit_window(series, lo, hi, closest, narrower, spread) {
            Some(f) if f.points >= 5 && f.points < fit.points => fit = f,
            _ => break,
        }
    }
    Some(fit)
}

/// Intervals of the grid over which c_P's residual is profiled across the bracket.
const PROFILE_NODES: usize = 64;

/// The residual profile of the saddle-node model over c_P ∈ [lo, hi] for (control, λ) points
/// below lo.
struct Profile {
    /// The best c_P.
    onset: f64,
    /// The grid of c_P across the bracket.
    grid: Vec<f64>,
    /// The residual at each grid node.
    rss: Vec<f64>,
}

/// Profile the residual over the bracket: a grid of [`PROFILE_NODES`] intervals, then golden-section refinement
/// around its best node. The points lie below lo, so D > 0 across the whole bracket.
fn profile_onset(points: &[(f64, f64)], lo: f64, hi: f64) -> Profile {
    let fit_at = |c_p: f64| linear_fit(&points.iter().map(|p| (c_p - p.0, p.1)).collect::<Vec<_>>());
    let nodes = PROFILE_NODES;
    let grid: Vec<f64> = (0..=nodes).map(|k| lo + (hi - lo) * k as f64 / nodes as f64).collect();
    let rss: Vec<f64> = grid.iter().map(|&c| fit_at(c).rss).collect();
    let best_node = (0..=nodes).min_by(|&a, &b| rss[a].total_cmp(&rss[b])).expect("non-empty grid");
    let (mut a, mut b) = (grid[best_node.saturating_sub(1)], grid[(best_node + 1).min(nodes)]);
    let golden = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..60 {
        if b - a <= 1e-3 * (hi - lo).max(f64::MIN_POSITIVE) {
            break;
        }
        let (x1, x2) = (b - golden * (b - a), a + golden * (b - a));
        if fit_at(x1).rss <= fit_at(x2).rss {
            b = x2;
        } else {
            a = x1;
        }
    }
    let refined = 0.5 * (a + b);
    let onset = if fit_at(refined).rss <= rss[best_node] { refined } else { grid[best_node] };
    Profile { onset, grid, rss }
}

/// The fit on one window: the points at least `closest` below lo and at most `near_limit`
/// below the bracket's midpoint (at least five, the closest ones beyond `closest` where there
/// are fewer), with c_P profiled over the bracket. None where fewer than three points lie
/// below the bracket.
pub(crate) fn fit_window(
    series: &[[f64; 2]],
    lo: f64,
    hi: f64,
    closest: f64,
    near_limit: f64,
    spread: OnsetSpread,
) -> Option<SaddleNodeFit> {
    let chosen = window_points(series, lo, hi, closest, near_limit)?;
    let at = |c_p: f64| -> Vec<(f64, f64)> { chosen.iter().map(|p| (c_p - p.0, p.1)).collect() };
    let fit_at = |c_p: f64| linear_fit(&at(c_p));
    let Profile { onset, grid, rss } = profile_onset(&chosen, lo, hi);
    let best = fit_at(onset);
    let m = chosen.len();
    // The profile interval: c_P where the residual exceeds the best by at most σ². With as many
    // parameters as points there is no σ, and the whole bracket is the interval.
    let sigma2 = if m > 4 { best.rss / (m as f64 - 4.0) } else { f64::INFINITY };
    let inside: Vec<f64> = grid.iter().zip(&rss).filter(|(_, &r)| r - best.rss <= sigma2).map(|(&c, _)| c).collect();
    let step = (hi - lo) / (grid.len() - 1) as f64;
    let interval = [
        inside.iter().copied().fold(onset, crate::flat::min_or_nan),
        inside.iter().copied().fold(onset, crate::flat::max_or_nan),
    ];
    // β at the ends of the interval widened by one grid step (the grid's resolution).
    let ends = match spread {
        OnsetSpread::Bracket => [lo, hi],
        OnsetSpread::Profile => [(interval[0] - step).max(lo), (interval[1] + step).min(hi)],
    };
    let betas = ends.map(|c| fit_at(c).beta);
    let spread = 0.5 * (betas[1] - betas[0]).abs();
    // The expansion is asymptotic: where its first correction c′ D^{1/2} is not small over the
    // fit range, the omitted terms bias β by more than the residual shows. The change of β
    // when the next term is fitted too measures that bias.
    let truncation_error = if m >= 5 { (linear_fit_order(&at(onset), true).beta - best.beta).abs() } else { 0.0 };
    // The statistical error: the least-squares one, or the jackknife's where larger (the
    // residuals of so precise a series are systematic rather than independent, and the
    // jackknife measures how much single points pull β).
    let jackknife = if m >= 5 { jackknife_exponent_error(&chosen, lo, hi) } else { 0.0 };
    let statistical = best.se.max(jackknife);
    let exponent_error = (statistical.powi(2) + spread.powi(2) + truncation_error.powi(2)).sqrt();
    let (exponent_plain, _, _) = fit_power_law(&at(onset));
    let dists: Vec<f64> = at(onset).iter().map(|p| p.0).collect();
    Some(SaddleNodeFit {
        exponent: best.beta,
        prefactor: best.ln_a.exp(),
        correction: best.correction,
        exponent_error,
        truncation_error,
        exponent_plain,
        onset,
        onset_interval: interval,
        range: [
            dists.iter().copied().fold(f64::INFINITY, crate::flat::min_or_nan),
            crate::flat::max_propagating_nan(dists.iter().copied()),
        ],
        points: m,
        rms_residual: (best.rss / m as f64).sqrt(),
    })
}

/// The points of the series a window fits, closest to the onset first: those below lo with
/// λ > 0, at least `closest` below lo (to 0.1 %) and at most `near_limit` below the bracket's
/// midpoint; the five closest beyond `closest` where that leaves fewer than five. None where
/// fewer than three remain.
fn window_points(series: &[[f64; 2]], lo: f64, hi: f64, closest: f64, near_limit: f64) -> Option<Vec<(f64, f64)>> {
    let mid = 0.5 * (lo + hi);
    let mut below: Vec<(f64, f64)> = series.iter().filter(|p| p[0] < lo && p[1] > 0.0).map(|p| (p[0], p[1])).collect();
    below.sort_by(|a, b| b.0.total_cmp(&a.0));
    let eligible: Vec<(f64, f64)> = below.iter().copied().filter(|p| lo - p.0 >= 0.999 * closest).collect();
    let mut chosen: Vec<(f64, f64)> = eligible.iter().copied().filter(|p| mid - p.0 <= near_limit).collect();
    if chosen.len() < 5 {
        chosen = eligible.iter().copied().take(5).collect();
    }
    if chosen.len() < 3 {
        return None;
    }
    Some(chosen)
}

/// The jackknife error of β over the `chosen` points (at least five): each point left out in
/// turn, the whole estimate repeated, c_P's profile over [lo, hi] included. The closest points,
/// which carry the largest errors (~μ/(2D) at the floor resolution μ), fix c_P, and with c_P
/// held at the full fit's best a point's pull on β through c_P went unseen (a field event at
/// N = 1000 fitted β = 0.5086 ± 0.0025 with one point 0.3 % off at D = 4.6·10⁻⁹, and 0.5011
/// without it).
fn jackknife_exponent_error(chosen: &[(f64, f64)], lo: f64, hi: f64) -> f64 {
    let m = chosen.len();
    let betas: Vec<f64> = (0..m)
        .map(|i| {
            let rest: Vec<(f64, f64)> = chosen.iter().enumerate().filter(|(k, _)| *k != i).map(|(_, p)| *p).collect();
            let c_p = profile_onset(&rest, lo, hi).onset;
            linear_fit(&rest.iter().map(|p| (c_p - p.0, p.1)).collect::<Vec<_>>()).beta
        })
        .collect();
    let mean = betas.iter().sum::<f64>() / m as f64;
    ((m as f64 - 1.0) / m as f64 * betas.iter().map(|b| (b - mean).powi(2)).sum::<f64>()).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saddle_node_fit_recovers_exponent_with_correction() {
        let pts: Vec<(f64, f64)> = (0..8)
            .map(|k| {
                let d = 1e-11 * 3f64.powi(k);
                (d, 2.0 * d.sqrt() * (1.0 + 300.0 * d.sqrt()))
            })
            .collect();
        let (b, a, c, _) = fit_saddle_node(&pts);
        // ln(1 + x) ≈ x − x²/2: the model is exact to O(D), so β is recovered to ~1e-4.
        assert!(
            (b - 0.5).abs() < 1e-3 && (a / 2.0 - 1.0).abs() < 1e-2 && (c / 300.0 - 1.0).abs() < 0.05,
            "{b} {a} {c}"
        );
    }

    #[test]
    fn power_law_fit_recovers_exponent() {
        let pts: Vec<(f64, f64)> = (0..10)
            .map(|k| {
                let d = 1e-8 * 2f64.powi(k);
                (d, 3.0 * d.powf(0.5))
            })
            .collect();
        let (b, a, se) = fit_power_law(&pts);
        assert!((b - 0.5).abs() < 1e-12 && (a - 3.0).abs() < 1e-9 && se < 1e-10);
    }

    /// A √ law with its correction, sampled from 1e-11 to 1e-7 below an onset that sits
    /// off-centre in a bracket as wide as a field's ghost resolution: the profiled fit finds the
    /// onset and β = ½, where fixing c_P at the bracket's midpoint biases β.
    #[test]
    fn profiled_onset_recovers_exponent_in_a_wide_bracket() {
        let (c_p, lo, hi) = (1.25, 1.25 - 4e-10, 1.25 + 1e-10);
        let series: Vec<[f64; 2]> = (0..18)
            .map(|k| {
                // Every point lies below the bracket's lower end.
                let d = 1e-7 * (1e-4f64).powf(k as f64 / 17.0) + 4e-10;
                [c_p - d, 3.0 * d.sqrt() * (1.0 + 20.0 * d.sqrt())]
            })
            .collect();
        let fit = fit_event(&series, lo, hi, 1e-11, 1e-7, OnsetSpread::Profile).expect("enough points");
        assert!((fit.exponent - 0.5).abs() < 1e-3, "{fit:?}");
        assert!(fit.exponent_error < 0.02, "{fit:?}");
        assert!((fit.onset - c_p).abs() < 5e-12, "{fit:?}");
        assert!(fit.onset_interval[0] <= c_p + 1e-11 && fit.onset_interval[1] >= c_p - 1e-11, "{fit:?}");
        // The midpoint, 1.5e-10 past the true onset, distorts the closest distances.
        let mid = 0.5 * (lo + hi);
        let pts: Vec<(f64, f64)> = series.iter().map(|p| (mid - p[0], p[1])).collect();
        let (b_mid, _, _, _) = fit_saddle_node(&pts);
        assert!((b_mid - 0.5).abs() > 10.0 * (fit.exponent - 0.5).abs(), "{b_mid} vs {}", fit.exponent);
    }
}

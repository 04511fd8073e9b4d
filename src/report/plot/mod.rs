//! Plot primitives of the paper's figures, generic over plotters' `DrawingBackend`: every
//! figure is written twice by the same drawing code, `STEM.png` (bitmap) and `STEM.svg`
//! (vector). Which figure shows which run and column is [`super::figures`]' business.
//!
//! - `stacked`: observables against the control parameter in stacked panels sharing the x
//!   axis ([`fig_observables_vs_control`]);
//! - `lambda`: λ_min approaching an event, linear and log–log with the fit
//!   ([`fig_lambda_approach`]);
//! - `arrows`: a vector field per particle as arrows, u (magenta) over Ψ_min (black)
//!   ([`fig_arrow_field`]);
//! - `summary`: a study's means ± standard errors against a parameter, and histograms
//!   (`fig_mean_se`, `fig_histogram`, `fig_log_log`);
//! - `scaling`: costs against N on log–log axes with fitted exponents (`fig_scaling`).
//!
//! Units (MODEL.md, "Units and particles"): lengths in d (the small diameter), charges in q;
//! strain γ^xy dimensionless, field E [q/d²], stress σ and λ_min [q²/d³], energy U [q²/d],
//! polarization P [q/d].

pub(crate) mod arrows;
pub(crate) mod lambda;
pub(crate) mod scaling;
pub(crate) mod stacked;
pub(crate) mod summary;

pub use arrows::{fig_arrow_field, ArrowView};
pub use lambda::fig_lambda_approach;
pub use stacked::{fig_observables_vs_control, Panel};
pub(crate) use summary::{fig_binned, fig_histogram, fig_log_log, fig_mean_se};

use crate::control::Control;
use crate::{Error, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

const FONT: &str = "sans-serif";
// Plotters' font size is 1.24 em (both backends divide by 1.24): these give glyphs of
// 21, 17.7 and 16.1 px em.
const TITLE_SIZE: u32 = 26;
const DESC_SIZE: u32 = 22;
const LABEL_SIZE: u32 = 20;
const LINE_WIDTH: u32 = 2;

/// Line colours: blue, orange, green, purple (the paper's three polarization lines take the first three).
const PALETTE: [RGBColor; 4] =
    [RGBColor(31, 119, 180), RGBColor(230, 110, 0), RGBColor(44, 160, 44), RGBColor(148, 103, 189)];
/// Plastic events and fits.
const EVENT_RED: RGBColor = RGBColor(214, 39, 40);
/// The non-affine displacement u (paper: magenta).
pub(crate) const U_COLOUR: RGBColor = RGBColor(220, 0, 200);
/// The softest mode Ψ_min (paper: black).
pub(crate) const PSI_COLOUR: RGBColor = RGBColor(0, 0, 0);

fn derr<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> Error {
    Error::InvalidState(format!("drawing failed: {e}"))
}

/// A legend sample: a short line in `style`.
fn line_sample(style: ShapeStyle) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + LEGEND_SAMPLE, y)], style)
}

/// Log axes that hold `values` (all positive) with a margin: a factor 1.8 on each side for a
/// range under a factor 3, else 1.4.
fn log_axis(values: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let lo = values.clone().fold(f64::INFINITY, f64::min);
    let hi = values.fold(f64::NEG_INFINITY, f64::max);
    if hi / lo < 3.0 {
        (lo / 1.8, hi * 1.8)
    } else {
        (lo / 1.4, hi * 1.4)
    }
}

/// The title font size that fits `title` into the width of `area` with 10 px to spare each
/// side: [`TITLE_SIZE`], smaller for a long title (plotters does not wrap, and a centred title
/// wider than the figure is cut at both ends).
fn title_size<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, title: &str) -> Result<u32> {
    fitting_size(area, title, TITLE_SIZE)
}

/// The largest font size up to `largest` (down to 14) at which `text` fits into the width of
/// `area` with 10 px to spare each side.
fn fitting_size<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, text: &str, largest: u32) -> Result<u32> {
    let width = area.dim_in_pixel().0.saturating_sub(20);
    let mut size = largest;
    while size > 14 && area.estimate_text_size(text, &TextStyle::from((FONT, size))).map_err(derr)?.0 > width {
        size -= 1;
    }
    Ok(size)
}

/// A figure that draws itself on any plotters backend.
trait Figure {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>;
}

fn with_suffix(stem: &Path, suffix: &str) -> PathBuf {
    let mut s = stem.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

/// Write `STEM.png` and `STEM.svg` with the same drawing code; create the folder if needed.
fn write_both(stem: &Path, figure: &impl Figure) -> Result<()> {
    super::register_fonts()?;
    if let Some(dir) = stem.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let size = figure.size();
    let png = with_suffix(stem, ".png");
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        figure.draw(&root)?;
        root.present().map_err(|e| Error::io(&png, std::io::Error::other(e.to_string())))?;
    }
    let svg = with_suffix(stem, ".svg");
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        figure.draw(&root)?;
        root.present().map_err(|e| Error::io(&svg, std::io::Error::other(e.to_string())))?;
    }
    Ok(())
}

/// Finite minimum and maximum of the values, padded by `pad` of the span (or ±|x|·pad, ±1·pad
/// for a constant); (0, 1) when there is no finite value.
fn padded_range(values: impl IntoIterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.into_iter().filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let span = hi - lo;
    if span <= 1e-12 * lo.abs().max(hi.abs()) || span == 0.0 {
        let h = if lo == 0.0 { 1.0 } else { 0.05 * lo.abs() };
        return (lo - h, hi + h);
    }
    (lo - pad * span, hi + pad * span)
}

/// Tick labels for a linear axis over [lo, hi]: fixed decimals fine enough for ~10 ticks,
/// trailing zeros trimmed; scientific notation for very large or very small magnitudes.
fn linear_formatter(lo: f64, hi: f64) -> impl Fn(&f64) -> String {
    let span = (hi - lo).abs().max(f64::MIN_POSITIVE);
    let mag = lo.abs().max(hi.abs());
    let scientific = !(1e-3..1e5).contains(&mag);
    let rel_digits = ((mag / span * 10.0).log10().ceil().max(1.0) as usize).min(8);
    let decimals = ((-(span / 10.0).log10()).ceil().max(0.0) as usize).min(10);
    move |v: &f64| {
        let v = if v.abs() < 1e-9 * span { 0.0 } else { *v };
        if scientific && v != 0.0 {
            let s = format!("{:.*e}", rel_digits.saturating_sub(1).max(1), v);
            trim_mantissa(&s)
        } else {
            let s = format!("{v:.decimals$}");
            let s = if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s };
            if s == "-0" {
                "0".into()
            } else {
                s
            }
        }
    }
}

fn trim_mantissa(s: &str) -> String {
    match s.split_once('e') {
        Some((m, e)) => {
            let m = if m.contains('.') { m.trim_end_matches('0').trim_end_matches('.') } else { m };
            format!("{m}e{e}")
        }
        None => s.to_string(),
    }
}

/// Tick labels for a log axis: 1e-6, 2e-6, ...
fn log_formatter(v: &f64) -> String {
    if *v <= 0.0 || !v.is_finite() {
        return String::new();
    }
    let s = format!("{:.1e}", v);
    trim_mantissa(&s)
}

/// Split a polyline into runs that plotters can stroke wider than 1 px without artefacts: its
/// bitmap rasterizer joins segments by intersecting their offset edges, which shoots spikes far
/// out of the frame where a line nearly reverses (a saw tooth's drop) and fails on
/// zero-length segments. Points that fall on the previous one's pixel are dropped, and a new
/// run starts (sharing the vertex) wherever the line turns by more than 120° on screen.
/// Always returns at least one run.
fn runs_without_reversals(points: &[(f64, f64)], to_px: impl Fn(&(f64, f64)) -> (i32, i32)) -> Vec<Vec<(f64, f64)>> {
    let mut kept: Vec<((f64, f64), (f64, f64))> = Vec::with_capacity(points.len());
    for p in points {
        let q = to_px(p);
        let q = (q.0 as f64, q.1 as f64);
        if kept.last().is_none_or(|(_, last)| *last != q) {
            kept.push((*p, q));
        }
    }
    let mut runs = vec![Vec::new()];
    for k in 0..kept.len() {
        runs.last_mut().expect("one run at least").push(kept[k].0);
        if k > 0 && k + 1 < kept.len() {
            let (a, b, c) = (kept[k - 1].1, kept[k].1, kept[k + 1].1);
            let (u, v) = ((b.0 - a.0, b.1 - a.1), (c.0 - b.0, c.1 - b.1));
            let cos = (u.0 * v.0 + u.1 * v.1) / (u.0.hypot(u.1) * v.0.hypot(v.1));
            if cos < -0.5 {
                runs.push(vec![kept[k].0]);
            }
        }
    }
    runs
}

/// Width of the legend's sample line [px]; the legend area is 10 px wider.
const LEGEND_SAMPLE: i32 = 30;

/// A corner for a legend box of `box_frac` (width, height as fractions of the plotting area)
/// that no line crosses: `lines` are polylines in data coordinates, sampled along every segment.
/// `None` if every corner is taken.
fn free_corner(
    lines: &[Vec<(f64, f64)>],
    x: (f64, f64),
    y: (f64, f64),
    box_frac: (f64, f64),
) -> Option<SeriesLabelPosition> {
    let (wx, wy) = ((x.1 - x.0).max(f64::MIN_POSITIVE), (y.1 - y.0).max(f64::MIN_POSITIVE));
    let (fw, fh) = box_frac;
    // Corners in normalized coordinates (u right, v up): [u0, u1] × [v0, v1].
    let corners = [
        (SeriesLabelPosition::UpperRight, (1.0 - fw, 1.0), (1.0 - fh, 1.0)),
        (SeriesLabelPosition::UpperLeft, (0.0, fw), (1.0 - fh, 1.0)),
        (SeriesLabelPosition::LowerRight, (1.0 - fw, 1.0), (0.0, fh)),
        (SeriesLabelPosition::LowerLeft, (0.0, fw), (0.0, fh)),
    ];
    let mut taken = [false; 4];
    for line in lines {
        let norm: Vec<(f64, f64)> = line
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .map(|p| ((p.0 - x.0) / wx, (p.1 - y.0) / wy))
            .collect();
        let mut mark = |u: f64, v: f64| {
            for (k, (_, (u0, u1), (v0, v1))) in corners.iter().enumerate() {
                if u >= *u0 && u <= *u1 && v >= *v0 && v <= *v1 {
                    taken[k] = true;
                }
            }
        };
        if let Some(&(u, v)) = norm.first() {
            mark(u, v);
        }
        for w in norm.windows(2) {
            for k in 1..=8 {
                let f = k as f64 / 8.0;
                mark(w[0].0 + f * (w[1].0 - w[0].0), w[0].1 + f * (w[1].1 - w[0].1));
            }
        }
    }
    corners.iter().zip(taken).find(|(_, t)| !t).map(|((pos, _, _), _)| pos.clone())
}

/// The colours of the curves of a multi-curve figure, in order.
const CURVE_COLOURS: [RGBColor; 6] = [PALETTE[0], PALETTE[1], PALETTE[2], PALETTE[3], EVENT_RED, BLACK];

/// Curve `k` of a multi-curve figure: `points` as a line with dots of radius `dot` [px] in the
/// k-th colour, the line broken wherever a point is not finite (a gap in the data), named in the
/// legend by `name`, followed by its least-squares power law (`∝ N^b`) where `fit_symbol` names
/// the variable and the points give a fit.
fn draw_power_law_curve<'a, DB: DrawingBackend + 'a, X, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    k: usize,
    name: &str,
    points: &[(f64, f64)],
    fit_symbol: Option<&str>,
    dot: u32,
) -> Result<()>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let colour = CURVE_COLOURS[k % CURVE_COLOURS.len()];
    let label = match fit_symbol.and_then(|x| Some((x, scaling::power_law_fit(points)?.1))) {
        Some((x, b)) => format!("{name}  ∝ {x}^{b:.2}"),
        None => name.to_string(),
    };
    let style = colour.stroke_width(LINE_WIDTH);
    let finite = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let runs: Vec<&[(f64, f64)]> = points.split(|p| !finite(p)).filter(|r| !r.is_empty()).collect();
    for (i, run) in runs.iter().enumerate() {
        let drawn = chart.draw_series(LineSeries::new(run.to_vec(), style)).map_err(derr)?;
        if i == 0 {
            drawn.label(label.as_str()).legend(line_sample(style));
        }
    }
    chart
        .draw_series(points.iter().filter(|p| finite(p)).map(|&p| Circle::new(p, dot, colour.filled())))
        .map_err(derr)?;
    Ok(())
}

/// A series legend in the figures' style.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<()> {
    chart
        .configure_series_labels()
        .legend_area_size(LEGEND_SAMPLE + 10)
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.5))
        .label_font((FONT, LABEL_SIZE))
        .margin(12)
        .draw()
        .map_err(derr)
}

/// The size [px] of a legend of `labels` in the label font, as plotters lays it out
/// (margin 12, sample area LEGEND_SAMPLE + 10), plus the 5 px plotters keeps from the frame.
fn legend_size<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, labels: &[&str]) -> Result<(f64, f64)> {
    let style: TextStyle = (FONT, LABEL_SIZE).into();
    let mut w = 0u32;
    for l in labels {
        w = w.max(area.estimate_text_size(l, &style).map_err(derr)?.0);
    }
    let line_height = (LABEL_SIZE as f64 * 1.25).ceil();
    Ok((w as f64 + (LEGEND_SAMPLE + 10) as f64 + 24.0 + 10.0, labels.len() as f64 * line_height + 24.0 + 10.0))
}

/// Axis labels and symbols of a control parameter.
pub(crate) struct ControlSymbols {
    /// "strain γˣʸ", "field Eˣ [q/d²]".
    pub axis: &'static str,
    /// "γ_P − γ", "E_P − Eˣ".
    pub distance: &'static str,
    /// "γ_P", "E_P".
    pub onset: &'static str,
}

pub(crate) fn control_symbols(control: Control) -> ControlSymbols {
    match control {
        Control::StrainXy => ControlSymbols { axis: "strain γˣʸ", distance: "γ_P − γˣʸ", onset: "γ_P" },
        Control::FieldX => ControlSymbols { axis: "field Eˣ [q/d²]", distance: "E_P − Eˣ [q/d²]", onset: "E_P" },
        Control::FieldY => ControlSymbols { axis: "field Eʸ [q/d²]", distance: "E_P − Eʸ [q/d²]", onset: "E_P" },
    }
}

/// A number with a few significant digits for titles.
pub(crate) fn short(v: f64) -> String {
    if !v.is_finite() {
        return "n/a".into();
    }
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        trim_mantissa(&format!("{v:.3e}"))
    } else {
        let decimals = if a == 0.0 { 1 } else { (4 - a.log10().floor() as i32).clamp(1, 6) as usize };
        let s = format!("{v:.decimals$}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// "β = 0.50 ± 0.01": as many decimals as the error's first significant digit needs (≥ 2).
fn exponent_text(beta: f64, err: f64) -> String {
    if err.is_finite() && err > 0.0 {
        let decimals = ((-err.log10()).ceil().max(2.0) as usize).min(6);
        format!("β = {beta:.decimals$} ± {err:.decimals$}")
    } else {
        format!("β = {beta:.2}")
    }
}

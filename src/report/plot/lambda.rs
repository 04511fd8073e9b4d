//! λ_min approaching a plastic event against the distance to the onset: (a) λ_min linear,
//! (b) log–log with the saddle-node fit (the paper's Figs. 6, 8, 10).

use super::*;
use crate::rundir::EventRecord;

struct Fit {
    prefactor: f64,
    exponent: f64,
    error: f64,
    range: (f64, f64),
}

struct LambdaFigure {
    title: String,
    symbols: ControlSymbols,
    onset: f64,
    /// (control, λ) with finite values.
    points: Vec<(f64, f64)>,
    fit: Option<Fit>,
}

impl LambdaFigure {
    /// |onset − control| of a point.
    fn distance(&self, c: f64) -> f64 {
        (self.onset - c).abs()
    }
    /// The fit's legend text: "λ = A (γ_P − γˣʸ)^β,  β = … ± …".
    fn fit_label(&self, f: &Fit) -> String {
        format!(
            "λ = A ({})^β,  {}",
            self.symbols.distance.split(" [").next().unwrap_or(""),
            exponent_text(f.exponent, f.error)
        )
    }

    /// Whether the distance `d` to the onset lies in the fit range.
    fn in_fit(&self, d: f64) -> bool {
        self.fit.as_ref().is_some_and(|f| d >= f.range.0 * (1.0 - 1e-9) && d <= f.range.1 * (1.0 + 1e-9))
    }

    /// The points at a positive distance to the onset and λ_min: (distance, λ_min).
    fn distance_points(&self, positive_lambda: bool) -> Vec<(f64, f64)> {
        self.points
            .iter()
            .map(|&(c, l)| (self.distance(c), l))
            .filter(|(d, l)| *d > 0.0 && (!positive_lambda || *l > 0.0))
            .collect()
    }

    /// Panel (a), λ_min on a linear axis against the distance to the onset on a log axis: the
    /// series approaches the onset geometrically (from 10⁻⁴ to 10⁻¹³ of the control), which on a
    /// linear control axis puts every point but the first against the onset. The fitted curve
    /// over its fit range; the legend in a corner no point or curve takes.
    fn draw_linear<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<()> {
        let pts = self.distance_points(false);
        if pts.is_empty() {
            return Ok(());
        }
        let (d_lo, d_hi) = log_axis(pts.iter().map(|p| p.0));
        let (_, y_top) = padded_range(pts.iter().map(|p| p.1).chain([0.0]), 0.06);
        let y_lo = 0.0f64.min(pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min));
        let yfmt = linear_formatter(y_lo, y_top);
        let mut chart = ChartBuilder::on(area)
            .margin(14)
            .margin_right(30)
            .x_label_area_size(65)
            .y_label_area_size(120)
            .build_cartesian_2d((d_lo..d_hi).log_scale(), y_lo..y_top)
            .map_err(derr)?;
        chart
            .configure_mesh()
            .bold_line_style(BLACK.mix(0.08))
            .light_line_style(TRANSPARENT)
            .x_labels(8)
            .y_labels(6)
            .x_desc(format!("{}  (log scale)", self.symbols.distance))
            .y_desc("(a)  λ_min [q²/d³]")
            .x_label_formatter(&log_formatter)
            .y_label_formatter(&yfmt)
            .label_style((FONT, LABEL_SIZE))
            .axis_desc_style((FONT, DESC_SIZE))
            .draw()
            .map_err(derr)?;
        let mut lines: Vec<Vec<(f64, f64)>> = pts.iter().map(|&p| vec![p]).collect();
        let mut labels = vec!["λ_min".to_string()];
        if let Some(f) = &self.fit {
            let curve: Vec<(f64, f64)> = (0..=120)
                .map(|k| f.range.0 * (f.range.1 / f.range.0).powf(k as f64 / 120.0))
                .filter(|d| *d >= d_lo && *d <= d_hi)
                .map(|d| (d, f.prefactor * d.powf(f.exponent)))
                .filter(|(_, l)| *l >= y_lo && *l <= y_top)
                .collect();
            let style = EVENT_RED.stroke_width(LINE_WIDTH);
            labels.push(self.fit_label(f));
            lines.push(curve.clone());
            chart
                .draw_series(LineSeries::new(curve, style))
                .map_err(derr)?
                .label(self.fit_label(f))
                .legend(line_sample(style));
        }
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 4, PALETTE[0].filled())))
            .map_err(derr)?
            .label("λ_min")
            .legend(|(x, y)| Circle::new((x + LEGEND_SAMPLE / 2, y), 4, PALETTE[0].filled()));
        let lines: Vec<Vec<(f64, f64)>> =
            lines.iter().map(|l| l.iter().map(|&(d, y)| (d.log10(), y)).collect()).collect();
        let axes = ((d_lo.log10(), d_hi.log10()), (y_lo, y_top));
        draw_legend(&mut chart, legend_place(area, &labels, &lines, axes, SeriesLabelPosition::UpperLeft)?)
    }

    /// Panel (b), log–log: λ_min against the distance to the onset, with the fitted line and a
    /// slope-1/2 guide. Nothing is drawn without a point at a positive distance and λ_min.
    fn draw_log<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<()> {
        let logpts = self.distance_points(true);
        if logpts.is_empty() {
            return Ok(());
        }
        let (d_lo, d_hi) = log_axis(logpts.iter().map(|p| p.0));
        let (l_lo, l_hi) = log_axis(logpts.iter().map(|p| p.1));
        let mut chart = ChartBuilder::on(area)
            .margin(14)
            .margin_right(30)
            .x_label_area_size(65)
            .y_label_area_size(120)
            .build_cartesian_2d((d_lo..d_hi).log_scale(), (l_lo..l_hi).log_scale())
            .map_err(derr)?;
        chart
            .configure_mesh()
            .bold_line_style(BLACK.mix(0.08))
            .light_line_style(TRANSPARENT)
            .x_labels(8)
            .y_labels(8)
            .x_desc(self.symbols.distance)
            .y_desc("(b)  λ_min [q²/d³]")
            .x_label_formatter(&log_formatter)
            .y_label_formatter(&log_formatter)
            .label_style((FONT, LABEL_SIZE))
            .axis_desc_style((FONT, DESC_SIZE))
            .draw()
            .map_err(derr)?;
        let mut lines: Vec<Vec<(f64, f64)>> = logpts.iter().map(|&p| vec![p]).collect();
        let mut labels: Vec<String> = Vec::new();
        if let Some(f) = &self.fit {
            if let Some(guide) = slope_half_guide(f, (d_lo, d_hi), (l_lo, l_hi)) {
                (labels.push("slope 1/2 (saddle node)".into()), lines.push(guide.clone()));
                let style = BLACK.mix(0.6).stroke_width(LINE_WIDTH);
                chart
                    .draw_series(DashedLineSeries::new(guide, 10, 6, style))
                    .map_err(derr)?
                    .label("slope 1/2 (saddle node)")
                    .legend(line_sample(style));
            }
            let (r0, r1) = (f.range.0.max(d_lo), f.range.1.min(d_hi));
            if r1 > r0 {
                let line: Vec<(f64, f64)> = [r0, r1]
                    .iter()
                    .map(|&d| (d, f.prefactor * d.powf(f.exponent)))
                    .map(|(d, l)| (d, l.clamp(l_lo, l_hi)))
                    .collect();
                let style = EVENT_RED.stroke_width(3);
                (labels.push(self.fit_label(f)), lines.push(line.clone()));
                chart
                    .draw_series(LineSeries::new(line, style))
                    .map_err(derr)?
                    .label(self.fit_label(f))
                    .legend(line_sample(style));
            }
        }
        chart
            .draw_series(logpts.iter().filter(|p| self.in_fit(p.0)).map(|&p| Circle::new(p, 4, PALETTE[0].filled())))
            .map_err(derr)?
            .label("λ_min (in the fit range)")
            .legend(|(x, y)| Circle::new((x + LEGEND_SAMPLE / 2, y), 4, PALETTE[0].filled()));
        labels.push("λ_min (in the fit range)".into());
        if logpts.iter().any(|p| !self.in_fit(p.0)) {
            chart
                .draw_series(
                    logpts.iter().filter(|p| !self.in_fit(p.0)).map(|&p| Circle::new(p, 4, PALETTE[0].stroke_width(2))),
                )
                .map_err(derr)?
                .label("λ_min (outside the fit range)")
                .legend(|(x, y)| Circle::new((x + LEGEND_SAMPLE / 2, y), 4, PALETTE[0].stroke_width(2)));
            labels.push("λ_min (outside the fit range)".into());
        }
        let log = |l: &Vec<(f64, f64)>| l.iter().map(|&(d, y)| (d.log10(), y.log10())).collect::<Vec<_>>();
        let lines: Vec<Vec<(f64, f64)>> = lines.iter().map(log).collect();
        let axes = ((d_lo.log10(), d_hi.log10()), (l_lo.log10(), l_hi.log10()));
        draw_legend(&mut chart, legend_place(area, &labels, &lines, axes, SeriesLabelPosition::LowerRight)?)
    }
}

/// A corner of a panel drawn on `area` (with the margins and label areas of the λ_min figure)
/// for the legend of `labels` that none of `lines` crosses (`lines`, `x` and `y` in the
/// coordinates that are linear on screen: log₁₀ of a log axis); `fallback` if every corner is
/// taken.
fn legend_place<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    labels: &[String],
    lines: &[Vec<(f64, f64)>],
    (x, y): ((f64, f64), (f64, f64)),
    fallback: SeriesLabelPosition,
) -> Result<SeriesLabelPosition> {
    let labels: Vec<&str> = labels.iter().map(String::as_str).collect();
    let (lw, lh) = legend_size(area, &labels)?;
    let (w, h) = area.dim_in_pixel();
    let (pw, ph) = ((w.saturating_sub(14 + 30 + 120)).max(1) as f64, (h.saturating_sub(14 + 14 + 65)).max(1) as f64);
    let frac = ((lw / pw).min(1.0), (lh / ph).min(1.0));
    Ok(free_corner(lines, x, y, frac).unwrap_or(fallback))
}

/// A slope-1/2 guide through the middle of the fit, a factor 2 below it, clipped to the axes
/// `d` × `l` (d ∈ d and a √d ∈ l); `None` where too little of it is left.
fn slope_half_guide(f: &Fit, d: (f64, f64), l: (f64, f64)) -> Option<Vec<(f64, f64)>> {
    let mid = (f.range.0 * f.range.1).sqrt();
    let a_half = 0.5 * f.prefactor * mid.powf(f.exponent) / mid.sqrt();
    let g0 = d.0.max((l.0 / a_half).powi(2));
    let g1 = d.1.min((l.1 / a_half).powi(2));
    (g1 > g0 * 1.01).then(|| [g0, g1].iter().map(|&d| (d, a_half * d.sqrt())).collect())
}

impl Figure for LambdaFigure {
    fn size(&self) -> (u32, u32) {
        (1000, 1060)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        root.fill(&WHITE).map_err(derr)?;
        let area = root.titled(&self.title, (FONT, title_size(root, &self.title)?)).map_err(derr)?;
        let (top, bottom) = area.split_vertically(area.dim_in_pixel().1 / 2);
        self.draw_linear(&top)?;
        self.draw_log(&bottom)
    }
}

/// λ_min approaching one plastic event: (a) the event's `lambda_series` on a linear λ axis
/// against the distance to the onset γ_P − γ (E_P − E) on a log axis, with the fitted curve
/// λ = A (γ_P − γ)^β over its fit range in red; (b) log–log λ_min against the distance to the
/// onset with the fitted line, β ± its error in the legend, and a dashed slope-1/2 guide.
/// Points inside the fit range are filled, outside open; each legend sits in a corner that no
/// point or line takes. Writes `stem.png`, `stem.svg`.
///
/// Errors: [`Error::InvalidState`] for an unknown control or an event without a finite
/// λ_min point; the errors of writing the files.
pub fn fig_lambda_approach(stem: &Path, event: &EventRecord, title: &str) -> Result<()> {
    let symbols = control_symbols(event.analysis.control);
    let points: Vec<(f64, f64)> = event
        .analysis
        .lambda_series
        .iter()
        .filter(|p| p[0].is_finite() && p[1].is_finite())
        .map(|p| (p[0], p[1]))
        .collect();
    if points.is_empty() {
        return Err(Error::InvalidState(format!(
            "event at step {}: no finite (control, λ_min) point in lambda_series to plot",
            event.analysis.step
        )));
    }
    let onset = if event.analysis.bracketing.onset.is_finite() {
        event.analysis.bracketing.onset
    } else {
        return Err(Error::InvalidState(format!(
            "event at step {}: the onset is not a finite number",
            event.analysis.step
        )));
    };
    let fit = event.analysis.fit.and_then(|f| {
        let [d0, d1] = f.range;
        (f.prefactor.is_finite()
            && f.exponent.is_finite()
            && f.prefactor > 0.0
            && d0.is_finite()
            && d1.is_finite()
            && d0 > 0.0
            && d1 > d0)
            .then_some(Fit { prefactor: f.prefactor, exponent: f.exponent, error: f.exponent_error, range: (d0, d1) })
    });
    let figure = LambdaFigure { title: title.to_string(), symbols, onset, points, fit };
    write_both(stem, &figure)
}

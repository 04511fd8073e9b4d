//! λ_min approaching a plastic event: (a) linear axes, (b) log–log against the distance to the
//! onset with the saddle-node fit (the paper's Figs. 6, 8, 10).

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
    /// The sign s with control = onset − s·distance (+1 for a rising ramp).
    fn direction(&self) -> f64 {
        let below = self.points.iter().filter(|p| p.0 <= self.onset).count();
        if 2 * below >= self.points.len() {
            1.0
        } else {
            -1.0
        }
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

    /// The fitted curve over its fit range in (control, λ), within the axes `x` × `y`.
    fn fit_curve(&self, f: &Fit, x: (f64, f64), y: (f64, f64)) -> Vec<(f64, f64)> {
        let m = 120;
        let dir = self.direction();
        (0..=m)
            .map(|k| {
                let d = f.range.0 * (f.range.1 / f.range.0).powf(k as f64 / m as f64);
                (self.onset - dir * d, f.prefactor * d.powf(f.exponent))
            })
            .filter(|(cx, cy)| *cx >= x.0 && *cx <= x.1 && *cy <= y.1 && *cy >= y.0)
            .collect()
    }

    /// Panel (a), linear axes: λ_min against the control, the onset dashed, the fitted curve.
    fn draw_linear<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<()> {
        let (x_lo, x_hi) = padded_range(self.points.iter().map(|p| p.0).chain([self.onset]), 0.04);
        let (_, y_top) = padded_range(self.points.iter().map(|p| p.1).chain([0.0]), 0.06);
        let y_lo = 0.0f64.min(self.points.iter().map(|p| p.1).fold(f64::INFINITY, f64::min));
        let (xfmt, yfmt) = (linear_formatter(x_lo, x_hi), linear_formatter(y_lo, y_top));
        let mut chart = ChartBuilder::on(area)
            .margin(14)
            .margin_right(30)
            .x_label_area_size(65)
            .y_label_area_size(120)
            .build_cartesian_2d(x_lo..x_hi, y_lo..y_top)
            .map_err(derr)?;
        chart
            .configure_mesh()
            .bold_line_style(BLACK.mix(0.08))
            .light_line_style(TRANSPARENT)
            .x_labels(7)
            .y_labels(6)
            .x_desc(self.symbols.axis)
            .y_desc("(a)  λ_min [q²/d³]")
            .x_label_formatter(&xfmt)
            .y_label_formatter(&yfmt)
            .label_style((FONT, LABEL_SIZE))
            .axis_desc_style((FONT, DESC_SIZE))
            .draw()
            .map_err(derr)?;
        let onset_style = EVENT_RED.mix(0.7).stroke_width(LINE_WIDTH);
        chart
            .draw_series(DashedLineSeries::new(vec![(self.onset, y_lo), (self.onset, y_top)], 8, 6, onset_style))
            .map_err(derr)?
            .label(format!("{} = {}", self.symbols.onset, short(self.onset)))
            .legend(line_sample(onset_style));
        if let Some(f) = &self.fit {
            let curve = self.fit_curve(f, (x_lo, x_hi), (y_lo, y_top));
            let style = EVENT_RED.stroke_width(LINE_WIDTH);
            chart
                .draw_series(LineSeries::new(curve, style))
                .map_err(derr)?
                .label(self.fit_label(f))
                .legend(line_sample(style));
        }
        chart
            .draw_series(self.points.iter().map(|&p| Circle::new(p, 4, PALETTE[0].filled())))
            .map_err(derr)?
            .label("λ_min")
            .legend(|(x, y)| Circle::new((x + LEGEND_SAMPLE / 2, y), 4, PALETTE[0].filled()));
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)
    }

    /// Panel (b), log–log: λ_min against the distance to the onset, with the fitted line and a
    /// slope-1/2 guide. Nothing is drawn without a point at a positive distance and λ_min.
    fn draw_log<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<()> {
        let logpts: Vec<(f64, f64)> =
            self.points.iter().map(|&(c, l)| (self.distance(c), l)).filter(|(d, l)| *d > 0.0 && *l > 0.0).collect();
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
        if let Some(f) = &self.fit {
            if let Some(guide) = slope_half_guide(f, (d_lo, d_hi), (l_lo, l_hi)) {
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
        if logpts.iter().any(|p| !self.in_fit(p.0)) {
            chart
                .draw_series(
                    logpts.iter().filter(|p| !self.in_fit(p.0)).map(|&p| Circle::new(p, 4, PALETTE[0].stroke_width(2))),
                )
                .map_err(derr)?
                .label("λ_min (outside the fit range)")
                .legend(|(x, y)| Circle::new((x + LEGEND_SAMPLE / 2, y), 4, PALETTE[0].stroke_width(2)));
        }
        draw_legend(&mut chart, SeriesLabelPosition::LowerRight)
    }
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
        let area = root.titled(&self.title, (FONT, TITLE_SIZE)).map_err(derr)?;
        let (top, bottom) = area.split_vertically(area.dim_in_pixel().1 / 2);
        self.draw_linear(&top)?;
        self.draw_log(&bottom)
    }
}

/// λ_min approaching one plastic event: (a) the event's `lambda_series` against the control
/// on linear axes (like the paper), the onset γ_P (E_P) dashed red and the fitted curve
/// λ = A (γ_P − γ)^β over its fit range in red; (b) log–log λ_min against the distance to the
/// onset with the fitted line, β ± its error in the legend, and a dashed slope-1/2 guide.
/// Points inside the fit range are filled, outside open. Writes `stem.png`, `stem.svg`.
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

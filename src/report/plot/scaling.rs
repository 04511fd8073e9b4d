//! Costs against the number of particles (`chargran bench scaling`): (a) the times of the
//! stages of an AQS step, (b) the peak memory, on log–log axes, each series with its power-law
//! exponent fitted by least squares in log N.

use super::*;

/// One series of a scaling figure: its name and its (N, value) points.
pub(crate) struct Series {
    /// The legend name, e.g. "forces".
    pub name: String,
    /// (N, value) points; non-positive or non-finite values are left out.
    pub points: Vec<(f64, f64)>,
}

/// The least-squares exponent b of value = a N^b over the positive finite points, where there
/// are at least two distinct N: (a, b).
pub(crate) fn power_law_fit(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    let logs: Vec<(f64, f64)> = points
        .iter()
        .filter(|(n, v)| *n > 0.0 && *v > 0.0 && n.is_finite() && v.is_finite())
        .map(|(n, v)| (n.ln(), v.ln()))
        .collect();
    let m = logs.len() as f64;
    if logs.len() < 2 {
        return None;
    }
    let (mx, my) = (logs.iter().map(|p| p.0).sum::<f64>() / m, logs.iter().map(|p| p.1).sum::<f64>() / m);
    let sxx: f64 = logs.iter().map(|p| (p.0 - mx).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let sxy: f64 = logs.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let b = sxy / sxx;
    Some(((my - b * mx).exp(), b))
}

struct ScalingFigure {
    title: String,
    times: Vec<Series>,
    memory: Vec<Series>,
}

fn positive(series: &[Series]) -> impl Iterator<Item = (f64, f64)> + Clone + '_ {
    series.iter().flat_map(|s| s.points.iter().copied()).filter(|(n, v)| *n > 0.0 && *v > 0.0 && v.is_finite())
}

/// The distinct N of the series, ascending (the ticks of the N axis).
fn sizes(series: &[Series]) -> Vec<f64> {
    let mut n: Vec<f64> = positive(series).map(|p| p.0).collect();
    n.sort_by(f64::total_cmp);
    n.dedup();
    n
}

/// Ticks 1, 2, 5 × 10^k within [lo, hi].
pub(super) fn one_two_five(lo: f64, hi: f64) -> Vec<f64> {
    let mut ticks = Vec::new();
    let mut decade = 10f64.powf(lo.log10().floor());
    while decade <= hi {
        for m in [1.0, 2.0, 5.0] {
            let t = m * decade;
            if t >= lo && t <= hi {
                ticks.push(t);
            }
        }
        decade *= 10.0;
    }
    ticks
}

impl ScalingFigure {
    fn panel<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, series: &[Series], y_desc: &str) -> Result<()> {
        if positive(series).next().is_none() {
            return Ok(());
        }
        let (n_lo, n_hi) = log_axis(positive(series).map(|p| p.0));
        let (v_lo, v_hi) = log_axis(positive(series).map(|p| p.1));
        let mut chart = ChartBuilder::on(area)
            .margin(14)
            .margin_right(30)
            .x_label_area_size(65)
            .y_label_area_size(120)
            .build_cartesian_2d(
                (n_lo..n_hi).log_scale().with_key_points(sizes(series)),
                (v_lo..v_hi).log_scale().with_key_points(one_two_five(v_lo, v_hi)),
            )
            .map_err(derr)?;
        chart
            .configure_mesh()
            .bold_line_style(BLACK.mix(0.08))
            .light_line_style(TRANSPARENT)
            .x_desc("N (particles)")
            .y_desc(y_desc)
            .x_label_formatter(&|v: &f64| format!("{v:.0}"))
            .y_label_formatter(&log_formatter)
            .label_style((FONT, LABEL_SIZE))
            .axis_desc_style((FONT, DESC_SIZE))
            .draw()
            .map_err(derr)?;
        for (k, s) in series.iter().enumerate() {
            let pts: Vec<(f64, f64)> =
                s.points.iter().copied().filter(|(n, v)| *n > 0.0 && *v > 0.0 && v.is_finite()).collect();
            if !pts.is_empty() {
                draw_power_law_curve(&mut chart, k, &s.name, &pts, Some("N"), 4)?;
            }
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)
    }
}

impl Figure for ScalingFigure {
    fn size(&self) -> (u32, u32) {
        (1000, 1060)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        root.fill(&WHITE).map_err(derr)?;
        let area = root.titled(&self.title, (FONT, TITLE_SIZE)).map_err(derr)?;
        let (top, bottom) = area.split_vertically(area.dim_in_pixel().1 * 3 / 5);
        self.panel(&top, &self.times, "(a)  time [ms]")?;
        self.panel(&bottom, &self.memory, "(b)  peak resident memory [MB]")
    }
}

/// `stem.png` and `stem.svg`: (a) the `times` series [ms] and (b) the `memory` series [MB]
/// against N on log–log axes, each named in the legend with its fitted exponent (N^b, least
/// squares in log–log over its points; none with fewer than two).
pub(crate) fn fig_scaling(stem: &Path, title: &str, times: Vec<Series>, memory: Vec<Series>) -> Result<()> {
    if positive(&times).next().is_none() {
        return Err(Error::InvalidState(format!("{}: no positive time to plot", stem.display())));
    }
    write_both(stem, &ScalingFigure { title: title.into(), times, memory })
}

#[cfg(test)]
mod tests {
    use super::power_law_fit;

    #[test]
    fn the_fit_recovers_an_exact_power_law() {
        let pts: Vec<(f64, f64)> = [1e3, 2e3, 5e3, 1e4].iter().map(|&n: &f64| (n, 0.3 * n.powf(1.5))).collect();
        let (a, b) = power_law_fit(&pts).unwrap();
        assert!((b - 1.5).abs() < 1e-12 && (a / 0.3 - 1.0).abs() < 1e-9, "a = {a}, b = {b}");
        assert!(power_law_fit(&pts[..1]).is_none());
        assert!(power_law_fit(&[(1e3, 1.0), (1e3, 2.0)]).is_none());
    }
}

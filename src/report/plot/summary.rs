//! Figures of a study's summary (`chargran study collect`): a quantity's mean ± standard error
//! against a swept parameter ([`fig_mean_se`]), and a distribution as a histogram
//! ([`fig_histogram`]), and curves on log–log axes ([`fig_log_log`]).

use super::*;

struct MeanSe {
    title: String,
    x_label: String,
    y_label: String,
    /// (x, mean, standard error; NaN where one value).
    points: Vec<(f64, f64, f64)>,
}

impl Figure for MeanSe {
    fn size(&self) -> (u32, u32) {
        (900, 620)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        root.fill(&WHITE).map_err(derr)?;
        let area = root.titled(&self.title, (FONT, title_size(root, &self.title)?)).map_err(derr)?;
        let (x_lo, x_hi) = padded_range(self.points.iter().map(|p| p.0), 0.08);
        let se = |p: &(f64, f64, f64)| if p.2.is_finite() { p.2 } else { 0.0 };
        let (y_lo, y_hi) = padded_range(self.points.iter().flat_map(|p| [p.1 - se(p), p.1 + se(p)]), 0.08);
        let (xfmt, yfmt) = (linear_formatter(x_lo, x_hi), linear_formatter(y_lo, y_hi));
        let mut chart = ChartBuilder::on(&area)
            .margin(14)
            .margin_right(30)
            .x_label_area_size(65)
            .y_label_area_size(120)
            .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
            .map_err(derr)?;
        chart
            .configure_mesh()
            .bold_line_style(BLACK.mix(0.08))
            .light_line_style(TRANSPARENT)
            .x_labels(7)
            .y_labels(6)
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .x_label_formatter(&xfmt)
            .y_label_formatter(&yfmt)
            .label_style((FONT, LABEL_SIZE))
            .axis_desc_style((FONT, DESC_SIZE))
            .draw()
            .map_err(derr)?;
        let colour = PALETTE[0];
        chart
            .draw_series(LineSeries::new(self.points.iter().map(|p| (p.0, p.1)), colour.stroke_width(LINE_WIDTH)))
            .map_err(derr)?;
        let half = 0.012 * (x_hi - x_lo);
        for p in self.points.iter().filter(|p| p.2.is_finite()) {
            let (lo, hi) = (p.1 - p.2, p.1 + p.2);
            let bar = vec![
                vec![(p.0, lo), (p.0, hi)],
                vec![(p.0 - half, lo), (p.0 + half, lo)],
                vec![(p.0 - half, hi), (p.0 + half, hi)],
            ];
            chart
                .draw_series(bar.into_iter().map(|seg| PathElement::new(seg, colour.stroke_width(LINE_WIDTH))))
                .map_err(derr)?;
        }
        chart.draw_series(self.points.iter().map(|p| Circle::new((p.0, p.1), 5, colour.filled()))).map_err(derr)?;
        Ok(())
    }
}

/// `stem.png` and `stem.svg`: the mean ± standard error (error bars) of a quantity at each
/// value of a parameter; `points` are (value, mean, standard error), NaN errors drawn without
/// a bar, non-finite means left out.
pub(crate) fn fig_mean_se(
    stem: &Path,
    points: &[(f64, f64, f64)],
    x_label: &str,
    y_label: &str,
    title: &str,
) -> Result<()> {
    let points: Vec<(f64, f64, f64)> = points.iter().copied().filter(|p| p.0.is_finite() && p.1.is_finite()).collect();
    if points.is_empty() {
        return Err(Error::InvalidState(format!("{}: no finite point to plot", stem.display())));
    }
    write_both(stem, &MeanSe { title: title.into(), x_label: x_label.into(), y_label: y_label.into(), points })
}

struct Histogram {
    title: String,
    x_label: String,
    /// (lower edge, upper edge, count, of them drawn apart).
    bins: Vec<(f64, f64, usize, usize)>,
    /// The legend of the part drawn apart (none where no bin has one).
    apart: String,
}

impl Figure for Histogram {
    fn size(&self) -> (u32, u32) {
        (900, 620)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        root.fill(&WHITE).map_err(derr)?;
        let area = root.titled(&self.title, (FONT, title_size(root, &self.title)?)).map_err(derr)?;
        let x_lo = self.bins.first().map(|b| b.0).unwrap_or(0.0);
        let x_hi = self.bins.last().map(|b| b.1).unwrap_or(1.0);
        let (x_lo, x_hi) = padded_range([x_lo, x_hi], 0.04);
        let top = self.bins.iter().map(|b| b.2).max().unwrap_or(1).max(1) as f64 * 1.08;
        let xfmt = linear_formatter(x_lo, x_hi);
        let mut chart = ChartBuilder::on(&area)
            .margin(14)
            .margin_right(30)
            .x_label_area_size(65)
            .y_label_area_size(100)
            .build_cartesian_2d(x_lo..x_hi, 0.0..top)
            .map_err(derr)?;
        chart
            .configure_mesh()
            .bold_line_style(BLACK.mix(0.08))
            .light_line_style(TRANSPARENT)
            .x_labels(7)
            .y_labels(6)
            .x_desc(self.x_label.as_str())
            .y_desc("count")
            .x_label_formatter(&xfmt)
            .y_label_formatter(&|v: &f64| format!("{v:.0}"))
            .label_style((FONT, LABEL_SIZE))
            .axis_desc_style((FONT, DESC_SIZE))
            .draw()
            .map_err(derr)?;
        chart
            .draw_series(
                self.bins
                    .iter()
                    .map(|&(lo, hi, c, _)| Rectangle::new([(lo, 0.0), (hi, c as f64)], PALETTE[0].mix(0.7).filled())),
            )
            .map_err(derr)?;
        // A white edge keeps neighbouring bars of equal height apart.
        chart
            .draw_series(
                self.bins
                    .iter()
                    .map(|&(lo, hi, c, _)| Rectangle::new([(lo, 0.0), (hi, c as f64)], WHITE.stroke_width(2))),
            )
            .map_err(derr)?;
        if self.bins.iter().any(|b| b.3 > 0) {
            let colour = PALETTE[1];
            chart
                .draw_series(
                    self.bins
                        .iter()
                        .filter(|b| b.3 > 0)
                        .map(|&(lo, hi, _, a)| Rectangle::new([(lo, 0.0), (hi, a as f64)], colour.mix(0.8).filled())),
                )
                .map_err(derr)?
                .label(self.apart.as_str())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + LEGEND_SAMPLE, y + 6)], colour.mix(0.8).filled())
                });
            draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
        Ok(())
    }
}

/// `stem.png` and `stem.svg`: a histogram of the finite `values` in `bins` equal bins over
/// their range (a single value gets one bin of width 1 around it).
pub(crate) fn fig_histogram(stem: &Path, values: &[f64], bins: usize, x_label: &str, title: &str) -> Result<()> {
    let v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() || bins == 0 {
        return Err(Error::InvalidState(format!("{}: no finite value to plot", stem.display())));
    }
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi, bins) = if hi > lo { (lo, hi, bins) } else { (lo - 0.5, lo + 0.5, 1) };
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0usize; bins];
    for x in &v {
        counts[(((x - lo) / width) as usize).min(bins - 1)] += 1;
    }
    let bins =
        counts.iter().enumerate().map(|(i, &c)| (lo + i as f64 * width, lo + (i + 1) as f64 * width, c, 0)).collect();
    write_both(stem, &Histogram { title: title.into(), x_label: x_label.into(), bins, apart: String::new() })
}

/// `stem.png` and `stem.svg`: a histogram of counts already binned, `bins` (lower edge, upper
/// edge, count, of them drawn apart in orange with the legend `apart`).
pub(crate) fn fig_binned(
    stem: &Path,
    bins: &[(f64, f64, usize, usize)],
    x_label: &str,
    title: &str,
    apart: &str,
) -> Result<()> {
    if bins.is_empty() {
        return Err(Error::InvalidState(format!("{}: no bin to plot", stem.display())));
    }
    let figure =
        Histogram { title: title.into(), x_label: x_label.into(), bins: bins.to_vec(), apart: apart.to_string() };
    write_both(stem, &figure)
}

/// Ticks of a log axis over [lo, hi]: 1, 2, 5 × 10^k, or the decades alone where the axis spans
/// more than three (their labels would run into each other).
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let ticks = super::scaling::one_two_five(lo, hi);
    if hi / lo > 1e3 {
        ticks.into_iter().filter(|t| (t.log10() - t.log10().round()).abs() < 1e-9).collect()
    } else {
        ticks
    }
}

/// Curves on log–log axes: each a legend name and its points.
struct LogLog {
    title: String,
    x_label: String,
    y_label: String,
    curves: Vec<(String, Vec<(f64, f64)>)>,
    /// Where set, the symbol of x (`N`): each curve is named in the legend with its fitted power
    /// law (`∝ N^b`), and the x axis has its ticks at the points' x values (the N of a study).
    fit: Option<String>,
}

impl Figure for LogLog {
    fn size(&self) -> (u32, u32) {
        (900, 620)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        root.fill(&WHITE).map_err(derr)?;
        let area = root.titled(&self.title, (FONT, title_size(root, &self.title)?)).map_err(derr)?;
        let all = || self.curves.iter().flat_map(|c| c.1.iter().copied()).filter(|p| p.0.is_finite());
        let (x_lo, x_hi) = log_axis(all().map(|p| p.0));
        let (y_lo, y_hi) = log_axis(all().map(|p| p.1));
        let x_ticks = match &self.fit {
            Some(_) => {
                let mut x: Vec<f64> = all().map(|p| p.0).collect();
                x.sort_by(f64::total_cmp);
                x.dedup();
                x
            }
            None => log_ticks(x_lo, x_hi),
        };
        let x_format = |v: &f64| if self.fit.is_some() { format!("{v:.0}") } else { log_formatter(v) };
        let mut chart = ChartBuilder::on(&area)
            .margin(14)
            .margin_right(30)
            .x_label_area_size(65)
            .y_label_area_size(120)
            .build_cartesian_2d(
                (x_lo..x_hi).log_scale().with_key_points(x_ticks),
                (y_lo..y_hi).log_scale().with_key_points(log_ticks(y_lo, y_hi)),
            )
            .map_err(derr)?;
        chart
            .configure_mesh()
            .bold_line_style(BLACK.mix(0.08))
            .light_line_style(TRANSPARENT)
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .x_label_formatter(&x_format)
            .y_label_formatter(&log_formatter)
            .label_style((FONT, LABEL_SIZE))
            .axis_desc_style((FONT, DESC_SIZE))
            .draw()
            .map_err(derr)?;
        for (k, (name, points)) in self.curves.iter().enumerate() {
            draw_power_law_curve(&mut chart, k, name, points, self.fit.as_deref(), 5)?;
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)
    }
}

/// `stem.png` and `stem.svg`: `curves` (legend name, (x, y) points) on log–log axes; a point
/// that is not positive and finite is not drawn and breaks its curve's line, and a curve with
/// no point left is dropped; with `fit` the symbol of x, each legend gives its least-squares
/// power law in log–log and the x ticks are at the points.
pub(crate) fn fig_log_log(
    stem: &Path,
    curves: &[(String, Vec<(f64, f64)>)],
    axes: (&str, &str),
    title: &str,
    fit: Option<&str>,
) -> Result<()> {
    let good = |p: &(f64, f64)| p.0 > 0.0 && p.1 > 0.0 && p.0.is_finite() && p.1.is_finite();
    let curves: Vec<(String, Vec<(f64, f64)>)> = curves
        .iter()
        .map(|(name, pts)| {
            (name.clone(), pts.iter().map(|&p| if good(&p) { p } else { (f64::NAN, f64::NAN) }).collect::<Vec<_>>())
        })
        .filter(|c| c.1.iter().any(good))
        .collect();
    if curves.is_empty() {
        return Err(Error::InvalidState(format!("{}: no positive point to plot", stem.display())));
    }
    let figure = LogLog {
        title: title.into(),
        x_label: axes.0.into(),
        y_label: axes.1.into(),
        curves,
        fit: fit.map(str::to_string),
    };
    write_both(stem, &figure)
}

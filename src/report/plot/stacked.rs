//! Observables against the control parameter: stacked panels sharing the x axis (the paper's
//! Figs. 2–5).

use super::*;
use crate::rundir::{StepColumn, StepQuantity, Steps};
use plotters::coord::types::RangedCoordf64;

/// One panel of a stacked figure ([`fig_observables_vs_control`]).
#[derive(Debug, Clone, Copy)]
pub struct Panel<'a> {
    /// The lines: (quantity for [`Steps::values`], legend text). With a single line the legend
    /// is left out; an empty legend text gives no legend entry.
    pub series: &'a [(StepQuantity, &'a str)],
    /// The y-axis label with symbol and unit, e.g. "σˣʸ [q²/d³]"; the panel letter is prefixed.
    pub y_label: &'a str,
    /// Mark the rows with event = 1 on the first line with small red dots.
    pub mark_events: bool,
}

struct StackedPanel {
    y_label: String,
    lines: Vec<(String, Vec<f64>, RGBColor)>,
    markers: Vec<(f64, f64)>,
    /// Markers of events judged not saddle-nodes (drawn as open black circles over the dots).
    open_markers: Vec<(f64, f64)>,
}

struct StackedFigure {
    title: String,
    x_label: String,
    x: Vec<f64>,
    panels: Vec<StackedPanel>,
    highlight: Vec<f64>,
}

impl StackedFigure {
    /// Panel `k` on `pa`, over the x range `x` (the bottom panel carries the x labels).
    fn draw_panel<DB: DrawingBackend>(&self, pa: &DrawingArea<DB, Shift>, k: usize, x: (f64, f64)) -> Result<()> {
        let panel = &self.panels[k];
        let (x_lo, x_hi) = x;
        let xfmt = linear_formatter(x_lo, x_hi);
        let last = k + 1 == self.panels.len();
        let (y_lo, mut y_hi) = padded_range(
            panel.lines.iter().flat_map(|(_, v, _)| v.iter().copied()).chain(panel.markers.iter().map(|m| m.1)),
            0.06,
        );
        let x_label_area = if last { 65 } else { 12 };
        let (margin_left, margin_right, margin_top, margin_bottom, y_label_area) = (10, 30, 8, 4, 120);
        // The legend: in a corner no line crosses, else above the data (more headroom).
        let with_legend = panel.lines.len() > 1 && panel.lines.iter().any(|(l, _, _)| !l.is_empty());
        let mut legend_position = SeriesLabelPosition::UpperRight;
        if with_legend {
            let (pw, ph) = pa.dim_in_pixel();
            let pw = pw.saturating_sub(margin_left + margin_right + y_label_area).max(1) as f64;
            let ph = ph.saturating_sub(margin_top + margin_bottom + x_label_area).max(1) as f64;
            match self.legend_corner(pa, panel, (pw, ph), (x_lo, x_hi), (y_lo, y_hi))? {
                (Some(p), _) => legend_position = p,
                (None, room) => y_hi = y_lo + (y_hi - y_lo) / (1.0 - room - 0.02),
            }
        }
        let yfmt = linear_formatter(y_lo, y_hi);
        let mut chart = ChartBuilder::on(pa)
            .margin_left(margin_left)
            .margin_right(margin_right)
            .margin_top(margin_top)
            .margin_bottom(margin_bottom)
            .x_label_area_size(x_label_area)
            .y_label_area_size(y_label_area)
            .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
            .map_err(derr)?;
        let letter = (b'a' + k as u8) as char;
        let y_desc = format!("({letter})  {}", panel.y_label);
        let blank = |_: &f64| String::new();
        let mut mesh = chart.configure_mesh();
        mesh.bold_line_style(BLACK.mix(0.08))
            .light_line_style(TRANSPARENT)
            .x_labels(8)
            .y_labels(5)
            .y_desc(y_desc)
            .y_label_formatter(&yfmt)
            .label_style((FONT, LABEL_SIZE))
            .axis_desc_style((FONT, DESC_SIZE))
            .axis_style(BLACK.stroke_width(1));
        if last {
            mesh.x_desc(self.x_label.as_str()).x_label_formatter(&xfmt);
        } else {
            mesh.x_label_formatter(&blank);
        }
        mesh.draw().map_err(derr)?;
        self.draw_data(&mut chart, panel, (x_lo, x_hi), (y_lo, y_hi), with_legend)?;
        if with_legend {
            draw_legend(&mut chart, legend_position)?;
        }
        Ok(())
    }

    /// The panel's data on its axes `x` × `y`: the highlight lines, the lines (labelled for
    /// the legend if `with_legend`) and the event markers.
    fn draw_data<'a, DB: DrawingBackend + 'a>(
        &self,
        chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
        panel: &StackedPanel,
        (x_lo, x_hi): (f64, f64),
        (y_lo, y_hi): (f64, f64),
        with_legend: bool,
    ) -> Result<()> {
        for &h in &self.highlight {
            if h.is_finite() && h >= x_lo && h <= x_hi {
                chart
                    .draw_series(DashedLineSeries::new(
                        vec![(h, y_lo), (h, y_hi)],
                        8,
                        6,
                        EVENT_RED.stroke_width(LINE_WIDTH),
                    ))
                    .map_err(derr)?;
            }
        }
        for (label, values, colour) in &panel.lines {
            let colour = *colour;
            let pts: Vec<(f64, f64)> = self
                .x
                .iter()
                .zip(values)
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|(x, y)| (*x, *y))
                .collect();
            let runs = runs_without_reversals(&pts, |p| chart.backend_coord(p));
            for (r, run) in runs.into_iter().enumerate() {
                let series = chart.draw_series(LineSeries::new(run, colour.stroke_width(LINE_WIDTH))).map_err(derr)?;
                if r == 0 && with_legend && !label.is_empty() {
                    series.label(label.as_str()).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + LEGEND_SAMPLE, y)], colour.stroke_width(3))
                    });
                }
            }
        }
        if !panel.markers.is_empty() {
            chart
                .draw_series(panel.markers.iter().map(|&(x, y)| Circle::new((x, y), 4, EVENT_RED.filled())))
                .map_err(derr)?;
        }
        if !panel.open_markers.is_empty() {
            chart
                .draw_series(panel.open_markers.iter().map(|&(x, y)| Circle::new((x, y), 8, BLACK.stroke_width(2))))
                .map_err(derr)?;
        }
        Ok(())
    }

    /// A corner of the panel (`plot_px`: its plotting area in pixels) for the legend that no
    /// line crosses, or `None` and the height fraction the legend needs above the data.
    fn legend_corner<DB: DrawingBackend>(
        &self,
        pa: &DrawingArea<DB, Shift>,
        panel: &StackedPanel,
        plot_px: (f64, f64),
        x: (f64, f64),
        y: (f64, f64),
    ) -> Result<(Option<SeriesLabelPosition>, f64)> {
        let labels: Vec<&str> = panel.lines.iter().map(|(l, _, _)| l.as_str()).filter(|l| !l.is_empty()).collect();
        let (lw, lh) = legend_size(pa, &labels)?;
        let frac = ((lw / plot_px.0).min(1.0), (lh / plot_px.1).min(0.8));
        let polylines: Vec<Vec<(f64, f64)>> =
            panel.lines.iter().map(|(_, v, _)| self.x.iter().copied().zip(v.iter().copied()).collect()).collect();
        Ok((free_corner(&polylines, x, y, frac), frac.1))
    }
}

impl Figure for StackedFigure {
    fn size(&self) -> (u32, u32) {
        (1000, 110 + 300 * self.panels.len() as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        root.fill(&WHITE).map_err(derr)?;
        let area = root.titled(&self.title, (FONT, TITLE_SIZE)).map_err(derr)?;
        let n = self.panels.len();
        // The bottom panel carries the x labels: give it the extra height.
        let (_, h) = area.dim_in_pixel();
        let bottom_extra = 55;
        let per = (h.saturating_sub(bottom_extra)) / n as u32;
        let mut breaks: Vec<u32> = (1..n as u32).map(|k| k * per).collect();
        breaks.dedup();
        let areas = area.split_by_breakpoints(Vec::<u32>::new(), breaks);
        let (x_lo, x_hi) = padded_range(self.x.iter().copied(), 0.02);
        for (k, pa) in areas.iter().enumerate().take(n) {
            self.draw_panel(pa, k, (x_lo, x_hi))?;
        }
        Ok(())
    }
}

/// A figure of stacked panels sharing the x axis: the quantities of each [`Panel`] against the
/// column `control_column` of `steps`, the rows with event = 1 marked with red dots on the
/// panels that ask for it (circled in black where the event's step is in `not_saddle_node`:
/// events judged not saddle-node bifurcations, `events.json`), and a red dashed vertical line
/// at each control value of `highlight` (e.g. the onset of the event shown in Figs. 6–7, the
/// paper's red arrow). Writes `stem.png` and `stem.svg`.
///
/// Errors: [`Error::InvalidState`] for an empty table or no panel; the
/// errors of writing the files.
pub fn fig_observables_vs_control(
    stem: &Path,
    steps: &Steps,
    control_column: StepColumn,
    x_label: &str,
    panels: &[Panel],
    title: &str,
    highlight: &[f64],
    not_saddle_node: &[usize],
) -> Result<()> {
    if steps.is_empty() {
        return Err(Error::InvalidState(format!("{}: no rows to plot", steps.path().display())));
    }
    if panels.is_empty() {
        return Err(Error::InvalidState(format!("{}: a figure needs at least one panel", stem.display())));
    }
    let x = steps.column(control_column);
    let events = steps.event_rows();
    let open: Vec<usize> =
        events.iter().copied().filter(|&i| not_saddle_node.contains(&steps.rows()[i].step)).collect();
    let mut out = Vec::with_capacity(panels.len());
    for panel in panels {
        if panel.series.is_empty() {
            return Err(Error::InvalidState(format!("{}: panel '{}' has no line", stem.display(), panel.y_label)));
        }
        let mut lines = Vec::new();
        for (k, (quantity, label)) in panel.series.iter().enumerate() {
            lines.push((label.to_string(), steps.values(*quantity), PALETTE[k % PALETTE.len()]));
        }
        let at = |rows: &[usize]| -> Vec<(f64, f64)> {
            if !panel.mark_events {
                return Vec::new();
            }
            rows.iter().map(|&i| (x[i], lines[0].1[i])).filter(|(a, b)| a.is_finite() && b.is_finite()).collect()
        };
        let (markers, open_markers) = (at(&events), at(&open));
        out.push(StackedPanel { y_label: panel.y_label.to_string(), lines, markers, open_markers });
    }
    let title = if open.is_empty() { title.to_string() } else { format!("{title}   (○: not a saddle-node)") };
    let figure = StackedFigure { title, x_label: x_label.to_string(), x, panels: out, highlight: highlight.to_vec() };
    write_both(stem, &figure)
}

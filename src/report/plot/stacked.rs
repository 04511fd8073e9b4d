//! Observables against the control parameter: stacked panels sharing the x axis (the paper's
//! Figs. 2–5).

use super::*;
use crate::rundir::{StepColumn, StepQuantity, Steps};
use plotters::coord::types::RangedCoordf64;
use plotters::style::text_anchor::{HPos, Pos, VPos};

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
    /// Draw each line as its change from its first finite value (ΔP from the start: changes
    /// of 1e-3 on values of order 0.3 would otherwise be flat lines), the start value in the
    /// legend.
    pub from_start: bool,
    /// Mark, with small orange triangles, the steps without an event over which the first line
    /// jumps far out of its step-to-step variation (`jump_rows`): rearrangements that stay
    /// below the event criterion.
    pub mark_jumps: bool,
}

/// A step's jump counts as a rearrangement when it departs from the median of its six
/// neighbouring steps by more than this many times the median such departure over the run.
/// In the paper runs the steps flagged as events depart by 15 to 1000 times, the smooth
/// loading between them by under 30, and the unflagged σˣˣ jump of the field ramp at
/// Eˣ = 0.38 → 0.40 by 850 (110 in the coarser ramp of the shear-under-field chain). That step
/// moves 127 of the 1000 particles by more than 10⁻³ d and one by 0.0108 d (the steps before it:
/// one particle, 0.0011 d): a rearrangement, below the event criterion's 0.02 d.
pub(crate) const JUMP_FACTOR: f64 = 100.0;

/// The small open triangles of those jumps: a field ramp near its flow has dozens of them,
/// which must not hide the events' red marks.
const JUMP_ORANGE: RGBColor = RGBColor(255, 127, 14);

/// The rows i ≥ 1 without an event over whose step `values` jumps: |Δ_i − median(Δ_j)|, the
/// Δ_j the six steps around i, exceeds [`JUMP_FACTOR`] times the median of that departure
/// over all steps (and 1e-12 of the largest |value|, against rounding). None under 8 rows.
pub(crate) fn jump_rows(values: &[f64], event: &[bool]) -> Vec<usize> {
    let n = values.len();
    if n < 8 || values.iter().any(|v| !v.is_finite()) {
        return Vec::new();
    }
    let delta: Vec<f64> = values.windows(2).map(|w| w[1] - w[0]).collect();
    let departure: Vec<f64> = (0..delta.len())
        .map(|i| {
            let mut around: Vec<f64> =
                (i.saturating_sub(3)..(i + 4).min(delta.len())).filter(|&j| j != i).map(|j| delta[j]).collect();
            around.sort_by(f64::total_cmp);
            (delta[i] - around[around.len() / 2]).abs()
        })
        .collect();
    let mut sorted = departure.clone();
    sorted.sort_by(f64::total_cmp);
    let floor = 1e-12 * values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let limit = (JUMP_FACTOR * sorted[sorted.len() / 2]).max(floor);
    (0..delta.len()).filter(|&i| departure[i] > limit && !event[i + 1]).map(|i| i + 1).collect()
}

/// Each value less the first finite one (and that one), for [`Panel::from_start`].
fn change_from_start(values: &[f64]) -> (Vec<f64>, f64) {
    let start = values.iter().copied().find(|v| v.is_finite()).unwrap_or(0.0);
    (values.iter().map(|v| v - start).collect(), start)
}

/// The y range of a panel: the padded range of all values, unless a tail of a few values far
/// off (at most 2 % of them, e.g. the energy the last event of a run releases) reaches further
/// from the rest than the rest spans; then the padded range without that tail, whose values are
/// drawn at the frame. Returns the range and whether values lie off it.
fn panel_range(values: &[f64]) -> ((f64, f64), bool) {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let full = padded_range(v.iter().copied(), 0.06);
    let n = v.len();
    if n < 20 {
        return (full, false);
    }
    let k = (n / 50).max(1);
    let central = v[n - 1 - k] - v[k];
    let (low_off, high_off) = (v[k] - v[0] > central, v[n - 1] - v[n - 1 - k] > central);
    if !(low_off || high_off) || central <= 0.0 {
        return (full, false);
    }
    let lo = if low_off { v[k] } else { v[0] };
    let hi = if high_off { v[n - 1 - k] } else { v[n - 1] };
    (padded_range([lo, hi], 0.1), true)
}

struct StackedPanel {
    y_label: String,
    lines: Vec<(String, Vec<f64>, RGBColor)>,
    markers: Vec<(f64, f64)>,
    /// Markers of events judged not saddle-nodes (drawn as open black circles over the dots).
    open_markers: Vec<(f64, f64)>,
    /// Jumps without an event ([`jump_rows`]), drawn as small orange triangles.
    jump_markers: Vec<(f64, f64)>,
}

struct StackedFigure {
    title: String,
    /// The key to the markers, a line under the title (empty: none).
    key: String,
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
        let all: Vec<f64> = panel.lines.iter().flat_map(|(_, v, _)| v.iter().copied()).collect();
        let ((y_lo, mut y_hi), _) = panel_range(&all);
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
            // Values off the panel's range ([`panel_range`]) are drawn at its frame.
            let pts: Vec<(f64, f64)> = self
                .x
                .iter()
                .zip(values)
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|(x, y)| (*x, y.clamp(y_lo, y_hi)))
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
        let at = |&(x, y): &(f64, f64)| (x, y.clamp(y_lo, y_hi));
        if !panel.markers.is_empty() {
            chart.draw_series(panel.markers.iter().map(|p| Circle::new(at(p), 4, EVENT_RED.filled()))).map_err(derr)?;
        }
        if !panel.open_markers.is_empty() {
            chart
                .draw_series(panel.open_markers.iter().map(|p| Circle::new(at(p), 8, BLACK.stroke_width(2))))
                .map_err(derr)?;
        }
        if !panel.jump_markers.is_empty() {
            chart
                .draw_series(
                    panel.jump_markers.iter().map(|p| TriangleMarker::new(at(p), 5, JUMP_ORANGE.stroke_width(1))),
                )
                .map_err(derr)?;
        }
        self.draw_off_scale(chart, panel, (y_lo, y_hi))
    }

    /// The values of the panel's first line off its range: each an open triangle at the frame
    /// pointing off it, with the value beside it.
    fn draw_off_scale<'a, DB: DrawingBackend + 'a>(
        &self,
        chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
        panel: &StackedPanel,
        (y_lo, y_hi): (f64, f64),
    ) -> Result<()> {
        let Some((_, values, colour)) = panel.lines.first() else { return Ok(()) };
        let off: Vec<(f64, f64)> = self
            .x
            .iter()
            .zip(values)
            .filter(|(x, y)| x.is_finite() && y.is_finite() && (**y < y_lo || **y > y_hi))
            .map(|(x, y)| (*x, *y))
            .collect();
        let (x_lo, x_hi) = padded_range(self.x.iter().copied(), 0.02);
        let style = TextStyle::from((FONT, LABEL_SIZE)).color(colour);
        for &(x, y) in off.iter().take(3) {
            let below = y < y_lo;
            let edge = if below { y_lo } else { y_hi };
            let (px, py) = chart.backend_coord(&(x, edge));
            let base = chart.plotting_area().get_base_pixel();
            let (px, py) = (px - base.0, py - base.1);
            let text = format!("{} {} (off scale)", if below { "▼" } else { "▲" }, short(y));
            // Right of the point in the left half of the panel, left of it in the right half.
            let (dx, h) = if x < 0.5 * (x_lo + x_hi) { (12, HPos::Left) } else { (-12, HPos::Right) };
            let dy = if below { -14 } else { 14 };
            let pos = Pos::new(h, VPos::Center);
            chart
                .plotting_area()
                .strip_coord_spec()
                .draw(&Text::new(text, (px + dx, py + dy), style.pos(pos)))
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
        let mut area = root.titled(&self.title, (FONT, title_size(root, &self.title)?)).map_err(derr)?;
        if !self.key.is_empty() {
            area = area.titled(&self.key, (FONT, fitting_size(root, &self.key, LABEL_SIZE)?)).map_err(derr)?;
        }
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
    let flags: Vec<bool> = steps.rows().iter().map(|r| r.event).collect();
    let mut any_jump = false;
    let mut out = Vec::with_capacity(panels.len());
    for panel in panels {
        if panel.series.is_empty() {
            return Err(Error::InvalidState(format!("{}: panel '{}' has no line", stem.display(), panel.y_label)));
        }
        let mut lines = Vec::new();
        for (k, (quantity, label)) in panel.series.iter().enumerate() {
            let values = steps.values(*quantity);
            let (values, label) = if panel.from_start {
                let (change, start) = change_from_start(&values);
                (change, if label.is_empty() { String::new() } else { format!("Δ{label}  (from {})", short(start)) })
            } else {
                (values, label.to_string())
            };
            lines.push((label, values, PALETTE[k % PALETTE.len()]));
        }
        let at = |rows: &[usize]| -> Vec<(f64, f64)> {
            if !panel.mark_events {
                return Vec::new();
            }
            rows.iter().map(|&i| (x[i], lines[0].1[i])).filter(|(a, b)| a.is_finite() && b.is_finite()).collect()
        };
        let (markers, open_markers) = (at(&events), at(&open));
        let jumps = if panel.mark_jumps { jump_rows(&lines[0].1, &flags) } else { Vec::new() };
        let jump_markers = jumps
            .iter()
            .map(|&i| (x[i], lines[0].1[i]))
            .filter(|(a, b)| a.is_finite() && b.is_finite())
            .collect::<Vec<_>>();
        any_jump |= !jump_markers.is_empty();
        out.push(StackedPanel { y_label: panel.y_label.to_string(), lines, markers, open_markers, jump_markers });
    }
    let mut key = Vec::new();
    if !open.is_empty() {
        key.push("○  not a saddle-node");
    }
    if any_jump {
        key.push("△  a jump at a step not flagged as an event (a rearrangement below the criterion)");
    }
    let key = key.join("     ");
    let title = title.to_string();
    let figure =
        StackedFigure { title, key, x_label: x_label.to_string(), x, panels: out, highlight: highlight.to_vec() };
    write_both(stem, &figure)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth loading curve (a parabola) with one step that jumps by `jump` at row 30.
    fn loading(jump: f64) -> Vec<f64> {
        (0..60).map(|i| 1e-3 * i as f64 + 1e-6 * (i * i) as f64 + if i >= 30 { jump } else { 0.0 }).collect()
    }

    #[test]
    fn a_jump_without_an_event_is_found_and_nothing_else() {
        let none = vec![false; 60];
        assert_eq!(jump_rows(&loading(0.0), &none), Vec::<usize>::new(), "a smooth curve has no jump");
        assert_eq!(jump_rows(&loading(-0.01), &none), vec![30]);
        // The same step flagged as an event is an event's marker, not a jump's.
        let mut flagged = none.clone();
        flagged[30] = true;
        assert_eq!(jump_rows(&loading(-0.01), &flagged), Vec::<usize>::new());
        // A jump of a hundredth of the curve's step-to-step variation is not one.
        assert_eq!(jump_rows(&loading(-1e-8), &none), Vec::<usize>::new());
    }

    #[test]
    fn one_value_far_off_leaves_the_range_to_the_others() {
        let mut v = loading(0.0);
        let (full, off) = panel_range(&v);
        assert!(!off && full.0 < v[0] && full.1 > v[59]);
        // The last row falls far below the rest (the energy a last event releases).
        v[59] = -10.0;
        let ((lo, hi), off) = panel_range(&v);
        assert!(off && lo > -10.0 && lo < v[0] && hi > v[58], "({lo}, {hi})");
        // Each value less the first.
        let (change, start) = change_from_start(&[f64::NAN, 2.0, 2.5]);
        assert_eq!(start, 2.0);
        assert_eq!(change[2], 0.5);
        assert!(change[0].is_nan());
    }
}

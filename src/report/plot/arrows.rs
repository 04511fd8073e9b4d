//! A vector field per particle as arrows: the non-affine displacement u and the softest mode
//! Ψ_min at the particles (the paper's Figs. 7, 9, 11).

use super::*;
use crate::geometry::LeesEdwardsBox;
use crate::state::State;
use plotters::coord::types::RangedCoordf64;

/// Which part of the configuration an arrow figure shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ArrowView {
    /// The whole Lees–Edwards cell (particles wrapped into the least-tilted cell).
    FullBox,
    /// A square of side `side` \[d\] centred on the particle with the largest |u|, every particle
    /// at its image nearest to that centre.
    Zoom {
        /// Side of the square \[d\].
        side: f64,
    },
}

/// Extra height above the data of an arrow figure, as a fraction of its width, for the legend.
const LEGEND_ROOM: f64 = 0.09;

struct ArrowFigure {
    title: String,
    /// Displayed positions, radii, u and Ψ (already scaled to lengths in d).
    positions: Vec<(f64, f64)>,
    radii: Vec<f64>,
    u: Vec<(f64, f64)>,
    psi: Vec<(f64, f64)>,
    /// Outline of the cell (closed polygon) for the full box.
    outline: Option<Vec<(f64, f64)>>,
    x: (f64, f64),
    y: (f64, f64),
}

impl ArrowFigure {
    fn arrow(from: (f64, f64), v: (f64, f64), px_per_d: f64) -> Vec<Vec<(f64, f64)>> {
        let len = v.0.hypot(v.1);
        let tip = (from.0 + v.0, from.1 + v.1);
        if len * px_per_d < 1.0 {
            return Vec::new();
        }
        let mut paths = vec![vec![from, tip]];
        if len * px_per_d >= 6.0 {
            // Head: 30 % of the arrow, at most 0.6 d, ±25°.
            let h = (0.3 * len).min(0.6);
            let (ux, uy) = (v.0 / len, v.1 / len);
            let (c, s) = (25f64.to_radians().cos(), 25f64.to_radians().sin());
            let left = (tip.0 - h * (c * ux - s * uy), tip.1 - h * (s * ux + c * uy));
            let right = (tip.0 - h * (c * ux + s * uy), tip.1 - h * (-s * ux + c * uy));
            paths.push(vec![left, tip, right]);
        }
        paths
    }

    /// The data ranges x × y, the shorter widened about its middle so that one d spans as many
    /// pixels on both axes of a plot area `pw` × `ph` px (equal aspect).
    fn equal_aspect_ranges(&self, pw: f64, ph: f64) -> ((f64, f64), (f64, f64)) {
        let (mut x, mut y) = (self.x, self.y);
        let (dx, dy) = (x.1 - x.0, y.1 - y.0);
        if dx / pw > dy / ph {
            let extra = 0.5 * (dx * ph / pw - dy);
            y = (y.0 - extra, y.1 + extra);
        } else {
            let extra = 0.5 * (dy * pw / ph - dx);
            x = (x.0 - extra, x.1 + extra);
        }
        (x, y)
    }

    /// What lies inside x × y: the disks, faint and to scale (`px_per_d` px to a d), the cell's
    /// outline, and the arrows with their legend entries: u thick magenta underneath, Ψ thin
    /// black on top, so that both stay visible where they agree.
    fn draw_particles_and_arrows<'a, DB: DrawingBackend + 'a>(
        &self,
        chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
        x: (f64, f64),
        y: (f64, f64),
        px_per_d: f64,
    ) -> Result<()> {
        let inside = |p: (f64, f64)| p.0 >= x.0 && p.0 <= x.1 && p.1 >= y.0 && p.1 <= y.1;
        // Disks, faint, to scale.
        chart
            .draw_series(self.positions.iter().zip(&self.radii).filter(|(p, _)| inside(**p)).map(|(p, r)| {
                Circle::new(*p, ((r * px_per_d) as i32).max(1), RGBColor(150, 150, 150).mix(0.5).stroke_width(1))
            }))
            .map_err(derr)?;
        if let Some(outline) = &self.outline {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    outline.clone(),
                    BLACK.mix(0.5).stroke_width(LINE_WIDTH),
                )))
                .map_err(derr)?;
        }
        // u thick magenta underneath, Ψ thin black on top: both stay visible where they agree.
        let arrows = |field: &[(f64, f64)]| -> Vec<Vec<(f64, f64)>> {
            self.positions
                .iter()
                .zip(field)
                .filter(|(p, _)| inside(**p))
                .flat_map(|(p, v)| Self::arrow(*p, *v, px_per_d))
                .collect()
        };
        let u_style = U_COLOUR.stroke_width(3);
        let psi_style = PSI_COLOUR.stroke_width(1);
        chart
            .draw_series(arrows(&self.u).into_iter().map(|p| PathElement::new(p, u_style)))
            .map_err(derr)?
            .label("u  (non-affine displacement)")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + LEGEND_SAMPLE, y)], u_style));
        chart
            .draw_series(arrows(&self.psi).into_iter().map(|p| PathElement::new(p, psi_style)))
            .map_err(derr)?
            .label("Ψ_min  (softest mode)")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + LEGEND_SAMPLE, y)], PSI_COLOUR.stroke_width(2)));
        Ok(())
    }
}

impl Figure for ArrowFigure {
    fn size(&self) -> (u32, u32) {
        (1000, 1000)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        root.fill(&WHITE).map_err(derr)?;
        let area = root.titled(&self.title, (FONT, TITLE_SIZE)).map_err(derr)?;
        // Equal aspect: widen the data range of the longer pixel side.
        let (margin, xl, yl) = (14u32, 60u32, 75u32);
        let (w, h) = area.dim_in_pixel();
        let (pw, ph) = ((w - 2 * margin - yl - 16) as f64, (h - 2 * margin - xl) as f64);
        let (x, y) = self.equal_aspect_ranges(pw, ph);
        let (xfmt, yfmt) = (linear_formatter(x.0, x.1), linear_formatter(y.0, y.1));
        let mut chart = ChartBuilder::on(&area)
            .margin(margin)
            .margin_right(margin + 16)
            .x_label_area_size(xl)
            .y_label_area_size(yl)
            .build_cartesian_2d(x.0..x.1, y.0..y.1)
            .map_err(derr)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("x [d]")
            .y_desc("y [d]")
            .x_label_formatter(&xfmt)
            .y_label_formatter(&yfmt)
            .label_style((FONT, LABEL_SIZE))
            .axis_desc_style((FONT, DESC_SIZE))
            .draw()
            .map_err(derr)?;
        let (p0, _) = chart.backend_coord(&(x.0, y.0));
        let (p1, _) = chart.backend_coord(&(x.1, y.0));
        let px_per_d = (p1 - p0) as f64 / (x.1 - x.0);
        self.draw_particles_and_arrows(&mut chart, x, y, px_per_d)?;
        chart
            .configure_series_labels()
            .legend_area_size(LEGEND_SAMPLE + 10)
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK.mix(0.5))
            .label_font((FONT, LABEL_SIZE))
            .margin(10)
            .draw()
            .map_err(derr)?;
        Ok(())
    }
}

/// The arrow field of one event: the non-affine displacement `u` (magenta, thick) and the
/// softest mode `psi` (black, thin) as arrows at the particle positions of `state`, both
/// scaled by the same factor so that the longest arrow is 3 d; Ψ's sign is chosen so that
/// u · Ψ ≥ 0 (an eigenvector has no sign). Disks are drawn faintly to scale. The title gets
/// "|u·Ψ_min| = ..." appended: `overlap` if finite, otherwise computed from u and Ψ.
/// Writes `stem.png`, `stem.svg`.
///
/// Errors: [`Error::InvalidState`] if u or Ψ do not hold one vector per particle, hold a
/// non-finite value, or are zero; the errors of writing the files.
pub fn fig_arrow_field(
    stem: &Path,
    state: &State,
    u: &[[f64; 2]],
    psi: &[[f64; 2]],
    overlap: f64,
    title: &str,
    view: ArrowView,
) -> Result<()> {
    check_vector_fields(stem, state.n(), u, psi)?;
    let norm = |f: &[[f64; 2]]| f.iter().map(|v| v[0] * v[0] + v[1] * v[1]).sum::<f64>().sqrt();
    let (nu, npsi) = (norm(u), norm(psi));
    if nu == 0.0 || npsi == 0.0 {
        return Err(Error::InvalidState(format!("{}: u or Ψ is identically zero", stem.display())));
    }
    let dot: f64 = u.iter().zip(psi).map(|(a, b)| a[0] * b[0] + a[1] * b[1]).sum();
    let sign = if dot < 0.0 { -1.0 } else { 1.0 };
    let overlap = if overlap.is_finite() { overlap } else { (dot / (nu * npsi)).abs() };
    // Both normalized, then one common scale: the longest arrow is 3 d.
    let longest = u
        .iter()
        .map(|v| v[0].hypot(v[1]) / nu)
        .chain(psi.iter().map(|v| v[0].hypot(v[1]) / npsi))
        .fold(0.0f64, f64::max);
    let scale = 3.0 / longest;
    let uu: Vec<(f64, f64)> = u.iter().map(|v| (scale * v[0] / nu, scale * v[1] / nu)).collect();
    let pp: Vec<(f64, f64)> = psi.iter().map(|v| (sign * scale * v[0] / npsi, sign * scale * v[1] / npsi)).collect();

    let (positions, outline, x, y) = displayed_positions(state, view, &uu)?;
    let figure = ArrowFigure {
        title: format!("{title}   |u·Ψ_min| = {overlap:.3}"),
        positions,
        radii: state.diameters.iter().map(|d| 0.5 * d).collect(),
        u: uu,
        psi: pp,
        outline,
        x,
        y,
    };
    write_both(stem, &figure)
}

/// u and Ψ of an arrow figure (`stem`) hold one vector per particle of the `n`, all finite.
fn check_vector_fields(stem: &Path, n: usize, u: &[[f64; 2]], psi: &[[f64; 2]]) -> Result<()> {
    if u.len() != n || psi.len() != n {
        return Err(Error::InvalidState(format!(
            "{}: u has {} and Ψ {} vectors for {n} particles",
            stem.display(),
            u.len(),
            psi.len()
        )));
    }
    if u.iter().chain(psi).flatten().any(|v| !v.is_finite()) {
        return Err(Error::InvalidState(format!("{}: u or Ψ holds a non-finite value", stem.display())));
    }
    Ok(())
}

/// The particle positions as the `view` shows them, the cell's outline (full box only) and
/// the data ranges x, y. The full box is the least-tilted equivalent cell, particles wrapped
/// into it, with room for the longest arrow (3 d) and the legend; a zoom is a square centred on
/// the particle with the longest arrow of `uu`, every particle at its image nearest to it.
#[allow(clippy::type_complexity)]
fn displayed_positions(
    state: &State,
    view: ArrowView,
    uu: &[(f64, f64)],
) -> Result<(Vec<(f64, f64)>, Option<Vec<(f64, f64)>>, (f64, f64), (f64, f64))> {
    let n = state.n();
    let l = state.cell.length;
    // The least-tilted equivalent cell: b' = b − round(γ) a spans the same lattice.
    let g = state.cell.binning_strain();
    let display_cell = LeesEdwardsBox::new(l, g);
    Ok(match view {
        ArrowView::FullBox => {
            let positions: Vec<(f64, f64)> = state
                .positions
                .iter()
                .map(|&p| {
                    let (s, t) = display_cell.reduced_wrapped(p);
                    (s * l + t * g * l, t * l)
                })
                .collect();
            let outline = vec![(0.0, 0.0), (l, 0.0), (l + g * l, l), (g * l, l), (0.0, 0.0)];
            let m = 3.6; // room for the longest arrow
            let x = (g.min(0.0) * l - m, l + g.max(0.0) * l + m);
            (positions, Some(outline), x, (-m, l + m + LEGEND_ROOM * (l + 2.0 * m)))
        }
        ArrowView::Zoom { side } => {
            if !(side.is_finite() && side > 0.0) {
                return Err(Error::InvalidArgument(format!("zoom side {side} must be a positive length [d]")));
            }
            let k = (0..n).max_by(|&a, &b| uu[a].0.hypot(uu[a].1).total_cmp(&uu[b].0.hypot(uu[b].1))).unwrap_or(0);
            let c = state.positions[k];
            let (s, t) = display_cell.reduced_wrapped(c);
            let centre = (s * l + t * g * l, t * l);
            let positions: Vec<(f64, f64)> = state
                .positions
                .iter()
                .map(|p| {
                    let (dx, dy) = state.cell.minimum_image(p[0] - c[0], p[1] - c[1]);
                    (centre.0 + dx, centre.1 + dy)
                })
                .collect();
            let h = 0.5 * side;
            (positions, None, (centre.0 - h, centre.0 + h), (centre.1 - h, centre.1 + h + LEGEND_ROOM * side))
        }
    })
}

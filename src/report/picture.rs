//! The configuration picture of the paper's Fig. 1: disks to scale, coloured by charge
//! (positive blue, negative green, as in the paper), the Lees–Edwards cell outlined, particles
//! wrapped into the cell for display and drawn with their periodic images where they cross
//! its edges, clipped to the axes (a disk across the frame is cut there, not drawn over the
//! title or the tick labels).

use crate::state::State;
use crate::{Error, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// Colour of positive charges (paper: blue).
pub(crate) const POSITIVE: RGBColor = RGBColor(40, 90, 200);
/// Colour of negative charges (paper: green).
pub(crate) const NEGATIVE: RGBColor = RGBColor(30, 160, 70);

/// Draw the configuration on a square drawing area.
pub(crate) fn draw_configuration<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    state: &State,
    title: &str,
) -> Result<()> {
    let l = state.cell.length;
    let g = state.cell.strain_xy - state.cell.strain_xy.round();
    let margin = 0.03 * l;
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| Error::InvalidState(format!("drawing failed: {e}"));
    area.fill(&WHITE).map_err(err)?;
    let (x_lo, x_hi) = (-margin + g.min(0.0) * l, l + margin + g.max(0.0) * l);
    // The title is drawn last, over a strip of its own: see `clip_to_axes`.
    let (title_area, body) = area.split_vertically(40);
    let mut chart = ChartBuilder::on(&body)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(x_lo..x_hi, -margin..(l + margin))
        .map_err(err)?;
    // Pixel scale for radii: data units → pixels along x.
    let (px0, _) = chart.backend_coord(&(0.0, 0.0));
    let (px1, _) = chart.backend_coord(&(l, 0.0));
    let scale = (px1 - px0) as f64 / l;
    // Reduced coordinates of the least-tilted lattice (b' = b − round(γ) a), the cell drawn.
    let cell = crate::geometry::LeesEdwardsBox::new(l, g);
    let gl = g * l;
    for i in 0..state.n() {
        let (s, t) = cell.reduced_wrapped(state.positions[i]);
        // Position in the displayed (least-tilted) cell.
        let (x, y) = (s * l + t * gl, t * l);
        let r = 0.5 * state.diameters[i];
        let colour = if state.charges[i] > 0.0 { POSITIVE } else { NEGATIVE };
        for m in -1..=1 {
            for nn in -1..=1 {
                // Image r + n a + m b, with a = (L, 0) and b = (γ'L, L).
                let (cx, cy) = (x + nn as f64 * l + m as f64 * gl, y + m as f64 * l);
                // Plotters clamps out-of-range centres onto the frame: draw only centres inside it.
                if cy < -margin || cy > l + margin || cx < x_lo || cx > x_hi {
                    continue;
                }
                let radius = (r * scale).max(1.0) as i32;
                chart
                    .draw_series(std::iter::once(Circle::new((cx, cy), radius, colour.mix(0.85).filled())))
                    .map_err(err)?;
                chart
                    .draw_series(std::iter::once(Circle::new((cx, cy), radius, BLACK.mix(0.6).stroke_width(1))))
                    .map_err(err)?;
            }
        }
    }
    // The cell outline.
    let outline = vec![(0.0, 0.0), (l, 0.0), (l + gl, l), (gl, l), (0.0, 0.0)];
    chart.draw_series(std::iter::once(PathElement::new(outline, BLACK.stroke_width(2)))).map_err(err)?;
    clip_to_axes(area, chart.plotting_area().get_pixel_range()).map_err(err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x [d]")
        .y_desc("y [d]")
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(err)?;
    title_area.fill(&WHITE).map_err(err)?;
    title_area.titled(title, ("sans-serif", 22)).map_err(err)?;
    Ok(())
}

/// Paint white what lies outside the axes' frame `(x, y)` (backend pixels) on `area`: plotters
/// does not clip a disk to the plotting area, so a disk whose centre lies near the frame would
/// spill over the tick labels and the title. Done before the axes and the title are drawn.
fn clip_to_axes<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    (x, y): (std::ops::Range<i32>, std::ops::Range<i32>),
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (w, h) = area.dim_in_pixel();
    let (w, h) = (w as i32, h as i32);
    let (x0, y0) = area.get_base_pixel();
    let (x, y) = ((x.start - x0)..(x.end - x0), (y.start - y0)..(y.end - y0));
    let white = WHITE.filled();
    for [a, b] in
        [[(0, 0), (w, y.start)], [(0, y.end), (w, h)], [(0, y.start), (x.start, y.end)], [(x.end, y.start), (w, y.end)]]
    {
        area.draw(&Rectangle::new([a, b], white))?;
    }
    Ok(())
}

/// Write the picture as PNG (or SVG if the path ends in .svg).
/// The title is followed by the colour key.
pub(crate) fn write_configuration_picture(path: &Path, state: &State, title: &str) -> Result<()> {
    super::register_fonts()?;
    let title = format!("{title}   (blue: +q, green: −q)");
    let title = title.as_str();
    let size = (900, 900);
    if path.extension().is_some_and(|e| e == "svg") {
        let root = SVGBackend::new(path, size).into_drawing_area();
        draw_configuration(&root, state, title)?;
        root.present().map_err(|e| Error::io(path, std::io::Error::other(e.to_string())))
    } else {
        let root = BitMapBackend::new(path, size).into_drawing_area();
        draw_configuration(&root, state, title)?;
        root.present().map_err(|e| Error::io(path, std::io::Error::other(e.to_string())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::LeesEdwardsBox;
    use crate::state::PotentialParams;

    /// Whether the RGB pixel is a disk's blue (POSITIVE at 85 % over white), not black text
    /// or the white background.
    fn bluish(p: &[u8]) -> bool {
        p[2] > 150 && i32::from(p[2]) > i32::from(p[0]) + 60
    }

    #[test]
    fn a_disk_across_the_top_edge_stays_out_of_the_title() {
        // L = 10: a large disk whose top reaches 0.35 d past the axes' frame (margin 0.3 d).
        let l = 10.0;
        let state = State {
            positions: vec![[5.0, l - 0.05], [2.0, 5.0]],
            diameters: vec![1.4, 1.0],
            charges: vec![1.0, -1.0],
            cell: LeesEdwardsBox::new(l, 0.0),
            field: [0.0, 0.0],
            params: PotentialParams::default(),
        };
        crate::report::register_fonts().unwrap();
        let (w, h) = (900usize, 900usize);
        let mut buffer = vec![0u8; w * h * 3];
        {
            let root = BitMapBackend::with_buffer(&mut buffer, (w as u32, h as u32)).into_drawing_area();
            draw_configuration(&root, &state, "title").unwrap();
            root.present().unwrap();
        }
        let row = |y: usize| &buffer[y * w * 3..(y + 1) * w * 3];
        // The disk is drawn (below the frame's top) …
        assert!((60..200).any(|y| row(y).chunks(3).any(bluish)), "no disk drawn");
        // … and nothing of it above the frame: the title strip and the margin are free of it.
        for y in 0..52 {
            assert!(!row(y).chunks(3).any(bluish), "disk colour in row {y}, above the axes");
        }
    }
}

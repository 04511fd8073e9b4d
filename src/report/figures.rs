//! The paper's Figs. 2–11, drawn from the output files of the protocol runs.
//!
//! A run directory `DIR` written by `chargran shear` or `chargran field` holds
//!
//! - `DIR/steps.csv`: one row per step with the columns of [`STEP_COLUMNS`] (read with
//!   [`read_steps`]);
//! - `DIR/events.json`: the plastic events (read with [`read_events`]), each with the
//!   λ_min series approaching the onset, the saddle-node fit λ = A (γ_P − γ)^β, and the
//!   non-affine displacement u, the softest mode Ψ_min (`.npy`, N × 2) and the last stable
//!   configuration (extended XYZ) relative to `DIR`.
//!
//! | figure | function | content |
//! |---|---|---|
//! | 2 | [`fig02`] | σ^xy, U_elas + U_elec, and \|P\|, P^x, P^y vs γ^xy (shear at E = 0) |
//! | 3 | [`fig03`] | U_elas and U_elec vs γ^xy |
//! | 4 | [`fig04`] | σ^xx, U_elas + U_elec, P^x vs E^x (field ramp at γ = 0) |
//! | 5 | [`fig05`] | σ^xy, U_elas + U_elec, P^x vs γ^xy under a fixed field E^x |
//! | 6, 8, 10 | [`fig06`], [`fig08`], [`fig10`] | λ_min approaching an event, linear and log–log with the fit |
//! | 7, 9, 11 | [`fig07`], [`fig09`], [`fig11`] | u (magenta) and Ψ_min (black) as arrows at the particles |
//!
//! Every figure is written twice by the same drawing code, generic over plotters'
//! `DrawingBackend`: `STEM.png` (bitmap) and `STEM.svg` (vector). [`write_paper_figures`]
//! draws all of them from the three run directories.
//!
//! Units (MODEL.md, "Units and particles"): lengths in d (the small diameter), charges in q;
//! strain γ^xy dimensionless, field E [q/d²], stress σ and λ_min [q²/d³], energy U [q²/d],
//! polarization P [q/d].

use crate::geometry::LeesEdwardsBox;
use crate::state::State;
use crate::{Error, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

// ---------------------------------------------------------------------------------------------
// steps.csv
// ---------------------------------------------------------------------------------------------

/// The columns that `steps.csv` must carry, in the order the protocols write them.
pub const STEP_COLUMNS: [&str; 18] = [
    "step",
    "strain_xy",
    "field_x",
    "field_y",
    "energy_total",
    "energy_elastic",
    "energy_electrostatic",
    "energy_field",
    "stress_xx",
    "stress_xy",
    "stress_yy",
    "pressure",
    "polarization_x",
    "polarization_y",
    "max_force",
    "lambda_min",
    "iterations",
    "event",
];

/// Derived column for [`Steps::values`]: U_elas + U_elec [q²/d], the energy the paper plots.
pub const ENERGY_PAIR: &str = "energy_pair";
/// Derived column for [`Steps::values`]: |P| = sqrt((P^x)² + (P^y)²) [q/d].
pub const POLARIZATION_MAGNITUDE: &str = "polarization_abs";

/// The table of `steps.csv`: one `Vec<f64>` per column, looked up by header name.
#[derive(Debug, Clone, PartialEq)]
pub struct Steps {
    path: PathBuf,
    names: Vec<String>,
    columns: Vec<Vec<f64>>,
}

impl Steps {
    /// The file the table was read from (used in messages).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The header names, in file order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Number of rows (steps).
    pub fn len(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// True when the table has no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The values of the column named `name` (as written in the header).
    ///
    /// Errors: [`Error::InvalidState`] naming the column and the file if there is none.
    pub fn column(&self, name: &str) -> Result<&[f64]> {
        match self.names.iter().position(|n| n == name) {
            Some(k) => Ok(&self.columns[k]),
            None => Err(Error::InvalidState(format!(
                "{}: no column '{name}' (columns: {})",
                self.path.display(),
                self.names.join(", ")
            ))),
        }
    }

    /// A column or a derived quantity: [`ENERGY_PAIR`] = energy_elastic + energy_electrostatic,
    /// [`POLARIZATION_MAGNITUDE`] = sqrt(polarization_x² + polarization_y²); any other name is
    /// looked up with [`Steps::column`].
    pub fn values(&self, name: &str) -> Result<Vec<f64>> {
        match name {
            ENERGY_PAIR => {
                let (a, b) = (self.column("energy_elastic")?, self.column("energy_electrostatic")?);
                Ok(a.iter().zip(b).map(|(a, b)| a + b).collect())
            }
            POLARIZATION_MAGNITUDE => {
                let (a, b) = (self.column("polarization_x")?, self.column("polarization_y")?);
                Ok(a.iter().zip(b).map(|(a, b)| a.hypot(*b)).collect())
            }
            _ => Ok(self.column(name)?.to_vec()),
        }
    }

    /// The indices of the rows whose `event` column is 1 (the steps that end at a plastic event).
    pub fn event_rows(&self) -> Result<Vec<usize>> {
        Ok(self.column("event")?.iter().enumerate().filter(|(_, e)| **e > 0.5).map(|(i, _)| i).collect())
    }

    /// A table holding only the rows `i` for which `keep(i)` is true.
    pub fn select_rows(&self, keep: impl Fn(usize) -> bool) -> Steps {
        let rows: Vec<usize> = (0..self.len()).filter(|&i| keep(i)).collect();
        Steps {
            path: self.path.clone(),
            names: self.names.clone(),
            columns: self.columns.iter().map(|c| rows.iter().map(|&i| c[i]).collect()).collect(),
        }
    }
}

/// Read `steps.csv` (see [`parse_steps`]).
///
/// Errors: [`Error::Io`] if the file cannot be read; [`Error::Input`] (file and line) for a
/// malformed table.
pub fn read_steps(path: &Path) -> Result<Steps> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_steps(&text, path)
}

/// Parse the text of a `steps.csv`: a header of comma-separated names that includes every
/// name of [`STEP_COLUMNS`] (extra columns are kept, order is free), then rows of as many
/// floating-point numbers. Blank lines are skipped. `path` is used in messages only.
///
/// Errors: [`Error::Input`] naming the file (and the line) for an empty file, a missing or
/// repeated column, a short or long row, or a cell that is not a number.
pub fn parse_steps(text: &str, path: &Path) -> Result<Steps> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((header_index, header)) = lines.next() else {
        return Err(Error::in_file(
            path,
            "empty file: expected a header line with the columns ".to_string() + &STEP_COLUMNS.join(","),
        ));
    };
    let names: Vec<String> = header.split(',').map(|s| s.trim().to_string()).collect();
    for (k, name) in names.iter().enumerate() {
        if names[..k].contains(name) {
            return Err(Error::at_line(path, header_index + 1, format!("column '{name}' appears twice in the header")));
        }
    }
    for required in STEP_COLUMNS {
        if !names.iter().any(|n| n == required) {
            return Err(Error::at_line(
                path,
                header_index + 1,
                format!("missing column '{required}' in the header (expected the columns {})", STEP_COLUMNS.join(",")),
            ));
        }
    }
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    for (index, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != names.len() {
            return Err(Error::at_line(
                path,
                index + 1,
                format!("{} values on this row, the header names {} columns", cells.len(), names.len()),
            ));
        }
        for (k, cell) in cells.iter().enumerate() {
            let v: f64 = cell.parse().map_err(|_| {
                Error::at_line(path, index + 1, format!("column '{}': '{cell}' is not a number", names[k]))
            })?;
            columns[k].push(v);
        }
    }
    Ok(Steps { path: path.to_path_buf(), names, columns })
}

// ---------------------------------------------------------------------------------------------
// events.json
// ---------------------------------------------------------------------------------------------

/// One plastic event of `events.json`. Unknown keys are ignored; every key but `step`,
/// `control` and `onset` may be missing (numbers then read as NaN, lists as empty, paths as
/// ""), and a JSON `null` where a number belongs reads as NaN (serde_json writes NaN as null).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct EventRecord {
    /// Index of the step that ends at the event (the `step` column of `steps.csv`).
    pub step: i64,
    /// The control parameter: "strain_xy", "field_x" or "field_y".
    pub control: String,
    /// γ_P (or E_P): where the last stable branch ends [control units].
    #[serde(deserialize_with = "number_or_nan")]
    pub onset: f64,
    /// The bracket [lo, hi] of the onset: lo stable, hi past the event.
    #[serde(default = "nan_pair", deserialize_with = "pair_or_nan")]
    pub bracket: [f64; 2],
    /// Fitted exponent β of λ_min = A (γ_P − γ)^β (saddle node: 1/2).
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub exponent: f64,
    /// Fitted prefactor A [λ units / control units^β].
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub prefactor: f64,
    /// Standard error of β.
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub exponent_error: f64,
    /// The range [min, max] of γ_P − γ used by the fit.
    #[serde(default = "nan_pair", deserialize_with = "pair_or_nan")]
    pub fit_range: [f64; 2],
    /// (control, λ_min) along the approach to the onset [control units, q²/d³].
    #[serde(default, deserialize_with = "pairs_or_nan")]
    pub lambda_series: Vec<[f64; 2]>,
    /// |u · Ψ_min| at the last stable step (paper: 0.994, 0.998, 0.999).
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub overlap: f64,
    /// The same overlap for a regular (non-critical) step, for comparison.
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub overlap_regular_step: f64,
    /// The overlap of Ψ_min with the displacement across the event.
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub overlap_across_event: f64,
    /// Drop of σ^xy (or σ^xx under a field ramp) at the event [q²/d³].
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub stress_drop: f64,
    /// Drop of U_elas + U_elec at the event [q²/d].
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub energy_drop: f64,
    /// Jump (ΔP^x, ΔP^y) of the polarization at the event [q/d].
    #[serde(default = "nan_pair", deserialize_with = "pair_or_nan")]
    pub polarization_jump: [f64; 2],
    /// The verdict: a saddle-node on the resolved scale (None in files written before verdicts
    /// existed).
    #[serde(default)]
    pub saddle_node: Option<bool>,
    /// Why not a saddle-node, as a code (e.g. "contact_opening").
    #[serde(default)]
    pub verdict_code: Option<String>,
    /// Why not a saddle-node, in words.
    #[serde(default)]
    pub verdict_reason: Option<String>,
    /// λ/(2|λ′|) at the lower end over the bracket width.
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub onset_consistency: f64,
    /// Path (relative to the run directory) of the N × 2 `.npy` of the normalized non-affine
    /// displacement u of the last stable step.
    #[serde(default)]
    pub u: String,
    /// Path (relative to the run directory) of the N × 2 `.npy` of Ψ_min at the last stable state.
    #[serde(default)]
    pub psi: String,
    /// Path (relative to the run directory) of the extended XYZ of the last stable state.
    #[serde(default)]
    pub state: String,
}

fn nan() -> f64 {
    f64::NAN
}

fn nan_pair() -> [f64; 2] {
    [f64::NAN; 2]
}

fn number_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn pair_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<[f64; 2], D::Error> {
    let p = <Option<[Option<f64>; 2]> as serde::Deserialize>::deserialize(d)?;
    Ok(p.map_or([f64::NAN; 2], |[a, b]| [a.unwrap_or(f64::NAN), b.unwrap_or(f64::NAN)]))
}

fn pairs_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Vec<[f64; 2]>, D::Error> {
    let v = <Option<Vec<[Option<f64>; 2]>> as serde::Deserialize>::deserialize(d)?;
    Ok(v.unwrap_or_default().into_iter().map(|[a, b]| [a.unwrap_or(f64::NAN), b.unwrap_or(f64::NAN)]).collect())
}

#[derive(serde::Deserialize)]
struct EventsFile {
    events: Vec<EventRecord>,
}

/// Read `events.json`: `{"events": [EventRecord, ...]}`.
///
/// Errors: [`Error::Io`] if the file cannot be read; [`Error::Input`] with the file, line and
/// serde's message if it is not of that shape.
pub fn read_events(path: &Path) -> Result<Vec<EventRecord>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let file: EventsFile = serde_json::from_str(&text).map_err(|e| {
        Error::at_line(path, e.line().max(1), format!("not an events file ({{\"events\": [...]}}): {e}"))
    })?;
    Ok(file.events)
}

/// The "typical" event to show in Figs. 6–11: among the events with at least three finite
/// λ_min points, the one with the largest |energy_drop| (the first event if no drop is
/// recorded), a saddle-node where there is one (the paper's figures show saddle-nodes);
/// `None` if no event has a λ_min series.
pub fn select_event(events: &[EventRecord]) -> Option<&EventRecord> {
    let series = |e: &EventRecord| e.lambda_series.iter().filter(|p| p[0].is_finite() && p[1].is_finite()).count() >= 3;
    let any_saddle_node = events.iter().any(|e| series(e) && e.saddle_node != Some(false));
    let usable = |e: &&EventRecord| series(e) && (!any_saddle_node || e.saddle_node != Some(false));
    let drop = |e: &EventRecord| if e.energy_drop.is_finite() { e.energy_drop.abs() } else { -1.0 };
    events.iter().filter(usable).fold(None, |best: Option<&EventRecord>, e| match best {
        Some(b) if drop(b) >= drop(e) => Some(b),
        _ => Some(e),
    })
}

/// Read an N × 2 `.npy` field (u or Ψ_min) as one [x, y] pair per particle; `expected_rows`
/// is N of the matching configuration.
///
/// Errors: those of [`crate::io::npy::read_npy_f64`]; [`Error::InvalidState`] naming the file
/// if the shape is not `expected_rows` × 2.
pub fn read_vector_field(path: &Path, expected_rows: usize) -> Result<Vec<[f64; 2]>> {
    let (shape, data) = crate::io::npy::read_npy_f64(path)?;
    if shape != [expected_rows, 2] {
        return Err(Error::InvalidState(format!(
            "{}: shape {shape:?}, expected [{expected_rows}, 2] (one row per particle of the configuration)",
            path.display()
        )));
    }
    Ok(data.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
}

// ---------------------------------------------------------------------------------------------
// Shared drawing helpers
// ---------------------------------------------------------------------------------------------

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
pub const U_COLOUR: RGBColor = RGBColor(220, 0, 200);
/// The softest mode Ψ_min (paper: black).
pub const PSI_COLOUR: RGBColor = RGBColor(0, 0, 0);

fn derr<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> Error {
    Error::InvalidState(format!("drawing failed: {e}"))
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
struct ControlSymbols {
    /// "strain γˣʸ", "field Eˣ [q/d²]".
    axis: &'static str,
    /// "γ_P − γ", "E_P − Eˣ".
    distance: &'static str,
    /// "γ_P", "E_P".
    onset: &'static str,
}

fn control_symbols(control: &str) -> Result<ControlSymbols> {
    match control {
        "strain_xy" => Ok(ControlSymbols { axis: "strain γˣʸ", distance: "γ_P − γˣʸ", onset: "γ_P" }),
        "field_x" => Ok(ControlSymbols { axis: "field Eˣ [q/d²]", distance: "E_P − Eˣ [q/d²]", onset: "E_P" }),
        "field_y" => Ok(ControlSymbols { axis: "field Eʸ [q/d²]", distance: "E_P − Eʸ [q/d²]", onset: "E_P" }),
        other => Err(Error::InvalidState(format!(
            "unknown control '{other}' of an event: expected strain_xy, field_x or field_y"
        ))),
    }
}

/// A number with a few significant digits for titles.
fn short(v: f64) -> String {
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

// ---------------------------------------------------------------------------------------------
// Figs. 2–5: observables against the control parameter, stacked panels
// ---------------------------------------------------------------------------------------------

/// One panel of a stacked figure ([`fig_observables_vs_control`]).
#[derive(Debug, Clone, Copy)]
pub struct Panel<'a> {
    /// The lines: (quantity for [`Steps::values`], legend text). With a single line the legend
    /// is left out; an empty legend text gives no legend entry.
    pub series: &'a [(&'a str, &'a str)],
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
        let xfmt = linear_formatter(x_lo, x_hi);
        for (k, (pa, panel)) in areas.iter().zip(&self.panels).enumerate() {
            let last = k + 1 == n;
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
                let labels: Vec<&str> =
                    panel.lines.iter().map(|(l, _, _)| l.as_str()).filter(|l| !l.is_empty()).collect();
                let (lw, lh) = legend_size(pa, &labels)?;
                let (pw, ph) = pa.dim_in_pixel();
                let pw = pw.saturating_sub(margin_left + margin_right + y_label_area).max(1) as f64;
                let ph = ph.saturating_sub(margin_top + margin_bottom + x_label_area).max(1) as f64;
                let frac = ((lw / pw).min(1.0), (lh / ph).min(0.8));
                let polylines: Vec<Vec<(f64, f64)>> = panel
                    .lines
                    .iter()
                    .map(|(_, v, _)| self.x.iter().copied().zip(v.iter().copied()).collect())
                    .collect();
                match free_corner(&polylines, (x_lo, x_hi), (y_lo, y_hi), frac) {
                    Some(p) => legend_position = p,
                    None => y_hi = y_lo + (y_hi - y_lo) / (1.0 - frac.1 - 0.02),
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
                    let series =
                        chart.draw_series(LineSeries::new(run, colour.stroke_width(LINE_WIDTH))).map_err(derr)?;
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
            if with_legend {
                chart
                    .configure_series_labels()
                    .legend_area_size(LEGEND_SAMPLE + 10)
                    .position(legend_position)
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK.mix(0.5))
                    .label_font((FONT, LABEL_SIZE))
                    .margin(12)
                    .draw()
                    .map_err(derr)?;
            }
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
/// Errors: [`Error::InvalidState`] for an empty table, no panel, or a missing column; the
/// errors of writing the files.
pub fn fig_observables_vs_control(
    stem: &Path,
    steps: &Steps,
    control_column: &str,
    x_label: &str,
    panels: &[Panel],
    title: &str,
    highlight: &[f64],
    not_saddle_node: &[i64],
) -> Result<()> {
    if steps.is_empty() {
        return Err(Error::InvalidState(format!("{}: no rows to plot", steps.path().display())));
    }
    if panels.is_empty() {
        return Err(Error::InvalidState(format!("{}: a figure needs at least one panel", stem.display())));
    }
    let x = steps.values(control_column)?;
    let events = steps.event_rows()?;
    let open: Vec<usize> = if not_saddle_node.is_empty() {
        Vec::new()
    } else {
        let step_numbers = steps.values("step")?;
        events.iter().copied().filter(|&i| not_saddle_node.iter().any(|&s| s as f64 == step_numbers[i])).collect()
    };
    let mut out = Vec::with_capacity(panels.len());
    for panel in panels {
        if panel.series.is_empty() {
            return Err(Error::InvalidState(format!("{}: panel '{}' has no line", stem.display(), panel.y_label)));
        }
        let mut lines = Vec::new();
        for (k, (name, label)) in panel.series.iter().enumerate() {
            lines.push((label.to_string(), steps.values(name)?, PALETTE[k % PALETTE.len()]));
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

/// Axis label of the strain.
const STRAIN_LABEL: &str = "strain γˣʸ";
/// Axis label of the field E^x.
const FIELD_X_LABEL: &str = "field Eˣ [q/d²]";
/// Axis label of U_elas + U_elec.
const ENERGY_LABEL: &str = "U_elas + U_elec [q²/d]";

/// Fig. 2, AQS shear at E = 0: (a) σ^xy, (b) U = U_elas + U_elec, (c) the polarization |P|,
/// P^x and P^y (three lines with a legend), against γ^xy; events marked on (a), a red dashed
/// line at each `highlight` strain (the event of Figs. 6–7). Writes `stem.png`, `stem.svg`.
pub fn fig02(stem: &Path, steps: &Steps, highlight: &[f64], not_saddle_node: &[i64]) -> Result<()> {
    fig_observables_vs_control(
        stem,
        steps,
        "strain_xy",
        STRAIN_LABEL,
        &[
            Panel { series: &[("stress_xy", "σˣʸ")], y_label: "stress σˣʸ [q²/d³]", mark_events: true },
            Panel { series: &[(ENERGY_PAIR, "U")], y_label: ENERGY_LABEL, mark_events: false },
            Panel {
                series: &[(POLARIZATION_MAGNITUDE, "|P|"), ("polarization_x", "Pˣ"), ("polarization_y", "Pʸ")],
                y_label: "polarization [q/d]",
                mark_events: false,
            },
        ],
        "Fig. 2  AQS shear, E = 0: stress, energy, polarization",
        highlight,
        not_saddle_node,
    )
}

/// Fig. 3, the energy of Fig. 2(b) split: (a) U_elas, (b) U_elec against γ^xy; events
/// marked on both. Writes `stem.png`, `stem.svg`.
pub fn fig03(stem: &Path, steps: &Steps, highlight: &[f64], not_saddle_node: &[i64]) -> Result<()> {
    fig_observables_vs_control(
        stem,
        steps,
        "strain_xy",
        STRAIN_LABEL,
        &[
            Panel { series: &[("energy_elastic", "U_elas")], y_label: "U_elas [q²/d]", mark_events: true },
            Panel { series: &[("energy_electrostatic", "U_elec")], y_label: "U_elec [q²/d]", mark_events: true },
        ],
        "Fig. 3  AQS shear, E = 0: elastic and electrostatic energy",
        highlight,
        not_saddle_node,
    )
}

/// Fig. 4, field ramp at γ = 0: (a) σ^xx, (b) U_elas + U_elec, (c) P^x against E^x; events
/// marked on (a). Writes `stem.png`, `stem.svg`.
pub fn fig04(stem: &Path, steps: &Steps, highlight: &[f64], not_saddle_node: &[i64]) -> Result<()> {
    fig_observables_vs_control(
        stem,
        steps,
        "field_x",
        FIELD_X_LABEL,
        &[
            Panel { series: &[("stress_xx", "σˣˣ")], y_label: "stress σˣˣ [q²/d³]", mark_events: true },
            Panel { series: &[(ENERGY_PAIR, "U")], y_label: ENERGY_LABEL, mark_events: false },
            Panel { series: &[("polarization_x", "Pˣ")], y_label: "polarization Pˣ [q/d]", mark_events: false },
        ],
        "Fig. 4  field ramp at γ = 0: stress, energy, polarization",
        highlight,
        not_saddle_node,
    )
}

/// Fig. 5, AQS shear under a fixed field E^x (paper: 0.5): (a) σ^xy, (b) U_elas + U_elec,
/// (c) P^x against γ^xy; events marked on (a). Rows of a preceding field ramp (field_x
/// different from the last row's) are left out; the field is quoted in the title.
/// Writes `stem.png`, `stem.svg`.
pub fn fig05(stem: &Path, steps: &Steps, highlight: &[f64], not_saddle_node: &[i64]) -> Result<()> {
    let field = steps.column("field_x")?;
    let Some(&e_final) = field.last() else {
        return Err(Error::InvalidState(format!("{}: no rows to plot", steps.path().display())));
    };
    let tol = 1e-9 * e_final.abs().max(1.0);
    let sheared = steps.select_rows(|i| (field[i] - e_final).abs() <= tol);
    fig_observables_vs_control(
        stem,
        &sheared,
        "strain_xy",
        STRAIN_LABEL,
        &[
            Panel { series: &[("stress_xy", "σˣʸ")], y_label: "stress σˣʸ [q²/d³]", mark_events: true },
            Panel { series: &[(ENERGY_PAIR, "U")], y_label: ENERGY_LABEL, mark_events: false },
            Panel { series: &[("polarization_x", "Pˣ")], y_label: "polarization Pˣ [q/d]", mark_events: false },
        ],
        &format!("Fig. 5  AQS shear at Eˣ = {}: stress, energy, polarization", short(e_final)),
        highlight,
        not_saddle_node,
    )
}

// ---------------------------------------------------------------------------------------------
// Figs. 6, 8, 10: λ_min approaching an event
// ---------------------------------------------------------------------------------------------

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
}

impl Figure for LambdaFigure {
    fn size(&self) -> (u32, u32) {
        (1000, 1060)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        root.fill(&WHITE).map_err(derr)?;
        let area = root.titled(&self.title, (FONT, TITLE_SIZE)).map_err(derr)?;
        let (top, bottom) = area.split_vertically(area.dim_in_pixel().1 / 2);
        let dir = self.direction();
        let fit_label = self.fit.as_ref().map(|f| {
            format!(
                "λ = A ({})^β,  {}",
                self.symbols.distance.split(" [").next().unwrap_or(""),
                exponent_text(f.exponent, f.error)
            )
        });

        // (a) linear axes: λ_min against the control, onset dashed.
        let (x_lo, x_hi) = padded_range(self.points.iter().map(|p| p.0).chain([self.onset]), 0.04);
        let (_, y_top) = padded_range(self.points.iter().map(|p| p.1).chain([0.0]), 0.06);
        let y_lo = 0.0f64.min(self.points.iter().map(|p| p.1).fold(f64::INFINITY, f64::min));
        let (xfmt, yfmt) = (linear_formatter(x_lo, x_hi), linear_formatter(y_lo, y_top));
        let mut chart = ChartBuilder::on(&top)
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
        chart
            .draw_series(DashedLineSeries::new(
                vec![(self.onset, y_lo), (self.onset, y_top)],
                8,
                6,
                EVENT_RED.mix(0.7).stroke_width(LINE_WIDTH),
            ))
            .map_err(derr)?
            .label(format!("{} = {}", self.symbols.onset, short(self.onset)))
            .legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + LEGEND_SAMPLE, y)], EVENT_RED.mix(0.7).stroke_width(LINE_WIDTH))
            });
        if let Some(f) = &self.fit {
            // The fitted curve over its fit range, on the linear axes too.
            let m = 120;
            let curve: Vec<(f64, f64)> = (0..=m)
                .map(|k| {
                    let d = f.range.0 * (f.range.1 / f.range.0).powf(k as f64 / m as f64);
                    (self.onset - dir * d, f.prefactor * d.powf(f.exponent))
                })
                .filter(|(x, y)| *x >= x_lo && *x <= x_hi && *y <= y_top && *y >= y_lo)
                .collect();
            chart
                .draw_series(LineSeries::new(curve, EVENT_RED.stroke_width(LINE_WIDTH)))
                .map_err(derr)?
                .label(fit_label.clone().unwrap_or_default())
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + LEGEND_SAMPLE, y)], EVENT_RED.stroke_width(LINE_WIDTH))
                });
        }
        chart
            .draw_series(self.points.iter().map(|&p| Circle::new(p, 4, PALETTE[0].filled())))
            .map_err(derr)?
            .label("λ_min")
            .legend(|(x, y)| Circle::new((x + LEGEND_SAMPLE / 2, y), 4, PALETTE[0].filled()));
        chart
            .configure_series_labels()
            .legend_area_size(LEGEND_SAMPLE + 10)
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.5))
            .label_font((FONT, LABEL_SIZE))
            .margin(12)
            .draw()
            .map_err(derr)?;

        // (b) log–log: λ_min against the distance to the onset, with the fit.
        let logpts: Vec<(f64, f64)> =
            self.points.iter().map(|&(c, l)| (self.distance(c), l)).filter(|(d, l)| *d > 0.0 && *l > 0.0).collect();
        if logpts.is_empty() {
            return Ok(());
        }
        let lmin = |v: &mut dyn Iterator<Item = f64>| v.fold(f64::INFINITY, f64::min);
        let lmax = |v: &mut dyn Iterator<Item = f64>| v.fold(f64::NEG_INFINITY, f64::max);
        let (d_lo, d_hi) = (lmin(&mut logpts.iter().map(|p| p.0)), lmax(&mut logpts.iter().map(|p| p.0)));
        let (l_lo, l_hi) = (lmin(&mut logpts.iter().map(|p| p.1)), lmax(&mut logpts.iter().map(|p| p.1)));
        let widen = |lo: f64, hi: f64| if hi / lo < 3.0 { (lo / 1.8, hi * 1.8) } else { (lo / 1.4, hi * 1.4) };
        let (d_lo, d_hi) = widen(d_lo, d_hi);
        let (l_lo, l_hi) = widen(l_lo, l_hi);
        let mut chart = ChartBuilder::on(&bottom)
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
            // A slope-1/2 guide through the middle of the fit, a factor 2 below it.
            let mid = (f.range.0 * f.range.1).sqrt();
            let a_half = 0.5 * f.prefactor * mid.powf(f.exponent) / mid.sqrt();
            // Within the axes: d ∈ [d_lo, d_hi] and a √d ∈ [l_lo, l_hi].
            let g0 = d_lo.max((l_lo / a_half).powi(2));
            let g1 = d_hi.min((l_hi / a_half).powi(2));
            let guide: Vec<(f64, f64)> = [g0, g1].iter().map(|&d| (d, a_half * d.sqrt())).collect();
            if g1 > g0 * 1.01 {
                chart
                    .draw_series(DashedLineSeries::new(guide, 10, 6, BLACK.mix(0.6).stroke_width(LINE_WIDTH)))
                    .map_err(derr)?
                    .label("slope 1/2 (saddle node)")
                    .legend(|(x, y)| {
                        PathElement::new(vec![(x, y), (x + LEGEND_SAMPLE, y)], BLACK.mix(0.6).stroke_width(LINE_WIDTH))
                    });
            }
            let (r0, r1) = (f.range.0.max(d_lo), f.range.1.min(d_hi));
            if r1 > r0 {
                let line: Vec<(f64, f64)> = [r0, r1]
                    .iter()
                    .map(|&d| (d, f.prefactor * d.powf(f.exponent)))
                    .map(|(d, l)| (d, l.clamp(l_lo, l_hi)))
                    .collect();
                chart
                    .draw_series(LineSeries::new(line, EVENT_RED.stroke_width(3)))
                    .map_err(derr)?
                    .label(fit_label.clone().unwrap_or_default())
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + LEGEND_SAMPLE, y)], EVENT_RED.stroke_width(3)));
            }
        }
        let in_fit =
            |d: f64| self.fit.as_ref().is_some_and(|f| d >= f.range.0 * (1.0 - 1e-9) && d <= f.range.1 * (1.0 + 1e-9));
        chart
            .draw_series(logpts.iter().filter(|p| in_fit(p.0)).map(|&p| Circle::new(p, 4, PALETTE[0].filled())))
            .map_err(derr)?
            .label("λ_min (in the fit range)")
            .legend(|(x, y)| Circle::new((x + LEGEND_SAMPLE / 2, y), 4, PALETTE[0].filled()));
        if logpts.iter().any(|p| !in_fit(p.0)) {
            chart
                .draw_series(
                    logpts.iter().filter(|p| !in_fit(p.0)).map(|&p| Circle::new(p, 4, PALETTE[0].stroke_width(2))),
                )
                .map_err(derr)?
                .label("λ_min (outside the fit range)")
                .legend(|(x, y)| Circle::new((x + LEGEND_SAMPLE / 2, y), 4, PALETTE[0].stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .legend_area_size(LEGEND_SAMPLE + 10)
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.5))
            .label_font((FONT, LABEL_SIZE))
            .margin(12)
            .draw()
            .map_err(derr)?;
        Ok(())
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
    let symbols = control_symbols(&event.control)?;
    let points: Vec<(f64, f64)> =
        event.lambda_series.iter().filter(|p| p[0].is_finite() && p[1].is_finite()).map(|p| (p[0], p[1])).collect();
    if points.is_empty() {
        return Err(Error::InvalidState(format!(
            "event at step {}: no finite (control, λ_min) point in lambda_series to plot",
            event.step
        )));
    }
    let onset = if event.onset.is_finite() {
        event.onset
    } else {
        return Err(Error::InvalidState(format!("event at step {}: the onset is not a finite number", event.step)));
    };
    let [d0, d1] = event.fit_range;
    let fit = (event.prefactor.is_finite()
        && event.exponent.is_finite()
        && event.prefactor > 0.0
        && d0.is_finite()
        && d1.is_finite()
        && d0 > 0.0
        && d1 > d0)
        .then_some(Fit {
            prefactor: event.prefactor,
            exponent: event.exponent,
            error: event.exponent_error,
            range: (d0, d1),
        });
    let figure = LambdaFigure { title: title.to_string(), symbols, onset, points, fit };
    write_both(stem, &figure)
}

fn lambda_title(fig: u32, what: &str, event: &EventRecord) -> Result<String> {
    let symbols = control_symbols(&event.control)?;
    let verdict = match (event.saddle_node, &event.verdict_code) {
        (Some(false), Some(code)) => format!("   (not a saddle-node: {})", code.replace('_', " ")),
        (Some(false), None) => "   (not a saddle-node)".to_string(),
        _ => String::new(),
    };
    Ok(format!("Fig. {fig}  λ_min before {what} at {} = {}{verdict}", symbols.onset, short(event.onset)))
}

/// Fig. 6: λ_min approaching a plastic event under AQS shear at E = 0 (paper: γ_P ≈ 0.0795,
/// Δγ = 1e-6); see [`fig_lambda_approach`].
pub fn fig06(stem: &Path, event: &EventRecord) -> Result<()> {
    fig_lambda_approach(stem, event, &lambda_title(6, "a shear event", event)?)
}

/// Fig. 8: λ_min approaching a plastic event of the field ramp (paper: ΔE^x = 1e-4); see
/// [`fig_lambda_approach`].
pub fn fig08(stem: &Path, event: &EventRecord) -> Result<()> {
    fig_lambda_approach(stem, event, &lambda_title(8, "a field-driven event", event)?)
}

/// Fig. 10: λ_min approaching a plastic event of AQS shear under the field E^x = 0.5 (paper:
/// Δγ = 1e-8); see [`fig_lambda_approach`].
pub fn fig10(stem: &Path, event: &EventRecord) -> Result<()> {
    fig_lambda_approach(stem, event, &lambda_title(10, "a shear event under field", event)?)
}

// ---------------------------------------------------------------------------------------------
// Figs. 7, 9, 11: the non-affine displacement and the softest mode as arrows
// ---------------------------------------------------------------------------------------------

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
        let (mut x, mut y) = (self.x, self.y);
        let (dx, dy) = (x.1 - x.0, y.1 - y.0);
        if dx / pw > dy / ph {
            let extra = 0.5 * (dx * ph / pw - dy);
            y = (y.0 - extra, y.1 + extra);
        } else {
            let extra = 0.5 * (dy * pw / ph - dx);
            x = (x.0 - extra, x.1 + extra);
        }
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
    let n = state.n();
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

    let l = state.cell.length;
    // The least-tilted equivalent cell: b' = b − round(γ) a spans the same lattice.
    let g = state.cell.binning_strain();
    let display_cell = LeesEdwardsBox::new(l, g);
    let (positions, outline, x, y) = match view {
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
    };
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

/// Read the configuration, u and Ψ of `event` (paths relative to the run directory `dir`)
/// and draw [`fig_arrow_field`].
pub fn fig_event_arrows(stem: &Path, dir: &Path, event: &EventRecord, title: &str, view: ArrowView) -> Result<()> {
    for (key, value) in [("state", &event.state), ("u", &event.u), ("psi", &event.psi)] {
        if value.is_empty() {
            return Err(Error::InvalidState(format!(
                "event at step {} in {}: no '{key}' file recorded",
                event.step,
                dir.display()
            )));
        }
    }
    let state = crate::io::read_extxyz(&dir.join(&event.state))?;
    let u = read_vector_field(&dir.join(&event.u), state.n())?;
    let psi = read_vector_field(&dir.join(&event.psi), state.n())?;
    fig_arrow_field(stem, &state, &u, &psi, event.overlap, title, view)
}

fn arrows_title(fig: u32, what: &str, event: &EventRecord) -> Result<String> {
    let symbols = control_symbols(&event.control)?;
    Ok(format!("Fig. {fig}  {what}, {} = {}", symbols.onset, short(event.onset)))
}

/// Fig. 7: u (magenta) and Ψ_min (black) at the last stable step before a shear event at
/// E = 0 (paper: |u·Ψ| = 0.994, quadrupolar); files of `event` relative to the run directory
/// `dir`. See [`fig_arrow_field`].
pub fn fig07(stem: &Path, dir: &Path, event: &EventRecord, view: ArrowView) -> Result<()> {
    fig_event_arrows(stem, dir, event, &arrows_title(7, "shear event", event)?, view)
}

/// Fig. 9: u and Ψ_min before a field-driven event (paper: |u·Ψ| = 0.998). See
/// [`fig_arrow_field`].
pub fn fig09(stem: &Path, dir: &Path, event: &EventRecord, view: ArrowView) -> Result<()> {
    fig_event_arrows(stem, dir, event, &arrows_title(9, "field event", event)?, view)
}

/// Fig. 11: u and Ψ_min before a shear event under the field E^x = 0.5 (paper:
/// |u·Ψ| = 0.999). See [`fig_arrow_field`].
pub fn fig11(stem: &Path, dir: &Path, event: &EventRecord, view: ArrowView) -> Result<()> {
    fig_event_arrows(stem, dir, event, &arrows_title(11, "shear event under field", event)?, view)
}

// ---------------------------------------------------------------------------------------------
// All of them
// ---------------------------------------------------------------------------------------------

/// The figures drawn from one run directory by [`write_paper_figures`].
struct RunFigures {
    observables: &'static [(&'static str, ObservablesFigure)],
    lambda: (&'static str, LambdaFigureFn),
    arrows: (&'static str, ArrowFigureFn),
}

type ObservablesFigure = fn(&Path, &Steps, &[f64], &[i64]) -> Result<()>;
type LambdaFigureFn = fn(&Path, &EventRecord) -> Result<()>;
type ArrowFigureFn = fn(&Path, &Path, &EventRecord, ArrowView) -> Result<()>;

/// Draw Figs. 2–11 into `out_dir` from the run directories of the three protocols (each
/// optional: a missing run skips its figures): `shear` (E = 0: Figs. 2, 3, 6, 7), `field`
/// (field ramp: Figs. 4, 8, 9) and `shear_field` (shear at E^x = 0.5: Figs. 5, 10, 11). The
/// event of Figs. 6–11 is [`select_event`]'s choice; its onset is marked on Figs. 2–5.
/// Returns the stems written (each with `.png` and `.svg`).
pub fn write_paper_figures(
    out_dir: &Path,
    shear: Option<&Path>,
    field: Option<&Path>,
    shear_field: Option<&Path>,
    view: ArrowView,
) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let shear_figs = RunFigures {
        observables: &[("fig02_stress_energy_polarization", fig02), ("fig03_elastic_electrostatic_energy", fig03)],
        lambda: ("fig06_lambda_shear", fig06),
        arrows: ("fig07_nonaffine_shear", fig07),
    };
    let field_figs = RunFigures {
        observables: &[("fig04_field_stress_energy_polarization", fig04)],
        lambda: ("fig08_lambda_field", fig08),
        arrows: ("fig09_nonaffine_field", fig09),
    };
    let shear_field_figs = RunFigures {
        observables: &[("fig05_shear_under_field", fig05)],
        lambda: ("fig10_lambda_shear_under_field", fig10),
        arrows: ("fig11_nonaffine_shear_under_field", fig11),
    };
    for (dir, figs) in [(shear, shear_figs), (field, field_figs), (shear_field, shear_field_figs)] {
        let Some(dir) = dir else { continue };
        let steps = read_steps(&dir.join("steps.csv"))?;
        let events_path = dir.join("events.json");
        let events = if events_path.exists() { read_events(&events_path)? } else { Vec::new() };
        let chosen = select_event(&events);
        let highlight: Vec<f64> = chosen.map(|e| e.onset).into_iter().collect();
        let not_saddle_node: Vec<i64> =
            events.iter().filter(|e| e.saddle_node == Some(false)).map(|e| e.step).collect();
        for (name, f) in figs.observables {
            let stem = out_dir.join(name);
            f(&stem, &steps, &highlight, &not_saddle_node)?;
            written.push(stem);
        }
        if let Some(event) = chosen {
            let stem = out_dir.join(figs.lambda.0);
            (figs.lambda.1)(&stem, event)?;
            written.push(stem);
            let stem = out_dir.join(figs.arrows.0);
            (figs.arrows.1)(&stem, dir, event, view)?;
            written.push(stem);
        }
    }
    Ok(written)
}

//! Export of a state to LAMMPS (`chargran export IN.xyz --lammps DIR`): a data file, pair tables
//! of the exact potential of MODEL.md ("Pair potential"), and an input script that evaluates the
//! state once (`run 0`) and writes its energy, pressure tensor and forces; with `--protocol`,
//! an AQS loop instead ([`super::lammps_aqs`]).
//!
//! # Conventions
//!
//! - **Units.** `units lj` with every LAMMPS conversion factor 1: lengths in small-disk
//!   diameters, energies in q²/d, charges in q, field in q/d², as in MODEL.md ("Units and
//!   particles"). The potential lives entirely in the tables, so LAMMPS's Coulomb constant
//!   never enters; `fix efield` in lj units applies F_i = q_i E.
//! - **Types.** Pair tables depend on the pair of types, while the Coulomb sign depends on the
//!   charges: a LAMMPS type is a species × a charge sign, 1 = A+, 2 = A−, 3 = B+, 4 = B−.
//!   Atom ids are 1 + the particle's index in the input file.
//! - **Box.** 2D triclinic: x and y in [0, L), tilt xy = γ′L. γ′ = γ − round(γ) spans the same
//!   Lees–Edwards lattice as γ (b′ = b − round(γ) a, MODEL.md "Box") and keeps |xy| ≤ L/2, the
//!   range LAMMPS accepts. Positions are written wrapped into that cell, with image flags such
//!   that LAMMPS's unwrapped coordinates are chargran's tracked positions.
//! - **Potential.** `pair_style hybrid/overlay table spline N_H table spline N_C`: sub-style 1
//!   holds Φ_elas per species pair (sections `HERTZ_AA`, `HERTZ_AB`, `HERTZ_BB` of
//!   `hertz.table`), sub-style 2 holds q_i q_j Φ_elec per charge-sign pair (`DSF_LIKE` for
//!   q_i q_j = +1, `DSF_UNLIKE` for −1, in `coulomb.table`). They are two tables because the
//!   Hertz force ∝ δ^{3/2} has an unbounded second derivative at contact: one table across
//!   r = R_ij would carry that kink into the interpolant of the smooth Coulomb part.
//! - **Energy.** `pe` = U_elas + U_elec + U_field, the total energy of MODEL.md ("Energy"), not
//!   per particle (`thermo_modify norm no`). U_field = −Σ q_i r_i·E over tracked positions is
//!   `fix efield`'s energy over unwrapped positions, added to `pe` by `fix_modify energy yes`;
//!   `c_uelas`, `c_uelec` and `f_efield` print the three parts.
//! - **Pressure.** LAMMPS's pressure tensor is minus chargran's stress: `pxx` = −σ^xx,
//!   `pyy` = −σ^yy, `pxy` = −σ^xy, and `press` = (pxx + pyy)/2 = p (MODEL.md, "Observables").
//!   In 2D LAMMPS divides by the area L², as MODEL.md does. The kinetic part is zero (the data
//!   file gives no velocities), and the field adds no virial (`fix_modify virial` stays off):
//!   MODEL.md's stress is the pair virial alone.
//!
//! # Tables and their error
//!
//! Each table section has `N` points evenly spaced in r² (`RSQ r_lo r_hi`) and the exact force
//! derivatives at its ends (`FPRIME`). With `pair_style table spline N` of the same N, LAMMPS's
//! internal knots are the file's points, so it interpolates the exact values there: a cubic
//! spline in r² of E(r) and of F(r)/r, clamped with the exact end slopes (dE/d(r²) = −F/(2r),
//! d(F/r)/d(r²) = (F′/r − F/r²)/(2r)). [`LammpsSpline`] computes that interpolant as LAMMPS
//! does, and N is doubled until its largest error over 8 points per interval is below the
//! tolerance relative to the largest |F| (and |E|) of the table. The error of a spline of the
//! smooth Coulomb part falls as N⁻⁴; the Hertz part is ∝ (R_ij − r)^{3/2} at contact, so its
//! error falls only as N^{-3/2} and that table is the longer one.
//!
//! The Hertz tables cover overlaps up to a largest overlap D (`--max-overlap`, by default twice
//! the state's largest overlap): r ∈ [R_ij − D, R_ij]. LAMMPS stops with "Pair distance < table
//! inner cutoff" on a pair closer than a table's inner end, so [`export`] refuses a state with an
//! overlap beyond D, and the Coulomb table starts at the smallest contact distance minus D.
//!
//! LAMMPS warns when reading the Coulomb tables that some tens of force values are
//! "inconsistent with -dE/dr" (its check compares F with secants of E). They lie within 0.04 of
//! R_c, where Φ_elec ~ 1e-14 is a difference of terms ~0.1 at its rounding level, so the
//! secants there are rounding; the values themselves are exact.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::neighbor::NeighborList;
use crate::potential::{DampedShiftedCoulomb, Hertz, Pair, PairTerm, PairTerms, LARGE_DIAMETER, SMALL_DIAMETER};
use crate::state::{Species, State};
use crate::{Error, Result};

/// The data file's name in the export directory.
pub(crate) const DATA_FILE: &str = "data.lammps";
/// The Hertz tables' file name.
pub(crate) const HERTZ_FILE: &str = "hertz.table";
/// The Coulomb tables' file name.
pub(crate) const COULOMB_FILE: &str = "coulomb.table";
/// The input script's file name.
pub const INPUT_FILE: &str = "in.lammps";
/// The forces `in.lammps` writes (columns `id fx fy`, sorted by id).
pub const FORCES_FILE: &str = "forces.dump";
/// Every file [`write_export`] writes.
pub const EXPORT_FILES: [&str; 4] = [DATA_FILE, HERTZ_FILE, COULOMB_FILE, INPUT_FILE];

/// Default bound on the tables' interpolation error, relative to the largest |F| (and |E|) of
/// each table: the tolerance the AQS comparison needs (docs/lammps.md, "Table size"). At 1e-8
/// (8.9 MB on the example packing) a LAMMPS minimization of the packing's 11th shear step ends
/// 8.1e-9 relative from chargran's σ^xy, at the edge of the 1e-8 the export promises; at 1e-9
/// (58 MB) 1e-13.
pub const DEFAULT_TOLERANCE: f64 = 1e-9;
/// Smallest table length tried (N, points).
const MIN_POINTS: usize = 1025;
/// Longest table allowed: 2²² + 1 points (about 170 MB per table on disk).
pub(crate) const MAX_POINTS: usize = (1 << 22) + 1;
/// Default largest overlap D when the state's largest overlap δ_max is small: D = max(2 δ_max,
/// this) \[d\].
pub(crate) const MIN_DEFAULT_OVERLAP: f64 = 1e-3;
/// Sample points per table interval where the interpolation error is measured.
const SAMPLES_PER_INTERVAL: usize = 8;

/// Options of [`export`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExportOptions {
    /// Largest overlap D the Hertz tables cover \[d\]; None: max(2 δ_max, 1e-3).
    pub max_overlap: Option<f64>,
    /// Bound on the interpolation error of every table, relative to its largest |F| and |E|.
    pub tolerance: f64,
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self { max_overlap: None, tolerance: DEFAULT_TOLERANCE }
    }
}

/// One section of a table file and its measured interpolation error.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TableSection {
    /// The section's keyword (`HERTZ_AB`, `DSF_LIKE`, …).
    pub keyword: String,
    /// Inner end r_lo \[d\].
    pub r_lo: f64,
    /// Outer end r_hi, the cutoff \[d\].
    pub r_hi: f64,
    /// Points N, evenly spaced in r².
    pub points: usize,
    /// max |F_spline − F| / max |F| over the table.
    pub force_error: f64,
    /// max |E_spline − E| / max |E| over the table.
    pub energy_error: f64,
    /// max |F| over the table \[q²/d²\].
    pub force_scale: f64,
}

/// What [`export`] produces: the four files' text and a summary.
#[derive(Debug, Clone)]
pub struct LammpsExport {
    /// `data.lammps`.
    pub data: String,
    /// `hertz.table`.
    pub hertz_table: String,
    /// `coulomb.table`.
    pub coulomb_table: String,
    /// `in.lammps`.
    pub input: String,
    /// The summary.
    pub report: ExportReport,
}

/// The summary of an export.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ExportReport {
    /// N.
    pub n: usize,
    /// The state's largest overlap δ_max \[d\].
    pub max_overlap_state: f64,
    /// The largest overlap D the Hertz tables cover \[d\].
    pub max_overlap_table: f64,
    /// γ′ = γ − round(γ), the tilt written (xy = γ′L).
    pub reduced_strain: f64,
    /// The Hertz sections (`pair_style table spline`, sub-style 1).
    pub hertz: Vec<TableSection>,
    /// The Coulomb sections (sub-style 2).
    pub coulomb: Vec<TableSection>,
}

/// LAMMPS type of a particle (module documentation, "Types"): 1 = A+, 2 = A−, 3 = B+, 4 = B−.
pub(crate) fn lammps_type(species: Species, charge: f64) -> usize {
    let s = match species {
        Species::A => 0,
        Species::B => 1,
    };
    1 + 2 * s + usize::from(charge < 0.0)
}

/// The r of point i of an N-point `RSQ r_lo r_hi` table, computed as LAMMPS computes it when it
/// reads the file (`pair_table.cpp`, `read_table`): sqrt(r_lo² + (r_hi² − r_lo²)·i/(N − 1)).
pub(crate) fn rsq_point(r_lo: f64, r_hi: f64, n: usize, i: usize) -> f64 {
    (r_lo * r_lo + (r_hi * r_hi - r_lo * r_lo) * (i as f64) / ((n - 1) as f64)).sqrt()
}

/// The inner end at or just below `r_lo` for which LAMMPS's last point equals `r_hi` exactly:
/// only then does it clamp the spline of F/r at r_hi with the file's `FPRIME` value, rather than
/// with a secant slope (which the Hertz kink at contact would make inaccurate).
/// None if no end within 256 ulps below `r_lo` qualifies (the unit tests find one within 16).
fn matched_inner_end(r_lo: f64, r_hi: f64, n: usize) -> Option<f64> {
    let mut r = r_lo;
    for _ in 0..256 {
        if rsq_point(r, r_hi, n, n - 1) == r_hi {
            return Some(r);
        }
        r = f64::from_bits(r.to_bits() - 1);
    }
    None
}

/// Second derivatives of the cubic spline through (x_i, y_i) with end slopes `yp1`, `ypn`:
/// Numerical Recipes' `spline`, operation for operation as LAMMPS's `PairTable::spline`, so that
/// the interpolant measured here is LAMMPS's to rounding.
fn spline_second_derivatives(x: &[f64], y: &[f64], yp1: f64, ypn: f64) -> Vec<f64> {
    let n = x.len();
    let mut y2 = vec![0.0; n];
    let mut u = vec![0.0; n];
    y2[0] = -0.5;
    u[0] = (3.0 / (x[1] - x[0])) * ((y[1] - y[0]) / (x[1] - x[0]) - yp1);
    for i in 1..n - 1 {
        let sig = (x[i] - x[i - 1]) / (x[i + 1] - x[i - 1]);
        let p = sig * y2[i - 1] + 2.0;
        y2[i] = (sig - 1.0) / p;
        let d = (y[i + 1] - y[i]) / (x[i + 1] - x[i]) - (y[i] - y[i - 1]) / (x[i] - x[i - 1]);
        u[i] = (6.0 * d / (x[i + 1] - x[i - 1]) - sig * u[i - 1]) / p;
    }
    let qn = 0.5;
    let un = (3.0 / (x[n - 1] - x[n - 2])) * (ypn - (y[n - 1] - y[n - 2]) / (x[n - 1] - x[n - 2]));
    y2[n - 1] = (un - qn * u[n - 2]) / (qn * y2[n - 2] + 1.0);
    for k in (0..n - 1).rev() {
        y2[k] = y2[k] * y2[k + 1] + u[k];
    }
    y2
}

/// The interpolant LAMMPS builds from an N-point `RSQ … FPRIME …` section read by
/// `pair_style table spline N` (`PairTable::compute_table`, `compute`): knots s_i = r_lo² + iΔ,
/// cubic splines in s = r² of E and of F/r, clamped at both ends with the exact slopes.
#[derive(Debug, Clone)]
pub struct LammpsSpline {
    inner_sq: f64,
    delta: f64,
    rsq: Vec<f64>,
    e: Vec<f64>,
    e2: Vec<f64>,
    f: Vec<f64>,
    f2: Vec<f64>,
}

impl LammpsSpline {
    /// The interpolant of a table of `n` points on [r_lo, r_hi] whose file holds, at the file's
    /// points, E = `terms(r).energy`, F = −`terms(r).d1`, and `FPRIME` −`terms.d2` at the ends.
    pub fn new(r_lo: f64, r_hi: f64, n: usize, terms: &dyn Fn(f64) -> PairTerms) -> Self {
        let inner_sq = r_lo * r_lo;
        let tlm1 = n - 1;
        let delta = (r_hi * r_hi - inner_sq) / tlm1 as f64;
        let mut rsq = Vec::with_capacity(n);
        let mut e = Vec::with_capacity(n);
        let mut f = Vec::with_capacity(n);
        for i in 0..n {
            let t = terms(rsq_point(r_lo, r_hi, n, i));
            rsq.push(inner_sq + i as f64 * delta);
            e.push(t.energy);
            f.push(-t.d1);
        }
        let ep0 = -f[0] / (2.0 * inner_sq.sqrt());
        let epn = -f[tlm1] / (2.0 * r_hi);
        let e2 = spline_second_derivatives(&rsq, &e, ep0, epn);
        let fplo = -terms(r_lo).d2;
        let fphi = -terms(r_hi).d2;
        let fp0 = (fplo / inner_sq.sqrt() - f[0] / inner_sq) / (2.0 * inner_sq.sqrt());
        let fpn = (fphi / r_hi - f[tlm1] / (r_hi * r_hi)) / (2.0 * r_hi);
        for i in 0..n {
            f[i] /= rsq[i].sqrt();
        }
        let f2 = spline_second_derivatives(&rsq, &f, fp0, fpn);
        Self { inner_sq, delta, rsq, e, e2, f, f2 }
    }

    /// (E, F) at r as LAMMPS computes them (F = r · the interpolated F/r).
    pub fn evaluate(&self, r: f64) -> (f64, f64) {
        let rsq = r * r;
        let tlm1 = self.rsq.len() - 1;
        let invdelta = 1.0 / self.delta;
        let itable = (((rsq - self.inner_sq) * invdelta) as usize).min(tlm1 - 1);
        let b = (rsq - self.rsq[itable]) * invdelta;
        let a = 1.0 - b;
        let deltasq6 = self.delta * self.delta / 6.0;
        let value = |y: &[f64], y2: &[f64]| {
            a * y[itable]
                + b * y[itable + 1]
                + ((a * a * a - a) * y2[itable] + (b * b * b - b) * y2[itable + 1]) * deltasq6
        };
        (value(&self.e, &self.e2), r * value(&self.f, &self.f2))
    }

    /// (max |F_spline − F| / max|F|, max |E_spline − E| / max|E|, max|F|) over the knots and
    /// 7 points inside every interval (`SAMPLES_PER_INTERVAL` − 1).
    pub(crate) fn errors(&self, terms: &dyn Fn(f64) -> PairTerms) -> (f64, f64, f64) {
        let (mut df, mut de, mut fs, mut es) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for i in 0..self.rsq.len() - 1 {
            for k in 0..SAMPLES_PER_INTERVAL {
                let s = self.rsq[i] + self.delta * (k as f64) / (SAMPLES_PER_INTERVAL as f64);
                let r = s.sqrt();
                let t = terms(r);
                let (e, f) = self.evaluate(r);
                df = df.max((f + t.d1).abs());
                de = de.max((e - t.energy).abs());
                fs = fs.max(t.d1.abs());
                es = es.max(t.energy.abs());
            }
        }
        (df / fs, de / es, fs)
    }
}

/// One table to be written: its keyword, range and exact terms.
struct Tabulated<'a> {
    keyword: String,
    r_lo: f64,
    r_hi: f64,
    terms: Box<dyn Fn(f64) -> PairTerms + 'a>,
}

/// The shortest N (1025, 2049, 4097, …) at which every table of `tables` interpolates within
/// `tolerance`, with each table's errors at that N and its inner end matched to N.
fn choose_points(tables: &mut [Tabulated<'_>], tolerance: f64, what: &str) -> Result<(usize, Vec<TableSection>)> {
    let requested: Vec<f64> = tables.iter().map(|t| t.r_lo).collect();
    let mut n = MIN_POINTS;
    loop {
        let mut sections = Vec::with_capacity(tables.len());
        let mut worst = 0.0f64;
        for (t, &r_lo) in tables.iter_mut().zip(&requested) {
            t.r_lo = matched_inner_end(r_lo, t.r_hi, n).ok_or_else(|| {
                Error::Numerical(format!(
                    "table {}: no inner end near {r_lo:?} makes LAMMPS's last point of {n} equal to the cutoff {:?}",
                    t.keyword, t.r_hi
                ))
            })?;
            let spline = LammpsSpline::new(t.r_lo, t.r_hi, n, &*t.terms);
            let (force_error, energy_error, force_scale) = spline.errors(&*t.terms);
            worst = worst.max(force_error).max(energy_error);
            sections.push(TableSection {
                keyword: t.keyword.clone(),
                r_lo: t.r_lo,
                r_hi: t.r_hi,
                points: n,
                force_error,
                energy_error,
                force_scale,
            });
        }
        if worst <= tolerance {
            return Ok((n, sections));
        }
        if worst.is_nan() || n >= MAX_POINTS {
            return Err(Error::Numerical(format!(
                "the {what} tables do not reach the interpolation tolerance {tolerance:e} with {n} points (error \
                 {worst:e}): loosen --tolerance"
            )));
        }
        n = 2 * (n - 1) + 1;
    }
}

/// A table file: each section as LAMMPS's `pair_style table` reads it (keyword; `N n RSQ r_lo
/// r_hi FPRIME F′(r_lo) F′(r_hi)`; a blank line; `i r E F` lines), numbers in Rust's shortest
/// round-trip form, so LAMMPS parses the exact f64 values.
fn format_tables(header: &str, tables: &[Tabulated<'_>], n: usize) -> String {
    let mut s = String::with_capacity(tables.len() * n * 80);
    for line in header.lines() {
        let _ = writeln!(s, "# {line}");
    }
    for t in tables {
        let fplo = -(t.terms)(t.r_lo).d2;
        let fphi = -(t.terms)(t.r_hi).d2;
        let _ = writeln!(s, "\n{}\nN {n} RSQ {:e} {:e} FPRIME {:e} {:e}\n", t.keyword, t.r_lo, t.r_hi, fplo, fphi);
        for i in 0..n {
            let r = rsq_point(t.r_lo, t.r_hi, n, i);
            let p = (t.terms)(r);
            let _ = writeln!(s, "{} {:e} {:e} {:e}", i + 1, r, p.energy, -p.d1);
        }
    }
    s
}

/// The largest overlap R_ij − r of any pair of the state, with the pair (0-based indices).
fn largest_overlap(state: &State) -> Result<(f64, Option<(usize, usize)>)> {
    let list = NeighborList::new(state, LARGE_DIAMETER, 0.0)?;
    let mut worst = (0.0f64, None);
    for (i, j) in list.pairs() {
        let (pi, pj) = (state.positions[i], state.positions[j]);
        let (dx, dy) = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
        let overlap = Hertz::contact(state.diameters[i], state.diameters[j]) - (dx * dx + dy * dy).sqrt();
        if overlap > worst.0 {
            worst = (overlap, Some((i, j)));
        }
    }
    Ok(worst)
}

/// Export `state` (module documentation): the data file, the tables and the input script.
/// Refuses a state whose largest overlap exceeds `options.max_overlap`, overlaps of half a
/// contact distance or more, and charges other than ±1.
pub fn export(state: &State, options: &ExportOptions) -> Result<LammpsExport> {
    check_exportable(state, options)?;
    let n = state.n();
    let (delta_max, worst_pair) = largest_overlap(state)?;
    let d = table_overlap(options, delta_max, worst_pair)?;

    let mut hertz_tables = hertz_tables(state, d);
    let mut coulomb_tables = coulomb_tables(state, d);
    let (n_hertz, hertz_sections) = choose_points(&mut hertz_tables, options.tolerance, "Hertz")?;
    let (n_coulomb, coulomb_sections) = choose_points(&mut coulomb_tables, options.tolerance, "Coulomb")?;

    let reduced_strain = state.cell.strain_xy - state.cell.strain_xy.round();
    let (hertz_header, coulomb_header) = table_headers(state, d);
    let report = ExportReport {
        n,
        max_overlap_state: delta_max,
        max_overlap_table: d,
        reduced_strain,
        hertz: hertz_sections,
        coulomb: coulomb_sections,
    };
    Ok(LammpsExport {
        data: format_data(state, reduced_strain),
        hertz_table: format_tables(&hertz_header, &hertz_tables, n_hertz),
        coulomb_table: format_tables(&coulomb_header, &coulomb_tables, n_coulomb),
        input: format_input(state, &report, n_hertz, n_coulomb),
        report,
    })
}

/// The options and charges an export takes: a table tolerance in (0, 1), and charges ±1 (the
/// export's types are species × charge sign, its Coulomb tables for q_i q_j = ±1).
fn check_exportable(state: &State, options: &ExportOptions) -> Result<()> {
    if !(options.tolerance.is_finite() && options.tolerance > 0.0 && options.tolerance < 1.0) {
        return Err(Error::InvalidArgument(format!(
            "--tolerance {:?}: the tables' relative interpolation error must be in (0, 1)",
            options.tolerance
        )));
    }
    if let Some(q) = state.charges.iter().find(|&&q| q != 1.0 && q != -1.0) {
        return Err(Error::InvalidState(format!(
            "charge {q:?}: the export's types are species × charge sign and its Coulomb tables are for q_i q_j = ±1"
        )));
    }
    Ok(())
}

/// The largest overlap D the Hertz tables cover: `--max-overlap`, or twice the state's largest
/// overlap `delta_max` (of `worst_pair`), at least [`MIN_DEFAULT_OVERLAP`]. Refused: D of half
/// the smallest contact distance or more (the option at fault where it was given, else the
/// state), and a state that overlaps beyond D.
fn table_overlap(options: &ExportOptions, delta_max: f64, worst_pair: Option<(usize, usize)>) -> Result<f64> {
    // The smallest contact distance of the model, A–A: the Coulomb table starts D below it.
    let min_contact = SMALL_DIAMETER;
    let d = match options.max_overlap {
        Some(d) => {
            if !(d.is_finite() && d > 0.0) {
                return Err(Error::InvalidArgument(format!("--max-overlap {d:?}: give a positive length")));
            }
            d
        }
        None => (2.0 * delta_max).max(MIN_DEFAULT_OVERLAP),
    };
    if d >= 0.5 * min_contact {
        // The option given is at fault, not the state; without it the state's overlap is.
        let reach = format!(
            "the Hertz tables would have to cover overlaps up to {d:?}, not below half the smallest contact distance \
             ({:?})",
            0.5 * min_contact
        );
        return Err(if options.max_overlap.is_some() {
            Error::InvalidArgument(format!("--max-overlap {d:?}: {reach}: give a smaller --max-overlap"))
        } else {
            Error::InvalidState(format!(
                "{reach}: the state's largest overlap is {delta_max:?}, not a packing of Hertzian disks"
            ))
        });
    }
    if delta_max > d {
        let (i, j) = worst_pair.expect("an overlap > 0 has a pair");
        return Err(Error::InvalidState(format!(
            "particles {} and {} (ids {} and {}) overlap by {delta_max:?}, beyond --max-overlap {d:?} that the Hertz \
             tables cover (LAMMPS would stop with \"Pair distance < table inner cutoff\"): raise --max-overlap",
            i,
            j,
            i + 1,
            j + 1
        )));
    }
    Ok(d)
}

/// The Hertz tables, one per species pair (AA, AB, BB): from the contact distance less `d` to
/// contact.
fn hertz_tables(state: &State, d: f64) -> Vec<Tabulated<'static>> {
    let hertz = Hertz { kn: state.params.kn };
    let diameters = [("A", SMALL_DIAMETER), ("B", LARGE_DIAMETER)];
    let mut hertz_tables: Vec<Tabulated<'_>> = Vec::new();
    for (a, &(la, da)) in diameters.iter().enumerate() {
        for &(lb, db) in &diameters[a..] {
            let contact = Hertz::contact(da, db);
            let pair = Pair { di: da, dj: db, qi: 1.0, qj: 1.0 };
            hertz_tables.push(Tabulated {
                keyword: format!("HERTZ_{la}{lb}"),
                r_lo: contact - d,
                r_hi: contact,
                terms: Box::new(move |r| hertz.terms(r, &pair)),
            });
        }
    }
    hertz_tables
}

/// The Coulomb tables of like and unlike charges (q_i q_j = ±1): from the smallest contact
/// distance less `d` to R_c.
fn coulomb_tables(state: &State, d: f64) -> Vec<Tabulated<'static>> {
    let coulomb = DampedShiftedCoulomb::new(state.params.alpha, state.params.rc);
    // The smallest contact distance of the model, A–A: the Coulomb table starts D below it.
    let min_contact = SMALL_DIAMETER;
    let coulomb_lo = min_contact - d;
    [("DSF_LIKE", 1.0), ("DSF_UNLIKE", -1.0)]
        .into_iter()
        .map(|(keyword, qq)| Tabulated {
            keyword: keyword.to_string(),
            r_lo: coulomb_lo,
            r_hi: coulomb.rc,
            terms: Box::new(move |r| coulomb.unit_terms(r).scaled(qq)) as Box<dyn Fn(f64) -> PairTerms>,
        })
        .collect()
}

/// The comment headers of the two table files: the pair term tabulated, the columns, and the
/// parameters with the overlap `d` the tables cover.
fn table_headers(state: &State, d: f64) -> (String, String) {
    let params = format!(
        "K_n = {:?}, alpha = {:?}, R_c = {:?}; tables cover overlaps up to {d:?}",
        state.params.kn, state.params.alpha, state.params.rc
    );
    let hertz_header = format!(
        "Hertz contact Phi_elas(r) = (2/5) K_n sqrt(R_eff) (R_ij - r)^(5/2) (chargran, MODEL.md), per species pair.\n\
         Columns: index, r, E = Phi_elas, F = -dPhi_elas/dr. {params}."
    );
    let coulomb_header = format!(
        "Damped shifted Coulomb q_i q_j Phi_elec(r), smoothed to four derivatives at R_c (chargran, MODEL.md):\n\
         DSF_LIKE for q_i q_j = +1, DSF_UNLIKE for -1. Columns: index, r, E, F = -dE/dr. {params}."
    );
    (hertz_header, coulomb_header)
}

/// The data file (`atom_style hybrid sphere charge`): box, then per atom `id type x y z
/// diameter density q ix iy iz`, with the density that gives every disk mass 1 (MODEL.md,
/// "Units and particles"; LAMMPS's sphere style takes the mass as ρ·(π/6)d³).
fn format_data(state: &State, reduced_strain: f64) -> String {
    let l = state.cell.length;
    let xy = reduced_strain * l;
    let mut s = String::with_capacity(state.n() * 120 + 512);
    let _ = writeln!(
        s,
        "LAMMPS data file from chargran: N = {}, L = {l:?}, strain_xy = {:?} (tilt xy = {reduced_strain:?} L), field \
         = ({:?}, {:?}); atom_style hybrid sphere charge, units lj\n",
        state.n(),
        state.cell.strain_xy,
        state.field[0],
        state.field[1]
    );
    let _ = writeln!(s, "{} atoms\n4 atom types\n", state.n());
    let _ = writeln!(s, "0 {l:e} xlo xhi\n0 {l:e} ylo yhi\n-0.5 0.5 zlo zhi\n{xy:e} 0 0 xy xz yz\n");
    let _ = writeln!(s, "Atoms # hybrid\n");
    for (i, p) in state.positions.iter().enumerate() {
        // Wrap the tracked position into the cell spanned by a = (L, 0), b' = (xy, L):
        // r = r_w + n_x a + n_y b', and LAMMPS's unwrapped x = x_w + n_x L + n_y xy.
        let iy = (p[1] / l).floor();
        let y = p[1] - iy * l;
        let x1 = p[0] - iy * xy;
        let ix = ((x1 - xy * y / l) / l).floor();
        let x = x1 - ix * l;
        let d = state.diameters[i];
        let density = 6.0 / (std::f64::consts::PI * d * d * d);
        let q = state.charges[i];
        let _ = writeln!(
            s,
            "{} {} {x:e} {y:e} 0 {d:?} {density:e} {q:?} {} {} 0",
            i + 1,
            lammps_type(state.species(i), q),
            ix as i64,
            iy as i64
        );
    }
    s
}

/// The input script (module documentation): the setup, then one evaluation.
fn format_input(state: &State, report: &ExportReport, n_hertz: usize, n_coulomb: usize) -> String {
    let mut s = format_setup(state, report, n_hertz, n_coulomb);
    s.push_str(
        "compute uelas all pair table 1 epair\ncompute uelec all pair table 2 epair\n\
         thermo_style custom step pe pxx pyy pxy press c_uelas c_uelec f_efield\n\
         thermo_modify norm no format float %.17g\n",
    );
    let _ =
        writeln!(s, "dump forces all custom 1 {FORCES_FILE} id fx fy\ndump_modify forces sort id format float %.17g");
    s.push_str("run 0\n");
    s
}

/// The setup every input script shares (module documentation): units, the data file, the pair
/// tables and `fix efield` at the state's field, energy counted in `pe`.
pub(crate) fn format_setup(state: &State, report: &ExportReport, n_hertz: usize, n_coulomb: usize) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# chargran state in LAMMPS: N = {}, strain_xy = {:?}, field = ({:?}, {:?}); run with `lmp -in {INPUT_FILE}`.\n\
         # units lj: lengths in small-disk diameters, energies in q^2/d, charges in q, field in q/d^2.\n\
         # Types: 1 = A+, 2 = A-, 3 = B+, 4 = B- (species x charge sign); ids = input order.\n\
         # pe = U_elas + U_elec + U_field (total, not per particle); pxx pyy pxy = -(chargran's stress),\n\
         # press = chargran's pressure; 2D, divided by the area L^2; no kinetic part.\n\
         # The Hertz tables cover overlaps up to {:?}: a closer pair stops LAMMPS\n\
         # (\"Pair distance < table inner cutoff\"); export again with a larger --max-overlap.",
        state.n(),
        state.cell.strain_xy,
        state.field[0],
        state.field[1],
        report.max_overlap_table
    );
    s.push_str("\nunits lj\ndimension 2\nboundary p p p\natom_style hybrid sphere charge\n");
    let _ = writeln!(s, "read_data {DATA_FILE}\n");
    let _ = writeln!(
        s,
        "# Sub-style 1: Hertz per species pair; sub-style 2: q_i q_j Phi_elec per charge-sign pair.\n\
         pair_style hybrid/overlay table spline {n_hertz} table spline {n_coulomb}"
    );
    // Types 1, 2 are A and 3, 4 are B: one Hertz section per species pair.
    let _ = writeln!(s, "pair_coeff 1*2 1*2 table 1 {HERTZ_FILE} HERTZ_AA");
    let _ = writeln!(s, "pair_coeff 1*2 3*4 table 1 {HERTZ_FILE} HERTZ_AB");
    let _ = writeln!(s, "pair_coeff 3*4 3*4 table 1 {HERTZ_FILE} HERTZ_BB");
    for i in 1..=4usize {
        for j in i..=4 {
            // Odd types carry +1, even types −1.
            let like = (i % 2) == (j % 2);
            let keyword = if like { "DSF_LIKE" } else { "DSF_UNLIKE" };
            let _ = writeln!(s, "pair_coeff {i} {j} table 2 {COULOMB_FILE} {keyword}");
        }
    }
    let _ = writeln!(
        s,
        "\n# U_field = -sum_i q_i E.r_i over unwrapped (= chargran's tracked) positions, counted in pe.\n\
         fix efield all efield {:e} {:e} 0.0\nfix_modify efield energy yes\n",
        state.field[0], state.field[1]
    );
    s
}

/// Write an export into `dir` (which must exist) through the crate's atomic writer; returns
/// the paths written.
pub fn write_export(dir: &Path, export: &LammpsExport) -> Result<Vec<PathBuf>> {
    let files = [
        (DATA_FILE, &export.data),
        (HERTZ_FILE, &export.hertz_table),
        (COULOMB_FILE, &export.coulomb_table),
        (INPUT_FILE, &export.input),
    ];
    let mut written = Vec::with_capacity(files.len());
    for (name, text) in files {
        let path = dir.join(name);
        super::write_text(&path, text)?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn coulomb_terms(qq: f64) -> impl Fn(f64) -> PairTerms {
        let c = DampedShiftedCoulomb::new(0.1, 12.5);
        move |r| c.unit_terms(r).scaled(qq)
    }

    fn hertz_terms(di: f64, dj: f64) -> impl Fn(f64) -> PairTerms {
        let h = Hertz { kn: 20000.0 };
        let pair = Pair { di, dj, qi: 1.0, qj: 1.0 };
        move |r| h.terms(r, &pair)
    }

    /// The emulated spline passes through the file's values at the knots and reproduces a cubic
    /// in r² (with exact end slopes) to rounding: it is the clamped cubic spline in r².
    #[test]
    fn the_emulated_spline_is_exact_for_a_cubic_in_r_squared() {
        // E(s) = 1 + s − s²/7 + s³/50, F = −dE/dr = −2r E′(s); F/r = −2E′(s) is quadratic in s.
        let e = |s: f64| 1.0 + s - s * s / 7.0 + s * s * s / 50.0;
        let ep = |s: f64| 1.0 - 2.0 * s / 7.0 + 3.0 * s * s / 50.0;
        let epp = |s: f64| -2.0 / 7.0 + 6.0 * s / 50.0;
        let terms = move |r: f64| {
            let s = r * r;
            // Φ' = 2r E′(s), Φ'' = 2E′ + 4r² E″.
            PairTerms { energy: e(s), d1: 2.0 * r * ep(s), d2: 2.0 * ep(s) + 4.0 * s * epp(s) }
        };
        let sp = LammpsSpline::new(0.7, 2.3, 33, &terms);
        for k in 0..=1000 {
            let r = 0.7 + 1.6 * k as f64 / 1000.0;
            let (en, f) = sp.evaluate(r);
            let t = terms(r);
            assert!((en - t.energy).abs() < 1e-12, "r = {r}: E {en} vs {}", t.energy);
            assert!((f + t.d1).abs() < 1e-12, "r = {r}: F {f} vs {}", -t.d1);
        }
    }

    /// The tables reach the tolerance: the measured bound of each section, and an independent
    /// check of the interpolant at points that are not the sampling grid of `errors`.
    #[test]
    fn tables_interpolate_the_exact_potential_within_the_tolerance() {
        let tol = DEFAULT_TOLERANCE;
        let d = 0.02;
        let mut tables = vec![
            Tabulated { keyword: "HERTZ_AA".into(), r_lo: 1.0 - d, r_hi: 1.0, terms: Box::new(hertz_terms(1.0, 1.0)) },
            Tabulated { keyword: "HERTZ_AB".into(), r_lo: 1.2 - d, r_hi: 1.2, terms: Box::new(hertz_terms(1.0, 1.4)) },
            Tabulated { keyword: "HERTZ_BB".into(), r_lo: 1.4 - d, r_hi: 1.4, terms: Box::new(hertz_terms(1.4, 1.4)) },
        ];
        let (n, sections) = choose_points(&mut tables, tol, "Hertz").unwrap();
        for (t, sec) in tables.iter().zip(&sections) {
            assert!(sec.force_error <= tol && sec.energy_error <= tol, "{sec:?}");
            assert_eq!(rsq_point(t.r_lo, t.r_hi, n, n - 1), t.r_hi, "last point must be the cutoff exactly");
            let sp = LammpsSpline::new(t.r_lo, t.r_hi, n, &*t.terms);
            // Irrational fractions of the range, dense near contact where the error peaks.
            let mut worst = 0.0f64;
            for k in 1..20000 {
                let x = (k as f64 * 0.618_033_988_749_895).fract();
                let r = t.r_hi - (t.r_hi - t.r_lo) * x * x;
                let (_, f) = sp.evaluate(r);
                worst = worst.max((f + (t.terms)(r).d1).abs() / sec.force_scale);
            }
            assert!(worst <= 1.5 * tol, "{}: {worst:e}", t.keyword);
        }
        let mut tables = vec![Tabulated {
            keyword: "DSF_UNLIKE".into(),
            r_lo: 1.0 - d,
            r_hi: 12.5,
            terms: Box::new(coulomb_terms(-1.0)),
        }];
        let (n, sections) = choose_points(&mut tables, tol, "Coulomb").unwrap();
        assert!(sections[0].force_error <= tol && sections[0].energy_error <= tol, "{:?}", sections[0]);
        let sp = LammpsSpline::new(tables[0].r_lo, 12.5, n, &*tables[0].terms);
        for k in 1..20000 {
            let r = tables[0].r_lo + (12.5 - tables[0].r_lo) * (k as f64 * 0.618_033_988_749_895).fract();
            let (e, f) = sp.evaluate(r);
            let t = (tables[0].terms)(r);
            assert!((f + t.d1).abs() <= 1.5 * tol * sections[0].force_scale, "r = {r}");
            assert!((e - t.energy).abs() <= 1.5 * tol * (tables[0].terms)(tables[0].r_lo).energy.abs(), "r = {r}");
        }
    }

    /// The length the search picks is the one the Hertz kink needs, not a generous default: a
    /// table of a quarter of that length misses the tolerance.
    #[test]
    fn a_shorter_hertz_table_misses_the_tolerance() {
        let terms = hertz_terms(1.0, 1.0);
        let n = {
            let mut t =
                vec![Tabulated { keyword: "H".into(), r_lo: 0.98, r_hi: 1.0, terms: Box::new(hertz_terms(1.0, 1.0)) }];
            choose_points(&mut t, DEFAULT_TOLERANCE, "Hertz").unwrap().0
        };
        let short = (n - 1) / 4 + 1;
        let sp = LammpsSpline::new(matched_inner_end(0.98, 1.0, short).unwrap(), 1.0, short, &terms);
        assert!(sp.errors(&terms).0 > DEFAULT_TOLERANCE);
    }

    #[test]
    fn an_inner_end_matched_to_the_cutoff_is_found_within_a_few_ulps() {
        for (k, &r_hi) in [1.0, 1.2, 1.4, 12.5, 6.0].iter().enumerate() {
            for n in [1025usize, 2049, 32769, 262145] {
                let r_lo = r_hi - 0.0137 * (k + 1) as f64;
                let r = matched_inner_end(r_lo, r_hi, n).unwrap();
                assert!(r_lo - r <= 16.0 * f64::EPSILON * r_lo, "{r_hi} {n}: {r_lo} → {r}");
                assert_eq!(rsq_point(r, r_hi, n, n - 1), r_hi);
            }
        }
    }

    #[test]
    fn file_points_are_lammps_points() {
        // The i-th r written is the one LAMMPS recomputes, so it never warns about distances.
        let tables =
            [Tabulated { keyword: "DSF_LIKE".into(), r_lo: 0.99, r_hi: 12.5, terms: Box::new(coulomb_terms(1.0)) }];
        let text = format_tables("header", &tables, 5);
        let rows: Vec<&str> = text.lines().filter(|l| l.starts_with(|c: char| c.is_ascii_digit())).collect();
        assert_eq!(rows.len(), 5);
        for (i, row) in rows.iter().enumerate() {
            let r: f64 = row.split_whitespace().nth(1).unwrap().parse().unwrap();
            assert_eq!(r, rsq_point(0.99, 12.5, 5, i));
        }
        assert!(text.contains("\nDSF_LIKE\nN 5 RSQ 9.9e-1 1.25e1 FPRIME "), "{text}");
    }

    /// The data file's wrapped positions and image flags unwrap, as LAMMPS unwraps them
    /// (x + ix L + iy xy, y + iy L), to the tracked positions, inside the cell of tilt γ′L.
    #[test]
    fn image_flags_unwrap_to_the_tracked_positions() {
        use crate::geometry::LeesEdwardsBox;
        use crate::state::PotentialParams;
        let l = 30.0;
        let strain = 1.3;
        let positions: Vec<[f64; 2]> = (0..8)
            .map(|k| {
                let (s, t) = (0.37 + k as f64 * 0.91 - 3.0, 0.11 + k as f64 * 0.53 - 2.0);
                [l * (s + strain * t), l * t]
            })
            .collect();
        let state = State {
            positions: positions.clone(),
            diameters: vec![1.0, 1.0, 1.0, 1.0, 1.4, 1.4, 1.4, 1.4],
            charges: vec![1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0],
            cell: LeesEdwardsBox::new(l, strain),
            field: [0.0, 0.0],
            params: PotentialParams::default(),
        };
        let reduced = strain - strain.round();
        let text = format_data(&state, reduced);
        let xy = reduced * l;
        assert!(text.contains(&format!("{xy:e} 0 0 xy xz yz")));
        let atoms: Vec<Vec<f64>> = text
            .split("Atoms # hybrid\n\n")
            .nth(1)
            .unwrap()
            .lines()
            .map(|line| line.split_whitespace().map(|v| v.parse().unwrap()).collect())
            .collect();
        assert_eq!(atoms.len(), 8);
        for (k, a) in atoms.iter().enumerate() {
            assert_eq!(a[0] as usize, k + 1);
            assert_eq!(a[1] as usize, lammps_type(state.species(k), state.charges[k]));
            let (x, y, ix, iy) = (a[2], a[3], a[8], a[9]);
            assert_eq!(a[10], 0.0);
            assert!((0.0..l).contains(&y) && (0.0..l).contains(&(x - xy * y / l)), "atom {k}: ({x}, {y})");
            let unwrapped = [x + ix * l + iy * xy, y + iy * l];
            for c in 0..2 {
                assert!(
                    (unwrapped[c] - positions[k][c]).abs() < 1e-12 * l,
                    "atom {k}: {unwrapped:?} vs {:?}",
                    positions[k]
                );
            }
            // Mass 1: ρ (π/6) d³.
            assert!((a[6] * std::f64::consts::PI / 6.0 * a[5].powi(3) - 1.0).abs() < 1e-15);
        }
    }

    #[test]
    fn types_are_species_times_charge_sign() {
        assert_eq!(lammps_type(Species::A, 1.0), 1);
        assert_eq!(lammps_type(Species::A, -1.0), 2);
        assert_eq!(lammps_type(Species::B, 1.0), 3);
        assert_eq!(lammps_type(Species::B, -1.0), 4);
    }
}

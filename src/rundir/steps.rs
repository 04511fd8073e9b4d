//! `steps.csv`: one row per step of a ramp (docs/run-directories.md, "Run directories"). The columns are
//! defined once, in the `step_columns!` list below: the row type [`StepRow`], the columns
//! [`StepColumn`] the figures and tables refer to, the header [`STEP_COLUMNS`] the protocols
//! write and the reader checks, how a row is formatted and how it is parsed all follow from it. Adding a column means adding it to that list (and saying
//! in `StepRow::new` what it holds).
//!
//! - Floats are written with Rust's shortest round-trip representation (`{:?}`), integers in
//!   decimal, the event flag as 0 or 1; step 0 is the input state.
//! - The reader takes a header that names every column (in any order; extra columns are
//!   ignored), then rows of as many cells; blank lines are skipped. Errors name the file, the
//!   line and the column.
//! - The writer keeps the length, line count and FNV-1a 64 of the file as it appends
//!   (`StepsFile`): the checkpoint records them, and a resume restores the file to exactly
//!   those bytes or refuses (`StepsFile::restore`).

use crate::branch::Point;
use crate::control::Control;
use crate::observables::polarization;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::hash::Hasher;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The file name.
pub(crate) const STEPS_FILE: &str = "steps.csv";

/// A cell type of `steps.csv`: how it is written and read.
trait Cell: Sized {
    /// Append the cell's text.
    fn write(&self, out: &mut String);
    /// Read a cell; the error says what the text is not.
    fn parse(text: &str) -> std::result::Result<Self, String>;
    /// The value as a number (for plotting by column name).
    fn to_f64(&self) -> f64;
}

impl Cell for f64 {
    fn write(&self, out: &mut String) {
        use std::fmt::Write as _;
        write!(out, "{self:?}").expect("writing to a String");
    }
    fn parse(text: &str) -> std::result::Result<Self, String> {
        text.parse().map_err(|_| format!("'{text}' is not a number"))
    }
    fn to_f64(&self) -> f64 {
        *self
    }
}

impl Cell for usize {
    fn write(&self, out: &mut String) {
        use std::fmt::Write as _;
        write!(out, "{self}").expect("writing to a String");
    }
    fn parse(text: &str) -> std::result::Result<Self, String> {
        text.parse().map_err(|_| format!("'{text}' is not a whole number"))
    }
    fn to_f64(&self) -> f64 {
        *self as f64
    }
}

impl Cell for bool {
    fn write(&self, out: &mut String) {
        out.push(if *self { '1' } else { '0' });
    }
    fn parse(text: &str) -> std::result::Result<Self, String> {
        match text {
            "0" => Ok(false),
            "1" => Ok(true),
            _ => Err(format!("'{text}' is not 0 or 1")),
        }
    }
    fn to_f64(&self) -> f64 {
        f64::from(u8::from(*self))
    }
}

/// Defines [`StepRow`], [`StepColumn`], [`STEP_COLUMNS`], the row's formatting, parsing and
/// lookup by column from one list of `Variant name: type` (types: `f64`, `usize`, `bool`).
macro_rules! step_columns {
    ($( $(#[doc = $doc:literal])* $variant:ident $name:ident : $ty:ty ),+ $(,)?) => {
        /// One row of `steps.csv`: the state after a step, relaxed.
        #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
        pub struct StepRow {
            $( $(#[doc = $doc])* pub $name: $ty, )+
        }

        /// A column of `steps.csv`: the figures and tables refer to the file's columns by these,
        /// never by their names as strings.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum StepColumn {
            $( $(#[doc = $doc])* $variant, )+
        }

        /// The columns of `steps.csv`, in the order they are written.
        pub const STEP_COLUMNS: &[&str] = &[$( stringify!($name) ),+];

        impl StepColumn {
            /// Every column, in the order they are written ([`STEP_COLUMNS`] names them).
            pub const ALL: &'static [StepColumn] = &[$( StepColumn::$variant ),+];

            /// The column's name in the header of `steps.csv`.
            pub fn name(self) -> &'static str {
                match self {
                    $( StepColumn::$variant => stringify!($name), )+
                }
            }
        }

        impl StepRow {
            /// The value of `column` as a number.
            pub(crate) fn get(&self, column: StepColumn) -> f64 {
                match column {
                    $( StepColumn::$variant => Cell::to_f64(&self.$name), )+
                }
            }

            /// The row as a line of `steps.csv` (with its newline).
            pub(crate) fn to_line(&self) -> String {
                let mut line = String::new();
                $(
                    Cell::write(&self.$name, &mut line);
                    line.push(',');
                )+
                line.pop();
                line.push('\n');
                line
            }

            /// The value of the column `name` as a number; `None` for a name that is not a
            /// column.
            pub fn value(&self, name: &str) -> Option<f64> {
                match name {
                    $( stringify!($name) => Some(Cell::to_f64(&self.$name)), )+
                    _ => None,
                }
            }

            /// Parse a row from its cells; `at[k]` is the index in `cells` of column k of
            /// [`STEP_COLUMNS`]. The error names the column.
            fn parse(cells: &[&str], at: &[usize]) -> std::result::Result<StepRow, String> {
                let mut cells = at.iter().map(|&k| cells[k]);
                // Struct fields are evaluated in the order written: the columns' order.
                Ok(StepRow {
                    $( $name: {
                        let cell = cells.next().expect("one cell per column");
                        <$ty as Cell>::parse(cell).map_err(|e| format!("column '{}': {e}", stringify!($name)))?
                    }, )+
                })
            }
        }
    };
}

step_columns! {
    /// Step index (0: the input state, relaxed).
    Step step: usize,
    /// γ^xy.
    StrainXy strain_xy: f64,
    /// E^x [q/d²].
    FieldX field_x: f64,
    /// E^y [q/d²].
    FieldY field_y: f64,
    /// U_elas + U_elec + U_field [q²/d].
    EnergyTotal energy_total: f64,
    /// U_elas [q²/d].
    EnergyElastic energy_elastic: f64,
    /// U_elec [q²/d].
    EnergyElectrostatic energy_electrostatic: f64,
    /// U_field = −E · P [q²/d].
    EnergyField energy_field: f64,
    /// σ^xx [q²/d³].
    StressXx stress_xx: f64,
    /// σ^xy [q²/d³].
    StressXy stress_xy: f64,
    /// σ^yy [q²/d³].
    StressYy stress_yy: f64,
    /// p = −(σ^xx + σ^yy)/2 [q²/d³].
    Pressure pressure: f64,
    /// P^x [q/d].
    PolarizationX polarization_x: f64,
    /// P^y [q/d].
    PolarizationY polarization_y: f64,
    /// max_i |F_i| [q²/d²].
    MaxForce max_force: f64,
    /// λ_min of the Hessian on the translation complement [q²/d³].
    LambdaMin lambda_min: f64,
    /// Iterations of the step's relaxation.
    Iterations iterations: usize,
    /// Whether the step ends at a plastic event.
    Event event: bool,
}

impl StepRow {
    /// The row of step `step` ending at the relaxed point `p`.
    pub(crate) fn new(step: usize, p: &Point, event: bool) -> StepRow {
        let ev = &p.evaluation;
        let s = ev.stress();
        let pol = polarization(&p.state);
        StepRow {
            step,
            strain_xy: p.state.cell.strain_xy,
            field_x: p.state.field[0],
            field_y: p.state.field[1],
            energy_total: ev.energy_total(),
            energy_elastic: ev.energy_elastic,
            energy_electrostatic: ev.energy_electrostatic,
            energy_field: ev.energy_field,
            stress_xx: s[0],
            stress_xy: s[1],
            stress_yy: s[2],
            pressure: ev.pressure(),
            polarization_x: pol[0],
            polarization_y: pol[1],
            max_force: ev.max_force(),
            lambda_min: p.lambda_min,
            iterations: p.iterations,
            event,
        }
    }
}

/// The header line of `steps.csv` (with its newline).
pub(crate) fn header_line() -> String {
    STEP_COLUMNS.join(",") + "\n"
}

// ---------------------------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------------------------

/// What a figure of `steps.csv` plots: a column, or a quantity derived from columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepQuantity {
    /// A column as it is.
    Column(StepColumn),
    /// U_elas + U_elec [q²/d], the energy the paper plots.
    EnergyPair,
    /// |P| = sqrt((P^x)² + (P^y)²) [q/d].
    PolarizationMagnitude,
}

impl StepColumn {
    /// The column of a control parameter's value (γ^xy, E^x, E^y).
    pub(crate) fn of_control(control: Control) -> StepColumn {
        match control {
            Control::StrainXy => StepColumn::StrainXy,
            Control::FieldX => StepColumn::FieldX,
            Control::FieldY => StepColumn::FieldY,
        }
    }
}

/// The rows of a `steps.csv`, with the file they came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Steps {
    path: PathBuf,
    rows: Vec<StepRow>,
}

impl Steps {
    /// The file the table was read from (used in messages).
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// The rows, in file order.
    pub fn rows(&self) -> &[StepRow] {
        &self.rows
    }

    /// Number of rows (steps).
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// True when the table has no rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The values of `column`, one per row.
    pub fn column(&self, column: StepColumn) -> Vec<f64> {
        self.rows.iter().map(|r| r.get(column)).collect()
    }

    /// The values of a column or of a quantity derived from columns, one per row.
    pub fn values(&self, quantity: StepQuantity) -> Vec<f64> {
        let value = |r: &StepRow| match quantity {
            StepQuantity::Column(c) => r.get(c),
            StepQuantity::EnergyPair => r.energy_elastic + r.energy_electrostatic,
            StepQuantity::PolarizationMagnitude => r.polarization_x.hypot(r.polarization_y),
        };
        self.rows.iter().map(value).collect()
    }

    /// The indices of the rows whose `event` column is 1 (the steps that end at a plastic event).
    pub fn event_rows(&self) -> Vec<usize> {
        self.rows.iter().enumerate().filter(|(_, r)| r.event).map(|(i, _)| i).collect()
    }

    /// A table holding only the rows `i` for which `keep(i)` is true.
    pub(crate) fn select_rows(&self, keep: impl Fn(usize) -> bool) -> Steps {
        let rows = self.rows.iter().enumerate().filter(|(i, _)| keep(*i)).map(|(_, r)| *r).collect();
        Steps { path: self.path.clone(), rows }
    }
}

/// Read `steps.csv` (see `parse_steps`).
///
/// Errors: [`Error::Io`] if the file cannot be read; [`Error::Input`] (file and line) for a
/// malformed table.
pub fn read_steps(path: &Path) -> Result<Steps> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_steps(&text, path)
}

/// The events flagged in the complete rows of a run's `steps.csv` (every detected event,
/// analysed or not).
pub(crate) fn detected_events(path: &Path) -> Result<usize> {
    Ok(read_complete_steps(path)?.0.event_rows().len())
}

/// " (M analysed)" where fewer than the `detected` events were analysed, else nothing: the
/// wording of progress lines and summaries.
pub(crate) fn analysed_note(detected: usize, analysed: usize) -> String {
    if analysed == detected {
        String::new()
    } else {
        format!(" ({analysed} analysed)")
    }
}

/// Read `steps.csv` as a reader beside a running ramp sees it: a last line without its newline
/// (a row being written) is left out, and its line number returned; any other fault is an
/// error as in [`parse_steps`].
pub(crate) fn read_complete_steps(path: &Path) -> Result<(Steps, Option<usize>)> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut torn_line = None;
    let mut complete = text.as_str();
    if !text.is_empty() && !text.ends_with('\n') {
        let cut = text.rfind('\n').map_or(0, |i| i + 1);
        // The header itself is never left out: a file of one unterminated line is read as it is.
        if cut > 0 && !text[cut..].trim().is_empty() {
            torn_line = Some(text[..cut].matches('\n').count() + 1);
            complete = &text[..cut];
        }
    }
    Ok((parse_steps(complete, path)?, torn_line))
}

/// Parse the text of a `steps.csv`: a header of comma-separated names that includes every
/// name of [`STEP_COLUMNS`] (order is free, extra columns are ignored), then rows of as many
/// cells. Blank lines are skipped. `path` is used in messages only.
///
/// Errors: [`Error::Input`] naming the file (and the line) for an empty file, a missing or
/// repeated column, a short or long row, or a cell that is not of its column's type.
pub(crate) fn parse_steps(text: &str, path: &Path) -> Result<Steps> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((header_index, header)) = lines.next() else {
        return Err(Error::in_file(
            path,
            "empty file: expected a header line with the columns ".to_string() + &STEP_COLUMNS.join(","),
        ));
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    for (k, name) in names.iter().enumerate() {
        if names[..k].contains(name) {
            return Err(Error::at_line(path, header_index + 1, format!("column '{name}' appears twice in the header")));
        }
    }
    let mut at = Vec::with_capacity(STEP_COLUMNS.len());
    for required in STEP_COLUMNS {
        match names.iter().position(|n| n == required) {
            Some(k) => at.push(k),
            None => {
                return Err(Error::at_line(
                    path,
                    header_index + 1,
                    format!(
                        "missing column '{required}' in the header (expected the columns {})",
                        STEP_COLUMNS.join(",")
                    ),
                ))
            }
        }
    }
    let mut rows = Vec::new();
    for (index, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != names.len() {
            return Err(Error::at_line(
                path,
                index + 1,
                format!("{} values on this row, the header names {} columns", cells.len(), names.len()),
            ));
        }
        rows.push(StepRow::parse(&cells, &at).map_err(|m| Error::at_line(path, index + 1, m))?);
    }
    Ok(Steps { path: path.to_path_buf(), rows })
}

// ---------------------------------------------------------------------------------------------
// Writing, and restoring on resume
// ---------------------------------------------------------------------------------------------

/// What a checkpoint records of `steps.csv`: its lines (header included), its length in bytes
/// and its FNV-1a 64 ([`super::fingerprint`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StepsDescription {
    /// Lines, the header included.
    pub lines: usize,
    /// Length in bytes.
    pub bytes: u64,
    /// FNV-1a 64 as 16 hex digits.
    pub fnv1a64: String,
}

/// `steps.csv` open for appending, with a running description of what it holds.
pub(crate) struct StepsFile {
    path: PathBuf,
    file: std::fs::File,
    hash: fnv::FnvHasher,
    bytes: u64,
    lines: usize,
}

impl StepsFile {
    /// Write a new `steps.csv` in `dir` (atomically): the header and the row of step 0.
    pub(crate) fn create(dir: &Path, first: &StepRow) -> Result<StepsFile> {
        let path = dir.join(STEPS_FILE);
        let text = header_line() + &first.to_line();
        crate::io::write_text(&path, &text)?;
        let mut hash = fnv::FnvHasher::default();
        hash.write(text.as_bytes());
        Self::open(path, hash, text.len() as u64, 2)
    }

    fn open(path: PathBuf, hash: fnv::FnvHasher, bytes: u64, lines: usize) -> Result<StepsFile> {
        let file = std::fs::OpenOptions::new().append(true).open(&path).map_err(|e| Error::io(&path, e))?;
        Ok(StepsFile { path, file, hash, bytes, lines })
    }

    /// Append a row and flush it.
    pub(crate) fn append(&mut self, row: &StepRow) -> Result<()> {
        let line = row.to_line();
        self.file.write_all(line.as_bytes()).map_err(|e| Error::io(&self.path, e))?;
        self.file.flush().map_err(|e| Error::io(&self.path, e))?;
        self.hash.write(line.as_bytes());
        self.bytes += line.len() as u64;
        self.lines += 1;
        Ok(())
    }

    /// What the file holds now.
    pub(crate) fn description(&self) -> StepsDescription {
        StepsDescription { lines: self.lines, bytes: self.bytes, fnv1a64: super::fingerprint(&self.hash) }
    }

    /// Bring `steps.csv` of `dir` back to exactly the bytes `covered` describes (rows appended
    /// after it are dropped), or refuse, saying what is inconsistent; `step` is the checkpoint's
    /// step (for messages). Returns the file open for appending.
    pub(crate) fn restore(dir: &Path, covered: &StepsDescription, step: usize) -> Result<StepsFile> {
        let path = dir.join(STEPS_FILE);
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let (hash, lines) = covered.check(&path, &bytes, step)?;
        let n = covered.bytes as usize;
        if bytes.len() > n {
            crate::io::write_atomically(&path, &bytes[..n])?;
        }
        Self::open(path, hash, n as u64, lines)
    }
}

impl StepsDescription {
    /// Whether `bytes`, the contents of the `steps.csv` at `path`, begin with what this
    /// description covers (rows appended after it are allowed); else the refusal, saying what
    /// is inconsistent (`step` is the checkpoint's, for messages). Returns the hash and line
    /// count of the covered part.
    pub(crate) fn check(&self, path: &Path, bytes: &[u8], step: usize) -> Result<(fnv::FnvHasher, usize)> {
        let covered = self;
        let n = covered.bytes as usize;
        if bytes.len() < n {
            return Err(Error::in_file(
                path,
                format!(
                    "{} bytes, but the checkpoint (step {step}) covers {n} bytes in {} lines: rows were lost; the run \
                     cannot be resumed (start it afresh with --force)",
                    bytes.len(),
                    covered.lines
                ),
            ));
        }
        let mut hash = fnv::FnvHasher::default();
        hash.write(&bytes[..n]);
        let lines = bytes[..n].iter().filter(|&&b| b == b'\n').count();
        if super::fingerprint(&hash) != covered.fnv1a64 || lines != covered.lines || !bytes[..n].ends_with(b"\n") {
            return Err(Error::in_file(
                path,
                format!(
                    "its first {n} bytes ({lines} lines) differ from what the checkpoint recorded at step {step} \
                     ({} lines, FNV-1a {}): the file was changed; the run cannot be resumed (start it afresh with \
                     --force)",
                    covered.lines, covered.fnv1a64
                ),
            ));
        }
        Ok((hash, lines))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row() -> StepRow {
        StepRow {
            step: 7,
            strain_xy: 7e-4,
            field_x: 0.1 + 0.2,
            field_y: -0.0,
            energy_total: -1234.5678901234567,
            energy_elastic: 1e-300,
            energy_electrostatic: -f64::MAX,
            energy_field: 1.0 / 3.0,
            stress_xx: f64::NAN,
            stress_xy: 2.5e-17,
            stress_yy: -1e21,
            pressure: 123456789.0,
            polarization_x: f64::INFINITY,
            polarization_y: 5e-324,
            max_force: 9.99e-11,
            lambda_min: 0.031,
            iterations: 12345,
            event: true,
        }
    }

    #[test]
    fn a_row_written_and_read_back_is_the_same_row() {
        let r = row();
        let text = header_line() + &r.to_line() + &StepRow { event: false, step: 8, ..r }.to_line();
        let steps = parse_steps(&text, Path::new("steps.csv")).unwrap();
        assert_eq!(steps.len(), 2);
        for (back, step, event) in [(&steps.rows()[0], 7, true), (&steps.rows()[1], 8, false)] {
            assert_eq!((back.step, back.event), (step, event));
            // Bit for bit (NaN included), and the same text again.
            for name in STEP_COLUMNS {
                assert_eq!(
                    back.value(name).unwrap().to_bits(),
                    StepRow { step, event, ..r }.value(name).unwrap().to_bits(),
                    "{name}"
                );
            }
            assert_eq!(back.to_line(), StepRow { step, event, ..r }.to_line());
        }
        assert_eq!(steps.event_rows(), vec![0]);
    }

    #[test]
    fn the_header_is_the_column_list_of_the_readme() {
        // docs/run-directories.md documents the header users parse; the writer's header and
        // the reader's required columns are both STEP_COLUMNS.
        let readme = include_str!("../../docs/run-directories.md");
        let documented = readme
            .lines()
            .find_map(|l| l.strip_prefix("- `steps.csv`, header `"))
            .and_then(|rest| rest.split('`').next())
            .expect("docs/run-directories.md documents the steps.csv header");
        assert_eq!(header_line().trim_end(), documented);
        // A header with the columns in another order and an extra one is read by name.
        let r = row();
        let mut names: Vec<&str> = STEP_COLUMNS.iter().rev().copied().collect();
        names.insert(3, "extra");
        let mut cells: Vec<String> = r.to_line().trim_end().split(',').rev().map(str::to_string).collect();
        cells.insert(3, "42".into());
        let text = format!("{}\n{}\n", names.join(","), cells.join(","));
        let back = parse_steps(&text, Path::new("s.csv")).unwrap();
        assert_eq!(back.rows()[0].to_line(), r.to_line());
    }

    #[test]
    fn bad_cells_name_the_line_and_the_column() {
        let text = header_line() + &row().to_line();
        for (from, to, needle) in [
            (",12345,", ",12.5,", "column 'iterations': '12.5' is not a whole number"),
            (",1\n", ",2\n", "column 'event': '2' is not 0 or 1"),
        ] {
            let e = parse_steps(&text.replacen(from, to, 1), Path::new("s.csv")).unwrap_err().to_string();
            assert!(e.contains("s.csv:2") && e.contains(needle), "{e}");
        }
        let e = parse_steps(&text.replacen(",0.031,", ",x,", 1), Path::new("s.csv")).unwrap_err().to_string();
        assert!(e.contains("s.csv:2") && e.contains("column 'lambda_min': 'x' is not a number"), "{e}");
    }
}

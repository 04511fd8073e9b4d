//! Extended XYZ configurations (MODEL.md, "Configuration files: extended XYZ"), in the dialect
//! that OVITO reads as it is:
//!
//! ```text
//! 1000
//! Lattice="L 0.0 0.0 γL L 0.0 0.0 0.0 1.0" Properties=species:S:1:pos:R:3:Z:I:1:diameter:R:1:radius:R:1:charge:R:1 pbc="T T F" strain_xy=γ field="Ex Ey" kn=20000.0 alpha=0.1 rc=12.5
//! A 12.345 6.789 0.0 1 1.0 0.5 1.0
//! ...
//! ```
//!
//! `Z` (1 for A, 2 for B) lets ASE build its Atoms (it refuses A and B as chemical symbols),
//! and `radius` (d/2) is the property OVITO draws the disks with (it does not know `diameter`).
//! Both are written and, where present, checked against `species` and `diameter` on input;
//! files without them (the layout before they were added) read as before.
//!
//! The reader also takes what ASE writes (`ase.io.write` of an Atoms of the model, e.g. one
//! that `chargran.ase.read` made): species H and He for A and B (ASE's symbols of `Z` = 1 and
//! 2), the charges in ASE's `initial_charges` column where there is no `charge` column (where
//! both are, they must agree), the diameters from `radius` where there is no `diameter` column
//! and else from the species, the calculator's results (`energy`, `stress` keys, a `forces`
//! column) and other columns ignored, quotes escaped as `\"` inside quoted values, and, in that
//! layout, the strain γ = b_x / L of the Lattice where `strain_xy` is absent. ASE's
//! `%16.8f` columns hold positions to 1e-8; the Lattice and the info keys are exact. Where such
//! a file lacks the field or the potential's parameters (ASE writes `atoms.info`, not a
//! calculator's parameters), the message says which `atoms.info` keys to set.
//!
//! Line 1 holds N, line 2 the info line (key=value pairs, values optionally double-quoted),
//! and particle k (0-based) sits on line k + 3. Numbers are written with Rust's `{:?}` format,
//! the shortest decimal string that round-trips an f64 exactly, so format → parse is
//! bit-exact.
//!
//! The reader refuses, with the file and line, every fault it can see: a malformed layout, bad
//! numbers (NaN and infinities included), species and diameters that disagree, a composition
//! that is not the model's (MODEL.md, "Units and particles"), a Lattice that disagrees with
//! `strain_xy`, an interaction range that the box cannot hold (MODEL.md, "Box"), and
//! coincident particles.

use std::fmt::Write as _;
use std::path::Path;

use crate::geometry::LeesEdwardsBox;
use crate::neighbor::{CellGrid, DEFAULT_SKIN};
use crate::potential::PairPotential;
use crate::state::{Place, PotentialParams, Species, State, StateFault};
use crate::{Error, Result};

/// The Properties that [`format_extxyz`] writes (and the layout the reader expects by default).
const PROPERTIES: &str = "species:S:1:pos:R:3:Z:I:1:diameter:R:1:radius:R:1:charge:R:1";

/// An example info line, quoted in messages about a missing or malformed key: the fixed keys,
/// then the potential's parameters at their defaults.
fn example_info() -> String {
    let mut s = String::from("Lattice=\"L 0.0 0.0 γL L 0.0 0.0 0.0 1.0\" Properties=");
    s.push_str(PROPERTIES);
    s.push_str(" pbc=\"T T F\" strain_xy=0.0 field=\"0.0 0.0\"");
    for (key, v) in PotentialParams::default().keyed() {
        let _ = write!(s, " {key}={v:?}");
    }
    s
}

/// Info keys that every file must carry (MODEL.md): the box, the columns, the strain and the
/// field, then every parameter of the potential ([`PotentialParams::PARAMETERS`]).
fn required_keys() -> impl Iterator<Item = &'static str> {
    ["Lattice", "Properties", "strain_xy", "field"].into_iter().chain(PotentialParams::PARAMETERS.iter().map(|p| p.key))
}

/// Two particles closer than this (minimum image) [d] are reported as coincident.
const COINCIDENCE_DISTANCE: f64 = 1e-8;

/// Relative tolerance (of L) on the Lattice vectors against (L, 0, 0) and (γL, L, 0).
const LATTICE_RTOL: f64 = 1e-12;

/// The 1-based line number of particle `k` (0-based): line 1 is the count, line 2 the info line.
fn particle_line(k: usize) -> usize {
    k + 3
}

/// Read an extended XYZ configuration from `path` and validate it (see [`parse_extxyz`]).
///
/// A missing or unreadable file gives [`Error::Io`] (its Display says "no such file" for a
/// missing one); a file that is not UTF-8 text, or any fault in its content, gives
/// [`Error::Input`] with the path and, where one line is at fault, its number.
pub fn read_extxyz(path: &Path) -> Result<State> {
    let text = read_text(path)?;
    parse_extxyz(&text, path)
}

/// Largest configuration file read [bytes]: 10⁷ particles at ~100 bytes a row.
const MAX_FILE_BYTES: usize = 1 << 30;

/// Text read from the start of a file before it is judged text or not [bytes].
const SNIFF_BYTES: usize = 1 << 20;

/// Read a text file in chunks, refusing early what cannot be a configuration: a NUL byte or
/// invalid UTF-8 within the first MiB (`/dev/urandom`, a binary file), or more than 1 GiB
/// (`/dev/zero`, which would otherwise be read until memory runs out).
fn read_text(path: &Path) -> Result<String> {
    use std::io::Read;
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::new();
    let mut chunk = vec![0u8; 1 << 16];
    let not_text = |bytes: &[u8], at: usize, what: &str| {
        let line = 1 + bytes[..at].iter().filter(|&&b| b == b'\n').count();
        Error::at_line(
            path,
            line,
            format!("line {line} holds {what} (byte {at}): this is binary data, not an extended XYZ text file"),
        )
    };
    loop {
        let n = match file.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(Error::io(path, e)),
        };
        let start = bytes.len();
        bytes.extend_from_slice(&chunk[..n]);
        if let Some(k) = chunk[..n].iter().position(|&b| b == 0) {
            return Err(not_text(&bytes, start + k, "a NUL byte"));
        }
        if bytes.len() <= SNIFF_BYTES {
            if let Err(e) = std::str::from_utf8(&bytes) {
                // error_len() is None for a character cut by the chunk's end.
                if e.error_len().is_some() {
                    return Err(not_text(&bytes, e.valid_up_to(), "invalid UTF-8"));
                }
            }
        }
        if bytes.len() > MAX_FILE_BYTES {
            return Err(Error::in_file(
                path,
                format!("larger than {} MiB: not a configuration file of this program", MAX_FILE_BYTES >> 20),
            ));
        }
    }
    String::from_utf8(bytes).map_err(|e| {
        Error::in_file(
            path,
            format!(
                "not UTF-8 text (invalid byte at offset {}): expected an extended XYZ text file",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

/// Parse and validate the text of an extended XYZ configuration; `path` is used only in
/// messages.
///
/// Properties are parsed generically (name:type:columns triples) and the columns located by
/// name: `species` (S:1: A or B, or ASE's H or He) and `pos` (R:3 or R:2) are required, the
/// charges in `charge` (R:1) or ASE's `initial_charges` (R:1); `diameter` (R:1), `Z` (I:1) and
/// `radius` (R:1) are optional and, where present, must agree with `species` and each other
/// (the diameter is `diameter`, else 2 × `radius`, else the species'); other columns are
/// ignored. Required info keys: `Lattice`, `Properties`, `strain_xy`, `field` (two numbers),
/// and the potential's parameters (`kn`, `alpha`, `rc`: [`PotentialParams::PARAMETERS`]);
/// `pbc` is optional, and so is `strain_xy` in ASE's layout (Properties declares
/// `initial_charges`), where γ is then the Lattice's b_x / L. The Lattice must be the square
/// Lees–Edwards cell a = (L, 0, 0), b = (γL, L, 0) with γ = `strain_xy`, and the state must
/// pass [`validate_state`]: the model (MODEL.md, "Units and particles": N a multiple of 4,
/// species A with diameter 1.0 and B with 1.4 in a 50:50 ratio, charges ±1, neutral within each
/// size class; values in their ranges), the potential's cutoff plus the neighbour skin below
/// L/2 (MODEL.md, "Box"), and no two particles coinciding (minimum-image distance below 1e-8).
/// A fault is reported on its line: a particle's on the particle's, the box's, strain's, field's
/// and parameters' on the info line. Never panics.
pub fn parse_extxyz(text: &str, path: &Path) -> Result<State> {
    // A UTF-8 byte-order mark (written by some Windows editors) is not part of line 1.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let lines: Vec<&str> = text.lines().collect();
    if let Some(k) = lines.iter().position(|l| l.contains('\0')) {
        return Err(Error::at_line(
            path,
            k + 1,
            format!("line {} holds a NUL byte: this is binary data, not an extended XYZ text file", k + 1),
        ));
    }

    // Line 1: the number of particles.
    let n = parse_count(&lines, path)?;

    // Line 2: the info line.
    let Some(info_line) = lines.get(1) else {
        return Err(Error::in_file(
            path,
            format!("the file ends after line 1: expected the info line on line 2, e.g. {}", example_info()),
        ));
    };
    let info = Info::parse(info_line).map_err(|m| Error::at_line(path, 2, m))?;
    let header = Header::from_info(&info).map_err(|m| Error::at_line(path, 2, m))?;

    // The particle rows: exactly n of them on lines 3..n+2; blank lines at the end are fine.
    check_row_count(&lines, n, path)?;
    let mut positions = Vec::with_capacity(n);
    let mut diameters = Vec::with_capacity(n);
    let mut charges = Vec::with_capacity(n);
    for k in 0..n {
        let line_no = particle_line(k);
        let line = lines.get(line_no - 1).copied().unwrap_or("");
        let row = parse_row(line, k, n, &header.columns).map_err(|m| Error::at_line(path, line_no, m))?;
        positions.push(row.position);
        diameters.push(row.diameter);
        charges.push(row.charge);
    }

    let state = State {
        positions,
        diameters,
        charges,
        cell: LeesEdwardsBox::new(header.length, header.strain_xy),
        field: header.field,
        params: header.params,
    };
    validate_state(&state).map_err(|fault| locate(path, fault))?;
    Ok(state)
}

/// Every check a state read from a file passes: [`State::validate`] (the model), then what the
/// neighbour machinery needs: the interaction range, neighbour skin included, below L/2
/// (MODEL.md, "Box") and no two particles closer than 1e-8 (minimum image). A state built
/// another way (the Python bindings' `State` from arrays) passes the same.
pub fn validate_state(state: &State) -> std::result::Result<(), StateFault> {
    state.validate()?;
    let cutoff = PairPotential::cutoff_of(&state.params);
    let range = cutoff + DEFAULT_SKIN;
    if state.cell.check_range(range).is_err() {
        let l = state.cell.length;
        let message = format!(
            "interaction range too large for the box: cutoff {cutoff:?} + neighbour skin {DEFAULT_SKIN:?} = \
             {range:?} is not below L/2 = {:?} (L = {l:?}), so the minimum image would be ambiguous; use a larger \
             box (more particles) or a smaller rc",
            0.5 * l
        );
        return Err(StateFault { place: Place::Range, message });
    }
    if let Some((i, j, r)) = find_coincident(&state.positions, &state.cell, COINCIDENCE_DISTANCE) {
        let message = format!(
            "coincide: their minimum-image distance {r:?} is below {COINCIDENCE_DISTANCE:e}; every disk needs its \
             own position"
        );
        return Err(StateFault { place: Place::Pair(i, j), message });
    }
    Ok(())
}

/// A state's fault as an input error about the file: on the line of the particle, the info
/// line for the box, strain, field and parameters (named by their keys), line 1 for the count,
/// the file as a whole for the composition and the range.
fn locate(path: &Path, fault: StateFault) -> Error {
    let StateFault { place, message } = fault;
    let row = |k: usize, column: &str| Error::at_line(path, particle_line(k), format!("column {column}: {message}"));
    match place {
        Place::Position { particle, axis } => row(particle, ["'pos' (x)", "'pos' (y)"][axis.min(1)]),
        Place::Diameter(k) => row(k, "'diameter'"),
        Place::Charge(k) => row(k, "'charge'"),
        Place::Pair(i, j) => {
            let (li, lj) = (particle_line(i), particle_line(j));
            Error::at_line(path, li, format!("particles on lines {li} and {lj} {message}"))
        }
        Place::Count => Error::at_line(path, 1, message),
        Place::Strain => Error::at_line(path, 2, format!("key 'strain_xy': {message}")),
        Place::Field => Error::at_line(path, 2, format!("key 'field': {message}")),
        Place::BoxLength => Error::at_line(path, 2, format!("key 'Lattice': {message}")),
        Place::Parameters => Error::at_line(path, 2, message),
        Place::Lengths | Place::Composition | Place::Range => Error::in_file(path, message),
    }
}

/// Format a state as extended XYZ text (MODEL.md), every float with `{:?}` so that
/// [`parse_extxyz`] gives back the identical state, bit for bit.
///
/// The Lattice is "L 0.0 0.0 γL L 0.0 0.0 0.0 1.0"; positions are written as tracked, with
/// z = 0. A diameter that is neither 1.0 nor 1.4 (not a valid state) gets the species label "?",
/// which the reader refuses.
pub fn format_extxyz(state: &State) -> String {
    let l = state.cell.length;
    let g = state.cell.strain_xy;
    let mut s = String::with_capacity(64 * (state.n() + 4));
    // Writing to a String cannot fail.
    let _ = writeln!(s, "{}", state.n());
    let _ = write!(
        s,
        "Lattice=\"{l:?} 0.0 0.0 {:?} {l:?} 0.0 0.0 0.0 1.0\" Properties={PROPERTIES} pbc=\"T T F\" \
         strain_xy={g:?} field=\"{:?} {:?}\"",
        g * l,
        state.field[0],
        state.field[1],
    );
    for (key, v) in state.params.keyed() {
        let _ = write!(s, " {key}={v:?}");
    }
    s.push('\n');
    for i in 0..state.n() {
        let pos = state.positions[i];
        let d = state.diameters.get(i).copied().unwrap_or(f64::NAN);
        let q = state.charges.get(i).copied().unwrap_or(f64::NAN);
        let species = Species::from_diameter(d);
        let label = species.map(Species::label).unwrap_or("?");
        let z = species.map(Species::atomic_number).unwrap_or(0);
        // d/2 is exact in binary, so the reader can demand radius = diameter/2 exactly.
        let _ = writeln!(s, "{label} {:?} {:?} 0.0 {z} {d:?} {:?} {q:?}", pos[0], pos[1], 0.5 * d);
    }
    s
}

/// Write a state to `path` as extended XYZ ([`format_extxyz`]): into a temporary file in the
/// same directory, then renamed over `path`, so that a crash never leaves a half-written file.
pub fn write_extxyz(path: &Path, state: &State) -> Result<()> {
    super::write_atomically(path, format_extxyz(state).as_bytes())
}

/// Line 1: a positive integer.
fn parse_count(lines: &[&str], path: &Path) -> Result<usize> {
    if lines.iter().all(|l| l.trim().is_empty()) {
        return Err(Error::in_file(
            path,
            "the file is empty: expected an extended XYZ configuration (line 1: the number of \
             particles; line 2: the info line; then one row per particle)",
        ));
    }
    let first = lines.first().map(|l| l.trim()).unwrap_or("");
    if first.is_empty() {
        return Err(Error::at_line(path, 1, "line 1 is blank: expected the number of particles, a positive integer"));
    }
    match first.parse::<usize>() {
        Ok(0) => Err(Error::at_line(path, 1, "the particle count is 0: expected a positive integer")),
        Ok(n) => Ok(n),
        Err(_) if first.bytes().all(|b| b.is_ascii_digit()) => Err(Error::at_line(
            path,
            1,
            format!(
                "the particle count {first} is too large: it exceeds {} (and the file has only {} lines)",
                usize::MAX,
                lines.len()
            ),
        )),
        Err(_) => Err(Error::at_line(
            path,
            1,
            format!("'{first}' is not a particle count: line 1 must hold the number of particles, a positive integer"),
        )),
    }
}

/// The number of particle rows must be the count on line 1. Blank lines after the last row are
/// allowed; a blank line inside the rows is reported by the row parser.
fn check_row_count(lines: &[&str], n: usize, path: &Path) -> Result<()> {
    let body = lines.get(2..).unwrap_or(&[]);
    // Rows present: up to and including the last non-blank line after the info line.
    let present = body.iter().rposition(|l| !l.trim().is_empty()).map_or(0, |k| k + 1);
    // A blank line among the rows (before the last row) is a fault of its own: counted as a row
    // it would make the count look wrong.
    if let Some(k) = body[..present.min(n)].iter().position(|l| l.trim().is_empty()) {
        return Err(Error::at_line(
            path,
            k + 3,
            format!(
                "line {} is blank, but it lies among the particle rows (line 1 declares {n} particles, on lines \
                 3 to {}): remove the blank line",
                k + 3,
                n as u128 + 2
            ),
        ));
    }
    if present < n {
        let last_line = 2 + present;
        let msg = if present == 0 {
            format!(
                "no particle rows after the info line, but line 1 declares {n} particles (expected rows on lines 3 to {})",
                n as u128 + 2
            )
        } else {
            format!(
                "the particle rows end at line {last_line} after {present} rows, but line 1 declares {n} \
                 particles: expected {n} rows, on lines 3 to {}",
                n as u128 + 2
            )
        };
        return Err(Error::at_line(path, last_line, msg));
    }
    if present > n {
        // The first non-blank line after the n declared rows.
        let extra = body.iter().enumerate().skip(n).find(|(_, l)| !l.trim().is_empty()).map_or(n + 3, |(k, _)| k + 3);
        return Err(Error::at_line(
            path,
            extra,
            format!(
                "extra row: line 1 declares {n} particles, so the rows end at line {}, but the file \
                 goes on; fix the count on line 1 or remove the extra rows",
                n + 2
            ),
        ));
    }
    Ok(())
}

/// The key=value pairs of the info line, in order of appearance.
#[derive(Debug)]
struct Info {
    pairs: Vec<(String, String)>,
}

impl Info {
    /// Split the info line into key=value pairs. Values may be double-quoted (and then contain
    /// spaces); spaces around '=' are allowed; a bare key is a flag with value "T".
    fn parse(line: &str) -> std::result::Result<Info, String> {
        let chars: Vec<char> = line.chars().collect();
        let len = chars.len();
        let is_space = |k: usize| k < len && chars[k].is_whitespace();
        let mut pairs: Vec<(String, String)> = Vec::new();
        let mut i = 0;
        loop {
            while is_space(i) {
                i += 1;
            }
            if i >= len {
                break;
            }
            let start = i;
            while i < len && !chars[i].is_whitespace() && chars[i] != '=' {
                i += 1;
            }
            let key: String = chars[start..i].iter().collect();
            if key.is_empty() {
                return Err(format!(
                    "info line: '=' without a key at character {}: expected key=value pairs, e.g. {}",
                    i + 1,
                    example_info()
                ));
            }
            let mut j = i;
            while is_space(j) {
                j += 1;
            }
            let value: String;
            if j < len && chars[j] == '=' {
                j += 1;
                while is_space(j) {
                    j += 1;
                }
                if j < len && chars[j] == '"' {
                    let vstart = j + 1;
                    // ASE writes a quote inside a quoted value as \" (its JSON values): it
                    // does not close the value.
                    let Some(close) = (vstart..len).find(|&k| chars[k] == '"' && chars[k - 1] != '\\') else {
                        return Err(format!("info line: the quoted value of key '{key}' has no closing '\"'"));
                    };
                    value = chars[vstart..close].iter().collect::<String>().replace("\\\"", "\"");
                    i = close + 1;
                } else {
                    let vstart = j;
                    while j < len && !chars[j].is_whitespace() {
                        j += 1;
                    }
                    value = chars[vstart..j].iter().collect();
                    if value.is_empty() {
                        return Err(format!("info line: key '{key}' has no value after '='"));
                    }
                    i = j;
                }
            } else {
                value = "T".to_string();
            }
            if pairs.iter().any(|(k, _)| *k == key) {
                return Err(format!("info line: key '{key}' appears twice"));
            }
            pairs.push((key, value));
        }
        Ok(Info { pairs })
    }

    /// The value of a key, if present.
    fn get(&self, key: &str) -> Option<&str> {
        self.pairs.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
    }

    /// The value of a required key (presence is checked up front by [`Header::from_info`]).
    fn required(&self, key: &str) -> std::result::Result<&str, String> {
        self.get(key).ok_or_else(|| format!("the info line lacks the required key '{key}'"))
    }

    /// A key holding exactly `count` whitespace-separated finite numbers.
    fn numbers(&self, key: &str, count: usize) -> std::result::Result<Vec<f64>, String> {
        let value = self.required(key)?;
        // ASE writes a tuple or list in atoms.info (field=(Ex, Ey)) as JSON: "_JSON [Ex, Ey]".
        let tokens: Vec<&str> = match value.strip_prefix("_JSON ").map(str::trim) {
            Some(json) if json.starts_with('[') && json.ends_with(']') => {
                json[1..json.len() - 1].split(',').map(str::trim).filter(|t| !t.is_empty()).collect()
            }
            _ => value.split_whitespace().collect(),
        };
        if tokens.len() != count {
            let expected =
                if count == 1 { "one number".to_string() } else { format!("{count} numbers in double quotes") };
            let found = match tokens.len() {
                1 => "1 value".to_string(),
                k => format!("{k} values"),
            };
            return Err(format!("key '{key}' holds {found} ('{value}'): expected {expected}"));
        }
        tokens.iter().map(|t| parse_number(t, &format!("key '{key}'"))).collect()
    }

    /// A key holding one finite number.
    fn number(&self, key: &str) -> std::result::Result<f64, String> {
        Ok(self.numbers(key, 1)?[0])
    }
}

/// Parse one finite number; `what` names the field in the message.
fn parse_number(s: &str, what: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => {
            Err(format!("{what}: '{s}' is not finite (NaN and infinities are not allowed): expected a finite number"))
        }
        Err(_) => Err(format!("{what}: '{s}' is not a number: expected a decimal number such as 1.0 or -2.5e-3")),
    }
}

/// Where the columns sit in a particle row.
#[derive(Debug, Clone)]
struct Columns {
    /// Index of the species column.
    species: usize,
    /// Index of the first position column (x; y follows).
    pos: usize,
    /// Position components: 2 or 3 (z is read and ignored).
    pos_dims: usize,
    /// Index of the `diameter` column, where there is one.
    diameter: Option<usize>,
    /// Index of the `charge` column, where there is one.
    charge: Option<usize>,
    /// Index of ASE's `initial_charges` column, where there is one: the charges of a file that
    /// ASE wrote (its `charge` column holds a calculator's results, where it has one).
    initial_charges: Option<usize>,
    /// Index of the optional `Z` column.
    atomic_number: Option<usize>,
    /// Index of the optional `radius` column.
    radius: Option<usize>,
    /// Total number of columns that Properties declares.
    total: usize,
    /// The Properties value, for messages.
    declared: String,
}

/// One `name:type:columns` entry of Properties.
struct Property<'a> {
    name: &'a str,
    kind: &'a str,
    ncols: usize,
    offset: usize,
}

/// The way out where a file lacks the charges, quoted in the message: what chargran writes, and
/// what an ASE Atoms needs before `ase.io.write`.
const NO_CHARGES_HINT: &str = "ASE's files: 'initial_charges', written where the Atoms carry charges: \
                               atoms.set_initial_charges(q) before ase.io.write";

/// Parse Properties generically: its `name:type:columns` triples, with their offsets in a row.
fn parse_properties(value: &str) -> std::result::Result<(Vec<Property<'_>>, usize), String> {
    let parts: Vec<&str> = value.split(':').collect();
    if value.is_empty() || !parts.len().is_multiple_of(3) {
        return Err(format!(
            "Properties={value} is not a list of name:type:columns triples: expected e.g. Properties={PROPERTIES}"
        ));
    }
    let mut props: Vec<Property> = Vec::new();
    let mut offset = 0;
    for chunk in parts.chunks(3) {
        let &[name, kind, ncols] = chunk else { continue };
        if name.is_empty() {
            return Err(format!("Properties={value}: a column has an empty name"));
        }
        if !matches!(kind, "S" | "R" | "I" | "L") {
            return Err(format!(
                "Properties: column '{name}' has type '{kind}': expected S (string), R (real), I (integer) or L (logical)"
            ));
        }
        let ncols = match ncols.parse::<usize>() {
            Ok(c) if c > 0 => c,
            _ => return Err(format!("Properties: column '{name}' has '{ncols}' columns: expected a positive integer")),
        };
        if props.iter().any(|p| p.name == name) {
            return Err(format!("Properties: column '{name}' is declared twice"));
        }
        props.push(Property { name, kind, ncols, offset });
        offset += ncols;
    }
    Ok((props, offset))
}

impl Columns {
    /// Parse Properties generically and locate the columns by name: `species` and `pos`
    /// required; the charges in `charge` or ASE's `initial_charges` (at least one); the
    /// diameters in `diameter`, else `radius`, else the species'.
    fn parse(value: &str) -> std::result::Result<Columns, String> {
        let (props, total) = parse_properties(value)?;
        let locate = |name: &str, kind: &str, allowed: &[usize]| -> std::result::Result<(usize, usize), String> {
            let expected = allowed.iter().map(|c| format!("{kind}:{c}")).collect::<Vec<_>>().join(" or ");
            match props.iter().find(|p| p.name == name) {
                None => Err(format!(
                    "Properties lacks the required column '{name}' ({expected}): expected e.g. Properties={PROPERTIES}"
                )),
                Some(p) if p.kind != kind || !allowed.contains(&p.ncols) => {
                    Err(format!("Properties declares column '{name}' as {}:{}: expected {expected}", p.kind, p.ncols))
                }
                Some(p) => Ok((p.offset, p.ncols)),
            }
        };
        let optional = |name: &str, kind: &str| -> std::result::Result<Option<usize>, String> {
            match props.iter().find(|p| p.name == name) {
                None => Ok(None),
                Some(_) => locate(name, kind, &[1]).map(|(offset, _)| Some(offset)),
            }
        };
        let (species, _) = locate("species", "S", &[1])?;
        let (pos, pos_dims) = locate("pos", "R", &[3, 2])?;
        let charge = optional("charge", "R")?;
        let initial_charges = optional("initial_charges", "R")?;
        if charge.is_none() && initial_charges.is_none() {
            return Err(format!("{} ({NO_CHARGES_HINT})", locate("charge", "R", &[1]).unwrap_err()));
        }
        Ok(Columns {
            species,
            pos,
            pos_dims,
            diameter: optional("diameter", "R")?,
            charge,
            initial_charges,
            atomic_number: optional("Z", "I")?,
            radius: optional("radius", "R")?,
            total,
            declared: value.to_string(),
        })
    }

    /// Whether the file is in ASE's layout: its charges in `initial_charges` (ASE's name), as
    /// `ase.io.write` writes an Atoms that carries charges.
    fn ase_layout(&self) -> bool {
        self.initial_charges.is_some()
    }
}

/// Everything the info line holds, validated.
#[derive(Debug)]
struct Header {
    columns: Columns,
    length: f64,
    strain_xy: f64,
    field: [f64; 2],
    params: PotentialParams,
}

impl Header {
    /// Validate the info keys: all required keys present, numbers finite, parameters positive,
    /// Lattice the square Lees–Edwards cell at `strain_xy`, pbc (if given) periodic in x and y.
    /// In ASE's layout ([`Columns::ase_layout`]) `strain_xy` may be absent: γ is then the
    /// Lattice's, b_x / L (what `chargran.ase` takes of an Atoms' cell).
    fn from_info(info: &Info) -> std::result::Result<Header, String> {
        let columns = info.get("Properties").map(Columns::parse);
        let ase = matches!(&columns, Some(Ok(c)) if c.ase_layout());
        let missing: Vec<&str> =
            required_keys().filter(|k| info.get(k).is_none() && !(ase && *k == "strain_xy")).collect();
        if !missing.is_empty() {
            let keys = if missing.len() == 1 { "key" } else { "keys" };
            let quoted: Vec<String> = missing.iter().map(|k| format!("'{k}'")).collect();
            // A Properties that fails too (an ASE Atoms written without charges) is said with it.
            let hint = match &columns {
                Some(Err(e)) => format!("; {}; and {e}", ase_missing_hint(&missing)),
                _ if ase => format!("; {}", ase_missing_hint(&missing)),
                _ => String::new(),
            };
            return Err(format!(
                "the info line lacks the required {keys} {}: expected e.g. {}{hint}",
                quoted.join(", "),
                example_info()
            ));
        }
        let columns = columns.expect("Properties is a required key")?;

        let lattice = info.numbers("Lattice", 9)?;
        let strain_xy = match info.get("strain_xy") {
            None => lattice[3] / lattice[0],
            Some(_) => info.number("strain_xy")?,
        };
        let field = info.numbers("field", 2)?;
        let mut values = [0.0; 3];
        for (slot, key) in values.iter_mut().zip(PotentialParams::PARAMETERS.map(|p| p.key)) {
            let v = info.number(key)?;
            if v <= 0.0 {
                return Err(format!("key '{key}' = {v:?} must be a positive number"));
            }
            *slot = v;
        }
        let params = PotentialParams::from_values(values);

        let length = check_lattice(&lattice, strain_xy)?;

        if let Some(pbc) = info.get("pbc") {
            check_pbc(pbc)?;
        }
        Ok(Header { columns, length, strain_xy, field: [field[0], field[1]], params })
    }
}

/// The way out for a file in ASE's layout that lacks info keys: `ase.io.write` writes the
/// Atoms' `info` and cell, not its calculator's parameters.
fn ase_missing_hint(missing: &[&str]) -> String {
    let mut ways = Vec::new();
    if missing.contains(&"Lattice") {
        ways.push("give the Atoms the box as its cell, atoms.set_cell([[L, 0, 0], [γL, L, 0], [0, 0, 1]]) with pbc=(True, True, False)".to_string());
    }
    let info: Vec<String> = missing
        .iter()
        .filter(|k| !matches!(**k, "Lattice" | "Properties"))
        .map(|&k| match k {
            "field" => "field=(0.0, 0.0)".to_string(),
            "strain_xy" => "strain_xy=γ".to_string(),
            key => {
                let v = PotentialParams::default().keyed().into_iter().find(|(name, _)| *name == key).map(|(_, v)| v);
                format!("{key}={:?}", v.unwrap_or(f64::NAN))
            }
        })
        .collect();
    if !info.is_empty() {
        ways.push(format!(
            "ase.io.write writes atoms.info, not the calculator's parameters: set atoms.info.update({}) (the \
             calculator's values; these are the defaults) before ase.io.write",
            info.join(", ")
        ));
    }
    ways.push("or write the Atoms with chargran.ase.write(path, atoms), which writes every key".to_string());
    format!("if this file is ASE's: {}", ways.join("; "))
}

/// The Lattice must be a = (L, 0, 0), b = (γL, L, 0), c = (0, 0, c_z > 0) with γ = `strain_xy`,
/// to a relative 1e-12 of L (MODEL.md, "Box" and "Configuration files"). Returns L.
fn check_lattice(v: &[f64], strain_xy: f64) -> std::result::Result<f64, String> {
    let [ax, ay, az, bx, by, bz, cx, cy, cz] = v else {
        return Err("Lattice must hold 9 numbers (vectors a, b, c)".to_string());
    };
    let l = *ax;
    if l <= 0.0 {
        return Err(format!("Lattice vector a = ({ax:?}, {ay:?}, {az:?}): expected (L, 0, 0) with L > 0"));
    }
    let tol = LATTICE_RTOL * l;
    if ay.abs() > tol || az.abs() > tol {
        return Err(format!("Lattice vector a = ({ax:?}, {ay:?}, {az:?}) is not along x: expected (L, 0, 0)"));
    }
    if (by - l).abs() > tol {
        return Err(format!(
            "the box is not square: Lattice vector b has y component {by:?} but a = (L, 0, 0) has L = {l:?}; \
             the Lees–Edwards box is square, b = (γL, L, 0)"
        ));
    }
    if bz.abs() > tol {
        return Err(format!("Lattice vector b = ({bx:?}, {by:?}, {bz:?}) has a z component: expected (γL, L, 0)"));
    }
    let expected_bx = strain_xy * l;
    if (bx - expected_bx).abs() > tol {
        return Err(format!(
            "Lattice vector b = ({bx:?}, {by:?}, {bz:?}) does not match strain_xy = {strain_xy:?}: expected \
             b = (γL, L, 0) with γL = {expected_bx:?}"
        ));
    }
    if cx.abs() > tol || cy.abs() > tol || *cz <= 0.0 {
        return Err(format!(
            "Lattice vector c = ({cx:?}, {cy:?}, {cz:?}): expected (0, 0, c_z) with c_z > 0, e.g. (0.0, 0.0, 1.0)"
        ));
    }
    Ok(l)
}

/// pbc, where given, must say periodic in x and y (the third flag is free).
fn check_pbc(value: &str) -> std::result::Result<(), String> {
    let flags: Vec<Option<bool>> = value
        .split_whitespace()
        .map(|t| match t.to_ascii_uppercase().as_str() {
            "T" | "TRUE" | "1" => Some(true),
            "F" | "FALSE" | "0" => Some(false),
            _ => None,
        })
        .collect();
    let ok = (flags.len() == 2 || flags.len() == 3)
        && flags.iter().all(Option::is_some)
        && flags[0] == Some(true)
        && flags[1] == Some(true);
    if ok {
        Ok(())
    } else {
        Err(format!("pbc=\"{value}\": the box is periodic in x and y: expected pbc=\"T T F\""))
    }
}

/// One parsed particle row (its values checked against the model by [`State::validate`]).
struct Row {
    position: [f64; 2],
    diameter: f64,
    charge: f64,
}

/// The species of a label: chargran's A and B, or the chemical symbols H and He that ASE
/// writes for them (their atomic numbers 1 and 2 are the `Z` chargran writes).
fn species_of_label(label: &str) -> Option<Species> {
    match label {
        "H" => Some(Species::A),
        "He" => Some(Species::B),
        _ => Species::from_label(label),
    }
}

/// Parse particle `k` (of `n`): column count, species, finite numbers, z = 0, diameter matching
/// the species (MODEL.md: A has d = 1.0, B has d = 1.4), `Z` and `radius` matching them.
fn parse_row(line: &str, k: usize, n: usize, cols: &Columns) -> std::result::Result<Row, String> {
    let fields: Vec<&str> = line.split_whitespace().collect();
    if fields.is_empty() {
        return Err(format!("blank line where particle row {} of {n} is expected", k + 1));
    }
    if fields.len() != cols.total {
        let which = if fields.len() < cols.total { "short row" } else { "long row" };
        return Err(format!(
            "{which}: {} columns, but Properties={} declares {} columns",
            fields.len(),
            cols.declared,
            cols.total
        ));
    }
    // Indices are below cols.total == fields.len() by construction of Columns.
    let label = fields[cols.species];
    let Some(species) = species_of_label(label) else {
        return Err(format!(
            "unknown species '{label}': expected A (small disk, diameter {:?}) or B (large disk, diameter {:?}), or \
             ASE's H and He for them (atomic numbers 1 and 2: an ASE Atoms of the model has numbers 1 for the small \
             and 2 for the large disks)",
            Species::A.diameter(),
            Species::B.diameter()
        ));
    };
    let x = parse_number(fields[cols.pos], "column 'pos' (x)")?;
    let y = parse_number(fields[cols.pos + 1], "column 'pos' (y)")?;
    if cols.pos_dims == 3 {
        let z = parse_number(fields[cols.pos + 2], "column 'pos' (z)")?;
        if z != 0.0 {
            return Err(format!("column 'pos' (z): z = {z:?}, but the model is two-dimensional: z must be 0"));
        }
    }
    let diameter = row_diameter(&fields, cols, label, species)?;
    let charge = row_charge(&fields, cols)?;
    if let Some(c) = cols.atomic_number {
        let z = fields[c];
        if z.parse::<i64>().ok() != Some(species.atomic_number()) {
            return Err(format!(
                "column 'Z': '{z}' for species {label}, which has Z = {} (A: {}, B: {})",
                species.atomic_number(),
                Species::A.atomic_number(),
                Species::B.atomic_number()
            ));
        }
    }
    Ok(Row { position: [x, y], diameter, charge })
}

/// A row's diameter: its `diameter` column, else twice its `radius` (the column OVITO draws and
/// ASE keeps), else the species' own; it must be the species' (A: 1.0, B: 1.4), and a radius
/// beside a diameter must be half of it.
fn row_diameter(fields: &[&str], cols: &Columns, label: &str, species: Species) -> std::result::Result<f64, String> {
    let radius = cols.radius.map(|c| parse_number(fields[c], "column 'radius'")).transpose()?;
    let diameter = match (cols.diameter, radius) {
        (Some(c), _) => parse_number(fields[c], "column 'diameter'")?,
        (None, Some(r)) => 2.0 * r,
        (None, None) => species.diameter(),
    };
    if diameter != species.diameter() {
        let given = if cols.diameter.is_some() { "diameter" } else { "radius × 2 = diameter" };
        return Err(format!(
            "species {label} has {given} {diameter:?}, but {label} disks have diameter {:?} \
             (A: {:?}, small; B: {:?}, large)",
            species.diameter(),
            Species::A.diameter(),
            Species::B.diameter()
        ));
    }
    if let (Some(radius), Some(_)) = (radius, cols.diameter) {
        if radius != 0.5 * diameter {
            return Err(format!(
                "column 'radius': {radius:?} is not half the diameter {diameter:?} (radius = d/2 = {:?})",
                0.5 * diameter
            ));
        }
    }
    Ok(diameter)
}

/// A row's charge: its `charge` column, else ASE's `initial_charges`; where a file has both
/// (ASE's, of Atoms read from a chargran file: the `charge` column is then the results of the
/// SinglePointCalculator ASE attached), they must agree.
fn row_charge(fields: &[&str], cols: &Columns) -> std::result::Result<f64, String> {
    let charge = cols.charge.map(|c| parse_number(fields[c], "column 'charge'")).transpose()?;
    let initial = cols.initial_charges.map(|c| parse_number(fields[c], "column 'initial_charges'")).transpose()?;
    match (charge, initial) {
        (Some(q), Some(q0)) if q != q0 => Err(format!(
            "column 'charge' holds {q:?} but 'initial_charges' {q0:?}: a disk has one charge (after \
             atoms.set_initial_charges(q) the calculator's charges are stale: write the Atoms without them, \
             ase.io.write(path, atoms, write_results=False))"
        )),
        (Some(q), _) | (None, Some(q)) => Ok(q),
        (None, None) => Err("no charge column (Properties declares neither 'charge' nor 'initial_charges')".into()),
    }
}

/// The first pair (i < j, smallest i, then smallest j) whose minimum-image distance is below
/// `tol`, with that distance; `None` if there is none.
///
/// Particles are binned on the code's one [`CellGrid`] with cells at least 1.0 wide (and at
/// least `tol`), which holds every pair closer than that in the same or adjacent cells, so
/// only those are compared and the cost is O(N) for a packing.
pub(crate) fn find_coincident(positions: &[[f64; 2]], cell: &LeesEdwardsBox, tol: f64) -> Option<(usize, usize, f64)> {
    let n = positions.len();
    if n < 2 {
        return None;
    }
    // Cells 1 wide (at least `tol`, far more than any coincidence tolerance) keep a packing's
    // cells to a few particles each.
    let grid = CellGrid::new(cell, tol.max(1.0), n);
    let binned = grid.bin(positions);
    for (i, &pi) in positions.iter().enumerate() {
        let mut best: Option<(usize, f64)> = None;
        for &c in grid.adjacent(binned.cell_of[i]) {
            for &j in binned.of(c) {
                let j = j as usize;
                if j <= i || best.is_some_and(|(bj, _)| j > bj) {
                    continue;
                }
                let pj = positions[j];
                let (dx, dy) = cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
                let r = dx.hypot(dy);
                if r < tol {
                    best = Some((j, r));
                }
            }
        }
        if let Some((j, r)) = best {
            return Some((i, j, r));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn example_path() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/packing_seed21.xyz")
    }

    fn assert_bit_exact(a: &State, b: &State) {
        assert_eq!(a, b);
        assert_eq!(a.n(), b.n());
        for i in 0..a.n() {
            for k in 0..2 {
                assert_eq!(a.positions[i][k].to_bits(), b.positions[i][k].to_bits(), "particle {i}");
            }
        }
        assert_eq!(a.cell.length.to_bits(), b.cell.length.to_bits());
        assert_eq!(a.cell.strain_xy.to_bits(), b.cell.strain_xy.to_bits());
        assert_eq!(a.field[0].to_bits(), b.field[0].to_bits());
        assert_eq!(a.field[1].to_bits(), b.field[1].to_bits());
    }

    fn round_trip(state: &State) {
        let text = format_extxyz(state);
        let back = parse_extxyz(&text, Path::new("mem.xyz")).unwrap_or_else(|e| panic!("{e}"));
        assert_bit_exact(state, &back);
        assert_eq!(format_extxyz(&back), text);
    }

    #[test]
    fn example_round_trips_bit_exact() {
        let text = std::fs::read_to_string(example_path()).unwrap();
        let state = read_extxyz(&example_path()).unwrap();
        assert_eq!(state.n(), 1000);
        // The example was written in this very format.
        assert_eq!(format_extxyz(&state), text);
        round_trip(&state);
    }

    /// A file without the `Z` and `radius` columns (the layout before they were added) reads
    /// to the same state; one whose `Z` or `radius` disagrees with its species is refused at
    /// its line, naming the column.
    #[test]
    fn z_and_radius_columns_are_optional_and_checked() {
        let state = read_extxyz(&example_path()).unwrap();
        let text = format_extxyz(&state);
        let old_layout: String = text
            .lines()
            .enumerate()
            .map(|(k, line)| match k {
                0 => line.to_string(),
                1 => line.replace(PROPERTIES, "species:S:1:pos:R:3:diameter:R:1:charge:R:1"),
                _ => {
                    let f: Vec<&str> = line.split_whitespace().collect();
                    [f[0], f[1], f[2], f[3], f[5], f[7]].join(" ")
                }
            })
            .map(|l| l + "\n")
            .collect();
        assert_ne!(old_layout, text);
        assert_bit_exact(&state, &parse_extxyz(&old_layout, Path::new("old.xyz")).unwrap());
        // Row of particle 0 sits on line 3.
        let row: Vec<&str> = text.lines().nth(2).unwrap().split_whitespace().collect();
        let edit = |column: usize, value: &str| -> String {
            let mut f = row.clone();
            f[column] = value;
            let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
            lines[2] = f.join(" ");
            lines.join("\n") + "\n"
        };
        let wrong_z = if row[0] == "A" { "2" } else { "1" };
        let e = parse_extxyz(&edit(4, wrong_z), Path::new("z.xyz")).unwrap_err().to_string();
        assert!(e.contains("z.xyz:3") && e.contains("column 'Z'"), "{e}");
        let e = parse_extxyz(&edit(4, "H"), Path::new("z.xyz")).unwrap_err().to_string();
        assert!(e.contains("z.xyz:3") && e.contains("column 'Z'"), "{e}");
        let e = parse_extxyz(&edit(6, "0.5000001"), Path::new("r.xyz")).unwrap_err().to_string();
        assert!(e.contains("r.xyz:3") && e.contains("column 'radius'"), "{e}");
        let e = parse_extxyz(&edit(6, "nan"), Path::new("r.xyz")).unwrap_err().to_string();
        assert!(e.contains("r.xyz:3") && e.contains("radius"), "{e}");
        // A `Z` declared as a real column is refused by its declaration.
        let bad_kind = text.replacen("Z:I:1", "Z:R:1", 1);
        let e = parse_extxyz(&bad_kind, Path::new("k.xyz")).unwrap_err().to_string();
        assert!(e.contains("'Z'") && e.contains("I:1"), "{e}");
    }

    /// A file in ASE's layout (species H and He, the charges in `initial_charges`, no
    /// `diameter`, `Z` or `strain_xy`; a `radius` column or none) reads to the state chargran
    /// wrote; a disagreeing `strain_xy` is still refused, and an unknown species names ASE's
    /// symbols.
    #[test]
    fn ase_layout_reads_to_the_same_state() {
        let mut state = read_extxyz(&example_path()).unwrap();
        let mut positions = state.positions.clone();
        // A dyadic strain: γ = (γL)/L exactly.
        state.cell.shear_affinely(&mut positions, 0.25);
        state.positions = positions;
        let text = format_extxyz(&state);
        let ase_text = |radius: bool| -> String {
            let properties = if radius { "radius:R:1:" } else { "" };
            let properties = format!("species:S:1:pos:R:3:{properties}initial_charges:R:1");
            text.lines()
                .enumerate()
                .map(|(k, line)| match k {
                    0 => line.to_string(),
                    1 => line.replace(PROPERTIES, &properties).replace(" strain_xy=0.25", "") + " energy=-1.5",
                    _ => {
                        let f: Vec<&str> = line.split_whitespace().collect();
                        let symbol = if f[0] == "A" { "H" } else { "He" };
                        let mut row = vec![symbol, f[1], f[2], f[3]];
                        if radius {
                            row.push(f[6]);
                        }
                        row.push(f[7]);
                        row.join(" ")
                    }
                })
                .map(|l| l + "\n")
                .collect()
        };
        for radius in [true, false] {
            let ase = ase_text(radius);
            assert!(!ase.contains("strain_xy") && ase.lines().nth(2).unwrap().starts_with('H'));
            assert_bit_exact(&state, &parse_extxyz(&ase, Path::new("ase.xyz")).unwrap_or_else(|e| panic!("{e}")));
        }
        let ase = ase_text(true);
        let wrong = ase.replacen(" energy=-1.5", " strain_xy=0.5", 1);
        let e = parse_extxyz(&wrong, Path::new("w.xyz")).unwrap_err().to_string();
        assert!(e.starts_with("w.xyz:2:") && e.contains("does not match strain_xy"), "{e}");
        let carbon = ase.replacen("\nH ", "\nC ", 1);
        let e = parse_extxyz(&carbon, Path::new("c.xyz")).unwrap_err().to_string();
        assert!(e.starts_with("c.xyz:") && e.contains("unknown species 'C'") && e.contains("H and He"), "{e}");
    }

    #[test]
    fn sheared_state_with_field_and_tracked_positions_round_trips() {
        let mut state = read_extxyz(&example_path()).unwrap();
        let l = state.cell.length;
        let mut positions = state.positions.clone();
        state.cell.shear_affinely(&mut positions, 0.0123);
        state.positions = positions;
        state.field = [0.5, -0.25];
        // Tracked positions outside [0, L), negative, and awkward decimals.
        state.positions[0] = [-3.0 * l - 0.1, -2.0 * l + 1e-9];
        state.positions[1] = [5.0 * l + 1.0 / 3.0, 7.0 * l];
        state.positions[2] = [-0.0, -1e-300];
        state.positions[3][0] += 0.1 + 0.2;
        assert_eq!(state.cell.strain_xy, 0.0123);
        round_trip(&state);
        let text = format_extxyz(&state);
        assert!(text.lines().nth(1).unwrap().contains("strain_xy=0.0123 field=\"0.5 -0.25\""));
    }

    #[test]
    fn write_then_read_is_exact_and_leaves_no_temp_file() {
        let state = read_extxyz(&example_path()).unwrap();
        let dir = std::env::temp_dir().join(format!("chargran_extxyz_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("out.xyz");
        write_extxyz(&path, &state).unwrap();
        write_extxyz(&path, &state).unwrap(); // overwrite
        let back = read_extxyz(&path).unwrap();
        assert_bit_exact(&state, &back);
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("out.xyz")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn info_line_tokenizer() {
        let info = Info::parse(r#"a=1 b="x y  z" flag c = 2 d="" e=T"#).unwrap();
        assert_eq!(info.get("a"), Some("1"));
        assert_eq!(info.get("b"), Some("x y  z"));
        assert_eq!(info.get("flag"), Some("T"));
        assert_eq!(info.get("c"), Some("2"));
        assert_eq!(info.get("d"), Some(""));
        assert_eq!(info.get("e"), Some("T"));
        // ASE's JSON values: quotes escaped inside the quoted value; a JSON list of numbers.
        let info = Info::parse(r#"note="_JSON {\"a\": \"b c\"}" field="_JSON [0.5, -0.25]" k=1"#).unwrap();
        assert_eq!(info.get("note"), Some(r#"_JSON {"a": "b c"}"#));
        assert_eq!(info.numbers("field", 2).unwrap(), vec![0.5, -0.25]);
        assert_eq!(info.get("k"), Some("1"));
        assert!(Info::parse(r#"a="1 2"#).unwrap_err().contains("closing"));
        assert!(Info::parse("a=1 a=2").unwrap_err().contains("twice"));
        assert!(Info::parse("a= ").unwrap_err().contains("no value"));
        assert!(Info::parse("=1").unwrap_err().contains("without a key"));
    }

    #[test]
    fn properties_are_parsed_generically() {
        let c = Columns::parse("id:I:1:species:S:1:velo:R:2:pos:R:2:charge:R:1:diameter:R:1").unwrap();
        assert_eq!((c.species, c.pos, c.pos_dims, c.charge, c.diameter, c.total), (1, 4, 2, Some(6), Some(7), 8));
        assert!(Columns::parse("species:S:1:pos:R:3:diameter:R:1").unwrap_err().contains("'charge'"));
        assert!(Columns::parse("species:S:1:pos:R:3:diameter:R:1:charge:R").is_err());
        assert!(Columns::parse("species:R:1:pos:R:3:diameter:R:1:charge:R:1").unwrap_err().contains("S:1"));
        assert!(Columns::parse("species:S:1:pos:R:4:diameter:R:1:charge:R:1").unwrap_err().contains("R:3 or R:2"));
        assert!(Columns::parse("species:S:1:pos:X:3:diameter:R:1:charge:R:1").is_err());
        assert!(Columns::parse("species:S:0:pos:R:3:diameter:R:1:charge:R:1").is_err());
    }

    #[test]
    fn garbage_never_panics() {
        let good = format_extxyz(&read_extxyz(&example_path()).unwrap());
        let head: String = good.lines().take(12).collect::<Vec<_>>().join("\n");
        let mut inputs: Vec<String> = vec![
            String::new(),
            "\n\n\n".into(),
            "4".into(),
            "4\n".into(),
            "-4\nx".into(),
            "18446744073709551616\n".into(),
            "18446744073709551615\nLattice=\"1 0 0 0 1 0 0 0 1\"\n".into(),
            "4\n\"\"\"\n".into(),
            "4\n=\n".into(),
            "4\nProperties=::\n".into(),
        ];
        // Every prefix of a good file, cut at any byte boundary of its first rows.
        for cut in (0..head.len()).step_by(7) {
            if head.is_char_boundary(cut) {
                inputs.push(head[..cut].to_string());
            }
        }
        for text in &inputs {
            assert!(parse_extxyz(text, Path::new("g.xyz")).is_err(), "accepted {text:?}");
        }
    }

    #[test]
    fn crlf_pbc_and_lattice_c() {
        let good = format_extxyz(&read_extxyz(&example_path()).unwrap());
        let crlf = good.replace('\n', "\r\n");
        assert_eq!(
            parse_extxyz(&crlf, Path::new("crlf.xyz")).unwrap(),
            parse_extxyz(&good, Path::new("lf.xyz")).unwrap()
        );
        let edit = |from: &str, to: &str| parse_extxyz(&good.replacen(from, to, 1), Path::new("e.xyz"));
        assert!(edit("pbc=\"T T F\"", "pbc=\"T T T\"").is_ok());
        assert!(edit("pbc=\"T T F\" ", "").is_ok());
        assert!(edit("pbc=\"T T F\"", "pbc=\"F T F\"").unwrap_err().to_string().contains("e.xyz:2: pbc"));
        assert!(edit(" 0.0 0.0 1.0\"", " 0.0 0.0 2.5\"").is_ok());
        let err = edit(" 0.0 0.0 1.0\"", " 0.0 0.0 0.0\"").unwrap_err().to_string();
        assert!(err.contains("Lattice vector c"), "{err}");
        let err = edit("Lattice=\"", "Lattice=\"1.0 ").unwrap_err().to_string();
        assert!(err.contains("key 'Lattice' holds 10 values"), "{err}");
        let err = edit("field=\"0.0 0.0\"", "field=0.0").unwrap_err().to_string();
        assert!(err.contains("key 'field' holds 1 value "), "{err}");
    }

    /// Brute force over all pairs.
    fn brute_coincident(p: &[[f64; 2]], cell: &LeesEdwardsBox, tol: f64) -> Option<(usize, usize)> {
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let (dx, dy) = cell.minimum_image(p[j][0] - p[i][0], p[j][1] - p[i][1]);
                if dx.hypot(dy) < tol {
                    return Some((i, j));
                }
            }
        }
        None
    }

    #[test]
    fn coincidence_search_matches_brute_force() {
        let mut seed = 99u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for &(l, g) in &[(30.0, 0.0), (30.0, 0.37), (30.0, -3.2), (1.5, 0.2), (0.7, 0.0), (2.5, 1.0)] {
            let cell = LeesEdwardsBox::new(l, g);
            for trial in 0..40 {
                let n = 2 + (rnd() * 60.0) as usize;
                let mut p: Vec<[f64; 2]> = (0..n).map(|_| [(rnd() - 0.5) * 6.0 * l, (rnd() - 0.5) * 6.0 * l]).collect();
                if trial % 2 == 0 {
                    // Plant an image of one particle (plus a tiny offset) on another.
                    let (i, j) = ((rnd() * n as f64) as usize % n, (rnd() * n as f64) as usize % n);
                    if i != j {
                        let (a, b) = ((rnd() * 7.0) as i32 - 3, (rnd() * 7.0) as i32 - 3);
                        p[j] = [p[i][0] + a as f64 * l + b as f64 * g * l + 1e-10, p[i][1] + b as f64 * l - 2e-10];
                    }
                }
                let fast = find_coincident(&p, &cell, 1e-8).map(|(i, j, _)| (i, j));
                assert_eq!(fast, brute_coincident(&p, &cell, 1e-8), "L={l} γ={g} trial {trial}");
            }
        }
    }

    #[test]
    fn coincident_particles_in_a_packing_name_both_lines() {
        let mut state = read_extxyz(&example_path()).unwrap();
        let l = state.cell.length;
        // Particle 700 onto an image of particle 3.
        let p = state.positions[3];
        state.positions[700] = [p[0] + l, p[1] - l];
        let err = parse_extxyz(&format_extxyz(&state), Path::new("c.xyz")).unwrap_err().to_string();
        assert!(err.starts_with("c.xyz:6:"), "{err}");
        assert!(err.contains("lines 6 and 703"), "{err}");
    }

    #[test]
    fn coincidence_search_scales_linearly() {
        // 200 000 points on a jittered grid: O(N²) would take minutes; binning takes milliseconds.
        let side = 400usize;
        let l = side as f64 * 1.1;
        let cell = LeesEdwardsBox::new(l, 0.05);
        let mut p: Vec<[f64; 2]> = Vec::with_capacity(side * side);
        for a in 0..side {
            for b in 0..side {
                p.push([a as f64 * 1.1 + 0.01 * (b % 7) as f64, b as f64 * 1.1]);
            }
        }
        let start = std::time::Instant::now();
        assert_eq!(find_coincident(&p, &cell, 1e-8), None);
        let n = p.len();
        p[n - 1] = [p[5][0] - l, p[5][1]];
        assert_eq!(find_coincident(&p, &cell, 1e-8).map(|(i, j, _)| (i, j)), Some((5, n - 1)));
        assert!(start.elapsed().as_secs_f64() < 20.0);
    }
}

//! The extended XYZ reader refuses every kind of bad input with the file, the line where one line
//! is at fault, and a message that says what is wrong (MODEL.md, "Configuration files: extended
//! XYZ"); good files read, and format → parse is bit-exact.

use std::path::{Path, PathBuf};

use chargran::io::{format_extxyz, parse_extxyz, read_extxyz};

fn fixture(kind: &str, name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(kind).join(name)
}

/// (fixture under tests/fixtures/bad/, expected line or None for a whole-file fault, a substring
/// the message must contain). Particle k (0-based) is on line k + 3.
const BAD: &[(&str, Option<usize>, &str)] = &[
    // 1. the count line and the number of rows
    ("empty.xyz", None, "the file is empty"),
    ("count_not_integer.xyz", Some(1), "'eight' is not a particle count"),
    ("too_few_rows.xyz", Some(10), "rows end at line 10 after 8 rows, but line 1 declares 12 particles"),
    ("extra_rows.xyz", Some(12), "extra row: line 1 declares 8 particles"),
    // 2. short rows and non-numeric fields
    ("short_row.xyz", Some(5), "short row: 5 columns"),
    ("non_numeric.xyz", Some(6), "column 'diameter': 'abc' is not a number"),
    // 3. NaN and infinities, in a row and on the info line
    ("nan_position.xyz", Some(7), "column 'pos' (y): 'NaN' is not finite"),
    ("inf_strain.xyz", Some(2), "key 'strain_xy': 'inf' is not finite"),
    // 4. unknown species
    ("unknown_species.xyz", Some(8), "unknown species 'C': expected A"),
    // 5. diameter and species disagree
    ("diameter_mismatch.xyz", Some(4), "species A has diameter 1.4, but A disks have diameter 1.0"),
    // 6. composition
    ("n_not_multiple_of_4.xyz", Some(1), "N = 6 particles is not a multiple of 4"),
    ("not_50_50.xyz", None, "5 small (A) and 3 large (B) disks: it must be 50:50"),
    ("not_neutral.xyz", None, "not neutral within each size class"),
    ("charge_not_unit.xyz", Some(9), "charge 2.0 is not ±1"),
    // 7. Lattice against strain_xy, and a non-square box
    ("lattice_strain_mismatch.xyz", Some(2), "does not match strain_xy = 0.1"),
    ("lattice_not_square.xyz", Some(2), "the box is not square"),
    // 8. missing info keys and columns
    ("missing_properties.xyz", Some(2), "lacks the required key 'Properties'"),
    ("missing_lattice.xyz", Some(2), "lacks the required key 'Lattice'"),
    ("missing_rc.xyz", Some(2), "lacks the required key 'rc'"),
    ("missing_column.xyz", Some(2), "lacks the required column 'charge'"),
    // 9. non-positive parameters
    ("negative_kn.xyz", Some(2), "key 'kn' = -20000.0 must be a positive number"),
    ("zero_alpha.xyz", Some(2), "key 'alpha' = 0.0 must be a positive number"),
    // 10. coincident particles (a Lees–Edwards image r + b of another particle)
    ("coincident.xyz", Some(3), "particles on lines 3 and 8 coincide"),
    // 11. interaction range against the box
    ("range_too_large.xyz", None, "cutoff 12.5 + neighbour skin 0.5 = 13.0 is not below L/2 = 5.0"),
    // 12. values outside the range where f64 results are meaningful, each with the range
    ("alpha_huge.xyz", Some(2), "α R_c = 1.25e301 above 25.0"),
    ("rc_tiny.xyz", Some(2), "key 'rc' = 1e-300 is below 1e-3"),
    ("field_huge.xyz", Some(2), "field component 1e300 is outside |E| ≤ 1e6"),
    ("strain_huge.xyz", Some(2), "strain γ = 1000000.0 is outside |γ| ≤ 100.0"),
    ("position_huge.xyz", Some(6), "coordinate 1e300 is outside |x| ≤ 1e4 L = 300000.0"),
    ("positions_shifted_1e9.xyz", Some(3), "coordinate 1000000001.0 is outside |x| ≤ 1e4 L"),
    ("z_nonzero.xyz", Some(8), "z = 0.5, but the model is two-dimensional"),
    // 13. layout faults that read as something else
    ("blank_line_in_rows.xyz", Some(7), "line 7 is blank, but it lies among the particle rows"),
    ("count_wraps.xyz", Some(10), "declares 18446744073709551615 particles: expected 18446744073709551615 rows, on lines 3 to 18446744073709551617"),
    ("count_overflows.xyz", Some(1), "the particle count 18446744073709551616 is too large"),
    ("nul_in_header.xyz", Some(2), "line 2 holds a NUL byte"),
];

#[test]
fn every_bad_fixture_is_refused_with_file_line_and_reason() {
    let mut failures = Vec::new();
    for &(name, line, needle) in BAD {
        let path = fixture("bad", name);
        let shown = path.display().to_string();
        let msg = match read_extxyz(&path) {
            Ok(_) => {
                failures.push(format!("{name}: accepted"));
                continue;
            }
            Err(e) => e.to_string(),
        };
        let located = match line {
            Some(l) => msg.starts_with(&format!("{shown}:{l}: ")),
            None => msg.starts_with(&format!("{shown}: ")),
        };
        if !located || !msg.contains(name) || !msg.contains(needle) {
            failures.push(format!("{name}: expected line {line:?} and '{needle}', got: {msg}"));
        }
    }
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}

#[test]
fn every_bad_fixture_is_in_the_table() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bad");
    for entry in std::fs::read_dir(dir).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        assert!(BAD.iter().any(|(n, _, _)| *n == name), "fixture {name} has no row in the table");
    }
}

#[test]
fn missing_file_says_no_such_file() {
    let path = fixture("bad", "does_not_exist.xyz");
    let msg = read_extxyz(&path).unwrap_err().to_string();
    assert!(msg.contains("does_not_exist.xyz") && msg.contains("no such file"), "{msg}");
}

#[test]
fn good_fixtures_read() {
    let s = read_extxyz(&fixture("good", "small8.xyz")).unwrap();
    assert_eq!(s.n(), 8);
    assert_eq!(s.cell.length, 30.0);
    assert_eq!(s.positions[1], [5.0, 1.0]);
    assert_eq!(s.diameters[4], 1.4);
    assert_eq!(s.charges[3], -1.0);

    // pos:R:2, columns in another order, unknown extra columns ignored.
    let t = read_extxyz(&fixture("good", "pos2_extra_columns.xyz")).unwrap();
    assert_eq!(t, s);

    // A UTF-8 byte-order mark before the count.
    assert_eq!(read_extxyz(&fixture("good", "small8_bom.xyz")).unwrap(), s);

    // Sheared box, a field, a tracked position outside the cell, blank lines at the end.
    let u = read_extxyz(&fixture("good", "sheared_tracked.xyz")).unwrap();
    assert_eq!(u.cell.strain_xy, 0.25);
    assert_eq!(u.field, [0.5, -0.25]);
    assert_eq!(u.positions[0], [-61.0, -29.5]);
}

#[test]
fn packing_round_trips_bit_exact() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/packing_seed21.xyz");
    let state = read_extxyz(&path).unwrap();
    assert_eq!(state.n(), 1000);
    let text = format_extxyz(&state);
    let back = parse_extxyz(&text, &path).unwrap();
    assert_eq!(back, state);
    for (a, b) in back.positions.iter().zip(&state.positions) {
        assert_eq!((a[0].to_bits(), a[1].to_bits()), (b[0].to_bits(), b[1].to_bits()));
    }
    assert_eq!(format_extxyz(&back), text);
}

#[test]
fn endless_or_binary_streams_are_refused_at_their_first_bytes() {
    // /dev/zero would otherwise be read until memory runs out, /dev/urandom forever.
    for dev in ["/dev/zero", "/dev/urandom"] {
        let msg = read_extxyz(Path::new(dev)).unwrap_err().to_string();
        assert!(msg.starts_with(dev) && msg.contains("not an extended XYZ text file"), "{msg}");
    }
}

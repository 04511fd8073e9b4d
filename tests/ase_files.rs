//! ASE reads the configurations chargran writes (MODEL.md, "Configuration files"): the species
//! as atomic numbers from `Z`, the positions, the 2D periodic cell, the charges and the radii,
//! all exactly, and the info keys. Run against the real ASE: `.ci/run` installs it in a virtual
//! environment and names its Python in `CHARGRAN_PYTHON`; elsewhere the first `python3` with
//! ASE is used, and the test reports itself skipped where there is none.

mod common;

use chargran::io::{read_extxyz, write_extxyz};
use chargran::state::Species;
use common::*;

#[test]
fn ase_reads_species_positions_cell_charges_and_radii() {
    let Some(python) = python_with("ase.io") else {
        chargran::testhook::report_skipped(
            "ase_reads_species_positions_cell_charges_and_radii",
            "no python with ASE",
            true,
        );
        return;
    };
    // A sheared state under a field, written by chargran.
    let mut state = read_extxyz(&example_path()).unwrap();
    let mut positions = state.positions.clone();
    state.cell.shear_affinely(&mut positions, 0.0371);
    state.positions = positions;
    state.field = [0.5, -0.25];
    let dir = tmp("ase_files");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("state.xyz");
    write_extxyz(&path, &state).unwrap();
    // ASE prints what it read with repr(), which round-trips every float.
    let script = r#"
import sys, ase.io
a = ase.io.read(sys.argv[1])
print("numbers", *a.numbers)
print("x", *map(repr, a.positions[:, 0].tolist()))
print("y", *map(repr, a.positions[:, 1].tolist()))
print("z", *map(repr, a.positions[:, 2].tolist()))
print("cell", *map(repr, a.cell[:].ravel().tolist()))
print("pbc", *a.pbc)
print("charges", *map(repr, a.get_charges().tolist()))
print("radius", *map(repr, a.arrays["radius"].tolist()))
print("diameter", *map(repr, a.arrays["diameter"].tolist()))
print("strain_xy", repr(float(a.info["strain_xy"])))
print("field", *map(repr, [float(x) for x in a.info["field"]]))
"#;
    let out = std::process::Command::new(&python).args(["-c", script, path.to_str().unwrap()]).output().unwrap();
    assert!(out.status.success(), "ASE failed to read the file: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let field = |name: &str| -> Vec<String> {
        let line = text.lines().find(|l| l.split_whitespace().next() == Some(name)).unwrap_or_else(|| panic!("{name}"));
        line.split_whitespace().skip(1).map(str::to_string).collect()
    };
    let floats = |name: &str| -> Vec<f64> { field(name).iter().map(|v| v.parse().unwrap()).collect() };
    let n = state.n();
    let numbers: Vec<i64> = field("numbers").iter().map(|v| v.parse().unwrap()).collect();
    let expected: Vec<i64> =
        state.diameters.iter().map(|&d| Species::from_diameter(d).unwrap().atomic_number()).collect();
    assert_eq!(numbers, expected);
    assert!(numbers.contains(&1) && numbers.contains(&2));
    let (x, y, z) = (floats("x"), floats("y"), floats("z"));
    assert_eq!(x.len(), n);
    for i in 0..n {
        assert_eq!(x[i].to_bits(), state.positions[i][0].to_bits(), "x of particle {i}");
        assert_eq!(y[i].to_bits(), state.positions[i][1].to_bits(), "y of particle {i}");
        assert_eq!(z[i], 0.0);
    }
    let l = state.cell.length;
    let g = state.cell.strain_xy;
    assert_eq!(floats("cell"), vec![l, 0.0, 0.0, g * l, l, 0.0, 0.0, 0.0, 1.0]);
    assert_eq!(field("pbc"), vec!["True", "True", "False"]);
    assert_eq!(floats("charges"), state.charges);
    let half: Vec<f64> = state.diameters.iter().map(|d| 0.5 * d).collect();
    assert_eq!(floats("radius"), half);
    assert_eq!(floats("diameter"), state.diameters);
    assert_eq!(floats("strain_xy"), vec![g]);
    assert_eq!(floats("field"), vec![0.5, -0.25]);
}

/// The state a test sends through ASE: the example packing sheared to γ = 0.0371 under the field
/// (0.5, −0.25), written by chargran.
fn sheared_state_file(name: &str) -> (chargran::state::State, std::path::PathBuf, std::path::PathBuf) {
    let mut state = read_extxyz(&example_path()).unwrap();
    let mut positions = state.positions.clone();
    state.cell.shear_affinely(&mut positions, 0.0371);
    state.positions = positions;
    state.field = [0.5, -0.25];
    let dir = tmp(name);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("state.xyz");
    write_extxyz(&path, &state).unwrap();
    (state, path, dir)
}

/// Run a Python script with ASE on `args`; its stdout.
fn run_python(python: &str, script: &str, args: &[&str]) -> String {
    let out = std::process::Command::new(python).arg("-c").arg(script).args(args).output().unwrap();
    assert!(out.status.success(), "the ASE script failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// ASE's writer rounds the positions to `%16.8f`: what it wrote is the 8-decimal rounding of
/// chargran's numbers, which both readers parse to the same bits (`ase_x`, `ase_y`, as ASE
/// prints them with repr()); everything else (Lattice, info keys, diameters, charges) comes back
/// exactly.
fn assert_same_up_to_ase_positions(state: &chargran::state::State, back: &chargran::state::State, ase_xy: &str) {
    let lines: Vec<&str> = ase_xy.lines().collect();
    let parse = |k: usize| -> Vec<f64> { lines[k].split_whitespace().map(|v| v.parse().unwrap()).collect() };
    let (ase_x, ase_y) = (parse(0), parse(1));
    assert_eq!(back.n(), state.n());
    for i in 0..state.n() {
        assert_eq!(back.positions[i][0].to_bits(), ase_x[i].to_bits(), "x of particle {i}");
        assert_eq!(back.positions[i][1].to_bits(), ase_y[i].to_bits(), "y of particle {i}");
        for k in 0..2 {
            let original = state.positions[i][k];
            // Half a unit of the 8th decimal, and the rounding of the decimal to binary.
            let bound = 5e-9 + 4.0 * f64::EPSILON * original.abs().max(1.0);
            assert!(
                (back.positions[i][k] - original).abs() <= bound,
                "particle {i}: {original} came back as {}",
                back.positions[i][k]
            );
        }
    }
    assert_eq!(back.diameters, state.diameters);
    assert_eq!(back.charges, state.charges);
    assert_eq!(back.cell.length.to_bits(), state.cell.length.to_bits());
    assert_eq!(back.cell.strain_xy.to_bits(), state.cell.strain_xy.to_bits());
    assert_eq!(back.field, state.field);
    assert_eq!(back.params, state.params);
}

/// chargran → ASE → `ase.io.write` → chargran: a file that ASE writes of the Atoms it read
/// (species H and He, the charges as `initial_charges`, masses 1, a calculator's energy, forces
/// and stress, and with the SinglePointCalculator's `charge` column kept beside them) reads
/// back, in the library and in `chargran inspect`.
#[test]
fn what_ase_writes_of_chargrans_files_reads_back() {
    let Some(python) = python_with("ase.io") else {
        chargran::testhook::report_skipped("what_ase_writes_of_chargrans_files_reads_back", "no python with ASE", true);
        return;
    };
    let (state, path, dir) = sheared_state_file("ase_write_back");
    let (with_results, with_charges) = (dir.join("results.xyz"), dir.join("charges.xyz"));
    let script = r#"
import sys, numpy as np, ase.io
from ase.calculators.singlepoint import SinglePointCalculator
a = ase.io.read(sys.argv[1])
a.set_initial_charges(a.get_charges())
ase.io.write(sys.argv[3], a)  # the SinglePointCalculator's charges as a 'charge' column too
a.set_masses(np.ones(len(a)))
n = len(a)
a.calc = SinglePointCalculator(a, energy=-1.25, forces=np.full((n, 3), 0.5), stress=np.arange(6.0))
ase.io.write(sys.argv[2], a)
b = ase.io.read(sys.argv[2])
assert np.all(b.get_masses() == 1.0)
print(*map(repr, b.positions[:, 0].tolist()))
print(*map(repr, b.positions[:, 1].tolist()))
"#;
    let ase_xy = run_python(
        &python,
        script,
        &[path.to_str().unwrap(), with_results.to_str().unwrap(), with_charges.to_str().unwrap()],
    );
    let text = std::fs::read_to_string(&with_results).unwrap();
    let header = text.lines().nth(1).unwrap();
    for key in ["initial_charges:R:1", "masses:R:1", "forces:R:3", "energy=", "stress="] {
        assert!(header.contains(key), "ASE's header lacks {key}: {header}");
    }
    assert!(!header.contains(":charge:") && text.lines().nth(2).unwrap().starts_with('H'), "{header}");
    for file in [&with_results, &with_charges] {
        let back = read_extxyz(file).unwrap_or_else(|e| panic!("{e}"));
        assert_same_up_to_ase_positions(&state, &back, &ase_xy);
        let out = bin().args(["inspect", file.to_str().unwrap()]).output().unwrap();
        assert!(out.status.success(), "inspect: {}", String::from_utf8_lossy(&out.stderr));
    }
    // A stale 'charge' column that disagrees with 'initial_charges' is refused on its row.
    let charges_text = std::fs::read_to_string(&with_charges).unwrap();
    let mut lines: Vec<String> = charges_text.lines().map(str::to_string).collect();
    let mut row: Vec<String> = lines[2].split_whitespace().map(str::to_string).collect();
    let last = row.len() - 1;
    row[last] = format!("{:.8}", -row[last].parse::<f64>().unwrap());
    lines[2] = row.join(" ");
    let stale = dir.join("stale.xyz");
    std::fs::write(&stale, lines.join("\n") + "\n").unwrap();
    let e = read_extxyz(&stale).unwrap_err().to_string();
    assert!(
        e.starts_with(&format!("{}:3: ", stale.display()))
            && e.contains("'initial_charges'")
            && e.contains("write_results=False"),
        "{e}"
    );
}

/// Atoms built in ASE (numbers 1 and 2, the box's cell, initial charges, no diameters, no
/// chargran keys) and written by `ase.io.write`: refused on the info line with the keys to set
/// and how; with them set in `atoms.info`, read with the diameters of the species and the strain
/// b_x / L of the Lattice.
#[test]
fn atoms_built_in_ase_read_once_their_info_has_the_parameters() {
    let Some(python) = python_with("ase.io") else {
        chargran::testhook::report_skipped(
            "atoms_built_in_ase_read_once_their_info_has_the_parameters",
            "no python with ASE",
            true,
        );
        return;
    };
    let (state, path, dir) = sheared_state_file("ase_built");
    let (bare, keyed) = (dir.join("bare.xyz"), dir.join("keyed.xyz"));
    // The numbers come from chargran's file; the Atoms are built anew.
    let script = r#"
import sys, numpy as np, ase, ase.io
r = ase.io.read(sys.argv[1])
L, g = r.cell[0, 0], float(r.info["strain_xy"])
a = ase.Atoms(numbers=r.numbers, positions=r.positions, cell=[[L, 0, 0], [g * L, L, 0], [0, 0, 1]], pbc=(True, True, False))
a.set_initial_charges(r.get_charges())
ase.io.write(sys.argv[2], a)
a.info.update(field=(0.5, -0.25), kn=20000.0, alpha=0.1, rc=12.5)
a.info["provenance"] = {"built": "in ASE"}  # written as JSON, its quotes escaped
ase.io.write(sys.argv[3], a)
b = ase.io.read(sys.argv[3])
print(*map(repr, b.positions[:, 0].tolist()))
print(*map(repr, b.positions[:, 1].tolist()))
"#;
    let ase_xy =
        run_python(&python, script, &[path.to_str().unwrap(), bare.to_str().unwrap(), keyed.to_str().unwrap()]);
    let e = read_extxyz(&bare).unwrap_err().to_string();
    assert!(e.starts_with(&format!("{}:2: ", bare.display())), "{e}");
    for needle in [
        "'field', 'kn', 'alpha', 'rc'",
        "atoms.info.update(field=(0.0, 0.0), kn=20000.0, alpha=0.1, rc=12.5)",
        "chargran.ase.write",
    ] {
        assert!(e.contains(needle), "{needle} not in: {e}");
    }
    let (_, inspect_error) = run_fail(&["inspect", bare.to_str().unwrap()]);
    assert!(inspect_error.contains("atoms.info.update("), "{inspect_error}");
    let back = read_extxyz(&keyed).unwrap_or_else(|e| panic!("{e}"));
    // γ is the Lattice's: (γL)/L as ASE wrote γL.
    let (l, g) = (state.cell.length, state.cell.strain_xy);
    let mut expected = state.clone();
    expected.cell = chargran::geometry::LeesEdwardsBox::new(l, (g * l) / l);
    assert_same_up_to_ase_positions(&expected, &back, &ase_xy);
}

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

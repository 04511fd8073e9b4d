//! The Hessian as files (`inspect --hessian`): a path ending in `.npz` gets the sparse matrix in
//! the layout of `scipy.sparse.save_npz`, and real scipy reads it back as the same matrix as the
//! dense `.npy`, entry for entry. `.ci/run` provides scipy (with ASE) in the virtual environment
//! it names in `CHARGRAN_PYTHON`; elsewhere the first `python3` with scipy is used, and the test
//! reports itself skipped where there is none.

mod common;

use chargran::io::{read_extxyz, write_extxyz};
use chargran::observables::ForceField;
use common::*;

#[test]
fn scipy_loads_the_sparse_hessian_as_the_dense_one() {
    let Some(python) = python_with("scipy.sparse") else {
        chargran::testhook::report_skipped(
            "scipy_loads_the_sparse_hessian_as_the_dense_one",
            "no python with scipy",
            true,
        );
        return;
    };
    let dir = tmp("hessian_files");
    std::fs::create_dir_all(&dir).unwrap();
    let (npz, npy) = (dir.join("H.npz"), dir.join("H.npy"));
    let input = example_path();
    run_ok(&["inspect", input.to_str().unwrap(), "--hessian", npz.to_str().unwrap()]);
    run_ok(&["inspect", input.to_str().unwrap(), "--hessian", npy.to_str().unwrap()]);
    // The stored entries: every 2 × 2 block of a particle and of each interacting pair, both ways.
    let state = read_extxyz(&input).unwrap();
    let ff = ForceField::new(&state).unwrap();
    let h = chargran::hessian::Hessian::assemble(&state, &ff.potential, &ff.list);
    let stored = 4 * (state.n() + 2 * h.pairs.len());
    let script = r#"
import sys, numpy as np, scipy.sparse as sp
h = sp.load_npz(sys.argv[1])
d = np.load(sys.argv[2])
print("format", h.format)
print("shape", *h.shape)
print("nnz", h.nnz)
print("sorted", int(h.has_sorted_indices))
print("index_dtype", h.indices.dtype)
print("max_diff", repr(float(np.abs(h.toarray() - d).max())))
print("asymmetry", repr(float(abs(h - h.T).max())))
"#;
    let out = std::process::Command::new(&python)
        .args(["-c", script, npz.to_str().unwrap(), npy.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "scipy failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let value = |key: &str| -> String {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{key} ")))
            .unwrap_or_else(|| panic!("no {key} in {text}"))
            .to_string()
    };
    let dim = 2 * state.n();
    assert_eq!(value("format"), "csr");
    assert_eq!(value("shape"), format!("{dim} {dim}"));
    assert_eq!(value("nnz"), stored.to_string());
    assert_eq!(value("sorted"), "1");
    assert_eq!(value("index_dtype"), "int32");
    // The same numbers, bit for bit, and symmetric.
    assert_eq!(value("max_diff"), "0.0");
    assert_eq!(value("asymmetry"), "0.0");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_dense_hessian_too_large_for_memory_is_refused_with_the_sparse_alternative() {
    let dir = tmp("hessian_too_large");
    std::fs::create_dir_all(&dir).unwrap();
    let n = chargran::commands::inspect::MAX_DENSE_HESSIAN_N + 4;
    let mut state = random_state(n, 100.0, 0.0, 7);
    state.params.rc = 3.0;
    let input = dir.join("large.xyz");
    write_extxyz(&input, &state).unwrap();
    let dense = dir.join("H.npy");
    let out = bin().args(["inspect", input.to_str().unwrap(), "--hessian", dense.to_str().unwrap()]).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--hessian") && err.contains("N = 8004") && err.contains(".npz"), "{err}");
    assert!(!dense.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

"""The Python bindings against what cannot lie: the command-line program on the same file,
central differences of the energy and of the forces, numpy's dense eigensolver, and the file
round trip. Run with pytest; CHARGRAN_BIN names the `chargran` program (default: the
repository's target/release/chargran)."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import chargran

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "packing_seed21.xyz"
SMALL = ROOT / "tests" / "fixtures" / "small_packing_n200_rc6.xyz"
BIN = Path(os.environ.get("CHARGRAN_BIN", ROOT / "target" / "release" / "chargran"))


def test_evaluate_is_bit_identical_to_inspect():
    if not BIN.exists():
        pytest.skip(f"no chargran program at {BIN} (set CHARGRAN_BIN)")
    cli = json.loads(subprocess.run([str(BIN), "inspect", str(EXAMPLE), "--json"], check=True,
                                    capture_output=True, text=True).stdout)
    ev = chargran.read(str(EXAMPLE)).evaluate()
    # Python's json reads the shortest round-trip decimals the program writes: bit for bit.
    assert ev["energy"] == cli["energy"]["total"]
    assert ev["energy_elastic"] == cli["energy"]["elastic"]
    assert ev["energy_electrostatic"] == cli["energy"]["electrostatic"]
    assert ev["energy_field"] == cli["energy"]["field"]
    assert ev["stress"] == (cli["stress"]["xx"], cli["stress"]["xy"], cli["stress"]["yy"])
    assert ev["pressure"] == cli["pressure"]
    assert ev["polarization"] == (cli["polarization"]["x"], cli["polarization"]["y"])
    fx, fy = ev["forces"][:, 0], ev["forces"][:, 1]
    assert np.max(np.sqrt(fx * fx + fy * fy)) == cli["max_force"]


def test_arrays_and_round_trip(tmp_path):
    s = chargran.read(str(EXAMPLE))
    assert s.n == 1000 and s.positions.shape == (1000, 2)
    assert set(np.unique(s.diameters)) == {1.0, 1.4} and set(np.unique(s.charges)) == {-1.0, 1.0}
    out = tmp_path / "again.xyz"
    s.write(str(out))
    assert out.read_bytes() == EXAMPLE.read_bytes()
    t = chargran.State(s.positions, s.diameters, s.charges, s.box_length, s.strain_xy, s.field, s.kn, s.alpha, s.rc)
    t.write(str(tmp_path / "from_arrays.xyz"))
    assert (tmp_path / "from_arrays.xyz").read_bytes() == EXAMPLE.read_bytes()


def test_a_state_from_arrays_is_the_state_from_the_file_bit_for_bit(tmp_path):
    s = chargran.read(str(SMALL))
    # Sheared and in a field, so that every number of the state is in play.
    t = chargran.State(s.positions, s.diameters, s.charges, s.box_length, 0.031, (0.3, -0.2), s.kn, s.alpha, s.rc)
    t.write(tmp_path / "t.xyz")
    s = chargran.read(tmp_path / "t.xyz")
    a, b = s.evaluate(), t.evaluate()
    assert set(a) == set(chargran.Evaluation.__required_keys__)
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    assert a["forces"].dtype == np.float64 and a["forces"].shape == (200, 2)
    assert np.array_equal(s.hessian(sparse=False), t.hessian(sparse=False))


def test_bad_arrays_raise_value_error_naming_the_element():
    s = chargran.read(str(SMALL))
    q = s.charges.copy()
    q[5] = 2.0
    with pytest.raises(ValueError, match=r"charges\[5\]: charge 2.0 is not ±1"):
        chargran.State(s.positions, s.diameters, q, s.box_length, kn=s.kn, alpha=s.alpha, rc=s.rc)
    p = s.positions.copy()
    p[3] = np.nan
    with pytest.raises(ValueError, match=r"positions\[3, 0\]: coordinate NaN"):
        chargran.State(p, s.diameters, s.charges, s.box_length, kn=s.kn, alpha=s.alpha, rc=s.rc)
    with pytest.raises(ValueError, match="one of each per particle"):
        chargran.State(s.positions, s.diameters[:-1], s.charges, s.box_length)
    with pytest.raises(ValueError, match=r"unknown_species.xyz:8: unknown species"):
        chargran.read(str(ROOT / "tests" / "fixtures" / "bad" / "unknown_species.xyz"))
    with pytest.raises(OSError):
        chargran.read(str(ROOT / "no_such_file.xyz"))


def test_arrays_of_any_numbers_are_converted_to_float64():
    s = chargran.read(str(SMALL))
    args = dict(kn=s.kn, alpha=s.alpha, rc=s.rc)
    energy = s.evaluate()["energy"]
    # Byte-swapped and list positions hold the same numbers: the same state, bit for bit.
    for positions in (s.positions.astype(">f8"), s.positions.tolist(), np.asfortranarray(s.positions)):
        t = chargran.State(positions, s.diameters, s.charges, s.box_length, **args)
        assert np.array_equal(t.positions, s.positions) and t.evaluate()["energy"] == energy
    # float32 positions and integer charges are taken as the float64 of their values.
    p32 = s.positions.astype(np.float32)
    t = chargran.State(p32, s.diameters.tolist(), s.charges.astype(np.int64), s.box_length, **args)
    assert np.array_equal(t.positions, p32.astype(np.float64)) and np.array_equal(t.charges, s.charges)
    assert np.array_equal(s.with_positions(s.positions.tolist()).positions, s.positions)
    with pytest.raises(ValueError, match=r"positions must be an N × 2 array of numbers \(float64\), not of shape \[200\]"):
        chargran.State(s.positions[:, 0], s.diameters, s.charges, s.box_length, **args)
    with pytest.raises(ValueError, match="positions must be an N × 2 array of numbers"):
        chargran.State([["a", "b"]], [1.0], [1.0], s.box_length)


def test_a_diameter_other_than_the_models_two_is_refused_naming_them():
    s = chargran.read(str(SMALL))
    d = s.diameters.copy()
    d[7] = 1.2
    with pytest.raises(chargran.InvalidStateError,
                       match=r"diameters\[7\]: diameter 1.2 is not one of the model's two: a disk is small \(diameter 1.0.*"
                             r"large \(diameter 1.4"):
        chargran.State(s.positions, d, s.charges, s.box_length, kn=s.kn, alpha=s.alpha, rc=s.rc)


def energy_at(s, positions):
    t = chargran.State(positions, s.diameters, s.charges, s.box_length, s.strain_xy, s.field, s.kn, s.alpha, s.rc)
    return t.evaluate()["energy"]


def test_forces_are_minus_the_gradient_of_the_energy():
    s = chargran.read(str(SMALL))
    s = chargran.State(s.positions, s.diameters, s.charges, s.box_length, 0.031, (0.3, -0.2), s.kn, s.alpha, s.rc)
    forces = s.evaluate()["forces"]
    h = 1e-6
    worst = 0.0
    for i in (0, 17, 99, 150):
        for a in (0, 1):
            p = s.positions.copy()
            p[i, a] += h
            up = energy_at(s, p)
            p[i, a] -= 2 * h
            down = energy_at(s, p)
            fd = -(up - down) / (2 * h)
            worst = max(worst, abs(fd - forces[i, a]) / max(1.0, abs(forces[i, a])))
    assert worst < 1e-6, worst


def test_hessian_is_minus_the_jacobian_of_the_forces_and_sparse_equals_dense():
    scipy_sparse = pytest.importorskip("scipy.sparse")
    s = chargran.read(str(SMALL))
    dense = s.hessian(sparse=False)
    csr = s.hessian(sparse=True)
    assert isinstance(csr, scipy_sparse.csr_matrix)
    assert np.array_equal(csr.toarray(), dense)
    assert np.array_equal(dense, dense.T)
    h = 1e-6
    for i, a in ((0, 0), (42, 1), (123, 0)):
        forces = []
        for sign in (1, -1):
            p = s.positions.copy()
            p[i, a] += sign * h
            t = chargran.State(p, s.diameters, s.charges, s.box_length, s.strain_xy, s.field, s.kn, s.alpha, s.rc)
            forces.append(t.evaluate()["forces"].ravel())
        column = -(forces[0] - forces[1]) / (2 * h)
        scale = np.max(np.abs(dense[:, 2 * i + a]))
        assert np.max(np.abs(column - dense[:, 2 * i + a])) < 1e-6 * scale


def test_lowest_modes_match_numpy_on_the_translation_complement():
    s = chargran.read(str(SMALL))
    values, vectors = s.lowest_modes(3)
    dense = s.hessian(sparse=False)
    w, v = np.linalg.eigh(dense)
    # Drop the two translations (eigenvalue ~0, eigenvectors uniform per component).
    n = s.n
    t = np.zeros((2 * n, 2))
    t[0::2, 0] = t[1::2, 1] = 1 / np.sqrt(n)
    keep = [k for k in range(2 * n) if np.linalg.norm(t.T @ v[:, k]) < 0.5]
    assert len(keep) == 2 * n - 2
    assert np.allclose(values, w[keep][:3], rtol=1e-9, atol=0)
    for k in range(3):
        r = dense @ vectors[k] - values[k] * vectors[k]
        assert np.linalg.norm(r) < 1e-7 * np.max(np.abs(w)), k
        assert abs(np.linalg.norm(vectors[k]) - 1) < 1e-12
    # Every mode (the dense eigendecomposition takes a large share of 2N).
    every, _ = s.lowest_modes(2 * n - 2)
    assert np.allclose(every, np.sort(w[keep]), rtol=1e-9, atol=0)


def test_with_positions_keeps_all_else_and_validates():
    s = chargran.read(str(SMALL))
    s.evaluate()
    rng = np.random.default_rng(3)
    p = s.positions + 1e-3 * rng.standard_normal(s.positions.shape)
    moved = s.with_positions(p)
    fresh = chargran.State(p, s.diameters, s.charges, s.box_length, s.strain_xy, s.field, s.kn, s.alpha, s.rc)
    assert np.array_equal(moved.positions, p) and np.array_equal(moved.diameters, s.diameters)
    assert (moved.box_length, moved.strain_xy, moved.field, moved.rc) == (s.box_length, s.strain_xy, s.field, s.rc)
    a, b = moved.evaluate(), fresh.evaluate()
    # The same pairs summed in another order at most: equal to rounding.
    assert abs(a["energy"] - b["energy"]) <= 1e-12 * abs(b["energy"])
    assert np.abs(a["forces"] - b["forces"]).max() <= 1e-9 * np.abs(b["forces"]).max()
    p[4] = np.inf
    with pytest.raises(ValueError, match="pos"):
        s.with_positions(p)
    with pytest.raises(ValueError, match="N × 2 = 200 × 2"):
        s.with_positions(p[:-1])

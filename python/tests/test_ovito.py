"""OVITO reads chargran's files: particle count, positions, Radius = d/2, charges and the
Lees–Edwards cell. Skipped where the ovito package is not installed (`pip install ovito`)."""

from pathlib import Path

import numpy as np
import pytest

import chargran

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "tests" / "fixtures" / "small_packing_n200_rc6.xyz"


def test_ovito_reads_a_chargran_file(tmp_path):
    try:
        from ovito.io import import_file
    except ImportError as e:  # not installed, or its shared libraries are missing
        pytest.skip(f"ovito not installable: {e}")
    s = chargran.read(str(SMALL))
    s = chargran.State(s.positions, s.diameters, s.charges, s.box_length, 0.031, (0.3, -0.2), s.kn, s.alpha, s.rc)
    path = tmp_path / "sheared.xyz"
    s.write(str(path))
    data = import_file(str(path)).compute()
    particles = data.particles
    assert particles.count == s.n
    # OVITO's number parser is not correctly rounded: within a few ulp of the written decimals.
    assert np.allclose(np.asarray(particles["Position"])[:, :2], s.positions, rtol=1e-14, atol=0)
    assert not np.asarray(particles["Position"])[:, 2].any()
    # OVITO stores Radius (and Charge) in single precision.
    assert np.array_equal(np.asarray(particles["Radius"]), (s.diameters / 2).astype(np.float32))
    assert np.array_equal(np.asarray(particles["Charge"]), s.charges)
    cell = np.asarray(data.cell[...])  # columns: a, b, c, origin
    L = s.box_length
    assert np.allclose(cell[:, :3], [[L, s.strain_xy * L, 0.0], [0.0, L, 0.0], [0.0, 0.0, 1.0]], rtol=1e-14, atol=0)
    assert list(data.cell.pbc) == [True, True, False]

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


def test_ovito_plays_a_runs_trajectory(tmp_path):
    try:
        from ovito.io import import_file
    except ImportError as e:
        pytest.skip(f"ovito not installable: {e}")
    out = tmp_path / "run"
    chargran.shear(SMALL, out, steps=8, dgamma=2e-3, save_every=2, progress=False)
    run = chargran.read_run(out)
    run.trajectory(tmp_path / "traj.xyz")
    pipeline = import_file(str(tmp_path / "traj.xyz"))
    snapshots = run.snapshots
    assert pipeline.source.num_frames == len(snapshots) == 4
    for frame, snapshot in enumerate(snapshots):
        s, k = snapshot.state, snapshot.step
        data = pipeline.compute(frame)
        particles = data.particles
        assert particles.count == s.n
        assert np.allclose(np.asarray(particles["Position"])[:, :2], s.positions, rtol=1e-14, atol=0)
        assert np.array_equal(np.asarray(particles["Radius"]), (s.diameters / 2).astype(np.float32))
        assert np.array_equal(np.asarray(particles["Charge"]), s.charges)
        # The cell of each frame is sheared by that step's strain.
        L, gamma = s.box_length, run.steps["strain_xy"][k]
        assert gamma == s.strain_xy and gamma > 0
        cell = np.asarray(data.cell[...])
        assert np.allclose(cell[:, :3], [[L, gamma * L, 0.0], [0.0, L, 0.0], [0.0, 0.0, 1.0]], rtol=1e-14, atol=0)
        # The header's keys, as OVITO's global attributes.
        attributes = data.attributes
        assert attributes["step"] == k and attributes["strain_xy"] == gamma
        assert attributes["energy"] == run.steps["energy_total"][k]
        assert attributes["event"] == int(run.steps["event"][k])
        assert tuple(attributes["field"]) == s.field

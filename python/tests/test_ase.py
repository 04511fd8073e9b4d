"""The ASE calculator chargran.ase.Chargran: the energy of a chargran file read by ASE is
State.evaluate()'s bit for bit; forces against ASE's central differences; the stress against
the energy's derivatives under the deformations a Lees–Edwards box can take; ASE's FIRE ends
at chargran.relax's minimum."""

from pathlib import Path

import numpy as np
import pytest

ase = pytest.importorskip("ase")
import ase.io  # noqa: E402
from ase.calculators.fd import calculate_numerical_forces  # noqa: E402
from ase.optimize import FIRE  # noqa: E402

import chargran  # noqa: E402
from chargran.ase import Chargran, read, state_from_atoms  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "tests" / "fixtures" / "small_packing_n200_rc6.xyz"


def state_with(strain=0.0, field=(0.0, 0.0), positions=None):
    s = chargran.read(str(SMALL))
    p = s.positions if positions is None else positions
    return chargran.State(p, s.diameters, s.charges, s.box_length, strain, field, s.kn, s.alpha, s.rc)


@pytest.fixture
def sheared_file(tmp_path):
    path = tmp_path / "sheared.xyz"
    state_with(0.031, (0.3, -0.2)).write(str(path))
    return path


def test_ase_read_and_the_calculator_give_evaluates_numbers(sheared_file):
    s = chargran.read(str(sheared_file))
    ev = s.evaluate()
    atoms = ase.io.read(str(sheared_file))
    atoms.set_initial_charges(atoms.get_charges())
    atoms.calc = Chargran(kn=s.kn, alpha=s.alpha, rc=s.rc, field=s.field)
    assert atoms.get_potential_energy() == ev["energy"]
    forces = atoms.get_forces()
    assert forces.shape == (200, 3) and np.array_equal(forces[:, :2], ev["forces"]) and not forces[:, 2].any()
    sxx, sxy, syy = ev["stress"]
    assert np.array_equal(atoms.get_stress(), [sxx, syy, 0.0, 0.0, 0.0, sxy])
    # chargran.ase.read: the same, with the file's parameters and field.
    again = read(sheared_file)
    assert again.get_potential_energy() == ev["energy"]
    assert again.calc.parameters["field"] == s.field and again.calc.parameters["rc"] == s.rc
    # The state the calculator builds is the file's, bit for bit (γ from the file's strain_xy).
    assert state_from_atoms(again, s.kn, s.alpha, s.rc, s.field).strain_xy == s.strain_xy


def test_atoms_without_what_the_model_needs_are_refused(sheared_file):
    atoms = ase.io.read(str(sheared_file))
    atoms.calc = Chargran(rc=6.0)
    with pytest.raises(ValueError, match="atoms carry no charges"):
        atoms.get_potential_energy()
    atoms = read(sheared_file)
    cell = atoms.cell[:].copy()
    cell[0, 1] = 0.1
    atoms.set_cell(cell)
    with pytest.raises(ValueError, match="not a Lees–Edwards box"):
        atoms.get_potential_energy()


def test_forces_match_central_differences(sheared_file):
    atoms = read(sheared_file)
    forces = atoms.get_forces()
    picked = [0, 17, 63, 111, 199]
    numeric = calculate_numerical_forces(atoms, eps=1e-5, iatoms=picked)
    scale = np.abs(forces).max()
    assert np.abs(numeric - forces[picked]).max() <= 1e-8 * scale
    assert not numeric[:, 2].any()


def energy_after(atoms, cell, positions):
    a = atoms.copy()
    a.set_cell(cell)
    a.positions = positions
    a.calc = Chargran(**atoms.calc.parameters)
    return a.get_potential_energy()


def test_stress_matches_the_energys_derivatives_at_zero_field(tmp_path):
    path = tmp_path / "s.xyz"
    state_with(0.031).write(str(path))
    atoms = read(path)
    stress = atoms.get_stress()
    length = atoms.cell[0, 0]
    volume = atoms.get_volume()
    h = 1e-6

    def sheared(dg):  # simple shear: b_x += δγ L, atoms moved affinely
        cell = atoms.cell[:].copy()
        cell[1, 0] += dg * length
        p = atoms.positions.copy()
        p[:, 0] += dg * p[:, 1]
        return energy_after(atoms, cell, p)

    def scaled(eps):  # isotropic in x and y: the box stays square
        cell = atoms.cell[:].copy()
        cell[:2, :2] *= 1 + eps
        p = atoms.positions.copy()
        p[:, :2] *= 1 + eps
        return energy_after(atoms, cell, p)

    sxy = (sheared(h) - sheared(-h)) / (2 * h * volume)
    trace = (scaled(h) - scaled(-h)) / (2 * h * volume)
    assert abs(sxy - stress[5]) <= 1e-6 * abs(stress[:2]).max()
    assert abs(trace - (stress[0] + stress[1])) <= 1e-6 * abs(stress[:2]).max()
    # The thickness Lz divides: a cell twice as thick has half the stress.
    thick = atoms.copy()
    cell = thick.cell[:].copy()
    cell[2, 2] = 2.0
    thick.set_cell(cell)
    thick.calc = Chargran(**atoms.calc.parameters)
    assert np.array_equal(thick.get_stress(), stress / 2)


def test_ase_fire_ends_at_chargrans_minimum():
    rng = np.random.default_rng(7)
    s = chargran.read(str(SMALL))
    start = state_with(positions=s.positions + 0.003 * rng.standard_normal(s.positions.shape))
    relaxed, report = chargran.relax(start, tol=1e-10)
    assert report["converged"]
    atoms = ase.Atoms(numbers=np.where(start.diameters == 1.0, 1, 2), pbc=(True, True, False),
                      positions=np.column_stack([start.positions, np.zeros(start.n)]),
                      cell=[[start.box_length, 0, 0], [0, start.box_length, 0], [0, 0, 1.0]])
    atoms.set_initial_charges(start.charges)
    atoms.arrays["diameter"] = start.diameters
    atoms.calc = Chargran(kn=start.kn, alpha=start.alpha, rc=start.rc)
    assert FIRE(atoms, logfile=None).run(fmax=1e-6, steps=20000)
    # Net force is zero: FIRE does not move the centre of mass, so no translation to remove.
    # |Δr| ≲ fmax / λ_min (λ_min ≈ 17 here): 1e-7 d; energies agree to fmax² / λ_min.
    assert np.abs(atoms.positions[:, :2] - relaxed.positions).max() <= 1e-6
    assert abs(atoms.get_potential_energy() - report["energy"]) <= 1e-10 * abs(report["energy"])

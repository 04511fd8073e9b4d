"""The ASE calculator chargran.ase.Chargran: the energy of a chargran file read by ASE is
State.evaluate()'s bit for bit; forces against ASE's central differences; the stress against
the energy's derivatives under the deformations a Lees–Edwards box can take; ASE's FIRE, and
LBFGS with the Hessian's scale, end at chargran.relax's minimum (LBFGS's defaults do not).
Both ways between ASE and chargran: what ase.io.write writes of chargran's Atoms reads back
(chargran.read and chargran.ase.read), Atoms built in ASE become the same State; masses are
the model's 1. matscipy's further properties: the Hessian in matscipy's layout against
matscipy's own pair-potential Hessian of the same potential and against central differences
of the forces; the non-affine forces against the forces' derivative under affine shear and
matscipy's; the Born term against matscipy's and the energy's second derivative; the moduli
are State.moduli's."""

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


# --- ASE → chargran, both ways -------------------------------------------------------------

def ase_rounded(x):
    """A number as ASE's extended XYZ writer leaves it: its %16.8f decimal, parsed."""
    return np.vectorize(lambda v: float("%16.8f" % v))(x)


def assert_same_state(back, state, positions=None):
    """back is state (positions: those expected instead of state's), every number bitwise."""
    expected = state.positions if positions is None else positions
    assert np.array_equal(back.positions, expected)
    assert np.array_equal(back.diameters, state.diameters) and np.array_equal(back.charges, state.charges)
    assert back.box_length == state.box_length and back.strain_xy == state.strain_xy
    assert back.field == state.field and (back.kn, back.alpha, back.rc) == (state.kn, state.alpha, state.rc)


def test_what_ase_writes_of_chargran_atoms_reads_back(sheared_file, tmp_path):
    state = chargran.read(str(sheared_file))
    atoms = read(sheared_file)
    energy = atoms.get_potential_energy()
    assert energy == state.evaluate()["energy"]
    path = tmp_path / "rt.xyz"
    ase.io.write(str(path), atoms)
    header = path.read_text().splitlines()[1]
    assert "initial_charges:R:1" in header and "energy=" in header and "forces:R:3" in header
    # ASE rounds the positions to 8 decimals; the rest comes back exactly, in both readers.
    expected = ase_rounded(state.positions)
    assert np.abs(expected - state.positions).max() <= 5e-9 + 1e-14
    rust = chargran.read(str(path))
    assert_same_state(rust, state, positions=expected)
    again = read(path)
    assert np.array_equal(again.positions[:, :2], expected)
    assert np.all(again.get_masses() == 1.0)
    assert_same_state(again.calc.state(again), state, positions=expected)
    assert again.get_potential_energy() == rust.evaluate()["energy"]
    # A file without a 'charge' column and with its results (energy, forces, stress) in it.
    assert "charge:R:1" not in header.replace("initial_charges:R:1", "")


def test_atoms_built_in_ase_become_the_same_state(sheared_file, tmp_path):
    state = chargran.read(str(sheared_file))
    length, gamma = state.box_length, state.strain_xy
    positions = np.column_stack([state.positions, np.zeros(state.n)])
    atoms = ase.Atoms(numbers=np.where(state.diameters == 1.0, 1, 2), positions=positions, pbc=(True, True, False),
                      cell=[[length, 0, 0], [gamma * length, length, 0], [0, 0, 1]])
    atoms.set_initial_charges(state.charges)
    atoms.info["strain_xy"] = gamma
    atoms.calc = Chargran(kn=state.kn, alpha=state.alpha, rc=state.rc, field=state.field)
    # The diameters of the numbers, the strain of info: the State is the file's, bitwise.
    assert_same_state(atoms.calc.state(atoms), state)
    assert atoms.get_potential_energy() == state.evaluate()["energy"]
    # chargran.ase.write: a chargran file, every number exact.
    path = tmp_path / "built.xyz"
    chargran.ase.write(path, atoms)
    assert_same_state(chargran.read(str(path)), state)
    # ase.io.write: read by chargran once atoms.info names the field and parameters.
    plain = tmp_path / "plain.xyz"
    ase.io.write(str(plain), atoms)
    with pytest.raises(chargran.InputError, match=r"plain\.xyz:2: .*atoms\.info\.update\(field=\(0\.0, 0\.0\)"):
        chargran.read(str(plain))
    atoms.info.update(field=state.field, kn=state.kn, alpha=state.alpha, rc=state.rc)
    ase.io.write(str(plain), atoms)
    assert_same_state(chargran.read(str(plain)), state, positions=ase_rounded(state.positions))
    # And the way back: atoms_from_state gives the State again, and its masses are 1.
    back = chargran.ase.atoms_from_state(state)
    assert_same_state(back.calc.state(back), state)
    assert np.array_equal(back.get_masses(), np.ones(state.n))


def test_masses_are_the_models_one(sheared_file, tmp_path):
    atoms = read(sheared_file)
    assert set(atoms.get_chemical_symbols()) == {"H", "He"}
    assert np.array_equal(atoms.get_masses(), np.ones(len(atoms)))
    # They survive ase.io.write (a 'masses' column) and chargran.ase.read sets them anyway.
    path = tmp_path / "m.xyz"
    ase.io.write(str(path), atoms)
    assert np.array_equal(ase.io.read(str(path)).get_masses(), np.ones(len(atoms)))
    ase.io.write(str(path), ase.io.read(str(sheared_file)))
    assert not np.all(ase.io.read(str(path)).get_masses() == 1.0)
    assert np.array_equal(read(path).get_masses(), np.ones(len(atoms)))
    # A chargran file without Z (species A and B only), which ASE cannot read: chargran's reader.
    old = read(SMALL)
    assert np.array_equal(old.get_masses(), np.ones(len(old)))
    assert_same_state(old.calc.state(old), chargran.read(str(SMALL)))


# --- matscipy's properties -----------------------------------------------------------------

def unit_coulomb_derivative(n, r, alpha):
    """f⁽ⁿ⁾(r) of f(r) = erfc(αr)/r, in closed form: erfc⁽ᵏ⁾(αr) = −(2α/√π) (−α)^(k−1)
    H_{k−1}(αr) e^(−α²r²) (physicists' Hermite H) and Leibniz's rule with (1/r)⁽ᵐ⁾ =
    (−1)^m m! / r^(m+1)."""
    from math import comb, factorial

    from numpy.polynomial.hermite import hermval
    from scipy.special import erfc

    r = np.asarray(r, dtype=float)
    total = np.zeros_like(r)
    for k in range(n + 1):
        if k == 0:
            g = erfc(alpha * r)
        else:
            g = -(2 * alpha / np.sqrt(np.pi)) * (-alpha) ** (k - 1) * hermval(alpha * r, [0] * (k - 1) + [1]) \
                * np.exp(-(alpha * r) ** 2)
        m = n - k
        total += comb(n, k) * g * (-1) ** m * factorial(m) / r ** (m + 1)
    return total


def matscipy_model(state):
    """matscipy's PairPotential of MODEL.md's Φ = Φ_elas + Φ_elec for the state's parameters,
    one interaction per pair of species (atomic numbers 1 and 2), in closed form: an independent
    implementation of the potential's derivatives in matscipy's machinery."""
    from math import factorial

    from matscipy.calculators.pair_potential import PairPotential
    from matscipy.calculators.pair_potential.calculator import CutoffInteraction

    kn, alpha, rc = state.kn, state.alpha, state.rc
    taylor = [unit_coulomb_derivative(n, rc, alpha) for n in range(5)]

    class Pair(CutoffInteraction):
        def __init__(self, di, dj):
            super().__init__(rc)
            self.contact = (di + dj) / 2
            self.stiffness = kn * np.sqrt(di * dj / (2 * (di + dj)))

        def term(self, k, r, qi, qj):
            delta = np.clip(self.contact - r, 0.0, None)
            hertz = [0.4 * self.stiffness * delta ** 2.5, -self.stiffness * delta ** 1.5,
                     1.5 * self.stiffness * delta ** 0.5][k]
            x = r - rc
            shift = sum(x ** (n - k) / factorial(n - k) * taylor[n] for n in range(k, 5))
            coulomb = np.where(r < rc, unit_coulomb_derivative(k, r, alpha) - shift, 0.0)
            return hertz + qi * qj * coulomb

        def __call__(self, r, qi, qj):
            return self.term(0, r, qi, qj)

        def first_derivative(self, r, qi, qj):
            return self.term(1, r, qi, qj)

        def second_derivative(self, r, qi, qj):
            return self.term(2, r, qi, qj)

    return PairPotential({(1, 1): Pair(1.0, 1.0), (1, 2): Pair(1.0, 1.4), (2, 2): Pair(1.4, 1.4)})


@pytest.fixture
def small_atoms():
    """The relaxed N = 200 packing (R_c = 6) as Atoms with its Chargran calculator (the fixture
    has no Z column, which ase.io.read would need)."""
    return chargran.ase.atoms_from_state(chargran.read(str(SMALL)))


@pytest.fixture
def matscipy_atoms(small_atoms):
    """The same atoms with matscipy's calculator of the same potential (charges in 'charge')."""
    pytest.importorskip("matscipy")
    atoms = small_atoms.copy()
    atoms.arrays["charge"] = small_atoms.get_initial_charges()
    atoms.calc = matscipy_model(chargran.read(str(SMALL)))
    return atoms


def test_the_matscipy_model_is_chargrans_potential(small_atoms, matscipy_atoms):
    energy = small_atoms.get_potential_energy()
    assert abs(matscipy_atoms.get_potential_energy() - energy) <= 1e-13 * abs(energy)
    # Off a minimum, where the forces are not ~0.
    shaken = [a.copy() for a in (small_atoms, matscipy_atoms)]
    rng = np.random.default_rng(3)
    shift = np.zeros((len(small_atoms), 3))
    shift[:, :2] = 0.01 * rng.standard_normal((len(small_atoms), 2))
    for a, calc in zip(shaken, (Chargran(**small_atoms.calc.parameters), matscipy_model(chargran.read(str(SMALL))))):
        a.positions += shift
        a.calc = calc
    f, g = shaken[0].get_forces(), shaken[1].get_forces()
    assert np.abs(f - g).max() <= 1e-9 * np.abs(f).max()


def test_hessian_in_matscipys_layout(small_atoms, matscipy_atoms):
    import scipy.sparse

    calc = small_atoms.calc
    n = len(small_atoms)
    dense = calc.get_hessian(small_atoms, format="dense")
    sparse = calc.get_hessian(small_atoms)
    assert isinstance(sparse, scipy.sparse.bsr_matrix) and sparse.blocksize == (3, 3)
    assert sparse.shape == dense.shape == (3 * n, 3 * n)
    assert np.array_equal(sparse.toarray(), dense)
    # The x and y rows and columns are State.hessian's, bit for bit; z's are zero.
    xy = (3 * np.arange(n)[:, None] + np.arange(2)).ravel()
    assert np.array_equal(dense[np.ix_(xy, xy)], calc.state(small_atoms).hessian(sparse=False))
    z = 3 * np.arange(n) + 2
    assert not dense[z].any() and not dense[:, z].any()
    assert np.array_equal(calc.get_hessian(small_atoms, format="dense", divide_by_masses=True), dense)
    with pytest.raises(ValueError, match="'sparse'"):
        calc.get_hessian(small_atoms, format="neighbour-list")
    # matscipy's Hessian of the same potential: the same matrix in x and y, block for block.
    theirs = matscipy_atoms.calc.get_hessian(matscipy_atoms, format="sparse")
    assert isinstance(theirs, scipy.sparse.bsr_matrix) and theirs.blocksize == (3, 3)
    theirs = theirs.toarray()
    scale = np.abs(dense).max()
    assert np.abs(theirs[np.ix_(xy, xy)] - dense[np.ix_(xy, xy)]).max() <= 1e-12 * scale
    # (matscipy's 3D pair Hessian puts −Φ'/r on zz, where this 2D model has zero.)
    assert np.abs(theirs[np.ix_(z, z)]).max() > 0


def test_hessian_matches_central_differences_of_the_forces(small_atoms):
    h = small_atoms.calc.get_hessian(small_atoms, format="dense")
    step = 1e-6
    worst = 0.0
    for i in (0, 41, 117, 199):
        for a in range(3):
            col = []
            for sign in (1, -1):
                moved = small_atoms.copy()
                moved.calc = Chargran(**small_atoms.calc.parameters)
                moved.positions[i, a] += sign * step
                col.append(moved.get_forces().ravel())
            numeric = -(col[0] - col[1]) / (2 * step)
            worst = max(worst, np.abs(numeric - h[:, 3 * i + a]).max())
    assert worst <= 1e-8 * np.abs(h).max()


def sheared_copy(atoms, dg):
    """atoms under the affine simple shear δγ: x → x + δγ y, b_x → b_x + δγ L."""
    a = atoms.copy()
    cell = a.cell[:].copy()
    cell[1, 0] += dg * cell[0, 0]
    a.set_cell(cell)
    a.info.pop("strain_xy", None)
    a.positions[:, 0] += dg * a.positions[:, 1]
    a.calc = Chargran(**atoms.calc.parameters)
    return a


def test_non_affine_forces_are_the_forces_derivative_under_affine_shear(small_atoms, matscipy_atoms):
    xi = small_atoms.calc.get_non_affine_forces(small_atoms)
    assert xi.shape == (len(small_atoms), 3) and not xi[:, 2].any()
    assert np.array_equal(xi[:, :2], chargran.read(str(SMALL)).non_affine_forces())
    h = 1e-6
    numeric = -(sheared_copy(small_atoms, h).get_forces() - sheared_copy(small_atoms, -h).get_forces()) / (2 * h)
    assert np.abs(numeric - xi).max() <= 1e-7 * np.abs(xi).max()
    # matscipy's non-affine forces, the forces' derivative under ∂u_x/∂y: −Ξ.
    theirs = matscipy_atoms.calc.get_nonaffine_forces(matscipy_atoms)[:, :, 0, 1]
    assert np.abs(theirs + xi).max() <= 1e-12 * np.abs(xi).max()


def test_born_term_and_moduli(small_atoms, matscipy_atoms):
    calc = small_atoms.calc
    state = chargran.read(str(SMALL))
    moduli = state.moduli()
    assert calc.get_moduli(small_atoms) == moduli
    assert calc.get_shear_modulus(small_atoms) == moduli["shear_modulus"]
    born = calc.get_born_shear_modulus(small_atoms)
    assert born == state.born_shear_modulus()
    assert born == moduli["born_shear"]
    # μ_Born = (1/A) ∂²U/∂γ² at fixed reduced coordinates.
    h = 1e-4
    energies = [sheared_copy(small_atoms, dg).get_potential_energy() for dg in (-h, 0.0, h)]
    second = (energies[0] - 2 * energies[1] + energies[2]) / (h * h * state.box_length ** 2)
    assert abs(second - born) <= 3e-6 * abs(born)
    # matscipy's Born constants (second derivative by the displacement gradient, less its stress
    # term for the Green–Lagrange strain): C_xyxy = μ_Born − σ_yy.
    c = matscipy_atoms.calc.get_born_elastic_constants(matscipy_atoms)
    sigma_yy = small_atoms.get_stress()[1]
    assert abs(c[0, 1, 0, 1] + sigma_yy - born) <= 1e-12 * abs(born)


# --- minimizers in these units -------------------------------------------------------------

def perturbed_atoms():
    rng = np.random.default_rng(7)
    s = chargran.read(str(SMALL))
    start = state_with(positions=s.positions + 0.003 * rng.standard_normal(s.positions.shape))
    relaxed, report = chargran.relax(start, tol=1e-10)
    assert report["converged"]
    return chargran.ase.atoms_from_state(start), relaxed, report


def test_lbfgs_diverges_with_its_defaults_and_converges_with_the_hessians_scale():
    from ase.optimize import LBFGS

    atoms, relaxed, report = perturbed_atoms()
    start = atoms.get_potential_energy()
    LBFGS(atoms, logfile=None).run(fmax=1e-6, steps=40)
    # Its default alpha = 70 takes steps of up to maxstep = 0.2 d into the contacts.
    assert atoms.get_potential_energy() > start + 100.0
    atoms, _, _ = perturbed_atoms()
    alpha = chargran.ase.lbfgs_alpha(atoms)
    assert alpha > 1000.0
    assert LBFGS(atoms, alpha=alpha, logfile=None).run(fmax=1e-6, steps=2000)
    assert np.abs(atoms.positions[:, :2] - relaxed.positions).max() <= 1e-6
    assert abs(atoms.get_potential_energy() - report["energy"]) <= 1e-10 * abs(report["energy"])

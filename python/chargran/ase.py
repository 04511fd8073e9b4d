"""An ASE calculator for chargran's model: ``Chargran(kn=, alpha=, rc=, field=)``, with what
matscipy's calculators offer beyond energy, forces and stress: the Hessian
(:meth:`Chargran.get_hessian`), the non-affine forces Ξ (:meth:`Chargran.get_non_affine_forces`),
the Born shear modulus and the relaxed moduli (:meth:`Chargran.get_born_shear_modulus`,
:meth:`Chargran.get_shear_modulus`, :meth:`Chargran.get_moduli`).

The ``ase.Atoms`` it computes carry

- positions: x and y are the disks' tracked positions [d]; z is ignored (the model is
  two-dimensional: the energy does not depend on it, and the z forces are 0);
- diameters: the per-atom array ``diameter`` [d], else ``radius`` (d/2, as chargran's files and
  OVITO have it), else the atomic numbers as chargran's files write them (Z = 1: d = 1.0,
  Z = 2: d = 1.4);
- charges ±1 [q]: the initial charges (``atoms.set_initial_charges``). ``ase.io.read`` of a
  chargran file files the charge column as results of a SinglePointCalculator, not as
  initial charges: :func:`read` moves them (or ``atoms.set_initial_charges(atoms.get_charges())``
  before the calculator is attached);
- the cell of a Lees–Edwards box, as chargran's files write it: rows a = (L, 0, 0),
  b = (γL, L, 0), c = (0, 0, Lz), pbc (True, True, any); the strain is γ = b_x / L (the
  file's exact ``strain_xy`` where ``atoms.info`` has it and γL is its b_x).

Atoms that this module makes (:func:`read`, :func:`atoms_from_state`) have masses 1, the
model's (MODEL.md, "Units and particles"), set explicitly: ASE would give the H and He of
their atomic numbers 1.008 and 4.0026. ``ase.io.write`` keeps them (a ``masses`` column).

Units are the model's, not ASE's eV and Å: energies [q²/d], forces and Ξ [q²/d²], lengths [d],
Hessian entries [q²/d³].

Stress: ASE's convention, σ = (1/V) ∂E/∂ε (tension positive, pressure = −trace/3), in Voigt
order (xx, yy, zz, yz, xz, xy), per volume V = A·Lz: chargran's two-dimensional stress
(the pair virial per area [q²/d³], tension positive, ``State.evaluate()["stress"]``, MODEL.md
"Observables") divided by the cell's thickness Lz (1 in chargran's files, where it is then the
2D stress itself); σ_zz = σ_yz = σ_xz = 0. It is the pair virial under a field too: the field
energy's change under a deformation, −E·δ(Σ q r), depends on the images the particles are
tracked in and is not invariant under rotations, and is left out (as chargran's σ leaves it
out). Only deformations that keep the box square with a along x are states of the model, so of
ASE's ``calculate_numerical_stress`` (symmetric strains, which make the box rectangular or turn
a) only what the tests compare holds: at zero field, σ_xy against the energy's derivative under
simple shear (b_x → b_x + δγ L, atoms moved affinely) and σ_xx + σ_yy against isotropic
scaling of x and y. The moduli, unlike the stress, are the model's two-dimensional ones (per
area, as ``State.moduli`` gives them), not divided by Lz.

Minimizers: ASE's ``BFGS`` and ``LBFGS`` diverge with their defaults, which are sized for eV
and Å: their first step takes the Hessian to be ``alpha`` = 70 (eV/Å²), while a packing's
largest Hessian eigenvalue is 1.8 × 10⁴ q²/d³ (the N = 200 test packing, K_n = 2 × 10⁴), so the first steps
(up to ``maxstep`` = 0.2 d) push disks deep into each other; at N = 200 from 0.003 d off the
minimum the energy rose by ~7500 q²/d within 20 steps and max|F| stayed ~1500 q²/d² for the
~200 steps tried (ASE 3.30).
Use ``chargran.relax`` (Newton on the model's Hessian: 7 iterations there), ASE's ``FIRE``
with its defaults (dt = 0.1, maxstep = 0.2: ~1100 steps to fmax = 10⁻⁶), or ``LBFGS`` with
``alpha`` set to the largest Hessian eigenvalue (:func:`lbfgs_alpha`: 286 steps there).
"""

from __future__ import annotations

import os
from typing import Optional, Sequence, Tuple, Union

import numpy as np
from ase.calculators.calculator import Calculator, all_changes

from ._chargran import InvalidArgumentError, State

__all__ = ["Chargran", "state_from_atoms", "atoms_from_state", "read", "write", "lbfgs_alpha"]

#: The paper's potential parameters: K_n [q²/d⁴], α [1/d], R_c [d].
DEFAULTS = {"kn": 20000.0, "alpha": 0.1, "rc": 12.5}

#: The model's mass of every disk (MODEL.md, "Units and particles").
MASS = 1.0


def _diameters(atoms) -> np.ndarray:
    if "diameter" in atoms.arrays:
        return np.asarray(atoms.arrays["diameter"], dtype=float)
    if "radius" in atoms.arrays:
        return 2.0 * np.asarray(atoms.arrays["radius"], dtype=float)
    z = atoms.get_atomic_numbers()
    if not np.all((z == 1) | (z == 2)):
        raise InvalidArgumentError("atoms carry no 'diameter' or 'radius' array and atomic numbers other than 1 (d = 1.0) "
                         "and 2 (d = 1.4): set atoms.arrays['diameter'] (1.0 and 1.4 [d]) or the numbers 1 and 2")
    return np.where(z == 1, 1.0, 1.4)


def _box(atoms) -> Tuple[float, float]:
    """(L, γ) of a Lees–Edwards cell [[L, 0, 0], [γL, L, 0], [0, 0, Lz]]."""
    cell = np.asarray(atoms.cell[:], dtype=float)
    length = cell[0, 0]
    if not (cell[0, 1] == 0.0 and cell[0, 2] == 0.0 and cell[1, 2] == 0.0 and cell[2, 0] == 0.0
            and cell[2, 1] == 0.0 and cell[1, 1] == length and length > 0.0):
        raise InvalidArgumentError(f"cell {cell.tolist()} is not a Lees–Edwards box [[L, 0, 0], [γL, L, 0], [0, 0, Lz]] "
                         "(chargran's box is square, with a along x)")
    if not (atoms.pbc[0] and atoms.pbc[1]):
        raise InvalidArgumentError(f"pbc {list(atoms.pbc)}: the box is periodic in x and y")
    gamma = cell[1, 0] / length
    written = atoms.info.get("strain_xy")
    if written is not None and float(written) * length == cell[1, 0]:
        gamma = float(written)
    return length, gamma


def state_from_atoms(atoms, kn: float = DEFAULTS["kn"], alpha: float = DEFAULTS["alpha"],
                     rc: float = DEFAULTS["rc"], field: Sequence[float] = (0.0, 0.0)) -> State:
    """The chargran State of an ``ase.Atoms`` (see the module's documentation for what it must
    carry), checked as chargran's file reader checks a file (InvalidStateError); atoms without
    charges, sizes or a Lees–Edwards cell raise InvalidArgumentError (both ValueErrors)."""
    charges = atoms.get_initial_charges()
    if len(atoms) and not np.any(charges):
        raise InvalidArgumentError("atoms carry no charges: set them with atoms.set_initial_charges(...) (after ase.io.read of "
                         "a chargran file: atoms.set_initial_charges(atoms.get_charges()), or use chargran.ase.read)")
    length, gamma = _box(atoms)
    positions = np.ascontiguousarray(atoms.positions[:, :2], dtype=float)
    return State(positions, _diameters(atoms), np.asarray(charges, dtype=float), length, gamma,
                 (float(field[0]), float(field[1])), kn, alpha, rc)


def atoms_from_state(state: State):
    """The ``ase.Atoms`` of a chargran State, every number exactly: numbers 1 (d = 1.0) and 2
    (d = 1.4), positions (x, y, 0) [d], the cell [[L, 0, 0], [γL, L, 0], [0, 0, 1]] with pbc
    (True, True, False), the arrays ``diameter`` and ``radius`` [d], the initial charges [q],
    masses 1, ``info`` strain_xy, field, kn, alpha and rc (as chargran's files carry them), and
    a :class:`Chargran` calculator with the state's parameters and field."""
    import ase

    n, length, gamma = state.n, state.box_length, state.strain_xy
    positions = np.zeros((n, 3))
    positions[:, :2] = state.positions
    diameters = state.diameters
    atoms = ase.Atoms(numbers=np.where(diameters == 1.0, 1, 2), positions=positions, pbc=(True, True, False),
                      cell=[[length, 0.0, 0.0], [gamma * length, length, 0.0], [0.0, 0.0, 1.0]])
    atoms.arrays["diameter"] = diameters.copy()
    atoms.arrays["radius"] = 0.5 * diameters
    atoms.set_initial_charges(state.charges)
    atoms.set_masses(np.full(n, MASS))
    atoms.info.update(strain_xy=gamma, field=np.array(state.field), kn=state.kn, alpha=state.alpha, rc=state.rc)
    atoms.calc = Chargran(kn=state.kn, alpha=state.alpha, rc=state.rc, field=state.field)
    return atoms


def _parameters(atoms) -> dict:
    """The potential's parameters and field for ``atoms``: its Chargran calculator's, else its
    ``info``'s (as chargran's files carry them), else the defaults."""
    if isinstance(atoms.calc, Chargran):
        p = atoms.calc.parameters
        return {"kn": p["kn"], "alpha": p["alpha"], "rc": p["rc"], "field": tuple(p["field"])}
    info = atoms.info
    return {"kn": float(info.get("kn", DEFAULTS["kn"])), "alpha": float(info.get("alpha", DEFAULTS["alpha"])),
            "rc": float(info.get("rc", DEFAULTS["rc"])),
            "field": tuple(float(f) for f in np.asarray(info.get("field", (0.0, 0.0)), dtype=float))}


class Chargran(Calculator):
    """ASE calculator of chargran's model: energy [q²/d], forces [q²/d²] (N × 3, z = 0) and
    stress (ASE's sign and Voigt conventions per volume A·Lz [q²/d³ / Lz]; see the module), and
    matscipy's further properties: the Hessian, the non-affine forces, the Born and relaxed
    shear moduli and every modulus of ``State.moduli``.

    Parameters: ``kn``: Hertz stiffness K_n [q²/d⁴] (20000); ``alpha``: Coulomb damping α [1/d]
    (0.1); ``rc``: Coulomb cutoff R_c [d] (12.5); ``field``: (E^x, E^y) [q/d²] ((0, 0)), which
    adds U_field = −E·P with P = Σ q_i r_i of the tracked positions."""

    implemented_properties = ["energy", "free_energy", "forces", "stress"]
    default_parameters = {**DEFAULTS, "field": (0.0, 0.0)}
    nolabel = True

    def __init__(self, kn: float = DEFAULTS["kn"], alpha: float = DEFAULTS["alpha"], rc: float = DEFAULTS["rc"],
                 field: Sequence[float] = (0.0, 0.0), **kwargs):
        super().__init__(kn=kn, alpha=alpha, rc=rc, field=tuple(float(f) for f in field), **kwargs)

    def state(self, atoms=None) -> State:
        """The chargran State of ``atoms`` (default: the calculator's) with this calculator's
        parameters."""
        atoms = self.atoms if atoms is None else atoms
        p = self.parameters
        return state_from_atoms(atoms, p["kn"], p["alpha"], p["rc"], p["field"])

    def reset(self):
        super().reset()
        self._state = None

    def set(self, **kwargs):
        changed = super().set(**kwargs)
        if changed:
            self._state = None
        return changed

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        super().calculate(atoms, properties, system_changes)
        previous = getattr(self, "_state", None)
        if previous is not None and set(system_changes) <= {"positions"}:
            # Only the positions moved (an optimizer's step): the previous state's force field
            # (tables, neighbour list) is updated instead of built anew. The numbers can differ
            # from a fresh State's in the last bits (the list's pair order).
            state = previous.with_positions(np.ascontiguousarray(self.atoms.positions[:, :2], dtype=float))
        else:
            state = self.state(self.atoms)
        self._state = state
        ev = state.evaluate()
        n = len(self.atoms)
        forces = np.zeros((n, 3))
        forces[:, :2] = ev["forces"]
        sxx, sxy, syy = ev["stress"]
        # Lz, 1 where the cell has no third vector.
        thickness = float(np.asarray(self.atoms.cell[:])[2, 2]) or 1.0
        self.results = {
            "energy": ev["energy"],
            "free_energy": ev["energy"],
            "forces": forces,
            "stress": np.array([sxx, syy, 0.0, 0.0, 0.0, sxy]) / thickness,
        }

    def _current_state(self, atoms=None) -> State:
        """The State of ``atoms`` (default: the calculator's), the one its energy and forces were
        computed on (computed first where ``atoms`` changed)."""
        self.get_property("energy", atoms)
        return self._state

    def get_hessian(self, atoms=None, format: str = "sparse", divide_by_masses: bool = False):
        """The Hessian ∂²U/∂r∂r [q²/d³] in matscipy's layout: 3N × 3N, row and column 3i + α
        (α = x, y, z), a ``scipy.sparse.bsr_matrix`` of 3 × 3 blocks with ``format="sparse"``
        (as matscipy's ``get_hessian``), a dense ndarray with ``format="dense"``. The x and y
        rows and columns are ``State.hessian``'s entries (MODEL.md, "Hessian"), bit for bit;
        the z rows and columns are zero, since the model's energy does not depend on z (a 3D
        pair potential such as matscipy's would put −Φ'/r on the zz entries of a planar
        configuration). ``divide_by_masses=True`` gives the dynamical matrix H_ij / √(m_i m_j)
        (masses from the atoms; the model's are 1)."""
        state = self._current_state(atoms)
        atoms = self.atoms
        n = state.n
        # Row 2i + α of chargran's Hessian is row 3i + α here.
        embed = (3 * np.arange(n)[:, None] + np.arange(2)[None, :]).ravel()
        scale = None
        if divide_by_masses:
            root = np.sqrt(np.repeat(np.asarray(atoms.get_masses(), dtype=float), 2))
            scale = (root[:, None], root[None, :])
        if format == "dense":
            h2 = state.hessian(sparse=False)
            if scale is not None:
                h2 = h2 / scale[0] / scale[1]
            h = np.zeros((3 * n, 3 * n))
            h[np.ix_(embed, embed)] = h2
            return h
        if format != "sparse":
            raise InvalidArgumentError(f"format={format!r}: 'sparse' (a scipy.sparse.bsr_matrix) or 'dense' (an ndarray)")
        import scipy.sparse

        h2 = state.hessian(sparse=True).tocoo()
        data = h2.data if scale is None else h2.data / scale[0][h2.row, 0] / scale[1][0, h2.col]
        h = scipy.sparse.coo_matrix((data, (embed[h2.row], embed[h2.col])), shape=(3 * n, 3 * n))
        return h.tobsr(blocksize=(3, 3))

    def get_non_affine_forces(self, atoms=None) -> np.ndarray:
        """The non-affine forces Ξ (N × 3, z = 0) [q²/d²] of the simple shear γ (MODEL.md,
        "Non-affine force and moduli"): Ξ_i^α = ∂/∂γ (∂U_pair/∂r_i^α) at fixed reduced
        coordinates, i.e. minus the derivative of the forces under the affine shear
        x → x + δγ y, b_x → b_x + δγ L. It is the shear component of matscipy's
        ``get_nonaffine_forces`` (its [i, α, x, y] entry, the force's derivative under the
        displacement gradient ∂u_x/∂y, is −Ξ_i^α) for the only deformation the box can take."""
        xi = self._current_state(atoms).non_affine_forces()
        out = np.zeros((len(xi), 3))
        out[:, :2] = xi
        return out

    def get_born_shear_modulus(self, atoms=None) -> float:
        """The Born (affine) shear modulus μ_Born = (1/L²) ∂²U_pair/∂γ² at fixed reduced
        coordinates [q²/d³], per area (the model's; ``State.moduli()["born_shear"]``), at any
        state, stable or not."""
        return self._current_state(atoms).born_shear_modulus()

    def get_moduli(self, atoms=None, numeric: bool = False) -> dict:
        """Every modulus of the state by the Hessian formulas, as ``State.moduli(numeric)`` and
        ``chargran inspect --moduli --json`` give them (paper Tables 1–2): ``chi`` [d],
        ``piezo`` [q/d], ``dPy_dgamma`` [q/d], ``electrostriction`` [q/d], ``shear_modulus``
        (relaxed, μ = μ_Born − (1/L²) Ξ·H⁺Ξ + E^x dP^y/dγ) and ``born_shear`` [q²/d³],
        ``lambda_min`` [q²/d³]. The state must be stable and at mechanical equilibrium (a
        RuntimeWarning where max|F| > 10⁻⁶: relax it first)."""
        return self._current_state(atoms).moduli(numeric)

    def get_shear_modulus(self, atoms=None) -> float:
        """The relaxed shear modulus μ = dσ^xy/dγ [q²/d³] (``get_moduli()["shear_modulus"]``)."""
        return self.get_moduli(atoms)["shear_modulus"]


def lbfgs_alpha(atoms) -> float:
    """The largest eigenvalue of the Hessian of ``atoms`` [q²/d³] (their Chargran calculator's):
    the ``alpha`` (initial Hessian) with which ASE's LBFGS converges in these units,
    ``LBFGS(atoms, alpha=lbfgs_alpha(atoms))`` (its default, 70, is sized for eV/Å²)."""
    import scipy.sparse.linalg

    h = atoms.calc.get_hessian(atoms, format="sparse").tocsr()
    return float(scipy.sparse.linalg.eigsh(h, k=1, which="LA", return_eigenvectors=False)[0])


def read(path: Union[str, "os.PathLike[str]"]):
    """``ase.io.read`` of a configuration file, chargran's or what ASE writes of such Atoms:
    the charges as initial charges (the file's ``initial_charges``, else its ``charge`` column,
    which ASE files as the results of a SinglePointCalculator), masses 1 (the model's), and a
    :class:`Chargran` calculator with the file's kn, alpha, rc and field attached (the defaults
    where the file lacks them). A chargran file without the ``Z`` column, which ASE cannot read,
    is read by chargran's reader (:func:`atoms_from_state`)."""
    import ase.io

    try:
        atoms = ase.io.read(os.fspath(path))
    except KeyError:
        # A chargran file without the Z column (species A and B only, the older layout), from
        # which ASE cannot build Atoms: chargran's reader reads it, or says what is wrong.
        from ._chargran import read as read_state

        return atoms_from_state(read_state(os.fspath(path)))
    initial = atoms.arrays.get("initial_charges")
    if initial is None or not np.any(initial):
        results = getattr(atoms.calc, "results", None) or {}
        if "charges" in results:
            atoms.set_initial_charges(np.asarray(results["charges"], dtype=float))
    atoms.set_masses(np.full(len(atoms), MASS))
    atoms.calc = None
    atoms.calc = Chargran(**_parameters(atoms))
    return atoms


def write(path: Union[str, "os.PathLike[str]"], atoms, kn: Optional[float] = None, alpha: Optional[float] = None,
          rc: Optional[float] = None, field: Optional[Sequence[float]] = None) -> None:
    """Write ``atoms`` as chargran's configuration file (``State.write``: every number exact, every
    key that chargran's reader needs): the parameters and field given, else those of the atoms'
    Chargran calculator, else of their ``info``, else the defaults."""
    p = _parameters(atoms)
    given = {"kn": kn, "alpha": alpha, "rc": rc, "field": field}
    p.update({k: v for k, v in given.items() if v is not None})
    state_from_atoms(atoms, p["kn"], p["alpha"], p["rc"], p["field"]).write(os.fspath(path))

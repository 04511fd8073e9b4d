"""An ASE calculator for chargran's model: ``Chargran(kn=, alpha=, rc=, field=)``.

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

Units are the model's, not ASE's eV and Å: energies [q²/d], forces [q²/d²], lengths [d].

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
scaling of x and y.
"""

from __future__ import annotations

import os
from typing import Sequence, Tuple, Union

import numpy as np
from ase.calculators.calculator import Calculator, all_changes

from ._chargran import InvalidArgumentError, State

__all__ = ["Chargran", "state_from_atoms", "read"]

#: The paper's potential parameters: K_n [q²/d⁴], α [1/d], R_c [d].
DEFAULTS = {"kn": 20000.0, "alpha": 0.1, "rc": 12.5}


def _diameters(atoms) -> np.ndarray:
    if "diameter" in atoms.arrays:
        return np.asarray(atoms.arrays["diameter"], dtype=float)
    if "radius" in atoms.arrays:
        return 2.0 * np.asarray(atoms.arrays["radius"], dtype=float)
    z = atoms.get_atomic_numbers()
    if not np.all((z == 1) | (z == 2)):
        raise InvalidArgumentError("atoms carry no 'diameter' or 'radius' array and atomic numbers other than 1 (d = 1.0) "
                         "and 2 (d = 1.4)")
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


class Chargran(Calculator):
    """ASE calculator of chargran's model: energy [q²/d], forces [q²/d²] (N × 3, z = 0) and
    stress (ASE's sign and Voigt conventions per volume A·Lz [q²/d³ / Lz]; see the module).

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


def read(path: Union[str, "os.PathLike[str]"]):
    """``ase.io.read`` of a chargran configuration file with its charges as initial charges and
    a :class:`Chargran` calculator with the file's kn, alpha, rc and field attached."""
    import ase.io

    atoms = ase.io.read(os.fspath(path))
    charges = atoms.get_charges() if atoms.calc is not None else atoms.get_initial_charges()
    atoms.set_initial_charges(charges)
    info = atoms.info
    atoms.calc = Chargran(kn=float(info.get("kn", DEFAULTS["kn"])), alpha=float(info.get("alpha", DEFAULTS["alpha"])),
                          rc=float(info.get("rc", DEFAULTS["rc"])),
                          field=tuple(np.asarray(info.get("field", (0.0, 0.0)), dtype=float)))
    return atoms

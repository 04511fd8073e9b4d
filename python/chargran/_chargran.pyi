"""Type stubs of the native module chargran._chargran (python/src). Units in brackets: lengths
[d], charges [q], energies [q²/d], forces [q²/d²], stresses and stiffnesses [q²/d³], fields
[q/d²], polarizations [q d]."""

import os
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str
#: The columns of steps.csv, in the order they are written.
STEP_COLUMNS: List[str]

_Path = Union[str, "os.PathLike[str]"]

class State:
    """A configuration: N disks in a Lees–Edwards box, with the field and the potential's
    parameters; validated as the file reader validates a file (ValueError)."""

    def __init__(
        self,
        positions: npt.ArrayLike,
        diameters: npt.ArrayLike,
        charges: npt.ArrayLike,
        box_length: float,
        strain_xy: float = 0.0,
        field: Tuple[float, float] = (0.0, 0.0),
        kn: Optional[float] = None,
        alpha: Optional[float] = None,
        rc: Optional[float] = None,
    ) -> None:
        """positions N × 2 [d] (tracked), diameters [d] (1.0 or 1.4), charges (±1) [q], box side
        L [d], shear strain γ, field (E^x, E^y) [q/d²], K_n [q²/d³] (20000), α [1/d] (0.1),
        R_c [d] (12.5); any arrays of numbers, converted to float64."""
    def with_positions(self, positions: npt.ArrayLike) -> "State":
        """This state with the positions N × 2 [d] and all else unchanged (validated), starting
        from a copy of this state's force field: cheap for small moves; numbers may differ from
        a fresh State's in the last bits (the neighbour list's pair order)."""
    def write(self, path: _Path) -> None:
        """Write the state as extended XYZ (atomically; read back bit for bit)."""
    @property
    def n(self) -> int:
        """Number of particles N."""
    @property
    def positions(self) -> npt.NDArray[np.float64]:
        """Positions N × 2 [d], tracked (not wrapped into the box)."""
    @property
    def diameters(self) -> npt.NDArray[np.float64]:
        """Diameters [d]."""
    @property
    def charges(self) -> npt.NDArray[np.float64]:
        """Charges (±1) [q]."""
    @property
    def box_length(self) -> float:
        """Box side L [d]."""
    @property
    def strain_xy(self) -> float:
        """Lees–Edwards shear strain γ."""
    @property
    def field(self) -> Tuple[float, float]:
        """Field (E^x, E^y) [q/d²]."""
    @property
    def kn(self) -> float:
        """Hertz stiffness K_n [q²/d³]."""
    @property
    def alpha(self) -> float:
        """Coulomb damping α [1/d]."""
    @property
    def rc(self) -> float:
        """Coulomb cutoff R_c [d]."""
    def evaluate(self) -> Dict[str, Any]:
        """energy_elastic, energy_electrostatic, energy_field, energy [q²/d]; forces N × 2
        [q²/d²]; stress (σ^xx, σ^xy, σ^yy) [q²/d³], tension positive; pressure [q²/d³];
        polarization (P^x, P^y) [q d]; as `chargran inspect` reports them, bit for bit."""
    def hessian(self, sparse: bool = True) -> Any:
        """The Hessian 2N × 2N (index 2i + α) [q²/d³]: scipy.sparse.csr_matrix, or a dense
        ndarray with sparse=False."""
    def lowest_modes(self, k: int = 1) -> Tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """The k lowest eigenvalues [q²/d³] and unit eigenvectors (k × 2N) on the complement of
        the translations; ValueError where the state is not mechanically stable."""
    def moduli(self, numeric: bool = False) -> Dict[str, Any]:
        """The moduli of `chargran inspect --moduli --json` ("moduli": chi [d²], piezo [q/d],
        dPy_dgamma [q/d], electrostriction [q/d], shear_modulus and born_shear [q²/d³], …);
        numeric=True adds "numeric" (relaxed central differences, their errors, relative
        differences and the Maxwell relation), as `--numeric` does."""

def read(path: _Path) -> State:
    """Read an extended XYZ configuration; ValueError naming the line, OSError."""

def relax(
    state: State, tol: float = 1e-10, minimizer: str = "auto", max_iter: int = 200000
) -> Tuple[State, Dict[str, Any]]:
    """Relax at the state's strain and field as `chargran relax` does: tol is max_i |F_i|
    [q²/d²]; minimizer "auto", "fire" or "newton". Returns the relaxed state and the report
    (converged, path, iterations, force_evaluations, hessian_evaluations, max_force [q²/d²],
    energy [q²/d], lambda_min [q²/d³], wall_time_s [s]; force_floor [q²/d²] where the minimum
    ended above tol within the force floor of its f64 positions, MODEL.md "The force floor")."""

def prepare(
    n: int = 1000,
    phi: float = 0.9,
    seed: int = 1,
    l_in: Optional[float] = None,
    dphi: float = 0.01,
    kn: float = 20000.0,
    alpha: float = 0.1,
    rc: float = 12.5,
) -> Tuple[State, Dict[str, Any]]:
    """The preparation protocol of `chargran prepare` (n a multiple of 4, packing fraction phi,
    seed, initial box side l_in [d] (default 50·√(n/1000)), compression step dphi, K_n [q²/d³], α [1/d], R_c [d]).
    Returns the packing and the summary of `prepare --json`; Ctrl-C raises KeyboardInterrupt."""

def _ramp(
    control: str,
    input: Optional[str],
    out: str,
    resume: bool,
    step: Optional[float],
    steps: Optional[int],
    to: Optional[float],
    tol: Optional[float],
    save_every: Optional[int],
    force: bool,
    event_analysis: bool,
    direction_given: bool,
) -> Dict[str, Any]: ...
def _read_steps(path: _Path) -> Dict[str, npt.NDArray[Any]]: ...
def _read_events(path: _Path) -> List[Dict[str, Any]]: ...
def _read_settings(dir: _Path) -> Dict[str, Any]: ...
def _stopped_reason(dir: _Path) -> Optional[str]: ...

"""Type stubs of the native module chargran._chargran (python/src). Units in brackets: lengths
[d], charges [q], energies [q²/d], forces [q²/d²], stresses, moduli and Hessian entries
[q²/d³], fields [q/d²], polarizations P = (1/L²) Σ q_i r_i [q/d], K_n [q²/d⁴]."""

import os
from typing import Any, Callable, Dict, List, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

from ._results import Evaluation, Moduli, PrepareSummary, RampSummary, RelaxReport

__version__: str

# One class per kind of the library's error (src/error.rs), each also the built-in exception
# it was raised as before (python/src/errors.rs).
class ChargranError(Exception):
    """Base class of every error chargran raises."""

class InputError(ChargranError, ValueError):
    """A configuration or run file is malformed, physically invalid or outside the range where
    f64 results are meaningful; the message names the file and, where one line is at fault,
    the line."""

class InvalidArgumentError(ChargranError, ValueError):
    """An argument is out of range, or arguments conflict; the message names the argument."""

class InvalidStateError(ChargranError, ValueError):
    """A state that is not one of the model's (a State from arrays names the array element at
    fault), or one a computation cannot take (not mechanically stable where moduli need it)."""

class NotConvergedError(ChargranError, RuntimeError):
    """No mechanically stable state was found (physics: e.g. a packing that flows under a
    strong field); a run directory keeps the steps before it and says why in stopped.json."""

class NumericalError(ChargranError, RuntimeError):
    """A numerical method failed for reasons of arithmetic, not physics: a non-finite energy,
    force, stress or Hessian entry, or an eigensolver that did not converge."""

class IoError(ChargranError, OSError):
    """The operating system refused a read or write (a missing file, a full disk); errno is set
    where the system gave one."""

class RunLockedError(ChargranError, RuntimeError):
    """Another process holds the run directory's lock (run.lock, with its PID)."""

class CheckFailedError(ChargranError, RuntimeError):
    """A check ran to its end and found what it checks for."""

class StopRequestedError(ChargranError, RuntimeError):
    """The computation stopped on request without a Python signal handler's exception to raise
    instead (Ctrl-C raises KeyboardInterrupt); what was done is on disk and resumable."""
#: The columns of steps.csv, in the order they are written.
STEP_COLUMNS: List[str]

_Path = Union[str, "os.PathLike[str]"]

class State:
    """A configuration: N disks in a Lees–Edwards box, with the field and the potential's
    parameters; checked as the file reader checks a file (InvalidStateError naming the element
    at fault)."""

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
        L [d], shear strain γ, field (E^x, E^y) [q/d²], K_n [q²/d⁴] (20000), α [1/d] (0.1),
        R_c [d] (12.5); any arrays of numbers, converted to float64. A state that is not the
        model's raises InvalidStateError naming the element (``charges[5]: charge 2.0 is not
        ±1``), arrays of another shape InvalidArgumentError."""
    def with_positions(self, positions: npt.ArrayLike) -> "State":
        """This state with the positions N × 2 [d] and all else unchanged (checked), starting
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
        """Hertz stiffness K_n [q²/d⁴] (Φ_elas = (2/5) K_n √R_eff δ^{5/2}, MODEL.md)."""
    @property
    def alpha(self) -> float:
        """Coulomb damping α [1/d]."""
    @property
    def rc(self) -> float:
        """Coulomb cutoff R_c [d]."""
    def evaluate(self) -> Evaluation:
        """energy_elastic, energy_electrostatic, energy_field, energy [q²/d]; forces N × 2
        [q²/d²]; stress (σ^xx, σ^xy, σ^yy) [q²/d³], tension positive; pressure [q²/d³];
        polarization (P^x, P^y) [q/d]; as `chargran inspect` reports them, bit for bit."""
    def hessian(self, sparse: bool = True, threads: Optional[int] = None) -> Any:
        """The Hessian 2N × 2N (index 2i + α) [q²/d³]: scipy.sparse.csr_matrix, or a dense
        ndarray with sparse=False; threads: the worker threads (default: set_num_threads's, else
        one per core)."""
    def lowest_modes(
        self, k: int = 1, threads: Optional[int] = None
    ) -> Tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """The k lowest eigenvalues [q²/d³] and unit eigenvectors (k × 2N) on the complement of
        the translations; InvalidStateError where the state is not mechanically stable."""
    def moduli(self, numeric: bool = False, threads: Optional[int] = None) -> Moduli:
        """The moduli of `chargran inspect --moduli --json` ("moduli": chi [d], piezo [q/d],
        dPy_dgamma [q/d], electrostriction [q/d], shear_modulus and born_shear [q²/d³], …);
        numeric=True adds "numeric" (relaxed central differences, their errors, relative
        differences and the Maxwell relation), as `--numeric` does; InvalidStateError where the
        state is not mechanically stable."""
    def non_affine_forces(self) -> npt.NDArray[np.float64]:
        """The non-affine force Ξ (N × 2) [q²/d²]: Ξ_i^α = ∂/∂γ (∂U_pair/∂r_i^α) under the
        affine shear at fixed reduced coordinates (MODEL.md); at any state."""
    def born_shear_modulus(self) -> float:
        """μ_Born = (1/L²) ∂²U_pair/∂γ² at fixed reduced coordinates [q²/d³]
        (moduli()["born_shear"], without the factorization); at any state."""

def read(path: _Path) -> State:
    """Read an extended XYZ configuration; InputError naming the line, IoError (an OSError)."""

def relax(
    state: State,
    tol: float = 1e-10,
    minimizer: str = "auto",
    max_iter: int = 200000,
    threads: Optional[int] = None,
) -> Tuple[State, RelaxReport]:
    """Relax at the state's strain and field as `chargran relax` does: tol is max_i |F_i|
    [q²/d²]; minimizer "auto", "fire" or "newton". Returns the relaxed state and the report
    (converged, path, iterations, force_evaluations, hessian_evaluations, max_force [q²/d²],
    energy [q²/d], lambda_min [q²/d³], wall_time_s [s]; force_floor [q²/d²] where the minimum
    ended above tol within the force floor of its f64 positions, MODEL.md "The force floor").
    A relaxation that does not converge is returned with converged False, not raised. threads:
    the worker threads (default: set_num_threads's, else one per core). Ctrl-C stops it between
    its stages and every 100 FIRE iterations and raises KeyboardInterrupt."""

def prepare(
    n: int = 1000,
    phi: float = 0.9,
    seed: int = 1,
    l_in: Optional[float] = None,
    dphi: float = 0.01,
    kn: float = 20000.0,
    alpha: float = 0.1,
    rc: float = 12.5,
    threads: Optional[int] = None,
    progress: Optional[Callable[[Dict[str, Any]], Any]] = None,
) -> Tuple[State, PrepareSummary]:
    """The preparation protocol of `chargran prepare` (n a multiple of 4, packing fraction phi,
    seed, initial box side l_in [d] (default 50·√(n/1000)), compression step dphi, K_n [q²/d⁴], α [1/d], R_c [d]).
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
    threads: Optional[int] = None,
    progress: Optional[Callable[[Dict[str, Any]], Any]] = None,
) -> RampSummary: ...
def set_num_threads(n: Optional[int]) -> None:
    """The worker threads of every later long call given no threads= (None: one per core)."""
def get_num_threads() -> int:
    """The worker threads a long call given no threads= runs on."""
def _write_trajectory(dir: _Path, path: _Path) -> Dict[str, Any]: ...
def _snapshot_files(dir: _Path) -> List[Tuple[int, str]]: ...
def _read_steps(path: _Path) -> Dict[str, npt.NDArray[Any]]: ...
def _read_events(path: _Path) -> List[Dict[str, Any]]: ...
def _read_settings(dir: _Path) -> Dict[str, Any]: ...
def _stopped_reason(dir: _Path) -> Optional[str]: ...

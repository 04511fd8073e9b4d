"""chargran: plasticity of charged amorphous granular solids.

Two-dimensional bidisperse Hertzian disks with charges ±1 and a damped, shifted, smoothed
Coulomb interaction in a Lees–Edwards box (MODEL.md). Units are the model's: lengths in
small-disk diameters [d], charges in [q], energies in [q²/d], forces in [q²/d²], stresses,
moduli and Hessian entries in [q²/d³], fields in [q/d²], polarizations P = (1/L²) Σ q_i r_i in
[q/d], the Hertz stiffness K_n in [q²/d⁴] (Φ_elas = (2/5) K_n √R_eff δ^{5/2}).

- ``read(path)``, ``State(...)``: a configuration, its energies, forces, stress, Hessian,
  lowest modes, non-affine forces and moduli (``State.evaluate``, ``hessian``, ``lowest_modes``,
  ``non_affine_forces``, ``born_shear_modulus``, ``moduli``);
- ``relax``, ``prepare``: the minimizer and the preparation protocol of ``chargran relax`` and
  ``chargran prepare``;
- ``shear``, ``field``: the AQS ramps of ``chargran shear`` / ``chargran field`` into a run
  directory (Ctrl-C stops them between steps, resumable with ``resume=True``);
- ``read_run``: a run directory's steps, settings, events (u and Ψ_min loaded on demand),
  final state and stop reason;
- ``chargran.ase.Chargran``: an ASE calculator (energy, forces, stress, and as matscipy's
  calculators the Hessian, the non-affine forces, the Born term and the moduli);
  ``chargran.ase.read``/``write``/``atoms_from_state``: Atoms both ways, with masses 1.
- ``set_num_threads``: the worker threads of the long calls (each also takes ``threads=``);
  ``progress=`` of ``prepare``, ``shear`` and ``field``: a callable (``tqdm_progress(bar)``,
  or the default line on stderr every 5 s; False for none; ``chargran._progress``);
- ``Run.snapshots``, ``Run.trajectory(path)``: a run's snapshots, and all of them as one
  multi-frame extended XYZ that OVITO plays (``chargran trajectory``).

Results are dicts typed by ``RelaxReport``, ``PrepareSummary``, ``Moduli``, ``Evaluation`` and
``RampSummary``. Errors are ``ChargranError``s, one class per kind of failure, each also the
built-in exception it was before: ``InputError`` (a bad file), ``InvalidArgumentError``,
``InvalidStateError`` (ValueError); ``NotConvergedError`` (no stable state), ``NumericalError``,
``RunLockedError`` (another process runs in the directory), ``CheckFailedError``,
``StopRequestedError`` (RuntimeError); ``IoError`` (OSError). Ctrl-C raises KeyboardInterrupt.
"""

from __future__ import annotations

import os
import tempfile
from typing import Any, Callable, Dict, Optional, Union

from . import _progress

try:
    from . import _chargran
except ImportError as e:  # the source tree python/chargran, without the built native module
    raise ImportError(f"chargran's native module chargran._chargran is not in {os.path.dirname(__file__)}: build "
                      "and install the package (pip install ./python, or maturin develop in python/), and import it "
                      "from outside python/ (python -m puts the current directory first on sys.path)") from e
from ._chargran import (
    ChargranError,
    CheckFailedError,
    InputError,
    InvalidArgumentError,
    InvalidStateError,
    IoError,
    NotConvergedError,
    NumericalError,
    RunLockedError,
    State,
    StopRequestedError,
    __version__,
    get_num_threads,
    read,
    relax,
    set_num_threads,
)
from ._progress import TextProgress, tqdm_progress
from ._results import (
    Evaluation,
    Flowed,
    Moduli,
    Piezo,
    Polarizability,
    PrepareSummary,
    RampSummary,
    RelaxReport,
    StageTimes,
)
from ._run import Event, Run, Snapshot, read_run

__all__ = [
    "State",
    "read",
    "relax",
    "prepare",
    "set_num_threads",
    "get_num_threads",
    "TextProgress",
    "tqdm_progress",
    "shear",
    "field",
    "read_run",
    "Run",
    "Event",
    "Snapshot",
    "RelaxReport",
    "Flowed",
    "PrepareSummary",
    "StageTimes",
    "Moduli",
    "Polarizability",
    "Piezo",
    "Evaluation",
    "RampSummary",
    "ChargranError",
    "InputError",
    "InvalidArgumentError",
    "InvalidStateError",
    "NotConvergedError",
    "NumericalError",
    "IoError",
    "RunLockedError",
    "CheckFailedError",
    "StopRequestedError",
    "__version__",
]

PathLike = Union[str, "os.PathLike[str]"]


def _ramp(
    control: str,
    state_or_path: Union[State, PathLike, None],
    out: Optional[PathLike],
    resume: bool,
    step: Optional[float],
    steps: Optional[int],
    to: Optional[float],
    tol: Optional[float],
    save_every: Optional[int],
    force: bool,
    event_analysis: bool,
    direction_given: bool,
    threads: Optional[int],
    progress: Any,
) -> RampSummary:
    progress = _progress.resolve(progress)
    if out is None:
        raise InvalidArgumentError("out (the run directory) is required")
    out = os.fspath(out)
    if isinstance(state_or_path, State):
        # The ramp starts from a configuration file (run.toml records its path; the run keeps
        # its own copy, input.xyz): a State is written to a temporary file for the start.
        with tempfile.TemporaryDirectory(prefix="chargran-") as tmp:
            path = os.path.join(tmp, "input.xyz")
            state_or_path.write(path)
            return _chargran._ramp(control, path, out, resume, step, steps, to, tol, save_every, force,
                                   event_analysis, direction_given, threads, progress)
    path = None if state_or_path is None else os.fspath(state_or_path)
    return _chargran._ramp(control, path, out, resume, step, steps, to, tol, save_every, force,
                           event_analysis, direction_given, threads, progress)


def shear(
    state_or_path: Union[State, PathLike, None] = None,
    out: Optional[PathLike] = None,
    *,
    to_strain: Optional[float] = None,
    dgamma: Optional[float] = None,
    steps: Optional[int] = None,
    tol: Optional[float] = None,
    save_every: Optional[int] = None,
    event_analysis: bool = True,
    force: bool = False,
    resume: bool = False,
    threads: Optional[int] = None,
    progress: Union[None, bool, Callable[[Dict[str, Any]], Any]] = None,
) -> RampSummary:
    """AQS simple shear into the run directory ``out``, as ``chargran shear IN --out OUT`` runs it
    (same settings, same defaults, the same files byte for byte apart from the command line
    that run.toml and events.json record).

    ``state_or_path``: a State or an extended XYZ file. ``to_strain`` (the target γ) or ``steps``
    (their number), one of them; ``dgamma``: the strain step Δγ (default 1e-4); ``tol``: the force
    tolerance max_i |F_i| [q²/d²] (default 1e-10); ``save_every``: a snapshot every this many
    steps (default 0: none); ``event_analysis=False`` detects events without analysing them
    (``--no-event-analysis``); ``force=True`` replaces a run directory (``--force``).

    ``resume=True`` continues the run in ``out`` from its checkpoint with the settings of its
    run.toml (``--resume OUT``): then no state and no setting may be given.

    ``threads``: the worker threads (default: ``set_num_threads``'s, else one per core; run.toml
    records the count used; results are bit-identical for any count). ``progress``: a callable
    given a dict per step (stage, step, total, fraction, status, events, log, elapsed_s;
    ``chargran._progress``), e.g. ``tqdm_progress(tqdm.tqdm())``; None (default) writes a line on
    stderr every 5 s, False nothing. An exception it raises stops the run as Ctrl-C does.

    Returns the summary: steps, events (detected), analysed_events, final_control,
    wall_time_s, median_step_s, mean_event_analysis_s [s]. The GIL is released while it runs; Ctrl-C stops it after the
    current step's checkpoint and raises KeyboardInterrupt, and ``shear(out=OUT, resume=True)``
    (or ``chargran shear --resume OUT``) finishes it with the files an uninterrupted run writes.
    A run that finds no stable state stops there and raises NotConvergedError, its steps so far
    kept (``read_run(out).stopped`` says why); a directory another process runs in raises
    RunLockedError; a bad input file InputError, a bad argument InvalidArgumentError.
    """
    return _ramp("strain_xy", state_or_path, out, resume, dgamma, steps, to_strain, tol, save_every, force,
                 event_analysis, False, threads, progress)


def field(
    state_or_path: Union[State, PathLike, None] = None,
    out: Optional[PathLike] = None,
    *,
    direction: Optional[str] = None,
    to_field: Optional[float] = None,
    dfield: Optional[float] = None,
    steps: Optional[int] = None,
    tol: Optional[float] = None,
    save_every: Optional[int] = None,
    event_analysis: bool = True,
    force: bool = False,
    resume: bool = False,
    threads: Optional[int] = None,
    progress: Union[None, bool, Callable[[Dict[str, Any]], Any]] = None,
) -> RampSummary:
    """AQS field ramp into the run directory ``out``, as ``chargran field IN --out OUT`` runs it
    (same settings, same defaults, the same files).

    ``direction``: "x" (default) or "y", the component E^x or E^y that is raised;
    ``to_field`` (the target E [q/d²]) or ``steps``; ``dfield``: the field step ΔE [q/d²]
    (``--de``, default 0.01); ``tol``, ``save_every``, ``event_analysis``, ``force``, ``resume``
    ``threads``, ``progress`` and the summary as for :func:`shear`; Ctrl-C stops it the same way.
    """
    d = "x" if direction is None else direction
    if d not in ("x", "y"):
        raise InvalidArgumentError(f"direction {d!r}: expected 'x' or 'y'")
    return _ramp("field_" + d, state_or_path, out, resume, dfield, steps, to_field, tol, save_every, force,
                 event_analysis, direction is not None, threads, progress)


def prepare(
    n: int = 1000,
    phi: float = 0.9,
    seed: int = 1,
    l_in: Optional[float] = None,
    dphi: float = 0.01,
    kn: float = 20000.0,
    alpha: float = 0.1,
    rc: float = 12.5,
    *,
    threads: Optional[int] = None,
    progress: Union[None, bool, Callable[[Dict[str, Any]], Any]] = None,
):
    return _chargran.prepare(n, phi, seed, l_in, dphi, kn, alpha, rc, threads, _progress.resolve(progress))


prepare.__doc__ = (_chargran.prepare.__doc__ or "") + """

``progress=None`` (the default) writes a line on stderr at each stage and every 5 s of the
compression; ``progress=False`` nothing; a callable gets the dicts of ``chargran._progress``."""

"""The results of ``relax``, ``prepare``, ``State.moduli``, ``State.evaluate`` and the ramps, as
typed dictionaries: at run time they are the dicts the functions return (the keys and numbers
of the program's ``--json`` output, so ``report["converged"]`` and comparisons with that
output work as with any dict); for a type checker they say every key's type. Units in
brackets as in the package's docstring; a number the program writes as null (NaN) is None."""

from __future__ import annotations

from typing import Any, Dict, Tuple, TypedDict

import numpy as np
import numpy.typing as npt


class Flowed(TypedDict):
    """Where the flow criterion stopped a relaxation."""

    #: The particles' mean displacement from the relaxation's start [d].
    mean_displacement: float
    #: The criterion it exceeded [d].
    criterion: float


class _RelaxReportKeys(TypedDict):
    converged: bool
    iterations: int
    force_evaluations: int
    hessian_evaluations: int
    max_force: float
    energy: float
    lambda_min: float
    path: str
    wall_time_s: float


class RelaxReport(_RelaxReportKeys, total=False):
    """The report of ``relax`` (``chargran relax --json``): ``converged`` (max|F| ≤ tol, or
    within the force floor where tol lies below it, and λ_min > 0), ``iterations``,
    ``force_evaluations``, ``hessian_evaluations``, ``max_force`` [q²/d²], ``energy`` [q²/d],
    ``lambda_min`` [q²/d³] (None where not computed), ``path`` (the methods taken, e.g.
    "newton+fire+newton"), ``wall_time_s`` [s]; ``flowed`` only where the flow criterion
    stopped it, ``force_floor`` [q²/d²] only where the minimum ended above tol within the
    force floor (MODEL.md, "The force floor")."""

    flowed: Flowed
    force_floor: float


class StageTimes(TypedDict):
    """Wall time of each stage of ``prepare`` [s]."""

    placement: float
    damped_md: float
    compression: float
    final_relaxation: float


class PrepareSummary(TypedDict):
    """The summary of ``prepare`` (``chargran prepare --json``)."""

    n: int
    #: Final box side L [d].
    box_length: float
    #: Final packing fraction φ.
    phi: float
    #: [q²/d³]
    pressure: float
    #: [q²/d²]
    max_force: float
    #: [q²/d³]
    lambda_min: float
    #: Particles with fewer than 3 Hertz contacts.
    rattlers: int
    mean_contacts: float
    md_steps: int
    compression_steps: int
    #: FIRE iterations of the compression, all steps together.
    compression_iterations: int
    #: Compression steps whose FIRE run reached its iteration budget before the tolerance.
    compression_steps_at_budget: int
    seed: int
    #: [s]
    wall_time_s: float
    stage_times_s: StageTimes
    final_relaxation: RelaxReport


class Polarizability(TypedDict):
    """χ = dP/dE [d]."""

    xx: float
    xy: float
    yy: float


class Piezo(TypedDict):
    """Σ = dP^x/dγ = A + B [q/d]: ``affine`` A = P^y, ``nonaffine`` B."""

    total: float
    affine: float
    nonaffine: float


class _ModuliKeys(TypedDict):
    chi: Polarizability
    piezo: Piezo
    #: dP^y/dγ [q/d]
    dPy_dgamma: float
    #: e = dσ^xy/dE^x [q/d]
    electrostriction: float
    #: μ = dσ^xy/dγ [q²/d³]
    shear_modulus: float
    #: μ_Born [q²/d³]
    born_shear: float
    #: λ_min [q²/d³]
    lambda_min: float


class Moduli(_ModuliKeys, total=False):
    """The moduli of ``State.moduli`` by the Hessian formulas (paper Eqs. 8–14), the "moduli" of
    ``chargran inspect --moduli --json``; ``numeric`` only with ``numeric=True``: what
    ``inspect --numeric`` adds (the same moduli by relaxed central differences, their
    Richardson errors, relative differences from the formulas, the Maxwell relation both ways
    and the steps)."""

    numeric: Dict[str, Any]


class Evaluation(TypedDict):
    """The observables of ``State.evaluate``, as ``chargran inspect`` reports them."""

    #: U_elas, U_elec, U_field and their sum U [q²/d].
    energy_elastic: float
    energy_electrostatic: float
    energy_field: float
    energy: float
    #: N × 2 [q²/d²]
    forces: npt.NDArray[np.float64]
    #: (σ^xx, σ^xy, σ^yy) [q²/d³], tension positive.
    stress: Tuple[float, float, float]
    #: [q²/d³]
    pressure: float
    #: (P^x, P^y) = (1/L²) Σ q_i r_i [q/d].
    polarization: Tuple[float, float]


class RampSummary(TypedDict):
    """What ``shear`` and ``field`` return: steps done, events detected (the steps flagged in
    steps.csv), of them the events analysed (events.json), the final control value (γ, or E
    [q/d²]), and the wall time of this call, the median step and the mean event analysis [s]."""

    steps: int
    events: int
    analysed_events: int
    final_control: float
    wall_time_s: float
    median_step_s: float
    mean_event_analysis_s: float

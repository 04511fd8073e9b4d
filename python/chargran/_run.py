"""``read_run``: a run directory of ``shear`` or ``field`` (docs/run-directories.md, "Run directories") read
through the library's parsers of steps.csv, run.toml and events.json."""

from __future__ import annotations

import os
from typing import Any, Dict, List, Optional, Union

import numpy as np

from . import _chargran
from ._chargran import State

PathLike = Union[str, "os.PathLike[str]"]


class Event:
    """One analysed plastic event: the record of events.json (docs/run-directories.md, "``events.json``", has
    every field: ``event["onset"]``, ``event.record``), with the event's arrays loaded from its
    .npy files when first asked for.

    ``u``: the normalized displacement across the event, N × 2; ``psi``: Ψ_min at the last
    stable state (the lower end of the bracket), N × 2 (unit vectors in the flat 2N sense);
    ``state``: that last stable state (a State)."""

    def __init__(self, directory: str, record: Dict[str, Any]):
        self.directory = directory
        self.record = record
        self._u: Optional[np.ndarray] = None
        self._psi: Optional[np.ndarray] = None
        self._state: Optional[State] = None

    def __getitem__(self, key: str) -> Any:
        return self.record[key]

    def keys(self):
        return self.record.keys()

    @property
    def step(self) -> int:
        """The protocol step that ended at the event (the ``step`` column of steps.csv)."""
        return self.record["step"]

    @property
    def onset(self) -> float:
        """c_P, the midpoint of the final bracket (γ, or E^x / E^y [q/d²])."""
        return self.record["onset"]

    def _path(self, key: str) -> str:
        name = self.record.get(key)
        if not name:
            raise FileNotFoundError(f"event at step {self.step}: events.json names no {key!r} file")
        return os.path.join(self.directory, name)

    @property
    def u(self) -> np.ndarray:
        """u, the normalized displacement from the last stable state to the post-event minimum,
        N × 2 [d/d: unit norm over all 2N components] (events/event_NNN_u.npy)."""
        if self._u is None:
            self._u = np.load(self._path("u"))
        return self._u

    @property
    def psi(self) -> np.ndarray:
        """Ψ_min at the last stable state, N × 2 (unit norm over all 2N components)
        (events/event_NNN_psi.npy)."""
        if self._psi is None:
            self._psi = np.load(self._path("psi"))
        return self._psi

    @property
    def state(self) -> State:
        """The last stable state before the event (events/event_NNN_state.xyz)."""
        if self._state is None:
            self._state = _chargran.read(self._path("state"))
        return self._state

    def __repr__(self) -> str:
        return (f"Event(step={self.step}, control={self.record.get('control')!r}, onset={self.onset!r}, "
                f"saddle_node={self.record.get('saddle_node')!r})")


class Snapshot:
    """One snapshot of a run (snapshots/step_NNNNNN.xyz, every ``save_every`` steps): its
    ``step``, its ``path``, and its ``state`` read when first asked for."""

    def __init__(self, step: int, path: str):
        self.step = step
        self.path = path
        self._state: Optional[State] = None

    @property
    def state(self) -> State:
        """The state at the end of the step (read from ``path``)."""
        if self._state is None:
            self._state = _chargran.read(self.path)
        return self._state

    def __repr__(self) -> str:
        return f"Snapshot(step={self.step}, path={self.path!r})"


class Run:
    """A run directory read by :func:`read_run`.

    - ``steps``: the columns of steps.csv as a dict of numpy arrays keyed by the column names
      (``step``, ``strain_xy``, ``field_x``, ``field_y``, ``energy_total`` … ``lambda_min``,
      ``iterations``, ``event``; docs/run-directories.md, "Run directories"), one entry per step, step 0 the
      relaxed input; ``steps_frame()`` gives them as a pandas DataFrame;
    - ``settings``: run.toml as a dict (the protocol, control, start, step, steps, tol, the event
      settings and the provenance);
    - ``events``: a list of :class:`Event` (events.json), the u and Ψ_min arrays loaded on demand;
    - ``final``: the final state (final.xyz) where the run finished, else None;
    - ``stopped``: why the run stopped early (stopped.json: no stable state found), else None;
    - ``finished``: whether final.xyz is there;
    - ``snapshots``: a list of :class:`Snapshot` (step, path, state read on demand), in step
      order; ``trajectory(path)`` writes them as one multi-frame extended XYZ for OVITO.
    """

    def __init__(self, directory: PathLike):
        self.directory = os.fspath(directory)
        self.settings: Dict[str, Any] = _chargran._read_settings(self.directory)
        steps_file = os.path.join(self.directory, "steps.csv")
        # A run stopped during its initial relaxation has no steps.csv yet: no rows.
        self.steps: Dict[str, np.ndarray] = (_chargran._read_steps(steps_file) if os.path.exists(steps_file) else
                                             {name: np.zeros(0, dtype=np.int64 if name in ("step", "iterations") else
                                                             bool if name == "event" else float)
                                              for name in _chargran.STEP_COLUMNS})
        events_file = os.path.join(self.directory, "events.json")
        records = _chargran._read_events(events_file) if os.path.exists(events_file) else []
        self.events: List[Event] = [Event(self.directory, r) for r in records]
        self.stopped: Optional[str] = _chargran._stopped_reason(self.directory)
        self._final: Optional[State] = None

    @property
    def finished(self) -> bool:
        return os.path.exists(os.path.join(self.directory, "final.xyz"))

    @property
    def final(self) -> Optional[State]:
        """The final state (final.xyz), None where the run has not finished."""
        if self._final is None and self.finished:
            self._final = _chargran.read(os.path.join(self.directory, "final.xyz"))
        return self._final

    @property
    def snapshots(self) -> List[Snapshot]:
        """The run's snapshots (snapshots/step_NNNNNN.xyz), in step order; empty where the run
        writes none (``save_every=0``)."""
        return [Snapshot(step, os.fspath(path)) for step, path in _chargran._snapshot_files(self.directory)]

    def trajectory(self, path: PathLike) -> Dict[str, Any]:
        """Write the snapshots to ``path`` as one multi-frame extended XYZ, the bytes of
        ``chargran trajectory DIR -o PATH`` (docs/run-directories.md, "Trajectories"): one frame per snapshot in
        step order, each with chargran's columns and Lattice (the sheared cell), strain_xy,
        field, and the step's ``step``, ``energy`` [q²/d] and ``event`` (1/0) from steps.csv.
        OVITO plays it as an animation; ``ase.io.read(path, ":")`` reads every frame. Returns
        ``{"steps": [...], "left_out": [...], "n": N}`` (left_out: snapshots without their
        steps.csv row yet). A run without snapshots raises InputError; a ``path`` that is a
        directory InvalidArgumentError."""
        return _chargran._write_trajectory(self.directory, os.fspath(path))

    def steps_frame(self):
        """steps.csv as a pandas DataFrame (the same columns; pandas must be installed)."""
        try:
            import pandas
        except ImportError as e:
            raise ImportError("Run.steps_frame() needs pandas (pip install pandas); Run.steps holds the "
                              "same columns as numpy arrays") from e
        return pandas.DataFrame(self.steps)

    def __repr__(self) -> str:
        return (f"Run({self.directory!r}, protocol={self.settings.get('protocol')!r}, "
                f"steps={len(self.steps['step'])}, events={len(self.events)}, finished={self.finished})")


def read_run(directory: PathLike) -> Run:
    """Read the run directory ``directory`` of ``shear`` or ``field`` (finished, interrupted or
    stopped) as a :class:`Run`: steps, settings, events, final state, stop reason. A file the
    library's readers refuse raises InputError (a ValueError) naming the file and line or key;
    a missing one IoError (an OSError)."""
    return Run(directory)

"""Progress of the long calls (``prepare``, ``shear``, ``field``): what their ``progress=``
argument takes.

``progress`` is a callable given one dict per report, with the GIL held, in the thread that
made the call or a worker thread of it:

- ``stage``: the call and, for ``prepare``, its stage ("shear", "prepare: compression", …);
- ``step``, ``total``: steps done and in all (a ramp's protocol steps; ``prepare``'s stage in
  thousandths), ``fraction`` = step/total;
- ``status``: the command-line program's status line ("strain_xy = 0.001200  events 1");
- ``events``: plastic events detected so far (ramps), else None;
- ``log``: a line of the program's log (an event analysed, a step that is not an event), else
  None;
- ``elapsed_s``: seconds since the call started.

An exception the callable raises stops the call at its next check (a ramp after the current
step's checkpoint, resumable) and is raised from it. ``progress=None`` (the default) writes a
line on ``sys.stderr`` at most every 5 s (:class:`TextProgress`, which notebooks show);
``progress=False`` shows nothing. :func:`tqdm_progress` adapts a ``tqdm`` bar.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Callable, Dict, Optional, Union

Report = Dict[str, Any]


class TextProgress:
    """The default progress: one line on ``sys.stderr`` (``stream``) at most every ``every``
    seconds, and every log line; e.g. ``chargran shear: step 120/1000 (12%), strain_xy =
    0.012000  events 2, 34 s``."""

    def __init__(self, every: float = 5.0, stream: Any = None):
        self.every = every
        self.stream = stream
        self._last: Optional[float] = None
        self._stage: Optional[str] = None

    def __call__(self, p: Report) -> None:
        stream = self.stream if self.stream is not None else sys.stderr
        if p["log"] is not None:
            stream.write(f"chargran {p['stage']}: {p['log']}\n")
            return
        now = time.monotonic()
        done = p["total"] > 0 and p["step"] >= p["total"]
        quiet = self._last is not None and now - self._last < self.every
        if quiet and not done and p["stage"] == self._stage:
            return
        self._last, self._stage = now, p["stage"]
        if p["status"] == "started":
            where = f"started, {p['total']} steps ({p['step']} done before)"
        elif p["stage"].startswith("prepare"):
            where = f"{100 * p['fraction']:.0f}%"
        else:
            where = f"step {p['step']}/{p['total']} ({100 * p['fraction']:.0f}%)" if p["total"] else "started"
        status = f", {p['status']}" if p["status"] and p["status"] != "started" else ""
        stream.write(f"chargran {p['stage']}: {where}{status}, {p['elapsed_s']:.0f} s\n")
        stream.flush()


def tqdm_progress(bar: Any) -> Callable[[Report], None]:
    """A progress callable that drives the tqdm bar ``bar`` (``tqdm.tqdm()`` or
    ``tqdm.auto.tqdm()``): its total and position from each report, the status as postfix, log
    lines written above it."""

    def update(p: Report) -> None:
        if p["log"] is not None:
            bar.write(f"chargran {p['stage']}: {p['log']}")
            return
        if bar.total != p["total"]:
            bar.reset(total=p["total"])
        bar.update(p["step"] - bar.n)
        bar.set_description(p["stage"], refresh=False)
        if p["status"]:
            bar.set_postfix_str(p["status"], refresh=False)

    return update


def resolve(progress: Union[None, bool, Callable[[Report], Any]]) -> Optional[Callable[[Report], Any]]:
    """The callable a call reports to: the default's for None or True, none for False."""
    if progress is None or progress is True:
        return TextProgress()
    if progress is False:
        return None
    if not callable(progress):
        from ._chargran import InvalidArgumentError

        raise InvalidArgumentError(f"progress={progress!r}: expected a callable, None (a line on stderr every 5 s) "
                                   "or False (nothing)")
    return progress

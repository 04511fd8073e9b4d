"""The package as a scientific library: worker threads (`threads=`, `set_num_threads`, recorded
in run.toml), progress through a callable (tqdm where installed, the default line on stderr,
an exception raised in it stops the run resumably), Ctrl-C during `relax`, and a run's
snapshots and trajectory (the bytes of `chargran trajectory`)."""

import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import chargran

try:
    import tomllib
except ImportError:  # Python < 3.11
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "tests" / "fixtures" / "small_packing_n200_rc6.xyz"
BIN = Path(os.environ.get("CHARGRAN_BIN", ROOT / "target" / "release" / "chargran"))


def test_threads_are_used_and_recorded_and_change_no_bit(tmp_path):
    s = chargran.read(str(SMALL))
    chargran.shear(SMALL, tmp_path / "one", steps=3, dgamma=1e-3, threads=1, progress=False)
    chargran.shear(SMALL, tmp_path / "three", steps=3, dgamma=1e-3, threads=3, progress=False)
    for name, n in [("one", 1), ("three", 3)]:
        assert tomllib.loads((tmp_path / name / "run.toml").read_text())["provenance"]["threads"] == n
    assert (tmp_path / "one" / "steps.csv").read_bytes() == (tmp_path / "three" / "steps.csv").read_bytes()
    assert s.moduli(threads=1) == s.moduli(threads=2)
    assert (s.hessian(sparse=False, threads=1) == s.hessian(sparse=False, threads=2)).all()
    assert np.array_equal(s.lowest_modes(2, threads=1)[0], s.lowest_modes(2, threads=2)[0])
    r1, r3 = chargran.relax(s, threads=1), chargran.relax(s, threads=3)
    assert np.array_equal(r1[0].positions, r3[0].positions)
    # The process-wide setting, used where no threads= is given.
    try:
        chargran.set_num_threads(1)
        assert chargran.get_num_threads() == 1
        chargran.shear(SMALL, tmp_path / "set", steps=1, dgamma=1e-3, progress=False)
        assert tomllib.loads((tmp_path / "set" / "run.toml").read_text())["provenance"]["threads"] == 1
    finally:
        chargran.set_num_threads(None)
    with pytest.raises(chargran.InvalidArgumentError, match=r"threads=0: the number of worker threads must be"):
        chargran.relax(s, threads=0)
    with pytest.raises(chargran.InvalidArgumentError, match=r"threads=5000: at most 1024 worker threads"):
        s.moduli(threads=5000)
    with pytest.raises(chargran.InvalidArgumentError, match=r"set_num_threads\(0: the number"):
        chargran.set_num_threads(0)
    with pytest.raises(OverflowError):
        chargran.shear(SMALL, tmp_path / "neg", steps=1, threads=-1, progress=False)


def test_progress_callable_gets_every_step_and_its_exception_stops_the_run(tmp_path):
    reports = []
    summary = chargran.shear(SMALL, tmp_path / "run", steps=6, dgamma=1e-3, progress=reports.append)
    steps = [r["step"] for r in reports if r["log"] is None]
    assert steps[0] == 0 and steps[1:] == [1, 2, 3, 4, 5, 6]
    assert all(r["total"] == 6 and r["stage"] == "shear" for r in reports)
    assert reports[-1]["fraction"] == 1.0 and reports[-1]["events"] == summary["events"]
    assert reports[-1]["status"].startswith("strain_xy = 0.006000")

    class Stop(Exception):
        pass

    def stop_at_3(p):
        if p["step"] == 3:
            raise Stop("enough")

    with pytest.raises(Stop, match="enough"):
        chargran.shear(SMALL, tmp_path / "stopped", steps=6, dgamma=1e-3, progress=stop_at_3)
    # Stopped after step 3's checkpoint: it resumes to the files of the run above.
    assert len((tmp_path / "stopped" / "steps.csv").read_text().splitlines()) == 1 + 4
    chargran.shear(out=tmp_path / "stopped", resume=True, progress=False)
    assert (tmp_path / "stopped" / "steps.csv").read_bytes() == (tmp_path / "run" / "steps.csv").read_bytes()
    # prepare reports its stages, in thousandths.
    stages = []
    chargran.prepare(n=200, phi=0.85, seed=3, rc=6.0, progress=lambda p: stages.append((p["stage"], p["step"])))
    names = [s for s, _ in stages]
    assert names[0] == "prepare: placement" and "prepare: compression" in names and names[-1] == "prepare: final relaxation"
    assert all(0 <= k <= 1000 for _, k in stages)
    with pytest.raises(chargran.InvalidArgumentError, match="progress=3: expected a callable"):
        chargran.shear(SMALL, tmp_path / "bad", steps=1, progress=3)


def test_the_default_progress_writes_lines_on_stderr(tmp_path, capsys):
    chargran.shear(SMALL, tmp_path / "run", steps=4, dgamma=1e-3)
    err = capsys.readouterr().err
    assert "chargran shear: started" in err and "chargran shear: step 4/4 (100%), strain_xy = 0.004000" in err
    chargran.shear(SMALL, tmp_path / "quiet", steps=2, dgamma=1e-3, progress=False)
    assert capsys.readouterr().err == ""
    # TextProgress writes at most every `every` seconds, and the last step always.
    stream = io.StringIO()
    chargran.shear(SMALL, tmp_path / "text", steps=5, dgamma=1e-4, progress=chargran.TextProgress(3600, stream))
    assert [line.split(":")[1].split(",")[0] for line in stream.getvalue().splitlines()] == [" started", " step 5/5 (100%)"]


def test_a_tqdm_bar_follows_a_ramp(tmp_path):
    tqdm = pytest.importorskip("tqdm")
    stream = io.StringIO()
    with tqdm.tqdm(file=stream, mininterval=0) as bar:
        chargran.shear(SMALL, tmp_path / "run", steps=5, dgamma=1e-3, progress=chargran.tqdm_progress(bar))
        assert bar.n == 5 and bar.total == 5
    assert "5/5" in stream.getvalue() and "events" in stream.getvalue()


LONG_RELAX = """
import sys, time, numpy as np, chargran
s = chargran.read(sys.argv[1])
rng = np.random.default_rng(1)
# Far from its minimum, with FIRE and a tolerance it cannot reach: minutes of iterations.
s = s.with_positions(s.positions + rng.normal(scale=0.3, size=s.positions.shape))
print("started", flush=True)
t = time.monotonic()
try:
    chargran.relax(s, tol=1e-14, minimizer="fire", max_iter=10**9)
except KeyboardInterrupt:
    print("KeyboardInterrupt", time.monotonic() - t)
    sys.exit(42)
print("finished")
"""


def test_ctrl_c_stops_relax():
    child = subprocess.Popen([sys.executable, "-c", LONG_RELAX, str(SMALL)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "started"
    time.sleep(1.0)
    sent = time.monotonic()
    child.send_signal(signal.SIGINT)
    stdout, stderr = child.communicate(timeout=60)
    assert child.returncode == 42, (stdout, stderr)
    word, seconds = stdout.split()
    assert word == "KeyboardInterrupt" and float(seconds) >= 1.0
    assert time.monotonic() - sent < 10 and "panicked" not in stderr


def test_snapshots_and_the_trajectory_of_the_program(tmp_path):
    out = tmp_path / "run"
    chargran.shear(SMALL, out, steps=6, dgamma=1e-3, save_every=2, progress=False)
    run = chargran.read_run(out)
    assert [s.step for s in run.snapshots] == [2, 4, 6]
    assert run.snapshots[1].state.strain_xy == run.steps["strain_xy"][4]
    written = run.trajectory(tmp_path / "traj.xyz")
    assert written == {"steps": [2, 4, 6], "left_out": [], "n": 200}
    if BIN.exists():
        subprocess.run([str(BIN), "trajectory", str(out), "-o", str(tmp_path / "cli.xyz")], check=True,
                       capture_output=True)
        assert (tmp_path / "cli.xyz").read_bytes() == (tmp_path / "traj.xyz").read_bytes()
    with pytest.raises(chargran.InvalidArgumentError, match="path .*: is a directory, not a file"):
        run.trajectory(tmp_path)
    chargran.shear(SMALL, tmp_path / "plain", steps=1, dgamma=1e-3, progress=False)
    plain = chargran.read_run(tmp_path / "plain")
    assert plain.snapshots == []
    with pytest.raises(chargran.InputError, match=r"the run has no snapshots .*save_every=10"):
        plain.trajectory(tmp_path / "none.xyz")
    with pytest.raises(chargran.InputError, match="no such run directory"):
        chargran._chargran._write_trajectory(str(tmp_path / "missing"), str(tmp_path / "m.xyz"))

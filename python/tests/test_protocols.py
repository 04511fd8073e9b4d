"""The protocols from Python (relax, prepare, shear, field), read_run and State.moduli against
the command-line program on the same inputs: the same files byte for byte, apart from the
command line that run.toml and events.json record. Ctrl-C stops a ramp between steps and the
directory resumes to the files of an uninterrupted run."""

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
import typing
from pathlib import Path

import numpy as np
import pytest

import chargran

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "tests" / "fixtures" / "small_packing_n200_rc6.xyz"
BIN = Path(os.environ.get("CHARGRAN_BIN", ROOT / "target" / "release" / "chargran"))


def cli(*args):
    if not BIN.exists():
        pytest.skip(f"no chargran program at {BIN} (set CHARGRAN_BIN)")
    return subprocess.run([str(BIN), *map(str, args)], check=True, capture_output=True, text=True).stdout


def files_of(d):
    return sorted((str(p.relative_to(d)), p.read_bytes()) for p in Path(d).rglob("*") if p.is_file())


def without_command_line(name, data, directory):
    """run.toml or events.json with the provenance's command line left out and the directory's
    name replaced (it is named in the command line and may be in messages)."""
    text = data.decode().replace(str(directory), "DIR")
    tree = tomllib.loads(text) if name == "run.toml" else json.loads(text)
    del tree["provenance"]["command_line"]
    return tree


def without_settings_hash(data):
    """checkpoint.json without settings_fnv1a64, the hash of run.toml's text, which holds the
    command line."""
    tree = json.loads(data)
    del tree["settings_fnv1a64"]
    return tree


def assert_same_run(a, b):
    """The files of run directories a and b are the same bytes, except run.lock (a PID) and
    the recorded command line of run.toml and events.json and its hash in checkpoint.json
    (compared without them)."""
    fa, fb = files_of(a), files_of(b)
    assert [x[0] for x in fa] == [x[0] for x in fb], "the run directories hold different files"
    for (name, ca), (_, cb) in zip(fa, fb):
        if name == "run.lock":
            continue
        if name in ("run.toml", "events.json"):
            assert without_command_line(name, ca, a) == without_command_line(name, cb, b), f"{name} differs"
        elif name == "checkpoint.json":
            assert without_settings_hash(ca) == without_settings_hash(cb), f"{name} differs"
        else:
            assert ca == cb, f"{name} differs"


def assert_typed(typed, value):
    """`value` holds the required keys of the TypedDict `typed`, perhaps some of its optional
    ones and nothing else, each nested typed dict in turn, each value of its declared type."""
    required, optional = typed.__required_keys__, typed.__optional_keys__
    assert required <= set(value) <= required | optional, (typed.__name__, set(value) ^ required)
    hints = typing.get_type_hints(typed)
    for key, v in value.items():
        hint = hints[key]
        if typing.is_typeddict(hint):
            assert_typed(hint, v)
        elif hint in (bool, int, str):
            assert type(v) is hint, (typed.__name__, key, v)
        elif hint is float:
            assert type(v) is float or v is None, (typed.__name__, key, v)


def perturbed(path, amplitude, seed=7):
    s = chargran.read(str(path))
    rng = np.random.default_rng(seed)
    p = s.positions + amplitude * rng.standard_normal(s.positions.shape)
    return chargran.State(p, s.diameters, s.charges, s.box_length, s.strain_xy, s.field, s.kn, s.alpha, s.rc)


@pytest.mark.parametrize("minimizer", ["auto", "fire"])
def test_relax_is_bit_identical_to_the_program(tmp_path, minimizer):
    start = perturbed(SMALL, 0.02)
    start.write(str(tmp_path / "in.xyz"))
    report_cli = json.loads(cli("relax", tmp_path / "in.xyz", "-o", tmp_path / "cli.xyz", "--minimizer", minimizer,
                                "--json"))
    relaxed, report = chargran.relax(start, tol=1e-10, minimizer=minimizer)
    relaxed.write(str(tmp_path / "py.xyz"))
    assert (tmp_path / "py.xyz").read_bytes() == (tmp_path / "cli.xyz").read_bytes()
    assert report["converged"] and report["max_force"] <= 1e-10
    assert_typed(chargran.RelaxReport, report)
    del report["wall_time_s"], report_cli["wall_time_s"]
    assert report == report_cli
    # The input State is not changed.
    assert np.array_equal(start.positions, chargran.read(str(tmp_path / "in.xyz")).positions)


def test_relax_arguments_are_checked():
    s = chargran.read(str(SMALL))
    with pytest.raises(ValueError, match="expected \"auto\", \"fire\" or \"newton\""):
        chargran.relax(s, minimizer="cg")
    with pytest.raises(ValueError, match="tol"):
        chargran.relax(s, tol=-1.0)
    _, report = chargran.relax(perturbed(SMALL, 0.05), minimizer="fire", max_iter=3)
    assert not report["converged"] and report["iterations"] <= 3


def test_prepare_is_bit_identical_to_the_program(tmp_path):
    summary_cli = json.loads(cli("prepare", "--n", 100, "--seed", 3, "--rc", 4, "-o", tmp_path / "cli.xyz",
                                 "--no-picture", "--json", "--quiet"))
    state, summary = chargran.prepare(n=100, seed=3, rc=4.0)
    assert_typed(chargran.PrepareSummary, summary)
    state.write(str(tmp_path / "py.xyz"))
    assert (tmp_path / "py.xyz").read_bytes() == (tmp_path / "cli.xyz").read_bytes()
    for s in (summary, summary_cli, summary["final_relaxation"], summary_cli["final_relaxation"]):
        del s["wall_time_s"]
    # Timings differ from run to run; the stages are the same.
    for s in (summary, summary_cli):
        assert sorted(s.pop("stage_times_s")) == ["compression", "damped_md", "final_relaxation", "placement"]
    assert summary == summary_cli
    with pytest.raises(ValueError, match="too small for the cutoff"):
        chargran.prepare(n=100)


def test_shear_and_field_write_the_programs_files(tmp_path):
    cli("shear", SMALL, "--out", tmp_path / "cli_shear", "--steps", 30, "--dgamma", 1e-3, "--quiet")
    summary = chargran.shear(str(SMALL), tmp_path / "py_shear", steps=30, dgamma=1e-3)
    assert_typed(chargran.RampSummary, summary)
    assert summary["steps"] == 30 and summary["events"] >= 1
    assert_same_run(tmp_path / "cli_shear", tmp_path / "py_shear")
    # From a State (written to a temporary file for the start; run.toml names that file).
    chargran.shear(chargran.read(SMALL), tmp_path / "py_shear_state", to_strain=0.03, dgamma=1e-3)
    for name in ("steps.csv", "final.xyz", "input.xyz"):
        assert (tmp_path / "py_shear_state" / name).read_bytes() == (tmp_path / "cli_shear" / name).read_bytes()

    cli("field", SMALL, "--out", tmp_path / "cli_field", "--direction", "y", "--to-field", 0.05, "--de", 0.01,
        "--quiet")
    chargran.field(SMALL, tmp_path / "py_field", direction="y", to_field=0.05, dfield=0.01)
    assert_same_run(tmp_path / "cli_field", tmp_path / "py_field")


def test_a_ramp_below_the_input_goes_down_as_the_programs(tmp_path):
    # Shear back: a to_strain below the input's strain steps the strain down, as `chargran shear`.
    chargran.shear(SMALL, tmp_path / "up", to_strain=0.004, dgamma=1e-3)
    back = tmp_path / "up" / "final.xyz"
    cli("shear", back, "--out", tmp_path / "cli_back", "--to-strain", -0.002, "--dgamma", 1e-3, "--quiet")
    summary = chargran.shear(str(back), tmp_path / "py_back", to_strain=-0.002, dgamma=1e-3)
    assert summary["steps"] == 6
    assert_same_run(tmp_path / "cli_back", tmp_path / "py_back")
    strain = chargran.read_run(tmp_path / "py_back").steps["strain_xy"]
    assert np.all(np.diff(strain) < 0) and abs(strain[-1] + 0.002) < 1e-15


def test_ramp_arguments_are_refused_with_the_programs_reasons(tmp_path):
    with pytest.raises(ValueError, match="give either steps or to_strain, not both"):
        chargran.shear(SMALL, tmp_path / "a", steps=3, to_strain=0.1)
    with pytest.raises(ValueError, match="dgamma -0.001: the step must be a positive number, its magnitude"):
        chargran.shear(SMALL, tmp_path / "a", steps=3, dgamma=-1e-3)
    with pytest.raises(ValueError, match="within half a step"):
        chargran.shear(SMALL, tmp_path / "a", to_strain=4e-4, dgamma=1e-3)
    with pytest.raises(ValueError, match="direction 'z'"):
        chargran.field(SMALL, tmp_path / "a", direction="z", steps=3)
    chargran.shear(SMALL, tmp_path / "b", steps=2, dgamma=1e-3)
    with pytest.raises(ValueError, match="already holds a finished run"):
        chargran.shear(SMALL, tmp_path / "b", steps=2, dgamma=1e-3)
    with pytest.raises(ValueError, match="it takes no steps"):
        chargran.shear(out=tmp_path / "b", resume=True, steps=3)
    with pytest.raises(ValueError, match="holds a shear run"):
        chargran.field(out=tmp_path / "b", resume=True)
    chargran.shear(SMALL, tmp_path / "b", steps=3, dgamma=1e-3, force=True)
    assert len(chargran.read_run(tmp_path / "b").steps["step"]) == 4


INTERRUPTED_RUN = """
import sys, chargran
try:
    chargran.shear(sys.argv[1], sys.argv[2], steps=150, dgamma=1e-3)
except KeyboardInterrupt:
    print("KeyboardInterrupt")
    sys.exit(42)
print("finished")
"""


def test_ctrl_c_stops_a_shear_that_resumes_to_the_same_files(tmp_path):
    out = tmp_path / "interrupted"
    child = subprocess.Popen([sys.executable, "-c", INTERRUPTED_RUN, str(SMALL), str(out)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    steps_csv = out / "steps.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and child.poll() is None:
        if steps_csv.exists() and len(steps_csv.read_text().splitlines()) >= 1 + 10:
            break
        time.sleep(0.02)
    assert child.poll() is None, f"the run ended before it could be interrupted: {child.communicate()}"
    child.send_signal(signal.SIGINT)
    stdout, stderr = child.communicate(timeout=120)
    assert child.returncode == 42, (stdout, stderr)
    assert stdout.strip() == "KeyboardInterrupt"
    assert not (out / "final.xyz").exists()
    rows = len(steps_csv.read_text().splitlines()) - 1
    assert 10 <= rows < 151
    partial = chargran.read_run(out)
    assert not partial.finished and partial.final is None and partial.stopped is None

    summary = chargran.shear(out=out, resume=True)
    assert summary["steps"] == 150
    cli("shear", SMALL, "--out", tmp_path / "uninterrupted", "--steps", 150, "--dgamma", 1e-3, "--quiet")
    assert_same_run(tmp_path / "uninterrupted", out)


def test_read_run_gives_the_files_contents(tmp_path):
    out = tmp_path / "run"
    chargran.shear(SMALL, out, steps=30, dgamma=1e-3)
    run = chargran.read_run(out)
    lines = (out / "steps.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert list(run.steps) == header
    rows = [line.split(",") for line in lines[1:]]
    for k, name in enumerate(header):
        column = run.steps[name]
        assert len(column) == 31
        if name == "event":
            assert column.dtype == bool and column.tolist() == [r[k] == "1" for r in rows]
        elif name in ("step", "iterations"):
            assert column.dtype == np.int64 and column.tolist() == [int(r[k]) for r in rows]
        else:
            assert column.tolist() == [float(r[k]) for r in rows]
    assert run.settings == tomllib.loads((out / "run.toml").read_text())
    assert run.settings["protocol"] == "shear" and run.settings["steps"] == 30
    records = json.loads((out / "events.json").read_text())["events"]
    assert len(run.events) == len(records) == int(run.steps["event"].sum()) >= 1
    for event, record in zip(run.events, records):
        assert event.step == record["step"] and event["onset"] == record["onset"]
        assert event.u.shape == (200, 2) and np.array_equal(event.u, np.load(out / record["u"]))
        assert np.array_equal(event.psi, np.load(out / record["psi"]))
        assert abs(np.linalg.norm(event.psi) - 1.0) < 1e-12
        assert event.state.n == 200
    assert run.finished and run.stopped is None
    assert np.array_equal(run.final.positions, chargran.read(str(out / "final.xyz")).positions)
    with pytest.raises(ValueError, match="no run.toml"):
        chargran.read_run(tmp_path)
    # A run stopped before its first step (in the initial relaxation): run.toml alone.
    (tmp_path / "early").mkdir()
    (tmp_path / "early" / "run.toml").write_bytes((out / "run.toml").read_bytes())
    early = chargran.read_run(tmp_path / "early")
    assert list(early.steps) == list(chargran._chargran.STEP_COLUMNS) and len(early.steps["step"]) == 0
    assert early.events == [] and not early.finished and early.final is None


def test_steps_frame_with_pandas(tmp_path):
    pandas = pytest.importorskip("pandas")
    chargran.shear(SMALL, tmp_path / "run", steps=2, dgamma=1e-3)
    frame = chargran.read_run(tmp_path / "run").steps_frame()
    assert isinstance(frame, pandas.DataFrame) and list(frame.columns)[0] == "step" and len(frame) == 3


def test_moduli_are_those_of_inspect():
    s = chargran.read(str(SMALL))
    report = json.loads(cli("inspect", SMALL, "--moduli", "--numeric", "--json"))
    assert s.moduli() == report["moduli"]
    m = s.moduli(numeric=True)
    assert_typed(chargran.Moduli, m)
    assert m.pop("numeric") == report["numeric"]
    assert m == report["moduli"]
    with pytest.warns(RuntimeWarning, match="not at mechanical equilibrium"):
        perturbed(SMALL, 1e-3).moduli()


INTERRUPTED_PREPARE = """
import sys, time, chargran
print("started", flush=True)
t = time.monotonic()
try:
    chargran.prepare(n=1000, seed=5)
except KeyboardInterrupt:
    print("KeyboardInterrupt", time.monotonic() - t)
    sys.exit(42)
print("finished")
"""


def test_ctrl_c_stops_prepare():
    child = subprocess.Popen([sys.executable, "-c", INTERRUPTED_PREPARE], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    # Signalled once the import is done (a loaded machine can take seconds over it), well inside
    # the damped MD (a minute at N = 1000).
    assert child.stdout.readline().strip() == "started"
    time.sleep(0.5)
    child.send_signal(signal.SIGINT)
    stdout, stderr = child.communicate(timeout=60)
    assert child.returncode == 42, (stdout, stderr)
    word, seconds = stdout.split()
    assert word == "KeyboardInterrupt" and float(seconds) < 30
    assert "panicked" not in stderr

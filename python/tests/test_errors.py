"""The exceptions of the package, each raised by a call that fails for real: one class per kind
of the library's error, each a ChargranError and the built-in exception it was raised as before
(so that old except clauses still catch it)."""

import errno
import fcntl
from pathlib import Path

import numpy as np
import pytest

import chargran

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "tests" / "fixtures" / "small_packing_n200_rc6.xyz"
BAD = ROOT / "tests" / "fixtures" / "bad"

BUILTIN = {
    "InputError": ValueError,
    "InvalidArgumentError": ValueError,
    "InvalidStateError": ValueError,
    "NotConvergedError": RuntimeError,
    "NumericalError": RuntimeError,
    "IoError": OSError,
    "RunLockedError": RuntimeError,
    "CheckFailedError": RuntimeError,
    "StopRequestedError": RuntimeError,
}


def test_each_class_is_a_chargran_error_and_its_builtin():
    for name, builtin in BUILTIN.items():
        cls = getattr(chargran, name)
        assert issubclass(cls, chargran.ChargranError) and issubclass(cls, builtin), name
        assert cls.__module__ == "chargran" and cls.__doc__ and name in chargran.__all__
    assert issubclass(chargran.ChargranError, Exception) and not issubclass(chargran.ChargranError, ValueError)


def test_a_malformed_file_is_an_input_error_naming_its_line():
    with pytest.raises(chargran.InputError, match=r"unknown_species.xyz:8: unknown species") as caught:
        chargran.read(BAD / "unknown_species.xyz")
    assert isinstance(caught.value, ValueError)


def test_a_missing_file_is_an_io_error_with_its_errno():
    with pytest.raises(chargran.IoError, match="no_such_file.xyz: no such file") as caught:
        chargran.read(ROOT / "no_such_file.xyz")
    assert isinstance(caught.value, OSError) and caught.value.errno == errno.ENOENT


def test_a_bad_argument_is_an_invalid_argument_error():
    s = chargran.read(SMALL)
    with pytest.raises(chargran.InvalidArgumentError, match="minimizer \"cg\""):
        chargran.relax(s, minimizer="cg")
    with pytest.raises(chargran.InvalidArgumentError, match="direction 'z'"):
        chargran.field(SMALL, "unused", direction="z", steps=1)


def test_a_state_off_the_model_is_an_invalid_state_error_naming_the_element():
    s = chargran.read(SMALL)
    args = dict(kn=s.kn, alpha=s.alpha, rc=s.rc)
    q = s.charges.copy()
    q[5] = 2.0
    with pytest.raises(chargran.InvalidStateError, match=r"charges\[5\]: charge 2.0 is not ±1"):
        chargran.State(s.positions, s.diameters, q, s.box_length, **args)
    p = s.positions.copy()
    p[3, 1] = np.inf
    with pytest.raises(chargran.InvalidStateError, match=r"positions\[3, 1\]: coordinate inf is outside"):
        chargran.State(p, s.diameters, s.charges, s.box_length, **args)
    # The reader's checks beyond the model's: coincident particles and the range against the box.
    p = s.positions.copy()
    p[9] = p[2]
    with pytest.raises(chargran.InvalidStateError, match=r"positions\[2\] and \[9\] coincide"):
        s.with_positions(p)
    with pytest.raises(chargran.InvalidStateError, match="interaction range too large for the box"):
        chargran.State(s.positions, s.diameters, s.charges, s.box_length, rc=12.5)
    with pytest.raises(chargran.InvalidStateError, match=r"strain_xy: strain γ = 1000.0 is outside"):
        chargran.State(s.positions, s.diameters, s.charges, s.box_length, 1000.0, **args)
    with pytest.raises(chargran.InvalidStateError, match="N = 2 particles is not a multiple of 4"):
        chargran.State([[0.0, 0.0], [5.0, 5.0]], [1.0, 1.4], [1.0, -1.0], s.box_length, **args)


def test_a_ramp_that_finds_no_stable_state_raises_not_converged_and_keeps_its_steps(tmp_path):
    # At E^x = 60 the packing flows (it does from |E| ~ 20): the first step finds no minimum.
    with pytest.raises(chargran.NotConvergedError, match="no mechanically stable state at field_x = 60.0"):
        chargran.field(SMALL, tmp_path / "flows", dfield=60.0, steps=1)
    run = chargran.read_run(tmp_path / "flows")
    assert run.stopped is not None and len(run.steps["step"]) == 1 and not run.finished


def test_a_run_directory_locked_by_another_process_raises_run_locked(tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    # An flock belongs to the open file description: this one conflicts with the ramp's own
    # open of run.lock as another process's would.
    with open(out / "run.lock", "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(chargran.RunLockedError, match="run directory in use by PID"):
            chargran.shear(SMALL, out, steps=1, dgamma=1e-3)
    # Free again, the directory takes the run.
    assert chargran.shear(SMALL, out, steps=1, dgamma=1e-3)["steps"] == 1


def test_messages_name_the_keyword_arguments_not_the_programs_options(tmp_path):
    # prepare's checks are the program's; their messages name the keywords.
    with pytest.raises(chargran.InvalidArgumentError, match=r"^invalid argument: n=200 at phi=0.9 gives L = .*, too small for the cutoff") as e:
        chargran.prepare(n=200, phi=0.9, progress=False)
    assert "--" not in str(e.value)
    with pytest.raises(chargran.InvalidArgumentError, match=r"^invalid argument: n=6: ") as e:
        chargran.prepare(n=6, progress=False)
    with pytest.raises(chargran.InvalidArgumentError, match=r"^invalid argument: phi=1.5: the packing fraction must lie in \(0, 1\)"):
        chargran.prepare(n=200, phi=1.5, progress=False)
    with pytest.raises(chargran.InvalidArgumentError, match=r"^invalid argument: l_in=-1 must be positive"):
        chargran.prepare(n=200, l_in=-1.0, progress=False)
    with pytest.raises(chargran.InvalidArgumentError, match=r"tol=1e0 must be a positive force tolerance"):
        chargran.relax(chargran.read(SMALL), tol=1.0)
    # A finished run: resume=True and force=True, not --resume DIR and --force.
    chargran.shear(SMALL, tmp_path / "done", steps=1, dgamma=1e-3, progress=False)
    with pytest.raises(chargran.InvalidArgumentError) as e:
        chargran.shear(SMALL, tmp_path / "done", steps=1, dgamma=1e-3, progress=False)
    assert "resume=True" in str(e.value) and "force=True" in str(e.value) and "--" not in str(e.value), str(e.value)
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("mine")
    with pytest.raises(chargran.InvalidArgumentError, match=r"^invalid argument: out=.*foreign: the directory exists and is not") as e:
        chargran.shear(SMALL, tmp_path / "foreign", steps=1, dgamma=1e-3, progress=False)
    assert "--" not in str(e.value), str(e.value)

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# One persistent XLA compilation cache for this test session, shared by the tests' own process and every
# `armfleet` subprocess and Ray worker they start (they inherit the environment). Most of a small CLI run is the
# compilation of its programs (measured: a tiny two-scenario `reproduce` took 121 s cold, 35 s with the cache
# warm); the programs and their results are the same either way. Set before JAX is imported; a fresh directory
# per session, so no test depends on an earlier session's cache.
# Made only where the variable is not set. The processes that inherit it (the xdist workers, and the worker processes
# of test_executors' and test_ray's executors, which import this module with the tests' functions they run) made a
# directory of their own as well, and the executors' workers left theirs in the system's temporary directory (8 from
# those two files in one run; hundreds in /tmp after a day of runs).
_OWN_CACHE = None  # the controller's, removed with the session; None where the variable was set
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _OWN_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="armfleet-test-xla-")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", "-1")  # the mode the CLI uses (cli/main.py, trim_cache)
# Python's bytecode, the same way: where PYTHONDONTWRITEBYTECODE is set (it is on the machine this project is
# developed on) and the test environment was installed with `pip install --no-compile`, no process may keep the
# bytecode of what it imports, so each of the session's Python processes (the xdist workers, every `armfleet`
# command and worker process) compiled the ~1,100 modules it imports from source again: an `armfleet --help` took
# 4.36 s of CPU so against 1.31 s with their bytecode (`python benchmarks/cli_start.py`, 2 cores), and the suite's
# CPU fell to 0.86x with this (`python benchmarks/suite_ab.py`). Here the session's processes write it to one
# directory of their own (PYTHONPYCACHEPREFIX), shared as the XLA cache is, and nothing is written beside the
# sources or the venv's packages. Only where the variable is set: elsewhere Python keeps its bytecode as usual.
_OWN_PYCACHE = None  # the controller's, removed with the session; None in the xdist workers and elsewhere
if os.environ.pop("PYTHONDONTWRITEBYTECODE", None):
    if "PYTHONPYCACHEPREFIX" not in os.environ:
        _OWN_PYCACHE = os.environ["PYTHONPYCACHEPREFIX"] = tempfile.mkdtemp(prefix="armfleet-test-pyc-")
    sys.pycache_prefix, sys.dont_write_bytecode = os.environ["PYTHONPYCACHEPREFIX"], False
# The Ray workers' XLA flags (one thread each, executors.WORKER_ENV) in every process of the session. XLA's
# flags are part of the cache key, so without this the Ray workers compiled every program of test_ray's grid
# again, in both workers (measured: the Ray half of the grid test 222 s with the local half's cache warm, 2092
# cache entries where 1072 would do). One thread per process also suits the two xdist workers on two cores. That
# the flags do not change results is its own test (test_ray.py, the worker environment's bits).
from armfleet.executors import WORKER_ENV  # noqa: E402  (no JAX import)

os.environ.setdefault("XLA_FLAGS", WORKER_ENV["XLA_FLAGS"])

import numpy as np  # noqa: E402  (after the cache settings, which must precede JAX)
import pytest  # noqa: E402


@pytest.fixture(scope="session")
def small_dataset():
    """10 variants per platform x 100 shared targets (the dataset tests' fleet)."""
    # imported here, not with the module: pytest-xdist's controller imports this module and runs no test, and
    # armfleet.data imports JAX (the module's import took 3.6 s with it, 0.8 s without, python -X importtime)
    from armfleet.data import GenerateConfig, TargetConfig, generate

    return generate(GenerateConfig(per_platform=10, seed=3, targets=TargetConfig(count=100)))


@pytest.fixture
def rng():
    return np.random.default_rng(0)

ARMFLEET = str(Path(sys.executable).with_name("armfleet"))


def run_cli(*args, ok: bool = True):
    """The installed `armfleet` script; with ``ok``, it must succeed."""
    run = subprocess.run([ARMFLEET, *map(str, args)], capture_output=True, text=True)
    if ok:
        assert run.returncode == 0, run.stderr[-2000:]
    return run


def cli_in_process(*args, cwd=None) -> subprocess.CompletedProcess:
    """``armfleet ARGS`` run by :func:`armfleet.cli.main.main` in this process, as the script runs it: its exit
    code (a ``SystemExit``'s, for tyro's ``--help`` and parse errors) and what it printed to stdout and stderr,
    as a :class:`subprocess.CompletedProcess`; ``cwd`` the directory it runs in. For the tests of a command's
    refusals, messages and files; every flow a user runs is tested through the installed script (:func:`run_cli`),
    which is where each ``armfleet`` process's start-up lives (importing JAX and the CLI: 1.6-2.3 s of CPU each on
    2 cores, measured with benchmarks/suite_compile.py, against a few milliseconds here). An exception that the
    command does not turn into its one-line error propagates and fails the test, as a traceback would."""
    import contextlib
    import io

    from armfleet.cli.main import main

    argv = [str(a) for a in args]
    # UTF-8 text streams, as a pipe's are here (rich and tyro draw ASCII boxes on a stream of unknown encoding)
    out, err = (io.TextIOWrapper(io.BytesIO(), encoding="utf-8", write_through=True) for _ in range(2))
    with contextlib.ExitStack() as stack:
        if cwd is not None:
            stack.enter_context(contextlib.chdir(cwd))
        stack.enter_context(contextlib.redirect_stdout(out))
        stack.enter_context(contextlib.redirect_stderr(err))
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return subprocess.CompletedProcess(["armfleet", *argv], code, *(s.buffer.getvalue().decode() for s in (out, err)))


def sigkill_when(proc: subprocess.Popen, path: Path, *, seconds: float = 300, poll: float = 0.02) -> bool:
    """SIGKILL ``proc`` as soon as ``path`` exists; False if it never appeared (the process ended or timed out)."""
    deadline = time.time() + seconds
    while not path.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(poll)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return path.exists()


@pytest.fixture(scope="session")
def trained_model(tmp_path_factory):
    """A small meta-model from the CLI: 20 YuMi and 20 Panda variants x 100 targets, VAE, EM sub-policy, ours
    (1000 epochs at meta-batch 8, the paper's loss: ``--end-weight 0``, on which test_adapt's thresholds were
    measured over 5 trainings). Shared by the adaptation, act and bad-input tests."""
    d = tmp_path_factory.mktemp("model")
    run_cli("generate", "--out", d / "data", "--platforms", "yumi,panda", "--per-platform", "20", "--targets", "100")
    run_cli("train-vae", "--data", d / "data", "--out", d / "vae")
    run_cli("train-policy", "--data", d / "data", "--vae", d / "vae", "--out", d / "policy")
    run_cli("meta-train", "--method", "ours", "--data", d / "data", "--vae", d / "vae", "--policy", d / "policy",
            "--out", d / "ours", "--epochs", "1000", "--meta-batch", "8", "--learning-rate", "1e-3",
            "--end-weight", "0")  # the paper's loss, on which test_adapt's thresholds were measured
    return d


def min_jerk_demo(home, goal):
    t = np.arange(1, 15) / 14
    s = t**3 * (10 - 15 * t + 6 * t * t)
    return home + s[:, None] * (goal - home)


@pytest.fixture(scope="session")
def panda_adapted(tmp_path_factory, trained_model):
    """The nominal Panda (robot.json), 5 demonstrations to goals in the workspace (demos.npz, by armfleet's IK)
    and the policy adapted to it (adapted/)."""
    import jax

    from armfleet.robots import load, solve_ik

    d = tmp_path_factory.mktemp("panda")
    robot = load("panda")
    robot.save(d / "robot.json")
    goals = np.array([[0.40, -0.08, 0.20], [0.52, 0.1, 0.3], [0.45, 0.0, 0.22], [0.38, 0.1, 0.28],
                      [0.5, -0.1, 0.2]])
    q, _ = solve_ik([robot], goals, key=jax.random.PRNGKey(0))
    np.savez(d / "demos.npz", joints=np.stack([min_jerk_demo(robot.home, g) for g in q[0]]))
    # in this process (the act and bad-input tests' policy; test_adapt runs adapt through the installed script)
    run = cli_in_process("adapt", "--model", trained_model / "ours", "--robot", d / "robot.json", "--demos",
                         d / "demos.npz", "--out", d / "adapted")
    assert run.returncode == 0, run.stderr[-2000:]
    return d


def assert_blr_reuses_ours(run: Path, logs: list | None = None, seeds: int = 2):
    """blr's units in scenario (b) of the reproduce run ``run``: with its ``logs``, its meta-training is ours'
    (Method.trained_as): its units run after ours' and reuse their training; its policy is its posterior mean (one
    per robot and seed) and its 20 posterior draws give its region."""
    import json

    if logs is not None:
        assert [m for m in logs if "trained as ours" in m] == [
            f"b/blr/seed-{k}: trained as ours (its checkpoint), calibrating" for k in range(seeds)]
    blr = json.loads((run / "units" / "b" / "blr" / "seed-0" / "eval.json").read_text())["per_robot"]
    assert all(len(r["per_policy_cm"]) == 1 and 0 <= r["coverage90"] <= 1 for r in blr.values())


#: the tests that adapt the model that ships (paper-b-blr) through the installed script, in one xdist worker one
#: after the other: they compile the same adaptation program, and on two workers at once each compiled it (11.6 s of
#: compile CPU twice, measured with benchmarks/suite_compile.py), where the second now loads the first's
SHIPPED_MODEL = pytest.mark.xdist_group("shipped_model")


#: the longest tests (3 to 6 minutes each in the suite on 2 cores), started first: in collection order they came
#: last and one of them ran alone at the end (measured: the two workers ended 140 s apart)
LONGEST_FIRST = ("test_reproduce.py::test_tiny_preset_end_to_end_after_an_interruption_and_its_units_equal_in_this_"
                 "process", "test_picking.py::test_tiny_picking_run_end_to_end")


#: the fixtures that are costly to build (a CLI-trained model, a fleet with its VAE, a Ray cluster), each with
#: the xdist group of the tests that use it: those tests run in one worker, so that each is built once (spread over
#: both workers, the tiny fleet and the cluster were built twice, measured: 9.5-14 s and 6-7.5 s of set-up each
#: time), and the programs their tests share are traced and compiled in one process; largest group first
SHARED_FIXTURES = ("trained_model", "tiny_fleet", "cluster")


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``-n 2 --dist loadgroup``), every test of a :data:`SHARED_FIXTURES` fixture runs in one
    worker, so that the fixture is built once. (Grouping the pipeline tests of test_ray and test_reproduce
    in the other worker as well was slower, measured: 611 s against 521 s.) The :data:`LONGEST_FIRST` tests go to
    the front of the collection (none of them uses a module-scoped fixture, so no module's fixtures are built
    twice), then the groups in that order (measured: 521 s against 562 s with the trained model's in collection
    order in this venv, but 552 against 558 s in .ci/run's fresh one: inside the noise). What xdist makes of the
    order: ``--dist loadgroup`` sends whole groups and, by its default ``--loadscope-reorder``, the groups with the
    most tests first, so each worker starts with a shared fixture's group, and the tests of no group follow in this
    order, the LONGEST_FIRST ones first (the timeline of one run: the tiny fleet's and the trained model's groups
    from 0 s, the tiny picking and reproduce runs from 148 and 215 s in the worker that finished the fleet's)."""
    group = {}  # item -> the index in SHARED_FIXTURES of its group; len(SHARED_FIXTURES) for none
    for item in items:
        used = getattr(item, "fixturenames", ())
        group[item] = next((i for i, f in enumerate(SHARED_FIXTURES) if f in used), len(SHARED_FIXTURES))
        if group[item] < len(SHARED_FIXTURES):
            item.add_marker(pytest.mark.xdist_group(SHARED_FIXTURES[group[item]]))
    # stable: within a rank the tests keep their order
    items.sort(key=lambda item: (not item.nodeid.endswith(LONGEST_FIRST), group[item]))


def pytest_unconfigure(config):
    """The session's compilation cache and bytecode go with the session (the controller's, which xdist workers
    share, are removed after they have finished)."""
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)
    if _OWN_PYCACHE is not None:
        shutil.rmtree(_OWN_PYCACHE, ignore_errors=True)

"""The ``processes`` executor (worker processes of this machine, the CLI's default): every unit's result handed
over, failures named, workers with the one-thread environment that die with the command. That its results equal
the in-process ones bit for bit: the reproduce grid in test_reproduce.py (and, slow, test_ray.py), the dataset in
test_ray.py."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import cli_in_process

from armfleet.errors import ConfigError, ExecutorError
from armfleet.executors import WORKER_ENV, ExecutorConfig, make_executor

# the functions below are pickled by reference: a worker imports this module (on the driver's sys.path)


def _fails_on_two(x):
    if x == 2:
        raise ValueError("unit two is broken")
    return x * 10


def _environment(_):
    return {name: os.environ.get(name) for name in WORKER_ENV}


def _after(directory, i, needs):
    """Unit i: fails unless unit ``needs`` wrote its file first (None: needs nothing); the first unit is slow."""
    from pathlib import Path

    if needs is not None and not (Path(directory) / f"{needs}.done").exists():
        raise RuntimeError(f"unit {i} started before unit {needs} ended")
    if i == 0:
        time.sleep(1.0)
    (Path(directory) / f"{i}.done").write_text("")
    return i


def _dies_on_one(x):
    if x == 1:
        os._exit(1)  # the worker process dies (as under the OOM killer or kill -9)
    return x


def test_every_unit_is_handed_over_and_one_that_raises_is_named():
    executor = make_executor(ExecutorConfig(name="processes", workers=2))
    seen = {}
    with pytest.raises(ExecutorError, match=r"unit item-2 failed: ValueError: unit two is broken.*rerun"):
        for i, value in executor.map(_fails_on_two, [(x,) for x in range(5)], describe=lambda i: f"item-{i}"):
            seen[i] = value
    assert seen == {0: 0, 1: 10, 3: 30, 4: 40}  # every other unit finished and was handed over
    # the workers run with the Ray workers' environment: one XLA/BLAS thread each
    assert all(env == WORKER_ENV for _, env in executor.map(_environment, [(0,), (1,)]))


def test_schedule_waits_for_dependencies_and_starts_a_cold_group_once():
    from armfleet.executors.base import Schedule

    s = Schedule(6, after=[None, None, None, 0, None, None], group=["a", "a", "b", "c", "a", "d"])
    assert s.next() == 0  # the first in order
    assert s.next() == 2  # 1 and 4 share group a, running and not yet compiled: another group first
    assert s.next() == 5  # 3 waits for 0; only group a's and d's units are left
    assert s.next() == 1  # nothing else can start: a second unit of the cold group rather than an idle worker
    assert s.next() == 4 and s.next() is None  # 3 waits for 0
    s.end(0)
    assert s.next() == 3 and s.next() is None
    with pytest.raises(ConfigError, match="unit 1 waits for unit 1: not another unit of the 2"):
        Schedule(2, after=[None, 1])
    with pytest.raises(ConfigError, match="unit 0 waits for itself through other units"):
        Schedule(3, after=[2, None, 0])
    s = Schedule(2, after=[1, None])  # a unit may wait for a later one (`--methods blr,ours`)
    assert s.next() == 1 and s.next() is None
    s.end(1)
    assert s.next() == 0


@pytest.mark.parametrize("name", ["local", "processes"])
def test_a_unit_starts_only_after_the_one_it_waits_for(tmp_path, name):
    executor = make_executor(ExecutorConfig(name=name, **({"workers": 2} if name == "processes" else {})))
    after = [None, 0, 3, 1]  # unit 2 waits for the later unit 3
    results = dict(executor.map(_after, [(str(tmp_path), i, a) for i, a in enumerate(after)], after=after))
    assert results == {0: 0, 1: 1, 2: 2, 3: 3}


def test_a_worker_that_dies_is_reported_as_lost():
    executor = make_executor(ExecutorConfig(name="processes", workers=1))
    with pytest.raises(ExecutorError, match=r"unit 1 was lost \(a worker process died\)"):
        list(executor.map(_dies_on_one, [(0,), (1,), (2,)]))


def test_workers_is_an_option_of_processes_and_ray_only(tmp_path):
    with pytest.raises(ConfigError, match="--workers 2 needs --executor processes or ray"):
        ExecutorConfig(name="local", workers=2)
    with pytest.raises(ConfigError, match="--workers 0 must be at least 1"):
        ExecutorConfig(name="processes", workers=0)
    # generate runs in this process unless told otherwise: --workers alone is refused, not ignored
    run = cli_in_process("generate", "--out", tmp_path / "data", "--workers", "2")
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert run.stderr.strip().splitlines() == ["error: --workers 2 needs --executor processes or ray (local runs "
                                               "every unit in this process)"]
    assert not (tmp_path / "data").exists()


_DRIVER = """
import json, sys, time
from armfleet.executors import ExecutorConfig, make_executor
from test_executors import _sleep_forever
ex = make_executor(ExecutorConfig(name="processes", workers=1))
list(ex.map(_sleep_forever, [(sys.argv[1],)]))
"""


def _sleep_forever(path):
    with open(path + ".tmp", "w") as f:
        json.dump(os.getpid(), f)
    os.replace(path + ".tmp", path)
    time.sleep(600)


def test_workers_die_with_a_killed_command(tmp_path):
    # a SIGKILLed run must leave no worker behind to go on writing units into the directory a rerun resumes
    pid_file = tmp_path / "worker.pid"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.path.dirname(__file__), *sys.path])}
    driver = subprocess.Popen([sys.executable, "-c", _DRIVER, str(pid_file)], env=env)
    deadline = time.time() + 120
    while not pid_file.exists() and time.time() < deadline and driver.poll() is None:
        time.sleep(0.05)
    assert pid_file.exists(), "the worker never started"
    worker = json.loads(pid_file.read_text())
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    for _ in range(100):  # the kernel delivers the worker's SIGKILL as its parent exits
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        os.kill(worker, signal.SIGKILL)
        pytest.fail(f"worker {worker} outlived its killed driver")


def test_a_machine_without_worker_processes_is_told_to_run_locally(monkeypatch):
    import armfleet.executors.processes as processes

    def no_semaphores(*args, **kwargs):  # what multiprocessing raises where /dev/shm is missing
        raise OSError(38, "Function not implemented")

    monkeypatch.setattr(processes, "ProcessPoolExecutor", no_semaphores)
    executor = make_executor(ExecutorConfig(name="processes", workers=2))
    with pytest.raises(ConfigError, match=r"worker processes cannot start here .*rerun with --executor local"):
        list(executor.map(_fails_on_two, [(0,)]))

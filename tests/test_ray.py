"""Scale-out on a local Ray cluster (one per test module, 2 CPUs): the same data and results as the local
executor, failures reported or retried and never lost, and reruns that resume."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_blr_reuses_ours, sigkill_when

ray = pytest.importorskip("ray")

from armfleet.data import GenerateConfig, TargetConfig, generate, load_dataset  # noqa: E402
from armfleet.data.dataset import ARRAYS  # noqa: E402
from armfleet.data.shards import shard_name, write_dataset  # noqa: E402
from armfleet.errors import ExecutorError  # noqa: E402
from armfleet.executors import ExecutorConfig, LocalExecutor, make_executor  # noqa: E402

ARMFLEET = str(Path(sys.executable).with_name("armfleet"))
CFG = GenerateConfig(per_platform=6, targets=TargetConfig(count=12))


@pytest.fixture(scope="module")
def cluster():
    """One local cluster for this module, shut down after it: its idle workers keep polling (measured: a quarter
    of a core each), which would slow every later test."""
    executor = make_executor(ExecutorConfig(name="ray", workers=2))  # ray.init(num_cpus=2)
    yield executor
    ray.shutdown()


def assert_same_dataset(a, b):
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert [r.to_dict() for r in a.robots] == [r.to_dict() for r in b.robots]


def test_sharded_generate_through_ray_equals_local_bit_for_bit(cluster, tmp_path):
    in_memory = generate(CFG)
    write_dataset(CFG, tmp_path / "local", shard_robots=8)
    counts = write_dataset(CFG, tmp_path / "ray", executor=cluster, shard_robots=5)  # other shards, 2 workers
    write_dataset(CFG, tmp_path / "processes", executor=make_executor(ExecutorConfig(name="processes", workers=2)),
                  shard_robots=7)
    local, through_ray = load_dataset(tmp_path / "local"), load_dataset(tmp_path / "ray")
    assert_same_dataset(local, in_memory)
    assert_same_dataset(through_ray, in_memory)
    assert_same_dataset(load_dataset(tmp_path / "processes"), in_memory)
    assert sum(c["robots"] for c in counts.values()) == 24
    assert sum(c["valid"] for c in counts.values()) == int(in_memory.valid.sum())
    # a subset of robots, read from the shards that hold them only
    part = load_dataset(tmp_path / "ray", robots=[17, "yumi_002", 3])
    assert [r.name for r in part.robots] == ["panda_005", "yumi_002", "yumi_003"]
    np.testing.assert_array_equal(part.trajectories, in_memory.trajectories[[17, 2, 3]])


def test_a_unit_that_raises_is_reported_with_its_name_and_the_rest_is_kept(cluster):
    def _fails_on_two(x):  # defined here, so Ray ships it by value (a test module is not importable on workers)
        if x == 2:
            raise ValueError("unit two is broken")
        return x * 10

    seen = {}
    with pytest.raises(ExecutorError, match=r"unit item-2 failed: ValueError: unit two is broken.*rerun"):
        for i, value in cluster.map(_fails_on_two, [(x,) for x in range(5)], describe=lambda i: f"item-{i}"):
            seen[i] = value
    assert seen == {0: 0, 1: 10, 3: 30, 4: 40}  # every other unit finished and was handed over
    with pytest.raises(ExecutorError, match="unit item-2 failed"):
        list(LocalExecutor().map(_fails_on_two, [(x,) for x in range(5)], describe=lambda i: f"item-{i}"))


def test_a_killed_worker_is_retried_and_one_that_always_dies_is_reported(cluster, tmp_path):
    flag = tmp_path / "died-once"

    def dies_once(x, flag):
        if x == 1 and not os.path.exists(flag):
            open(flag, "w").close()
            os._exit(1)  # the worker process dies (as under the OOM killer or kill -9)
        return x + 100

    assert dict(cluster.map(dies_once, [(x, str(flag)) for x in range(3)])) == {0: 100, 1: 101, 2: 102}
    assert flag.exists()

    def always_dies(x):
        if x == 0:
            os._exit(1)
        return x

    with pytest.raises(ExecutorError, match=r"unit 0 was lost \(its worker died 3 times"):
        list(cluster.map(always_dies, [(0,), (1,)]))


def test_interrupted_generate_failed_shard_reported_then_rerun_resumes(cluster, tmp_path):
    out = tmp_path / "data"
    args = [ARMFLEET, "generate", "--out", str(out), "--per-platform", "6", "--targets", "12", "--shard-robots", "4"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "shards" / f"{shard_name(0)}.npz"
    assert sigkill_when(proc, first), "the first shard never appeared"
    assert not (out / "manifest.json").exists()
    with pytest.raises(Exception, match="unfinished"):
        load_dataset(out)
    stamp = first.stat().st_mtime_ns
    (out / "shards" / f"{shard_name(8)}.npz").mkdir()  # this shard's unit cannot write its file
    with pytest.raises(ExecutorError, match="robots 8-11 \\(shard\\) failed.*rerun the command to resume"):
        write_dataset(CFG, out, executor=cluster, shard_robots=4)
    assert (out / "shards" / f"{shard_name(12)}.npz").exists()  # the others were written
    (out / "shards" / f"{shard_name(8)}.npz").rmdir()
    write_dataset(CFG, out, executor=cluster, shard_robots=4)
    assert first.stat().st_mtime_ns == stamp  # not recomputed
    assert_same_dataset(load_dataset(out), generate(CFG))


def grid_equals_local(tmp_path, methods, executors):
    """The protocol at toy size in scenario (b), 2 training seeds, run in this process and then by each executor
    of ``executors`` (name -> executor) on a copy of the run's data, VAE and sub-policy: every grid unit gives the
    same results wherever it runs. ``methods`` holds ours and blr: blr's units must reuse ours' training."""
    import dataclasses
    import json
    import shutil

    from armfleet.eval import PRESETS
    from armfleet.eval.reproduce import reproduce
    from armfleet.models import VAEConfig
    from armfleet.policy import PolicyConfig

    quick = PRESETS["quick"]
    cfg = quick.__class__(
        data=GenerateConfig(per_platform=22, targets=TargetConfig(count=24)), vae=VAEConfig(steps=200),
        policy=PolicyConfig(iterations=10), train=quick.train.__class__(epochs=2, meta_batch=8, learning_rate=1e-3),
        methods=methods, scenarios=("b",), n_test=2,
        oracle=dataclasses.replace(quick.oracle, steps=100),
        seeds=2)  # test_reproduce's TINY sizes, with 2 novel robots per platform and 2 training seeds
    logs = []
    local = reproduce(tmp_path / "local", cfg, preset="quick", log=logs.append)
    assert_blr_reuses_ours(tmp_path / "local", logs)
    shutil.copytree(tmp_path / "local", tmp_path / "base")  # same data, VAE and sub-policy: only the grid reruns
    for name in ("units", "models", "results.json", "report.md", "figures"):
        target = tmp_path / "base" / name
        shutil.rmtree(target) if target.is_dir() else target.unlink()
    marker = tmp_path / "base" / "armfleet-output.json"
    marker.write_text(json.dumps({**json.loads(marker.read_text()), "complete": False}))
    for name, executor in executors.items():
        shutil.copytree(tmp_path / "base", tmp_path / name)
        elsewhere = reproduce(tmp_path / name, cfg, preset="quick", executor=executor)
        for method in (*methods, "no_adapt", "oracle", "calibrated_ik"):
            assert elsewhere["scenarios"]["b"]["methods"][method] == local["scenarios"]["b"]["methods"][method], \
                (name, method)
        assert_blr_reuses_ours(tmp_path / name)
        assert (tmp_path / name / "models" / "b-ours" / "config.json").exists()
    assert len(local["scenarios"]["b"]["methods"]["ours"]["seeds"]["mean_cm"]) == 2


@pytest.mark.slow
def test_tiny_reproduce_grid_through_ray_and_processes_equals_local(cluster, tmp_path):
    # ours, MAML and blr in (b) through Ray and worker processes against this process (the Ray workers' programs
    # are cached by the local run); the default suite checks the worker processes' grid units against this
    # process on test_reproduce's tiny run, with ours alone: blr's units reusing ours' training in a reproduce run
    # are checked here only (slow: 500 s of a 20-minute suite on a 2-core machine, measured)
    grid_equals_local(tmp_path, ("ours", "maml", "blr"),
                       {"ray": cluster, "processes": make_executor(ExecutorConfig(name="processes", workers=2))})


#: one compiled program per process: its random inputs drawn inside it, the others made with NumPy (drawn eagerly,
#: each shape was one more program to compile: about 4 s of the test's compile CPU, benchmarks/suite_compile.py)
_FLAG_PROBE = """
import hashlib, jax, jax.numpy as jnp, numpy as np
def loss(w, f):
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    x, img = jax.random.normal(k1, (512, 64)), jax.random.normal(k2, (8, 64, 64, 3))
    y = jnp.tanh(x @ w) @ w.T
    z = jax.lax.conv_general_dilated(img, f, (2, 2), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    return jnp.sum(y ** 2) + jnp.sum(jnp.tanh(z))
w = (np.linspace(-1.0, 1.0, 64 * 98, dtype=np.float32) ** 3).reshape(64, 98)
f = np.cos(np.arange(5 * 5 * 3 * 32, dtype=np.float32)).reshape(5, 5, 3, 32)
out = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))(w, f)
print(hashlib.sha256(b"".join(bytes(jax.device_get(a).data) for a in jax.tree_util.tree_leaves(out))).hexdigest())
"""


def test_the_ray_workers_xla_flags_do_not_change_results():
    """The workers' one-thread XLA flags (WORKER_ENV) against XLA's defaults, on the kinds of programs the
    pipeline runs (dense layers, a strided convolution, their gradients): the same bits. The tests run every
    process with the workers' flags (conftest), so this is where the two settings meet."""
    from armfleet.executors import WORKER_ENV

    digests = []
    for flags in (WORKER_ENV["XLA_FLAGS"], ""):
        env = {**os.environ, "XLA_FLAGS": flags, "JAX_COMPILATION_CACHE_DIR": ""}
        run = subprocess.run([sys.executable, "-c", _FLAG_PROBE], capture_output=True, text=True, env=env)
        assert run.returncode == 0, run.stderr[-2000:]
        digests.append(run.stdout.strip())
    assert len(digests[0]) == 64 and digests[0] == digests[1]

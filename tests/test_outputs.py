"""The --out rules (armfleet.io): what may be created, replaced or resumed, and what is always left untouched."""

import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import cli_in_process

from armfleet.errors import OutputError
from armfleet.io import (MARKER, atomic_directory, atomic_write_bytes, claim_directory, directory_refusal,
                         is_resumable, output_lock, start_resumable)

ARMFLEET = str(Path(sys.executable).with_name("armfleet"))


def snapshot(root: Path) -> dict:
    """Every path under root with its type, size, mode and content digest."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        out[str(p.relative_to(root))] = (stat.S_IFMT(st.st_mode), st.st_size, stat.S_IMODE(st.st_mode),
                                         p.read_bytes() if p.is_file() else None)
    return out


def write_dataset(path: Path, *, overwrite=False, payload=b"data"):
    with atomic_directory(path, kind="dataset", overwrite=overwrite) as tmp:
        (tmp / "arrays.bin").write_bytes(payload)


def test_new_and_empty_directories_become_outputs(tmp_path):
    write_dataset(tmp_path / "new" / "deep")
    assert (tmp_path / "new" / "deep" / "arrays.bin").read_bytes() == b"data"
    (tmp_path / "empty").mkdir()
    write_dataset(tmp_path / "empty")
    assert (tmp_path / "empty" / MARKER).exists()


def test_an_earlier_output_is_replaced_only_with_overwrite(tmp_path):
    out = tmp_path / "ds"
    write_dataset(out)
    with pytest.raises(OutputError, match="pass --overwrite"):
        write_dataset(out, payload=b"new")
    assert (out / "arrays.bin").read_bytes() == b"data"
    write_dataset(out, overwrite=True, payload=b"new")
    assert (out / "arrays.bin").read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no temporaries or old copies left


@pytest.mark.parametrize("make", ["user_dir", "file", "other_kind", "symlink_to_user_dir"])
def test_anything_else_is_refused_untouched_even_with_overwrite(tmp_path, make):
    target = tmp_path / "out"
    user = tmp_path / "user"
    user.mkdir()
    (user / "thesis.txt").write_text("years of work")
    (user / "sub").mkdir()
    (user / "sub" / "data.csv").write_text("1,2,3")
    if make == "user_dir":
        target = user
    elif make == "file":
        target.write_text("a user's file")
    elif make == "other_kind":
        with atomic_directory(target, kind="checkpoint-vae"):
            pass
    else:
        target.symlink_to(user)
    before = snapshot(tmp_path)
    for overwrite in (False, True):
        with pytest.raises(OutputError, match="choose a new --out"):
            write_dataset(target, overwrite=overwrite)
        assert directory_refusal(target, "dataset", overwrite=overwrite) is not None
    assert snapshot(tmp_path) == before


def test_a_failed_write_leaves_the_old_output(tmp_path):
    out = tmp_path / "ds"
    write_dataset(out)
    with pytest.raises(RuntimeError):
        with atomic_directory(out, kind="dataset", overwrite=True) as tmp:
            (tmp / "arrays.bin").write_bytes(b"half")
            raise RuntimeError("killed mid-way")
    assert (out / "arrays.bin").read_bytes() == b"data"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_temporaries_of_dead_processes_are_cleaned(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale_dir = tmp_path / f".ds.armfleet-tmp-{dead.pid}-abc"
    stale_dir.mkdir()
    (stale_dir / "arrays.bin").write_bytes(b"half")
    stale_file = tmp_path / f".r.json.armfleet-tmp-{dead.pid}-x.tmp"
    stale_file.write_bytes(b"half")
    alive = tmp_path / f".ds.armfleet-tmp-{os.getpid()}-live"  # a writer that still runs: kept
    alive.mkdir()
    unrelated = tmp_path / ".ds.mine"
    unrelated.mkdir()
    write_dataset(tmp_path / "ds")
    atomic_write_bytes(tmp_path / "r.json", b"{}")
    assert not stale_dir.exists() and not stale_file.exists()
    assert alive.exists() and unrelated.exists()


def test_outputs_get_the_users_umask(tmp_path):
    old = os.umask(0o002)
    try:
        write_dataset(tmp_path / "ds")
        atomic_write_bytes(tmp_path / "f.json", b"{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "ds").stat().st_mode) == 0o775
    assert stat.S_IMODE((tmp_path / "ds" / MARKER).stat().st_mode) == 0o664
    assert stat.S_IMODE((tmp_path / "f.json").stat().st_mode) == 0o664


def test_files_are_replaced_only_with_overwrite(tmp_path):
    path = tmp_path / "traj.json"
    path.write_text("mine")
    with pytest.raises(OutputError, match="pass --overwrite"):
        atomic_write_bytes(path, b"new")
    assert path.read_text() == "mine"
    atomic_write_bytes(path, b"new", overwrite=True)
    assert path.read_text() == "new"
    with pytest.raises(OutputError, match="is a directory"):
        atomic_write_bytes(tmp_path, b"x", overwrite=True)
    with pytest.raises(OutputError, match="is a file"):
        atomic_write_bytes(path / "below", b"x")
    with pytest.raises(OutputError, match="cannot"):
        atomic_write_bytes(Path("/proc/armfleet-test/x.json"), b"x")


def test_a_second_writer_of_the_same_path_is_refused(tmp_path):
    out = tmp_path / "ds"
    code = ("import sys, time; from armfleet.io import output_lock\n"
            f"with output_lock({str(out)!r}):\n    print('locked', flush=True); time.sleep(30)\n")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(OutputError, match="another armfleet command is writing"):
            with claim_directory(out, "dataset", overwrite=False):
                pass
    finally:
        holder.kill()
        holder.wait()
    with output_lock(out):  # a killed holder leaves no lock behind
        pass
    assert list(tmp_path.iterdir()) == []


def test_resumable_outputs(tmp_path):
    out = tmp_path / "run"
    start_resumable(out, "reproduce-run", overwrite=False)
    assert is_resumable(out, "reproduce-run") and not is_resumable(out, "dataset")
    (out / "unit.json").write_text("{}")
    with pytest.raises(OutputError, match="pass --overwrite"):
        start_resumable(out, "reproduce-run", overwrite=False)
    start_resumable(out, "reproduce-run", overwrite=True)
    assert not (out / "unit.json").exists()
    (tmp_path / "user").mkdir()
    (tmp_path / "user" / "a.txt").write_text("x")
    with pytest.raises(OutputError, match="other files"):
        start_resumable(tmp_path / "user", "reproduce-run", overwrite=True)


GEN = ["--platforms", "panda", "--per-platform", "2", "--targets", "6"]


def test_generate_never_deletes_a_users_directory(tmp_path):
    """The reported data loss: `generate --out DIR` on a user's folder, and `--out .`, emptied them."""
    user = tmp_path / "work"
    user.mkdir()
    (user / "thesis.txt").write_text("years of work")
    (user / "sub").mkdir()
    before = snapshot(tmp_path)
    for args in ([*GEN, "--out", user], [*GEN, "--out", user, "--overwrite"], [*GEN, "--out", "."],
                 [*GEN, "--out", user / "thesis.txt"]):
        run = cli_in_process("generate", *args, cwd=user)
        assert run.returncode == 2, run.stderr
        assert run.stderr.strip().splitlines()[-1].startswith("error: --out")
        assert "Traceback" not in run.stderr
        assert snapshot(tmp_path) == before


def test_two_generates_into_one_path(tmp_path):
    """Two `generate --out SAME` at once: one writes the dataset, the other is told; nothing is lost silently."""
    out = tmp_path / "ds"
    procs = [subprocess.Popen([ARMFLEET, "generate", *GEN, "--out", str(out)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(), p.stderr.read()) for p in procs]
    codes = sorted(code for code, _ in results)
    assert codes == [0, 2], results
    loser = next(text for code, text in results if code == 2)
    assert ("another armfleet command is writing" in loser) or ("pass --overwrite" in loser)
    from armfleet.data import load_dataset

    assert len(load_dataset(out).robots) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_dataset_round_trip_is_unchanged_by_the_rules(tmp_path, small_dataset):
    from armfleet.data import load_dataset

    small_dataset.save(tmp_path / "ds")
    back = load_dataset(tmp_path / "ds")
    np.testing.assert_array_equal(back.trajectories, small_dataset.trajectories)
    with pytest.raises(OutputError, match="pass --overwrite"):
        small_dataset.save(tmp_path / "ds")


def test_the_cli_keeps_compiled_programs_in_the_user_cache_and_the_results_do_not_depend_on_it(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    args = ["generate", "--per-platform", "2", "--targets", "6", "--platforms", "panda"]
    for name in ("cold", "warm"):
        run = subprocess.run([ARMFLEET, *args, "--out", str(tmp_path / name)], capture_output=True, text=True,
                             env={**env, "XDG_CACHE_HOME": str(tmp_path / "cache")})
        assert run.returncode == 0, run.stderr[-2000:]
        assert list((tmp_path / "cache" / "armfleet" / "xla").iterdir()), "no compiled program was kept"
        assert "persistent compilation cache" not in run.stderr  # JAX's warning of a cache it cannot read or write
    with np.load(tmp_path / "cold" / "shards" / "robots-0000000.npz") as x, \
            np.load(tmp_path / "warm" / "shards" / "robots-0000000.npz") as y:
        for key in x.files:  # the same dataset from programs compiled and from programs loaded
            np.testing.assert_array_equal(x[key], y[key], err_msg=key)
    off = subprocess.run([ARMFLEET, "models"], capture_output=True, text=True,
                         env={**env, "XDG_CACHE_HOME": str(tmp_path / "cache2"), "ARMFLEET_XLA_CACHE": "0"})
    assert off.returncode == 0, off.stderr[-2000:]
    assert not (tmp_path / "cache2").exists()


def test_the_core_install_has_what_the_compilation_cache_needs():
    # the Quick start installs no extra; JAX's size-limited cache (cli/main.py) then needs filelock, which only
    # Ray brought before: without it every cache read of `armfleet reproduce` warned and failed
    import tomllib

    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]
    assert "filelock" in {re.split(r"[<>=!~ ]", dep)[0] for dep in project["dependencies"]}

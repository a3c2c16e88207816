"""Entry point of the ``armfleet`` console script."""

from __future__ import annotations

import dataclasses
import os
import select
import sys
from pathlib import Path

import tyro

from armfleet.cli import common

from armfleet.cli.adapt import Act, Adapt, ImportRobot, Models, Simulate
from armfleet.cli.generate import Generate
from armfleet.cli.reproduce import Reproduce
from armfleet.cli.train import MetaTrain, TrainPolicy, TrainVAE
from armfleet.errors import ArmfleetError

COMMANDS = {"generate": Generate, "train-vae": TrainVAE, "train-policy": TrainPolicy, "meta-train": MetaTrain,
            "reproduce": Reproduce, "adapt": Adapt, "act": Act, "simulate": Simulate, "models": Models}


ROBOTS = {"import": ImportRobot}


@dataclasses.dataclass(frozen=True)
class RobotsHelp:
    """Robot descriptions: `armfleet robots import URDF --base-link L --tip-link L --out robot.json`."""


def use_compilation_cache() -> str | None:
    """Keep XLA's compiled programs on disk between runs (JAX's persistent compilation cache), in
    ``$JAX_COMPILATION_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/armfleet/xla`` (``~/.cache/armfleet/xla``);
    ``ARMFLEET_XLA_CACHE=0`` turns it off; cut to :data:`CACHE_LIMIT_BYTES` as the command starts (the least
    recently used programs go first, :func:`trim_cache`). Most of a short command is compilation (a tiny
    two-scenario `reproduce` took 121 s with nothing cached, 35 s with everything), and every program is cached,
    however quick to compile. The results do not depend on it: a cached program is the same program. Ray workers
    inherit the setting through the environment. Returns the directory, or None where it is off."""
    if os.environ.get("ARMFLEET_XLA_CACHE", "1") == "0":
        return None
    path = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if not path:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        path = str(base / "armfleet" / "xla")
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: run without the cache
        return None
    # in the environment, so that the worker processes and Ray workers use the cache in the same mode. JAX's own
    # size limit off (-1): see trim_cache
    for name, value in (("JAX_COMPILATION_CACHE_DIR", path), ("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0"),
                        ("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0"), ("JAX_COMPILATION_CACHE_MAX_SIZE", "-1")):
        os.environ.setdefault(name, value)
    if int(os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"]) > 0:  # a limit set by the user: JAX's, which reads
        add_missing_access_times(Path(path))  # every entry's access-time file on each write
    else:
        trim_cache(Path(path), CACHE_LIMIT_BYTES)
    import jax

    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes",
                      int(os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"]))
    jax.config.update("jax_compilation_cache_max_size", int(os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"]))
    return path


def use_one_thread_xla() -> None:
    """Run this command's XLA programs on one thread each, as the worker processes run theirs
    (``WORKER_ENV``), unless ``XLA_FLAGS`` is set. armfleet's programs are small (a meta-batch of 8, a 938-weight
    decoder), and XLA's intra-op threads cost more than they give there (measured on 2 cores, the quick preset
    from an empty cache: in one process 162 s with XLA's defaults (`--executor local`) against 123 s with one
    thread; through the worker processes 157.6 s against 143.5 s, back to back). With the workers' flags the
    command and its workers also share one compilation-cache key. The flags change no result
    (tests/test_ray.py: the worker environment's bits). Called before any JAX computation: XLA reads its flags
    when its client starts."""
    from armfleet.executors import WORKER_ENV

    os.environ.setdefault("XLA_FLAGS", WORKER_ENV["XLA_FLAGS"])


def _access_record(entry: Path) -> Path:
    """The ``KEY-atime`` file where JAX's size-limited cache records when the entry ``KEY-cache`` was last used."""
    return entry.with_name(entry.name.removesuffix("-cache") + "-atime")


#: the most the compilation cache keeps between commands (:func:`trim_cache`)
CACHE_LIMIT_BYTES = 1 << 30


def trim_cache(path: Path, limit: int) -> int:
    """Remove the least recently used entries of the compilation cache at ``path`` until it holds at most ``limit``
    bytes: once, as a command starts. JAX's own limit (``JAX_COMPILATION_CACHE_MAX_SIZE`` > 0) does this on each
    write, reading every entry's size and access-time file each time, which grows with the square of the entries:
    2,500 writes of 20 kB took 77.1 s of CPU with it against 0.19 s without (`python benchmarks/xla_cache.py`),
    and every process sharing the cache waits on its file lock meanwhile. An entry's last use is the latest of
    its file's access and modification times and its JAX access-time record, where an earlier bounded run wrote
    one (a file's access time follows the mount's rule: on Linux's default, relatime, at most a day behind).
    Returns how many entries were removed; an unreadable cache is left as it is."""
    entries, total = [], 0
    try:
        for entry in path.glob("*-cache"):
            stat = entry.stat()
            record = _access_record(entry)
            used = max(stat.st_atime_ns, stat.st_mtime_ns)
            if record.exists():
                used = max(used, int.from_bytes(record.read_bytes()[:8], "little"))
            entries.append((used, entry.name, stat.st_size, entry, record))
            total += stat.st_size
        removed = 0
        for _, _, size, entry, record in sorted(entries):
            if total <= limit:
                break
            entry.unlink(missing_ok=True)
            record.unlink(missing_ok=True)
            total -= size
            removed += 1
    except OSError:  # a cache we cannot read or write: JAX warns and runs without it
        return 0
    return removed


def add_missing_access_times(path: Path) -> int:
    """Give every entry of the compilation cache at ``path`` that lacks its ``-atime`` file one that makes it the
    least recently used. Entries written without JAX's size limit have none (armfleet's commands write theirs so,
    :func:`trim_cache`), and where a user sets ``JAX_COMPILATION_CACHE_MAX_SIZE``, JAX 0.10's eviction, which
    reads every entry's access time, then fails on each later write with "Error writing persistent compilation
    cache entry" (fixed upstream in jax-ml/jax#39883). Returns how many were added."""
    added = 0
    try:
        for entry in path.glob("*-cache"):
            atime = _access_record(entry)
            if not atime.exists():
                atime.write_bytes((0).to_bytes(8, "little"))
                added += 1
    except OSError:  # a cache we cannot write to: JAX warns and runs without it
        pass
    return added


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    common.COMMAND_LINE[:] = ["armfleet", *argv]
    use_one_thread_xla()
    use_compilation_cache()
    try:  # parsing too: the configs validate themselves when tyro builds them
        if argv[:1] == ["robots"]:  # the one nested group; RobotsHelp only lists it in `armfleet --help`
            command = tyro.extras.subcommand_cli_from_dict(ROBOTS, args=argv[1:], prog="armfleet robots",
                                                           description="Robot descriptions.")
        else:
            command = tyro.extras.subcommand_cli_from_dict({**COMMANDS, "robots": RobotsHelp}, args=argv,
                                                           prog="armfleet")
        command.run()
    except ArmfleetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted; finished work is kept and a rerun resumes where it can", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout left (`armfleet --help | head -1`): end quietly, as a pipe expects
        fd = _stdout_fd()
        if fd is None or not _reader_gone(fd):  # another pipe broke (a worker process's): a failure, raised
            raise
        _detach(fd)
        return 141  # 128 + SIGPIPE: what a shell reports for a writer the broken pipe stopped
    return 0


def _stdout_fd() -> int | None:
    """The file descriptor under ``sys.stdout``; None where it is no file (a test's in-memory stream)."""
    try:
        return sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        return None


def _reader_gone(fd: int) -> bool:
    """Whether ``fd`` is a pipe whose reading end is closed: poll reports an error on its writing end (a file or a
    terminal reports none)."""
    if not hasattr(select, "poll"):
        return False
    poller = select.poll()
    poller.register(fd, select.POLLOUT)
    return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))


def _detach(fd: int) -> None:
    """Point ``fd`` (stdout's) at /dev/null, so that Python's flush of stdout at exit does not fail a second time and
    print a traceback."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())

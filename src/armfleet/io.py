"""Where armfleet writes: the one definition of ``--out`` semantics, atomic writes and guarded reads.

Directory outputs (``generate``, ``train-vae``, ``train-policy``, ``meta-train``, ``adapt``, ``reproduce``):

* a path that does not exist, or an empty directory, becomes the output;
* an existing armfleet output of the same kind (its marker file :data:`MARKER` names the kind) is replaced
  only with ``--overwrite``, or resumed where resuming is the command's nature (``reproduce``, ``meta-train``
  after an interruption);
* anything else (a file, a directory holding other files, an armfleet output of another kind) is refused and
  left untouched, ``--overwrite`` or not.

File outputs (``robots import``, ``act``, ``simulate --video``): a new file is written; an existing file is
replaced only with ``--overwrite``; a directory in its place is refused.

Every write goes to a temporary sibling (``.NAME.armfleet-tmp-PID-...``) that is renamed into place, so a reader
sees the old output or the whole new one. Temporaries left by a killed command are removed by the next command
that writes the same NAME once their process is gone. A lock beside the output (``.NAME.armfleet-lock``, held
with ``flock`` for the whole command) refuses a second command writing the same path at the same time. Files
and directories get the user's umask (not the 0600/0700 of ``mkstemp``/``mkdtemp``).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from armfleet.errors import FileFormatError, OutputError

#: the file that marks a directory as an armfleet output of one kind
MARKER = "armfleet-output.json"
_TMP = ".armfleet-tmp-"
_OLD = ".armfleet-old-"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _chmod_default(path: Path, *, directory: bool) -> None:
    os.chmod(path, (0o777 if directory else 0o666) & ~_umask())


def _fail(path: Path, action: str, exc: OSError) -> OutputError:
    return OutputError(f"cannot {action} {str(path)!r} ({exc.strerror or exc}): choose a writable --out")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temporaries(path: Path) -> None:
    """Remove ``.NAME.armfleet-tmp-PID-*`` / ``-old-`` siblings of ``path`` whose process no longer runs."""
    parent = path.parent
    if not parent.is_dir():
        return
    pattern = re.compile(re.escape(f".{path.name}") + r"\.armfleet-(?:tmp|old)-(\d+)-")
    for entry in parent.iterdir():
        m = pattern.match(entry.name)
        if m and not _pid_alive(int(m.group(1))):
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)


def _mkdirs(directory: Path) -> None:
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _fail(directory, "create the directory", exc) from exc
    if not directory.is_dir():
        raise OutputError(f"{str(directory)!r} is not a directory: choose another --out")


def marked_kind(directory: Path) -> str | None:
    """The kind recorded in ``directory``'s marker, or None if it is not an armfleet output."""
    try:
        data = json.loads((Path(directory) / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return data.get("kind") if isinstance(data, dict) and isinstance(data.get("kind"), str) else None


def marker_text(kind: str, *, complete: bool = True) -> str:
    return json.dumps({"format": "armfleet-output", "kind": kind, "complete": complete}, indent=1) + "\n"


def is_resumable(directory: str | Path, kind: str) -> bool:
    """Whether ``directory`` is an unfinished (resumable) output of ``kind`` (see :func:`start_resumable`)."""
    try:
        data = json.loads((Path(directory) / MARKER).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("kind") == kind and data.get("complete") is False


def start_resumable(directory: str | Path, kind: str, *, overwrite: bool) -> Path:
    """Make ``directory`` an unfinished output of ``kind`` that a command fills in place and a rerun resumes
    (``reproduce``, ``meta-train``). The --out rules apply; with ``overwrite`` an earlier output of ``kind`` is
    removed first."""
    directory = Path(directory)
    check_directory(directory, kind, overwrite=overwrite)
    _mkdirs(directory.parent)
    clean_stale_temporaries(directory)
    try:
        if directory.exists() and any(directory.iterdir()):  # ours (checked above): replaced on request
            old = Path(tempfile.mkdtemp(dir=directory.parent, prefix=_temp_name(directory, _OLD)))
            os.replace(directory, old / "old")
            shutil.rmtree(old, ignore_errors=True)
        _mkdirs(directory)
        atomic_write_text(directory / MARKER, marker_text(kind, complete=False), overwrite=True)
    except OSError as exc:
        raise _fail(directory, "write", exc) from exc
    return directory


def directory_refusal(directory: str | Path, kind: str, *, overwrite: bool) -> str | None:
    """Why ``directory`` may not become (or be replaced by) an output of ``kind``, or None if it may."""
    directory = Path(directory)
    if not directory.exists() and not directory.is_symlink():
        return None
    if not directory.is_dir():
        return f"--out {str(directory)!r} exists and is not a directory: choose a new --out"
    if not any(directory.iterdir()):
        return None
    found = marked_kind(directory)
    if found is None:
        return (f"--out {str(directory)!r} is a directory of other files, not an armfleet output: it is left "
                "untouched; choose a new --out")
    if found != kind:
        return (f"--out {str(directory)!r} holds an armfleet {found!r} output, not a {kind!r} one: it is left "
                "untouched; choose a new --out")
    if not overwrite:
        return f"--out {str(directory)!r} holds an earlier {kind!r} output: pass --overwrite to replace it"
    return None


def file_refusal(path: str | Path, *, overwrite: bool) -> str | None:
    """Why the file ``path`` may not be written, or None."""
    path = Path(path)
    if path.is_dir():
        return f"{str(path)!r} is a directory: give a file name"
    if path.exists() and not overwrite:
        return f"{str(path)!r} exists: pass --overwrite to replace it, or choose another file name"
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                return f"{str(parent)!r} is a file, so {str(path)!r} cannot be written: choose another path"
            break
    return None


def check_directory(directory: str | Path, kind: str, *, overwrite: bool) -> None:
    if (why := directory_refusal(directory, kind, overwrite=overwrite)) is not None:
        raise OutputError(why)


def check_file(path: str | Path, *, overwrite: bool) -> None:
    if (why := file_refusal(path, overwrite=overwrite)) is not None:
        raise OutputError(why)


def _temp_name(path: Path, tag: str) -> str:
    return f".{path.name}{tag}{os.getpid()}-"


def atomic_write_bytes(path: str | Path, data: bytes, *, overwrite: bool = False) -> None:
    """Write ``data`` to a temporary file beside ``path``, then rename it over ``path``. An existing ``path`` is
    replaced only with ``overwrite``."""
    path = Path(path)
    check_file(path, overwrite=overwrite)
    _mkdirs(path.parent)
    clean_stale_temporaries(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=_temp_name(path, _TMP), suffix=".tmp")
    except OSError as exc:
        raise _fail(path, "write", exc) from exc
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        _chmod_default(Path(tmp), directory=False)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise _fail(path, "write", exc) from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str, *, overwrite: bool = False) -> None:
    atomic_write_bytes(path, text.encode(), overwrite=overwrite)


@contextmanager
def atomic_directory(directory: str | Path, *, kind: str, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary directory beside ``directory`` (holding the marker of ``kind``); on success it replaces
    ``directory`` by renames, on failure it is removed, so readers see the old directory or the whole new one.
    ``directory`` may be new, empty, or (with ``overwrite``) an armfleet output of the same kind; anything else
    is refused before anything is written."""
    directory = Path(directory)
    check_directory(directory, kind, overwrite=overwrite)
    _mkdirs(directory.parent)
    clean_stale_temporaries(directory)
    try:
        tmp = Path(tempfile.mkdtemp(dir=directory.parent, prefix=_temp_name(directory, _TMP)))
        _chmod_default(tmp, directory=True)
    except OSError as exc:
        raise _fail(directory, "write", exc) from exc
    try:
        (tmp / MARKER).write_text(marker_text(kind))
        yield tmp
        check_directory(directory, kind, overwrite=overwrite)  # still ours: nothing replaced it meanwhile
        old = None
        if directory.exists() and any(directory.iterdir()):
            old = Path(tempfile.mkdtemp(dir=directory.parent, prefix=_temp_name(directory, _OLD)))
            os.replace(directory, old / "old")
        elif directory.exists():
            directory.rmdir()
        os.replace(tmp, directory)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise _fail(directory, "write", exc) from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextmanager
def output_lock(path: str | Path) -> Iterator[None]:
    """Hold an exclusive lock on output ``path`` for the duration; a second holder is refused at once."""
    path = Path(path)
    _mkdirs(path.parent)
    lock = path.parent / f".{path.name}.armfleet-lock"
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
        except OSError as exc:
            raise _fail(path, "write", exc) from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutputError(f"another armfleet command is writing {str(path)!r} right now: wait for it to "
                                  "finish or choose another --out") from exc
            raise _fail(path, "lock", exc) from exc
        try:  # the lock file may have been removed by a holder that just finished: lock the current one
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)
        os.close(fd)


@contextmanager
def claim_directory(directory: str | Path, kind: str, *, overwrite: bool,
                    resumable: bool = False) -> Iterator[Path]:
    """What a command does before its work: check that ``directory`` may become an output of ``kind`` and lock it
    for the command's duration. With ``resumable``, an unfinished output of ``kind`` is accepted as well (the
    command resumes it)."""
    directory = Path(directory)

    def check():
        if not (resumable and is_resumable(directory, kind)):
            check_directory(directory, kind, overwrite=overwrite)

    check()
    with output_lock(directory):
        check()
        yield directory


@contextmanager
def claim_file(path: str | Path, *, overwrite: bool) -> Iterator[Path]:
    """The same for a file output."""
    path = Path(path)
    check_file(path, overwrite=overwrite)
    with output_lock(path):
        check_file(path, overwrite=overwrite)
        yield path


def read_json(path: str | Path, *, what: str) -> dict:
    """Parse a JSON object, turning every failure into a one-line :class:`FileFormatError`."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise FileFormatError(f"{what} {str(path)!r} does not exist: check the path") from exc
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise FileFormatError(f"{what} {str(path)!r} is not valid JSON ({exc}): regenerate it") from exc
    if not isinstance(data, dict):
        raise FileFormatError(f"{what} {str(path)!r} holds a {type(data).__name__}, expected a JSON object")
    return data

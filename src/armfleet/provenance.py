"""Where a result came from: the code's git commit when a run starts."""

from __future__ import annotations

import subprocess
from pathlib import Path


def code_commit() -> str:
    """The code's git commit when the run starts (``-dirty`` with uncommitted changes), or "unknown"."""
    def git(*args):
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=Path(__file__).parent,
                              timeout=5).stdout.strip()

    try:
        head = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head + ("-dirty" if dirty else "")) if head else "unknown"

"""armfleet's one error hierarchy.

Every failure that a user can cause ends in an :class:`ArmfleetError` whose message is one line naming the bad
value and the fix. The CLI prints that line (``error: ...``) and exits with status 2; it never shows a traceback
from inside JAX.
"""

from __future__ import annotations


class ArmfleetError(Exception):
    """Base class of every error armfleet raises on purpose."""


class UnknownPlatformError(ArmfleetError, KeyError):
    """A platform or robot name that armfleet does not know."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class ShapeError(ArmfleetError, ValueError):
    """An array of the wrong shape."""


class NonFiniteError(ArmfleetError, ValueError):
    """An array holding NaN or inf."""


class UnitsError(ArmfleetError, ValueError):
    """Joint values far outside +-2 pi: most likely degrees given for radians."""


class UnreachableError(ArmfleetError, ValueError):
    """A goal that the robot cannot reach."""


class ConfigError(ArmfleetError, ValueError):
    """An invalid configuration value."""


class FileFormatError(ArmfleetError, OSError):
    """A file that is missing, unreadable, corrupt or of another format version."""


class PlanningError(ArmfleetError, RuntimeError):
    """The planner found no valid path."""


class OutputError(ArmfleetError, OSError):
    """An output path that a command may not write: another user's files, an existing output without
    ``--overwrite``, an unwritable place, or a path another armfleet command is writing."""

    def __str__(self) -> str:  # OSError would format (errno, strerror)
        return str(self.args[0])


class ExecutorError(ArmfleetError, RuntimeError):
    """A work unit failed (it raised, or its worker died more often than the retries allow)."""

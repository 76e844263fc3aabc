"""One exception tree for the whole library (after evo's ``EvoException``).

Library code raises these; only the CLI entry point turns them into ``error: ...`` and exit code 2.
A message always says *what* went wrong, *where* (file, line, field) and *what was expected*.
"""
from __future__ import annotations

from typing import Optional


class IglnavError(Exception):
    """Base of every error the project raises on purpose (bad input, bad config, unmet precondition)."""

    def __init__(self, what: str, where: Optional[str] = None, expected: Optional[str] = None):
        self.what = what
        self.where = where
        self.expected = expected
        parts = [what]
        if where:
            parts.append(str(where))
        if expected:
            parts.append(f"expected {expected}")
        super().__init__(", ".join(parts))


class DataError(IglnavError):
    """An input file or folder is missing, corrupt or inconsistent."""


class FormatError(DataError):
    """A dataset folder or file is not in any recognised format (or not the one asked for)."""


class PoseError(DataError):
    """A pose is malformed: wrong field count, NaN, a rotation that is not orthonormal."""


class CameraError(IglnavError):
    """Intrinsics are invalid (NaN, zero or negative focal, bad size)."""


class ConfigError(IglnavError):
    """A command-line option or config value is invalid."""


class SceneError(IglnavError):
    """A scene cannot be used (no faces, no navigable floor...)."""


class EpisodeError(IglnavError):
    """An episode file has a wrong schema, or an episode is unusable (unreachable goal...)."""

"""One exception tree for the whole library (after evo's ``EvoException``).

Library code raises these; only the CLI entry point turns them into ``error: ...`` and exit code 2.
A message always says *what* went wrong, *where* (file, line, field) and *what was expected*, in library terms
(option and field names, never command-line flags), plus an optional :class:`Hint`: the setting that would fix it.
The CLI turns a hint into its flag words (``Hint("poses", "kiss-icp")`` -> ``--poses kiss-icp``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass(frozen=True)
class Hint:
    """A remedy in library terms: the option (a config field or function argument, ``snake_case``) to set, and
    the value to set it to (None: choose one of those the message expects)."""
    option: str
    value: Optional[str] = None

    def __str__(self) -> str:
        return f"set {self.option}" + (f" = {self.value}" if self.value is not None else "")


class IglnavError(Exception):
    """Base of every error the project raises on purpose (bad input, bad config, unmet precondition)."""

    def __init__(self, what: str, where: Optional[str] = None, expected: Optional[str] = None,
                 hint: Optional[Hint] = None):
        self.what = what
        self.where = where
        self.expected = expected
        self.hint = hint
        parts = [what]
        if where:
            parts.append(str(where))
        if expected:
            parts.append(f"expected {expected}")
        self.message = ", ".join(parts)   # without the hint (the CLI words the hint itself)
        super().__init__(self.message + (f" (hint: {hint})" if hint is not None else ""))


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

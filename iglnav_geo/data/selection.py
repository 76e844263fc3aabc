"""Frame selections: ``START:STOP:STEP`` strings (the frame ranges of configs and commands) -> ``slice``."""
from __future__ import annotations

from typing import Optional

from iglnav_geo.errors import ConfigError


def parse_slice(text: Optional[str], field: str = "frames") -> slice:
    """``START:STOP:STEP`` (each part optional, like Python) -> ``slice``; a single index ``I`` selects frame I;
    ``None`` or blank -> everything. ``field`` names the setting in errors."""
    if text is None or text.strip() == "":
        return slice(None)
    parts = text.split(":")
    if len(parts) > 3:
        raise ConfigError(f"frame range '{text}' has {len(parts)} fields", field, "START:STOP:STEP")
    vals = []
    for p in parts:
        p = p.strip()
        if p == "":
            vals.append(None)
            continue
        try:
            vals.append(int(p))
        except ValueError:
            raise ConfigError(f"frame range '{text}' holds '{p}'", field, "integers as START:STOP:STEP") from None
    if len(vals) == 1:  # a single index
        i = vals[0]
        if i is None:
            return slice(None)
        return slice(i, i + 1 if i != -1 else None)
    while len(vals) < 3:
        vals.append(None)
    if vals[2] is not None and vals[2] <= 0:
        raise ConfigError(f"frame range '{text}' has step {vals[2]}", field, "a positive step")
    return slice(*vals)

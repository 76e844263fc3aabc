"""Typed config dataclasses to and from plain dicts (what a run saves as ``config.json``), in one place.

:func:`config_from_dict` refuses unknown keys by name (a typo in a config file is an error, never silently
dropped), builds nested config dataclasses from nested dicts, and turns JSON lists back into tuples wherever the
field's default is a tuple (or a dict of tuples), so ``config_from_dict(C, json.loads(json.dumps(config_to_dict(c))))
== c`` for every config ``c``: what a run saves loads back and gives the same result.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Optional, TypeVar

from iglnav_geo.errors import ConfigError

C = TypeVar("C")


def config_to_dict(config) -> dict:
    """A config dataclass (nested ones included) -> JSON-able dict: tuples become lists."""
    return _jsonable(dataclasses.asdict(config))


def config_from_dict(cls: type[C], d: Optional[dict], where: Optional[str] = None) -> C:
    """``cls(**d)`` for a config dataclass, recursively; missing keys keep their defaults. Raises
    :class:`ConfigError` naming every unknown key (``where``: the config's name in messages, default the class)."""
    where = where or cls.__name__
    if d is None:
        return cls()
    if not isinstance(d, dict):
        raise ConfigError(f"{where} is a {type(d).__name__}", where, "a JSON object of its fields")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ConfigError(f"{where} has unknown field{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}", where,
                          f"fields of {cls.__name__}: {', '.join(fields)}")
    kw = {k: _like(v, _default(fields[k]), f"{where}.{k}") for k, v in d.items()}
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where} cannot be built ({e})", where, f"valid values for {cls.__name__}") from None


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return None


def _like(value: Any, template: Any, where: str) -> Any:
    """``value`` shaped like the field's default ``template``: nested configs built, lists made tuples."""
    if dataclasses.is_dataclass(template) and isinstance(value, dict):
        return config_from_dict(type(template), value, where)
    if isinstance(template, tuple) and isinstance(value, (list, tuple)):
        return _deep_tuple(value)
    if isinstance(template, dict) and isinstance(value, dict) and template:
        sample = next(iter(template.values()))
        return {k: _like(v, template.get(k, sample), f"{where}.{k}") for k, v in value.items()}
    return value


def _deep_tuple(value: Any) -> Any:
    return tuple(_deep_tuple(v) for v in value) if isinstance(value, (list, tuple)) else value


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value

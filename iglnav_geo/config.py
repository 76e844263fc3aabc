"""Typed config dataclasses to and from plain dicts (what a run saves as ``config.json``), in one place.

:func:`config_from_dict` refuses unknown keys by name (a typo in a config file is an error, never silently
dropped), builds nested config dataclasses from nested dicts, and turns JSON lists back into tuples wherever the
field's default is a tuple (or a dict of tuples), so ``config_from_dict(C, json.loads(json.dumps(config_to_dict(c))))
== c`` for every config ``c``: what a run saves loads back and gives the same result.

Every config dataclass handles itself one way: it subclasses :class:`ConfigBase`, which gives ``to_dict()``
(:func:`config_to_dict`), ``from_dict(d)`` (:func:`config_from_dict`, then :func:`validate_config`) and a
``validate()`` that returns the config. A config with value checks overrides ``validate()`` only: it raises
:class:`ConfigError` naming the field and returns ``self``; nested configs are validated by
:func:`validate_config`, not by their parent. Checks live in ``validate()``, never in ``__post_init__``, so that a
config can be built, changed with ``dataclasses.replace`` and checked once, with the same message everywhere.
"""
from __future__ import annotations

import dataclasses
import numbers
import typing
from pathlib import Path
from typing import Any, Optional, TypeVar, Union

from iglnav_geo.errors import ConfigError

C = TypeVar("C")


class ConfigBase:
    """Base of the project's config dataclasses (``@dataclass class FooConfig(ConfigBase): ...``)."""

    def to_dict(self) -> dict:
        """This config as a JSON-able dict (nested configs as nested dicts, tuples as lists)."""
        return config_to_dict(self)

    @classmethod
    def from_dict(cls: type[C], d: Optional[dict], where: Optional[str] = None) -> C:
        """The config a dict (e.g. a saved ``config.json``) holds, unknown keys refused by name, validated."""
        return validate_config(config_from_dict(cls, d, where), where or cls.__name__)

    def validate(self):
        """Raise :class:`ConfigError` naming the first out-of-range field; return ``self``. Overridden by configs
        that have value checks; nested configs are checked by :func:`validate_config`."""
        return self


def validate_config(config: C, where: Optional[str] = None) -> C:
    """``config.validate()`` after that of every nested config; errors name the nested path. Returns the config
    (or what its ``validate()`` returned, where that is another config)."""
    return _validate_tree(config, where or type(config).__name__)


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
    hints = _type_hints(cls)
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ConfigError(f"{where} has unknown field{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}", where,
                          f"fields of {cls.__name__}: {', '.join(fields)}")
    for k, v in d.items():
        _check_type(v, hints.get(k), f"{where}.{k}")
    kw = {k: _like(v, _default(fields[k]), f"{where}.{k}", hints.get(k)) for k, v in d.items()}
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where} cannot be built ({e})", where, f"valid values for {cls.__name__}") from None


def _type_hints(cls) -> dict:
    try:
        return typing.get_type_hints(cls)
    except Exception:  # an annotation that cannot be resolved at run time: no type checks for that class
        return {}


_SCALARS = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _check_type(value: Any, hint: Any, where: str) -> None:
    """Refuse a value whose JSON/YAML type cannot be the field's annotated type (``0.5`` for an int, ``"5"`` for a
    float, ``1`` for a bool). ``None`` is accepted (the field's own validation decides); unknown hints pass."""
    if hint is None or value is None:
        return
    origin = typing.get_origin(hint)
    if origin is Union or type(hint).__name__ == "UnionType":
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1:
            _check_type(value, args[0], where)
        return
    ok = True
    if hint is bool:
        ok = isinstance(value, (bool,)) or type(value).__name__ == "bool_"
    elif hint is int:
        ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    elif hint is float:
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    elif hint is str:
        ok = isinstance(value, str)
    elif origin in (tuple, list) or hint in (tuple, list):
        ok = isinstance(value, (list, tuple))
        expected = "a list"
    elif origin is dict or hint is dict:
        ok = isinstance(value, dict)
        expected = "a mapping"
    elif dataclasses.is_dataclass(hint):
        ok = isinstance(value, (dict, hint))
        expected = f"a mapping of {hint.__name__} fields"
    else:
        return
    if not ok:
        raise ConfigError(f"{where} is {value!r} ({type(value).__name__})", where,
                          _SCALARS.get(hint) or expected)


def read_config_mapping(path: Union[str, Path], cls: Optional[type] = None) -> dict:
    """The mapping a YAML (``.yaml``/``.yml``) or JSON config file holds (a saved run's file with the config under
    ``"config"`` gives that, unless ``cls`` has a field named ``config``); unchecked. Raises :class:`ConfigError`
    naming the file when it is missing, not YAML/JSON, or not a mapping."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError("config file not found", str(p), "a YAML or JSON file of config fields")
    text = p.read_text(encoding="utf-8", errors="replace")
    try:
        if p.suffix.lower() in (".yaml", ".yml"):
            import yaml

            raw = yaml.safe_load(text)
        else:
            import json

            raw = json.loads(text)
    except Exception as e:  # yaml.YAMLError / json.JSONDecodeError: name the file and the line
        msg = str(e).replace("\n", " ")
        raise ConfigError(f"config is not valid {'YAML' if p.suffix.lower() in ('.yaml', '.yml') else 'JSON'} "
                          f"({msg[:160]})", str(p), "a mapping of config fields") from None
    if raw is None:
        raw = {}
    names = {f.name for f in dataclasses.fields(cls)} if cls is not None else set()
    if isinstance(raw, dict) and isinstance(raw.get("config"), dict) and "config" not in names:
        raw = raw["config"]  # a saved run's result or side file, with the config under "config"
    if not isinstance(raw, dict):
        raise ConfigError(f"config holds a {type(raw).__name__}", str(p),
                          f"a mapping of {cls.__name__ if cls else 'config'} fields")
    return raw


def load_config_file(path: Union[str, Path], cls: type[C], base: Optional[C] = None,
                     provenance: tuple = ()) -> C:
    """A YAML (``.yaml``/``.yml``) or JSON config file merged over ``base`` (default ``cls()``) into ``cls``.

    The file holds the config's fields (nested configs as nested mappings; any subset), or a saved run's
    ``config.json`` that has them under ``"config"``. Unknown keys, wrong types and (through the class's
    ``validate()``, where it has one) out-of-range values raise :class:`ConfigError` naming the key and the file.
    ``provenance``: top-level keys a saved run adds beside the config (e.g. the data path), skipped on load.
    """
    p = Path(path)
    raw = read_config_mapping(p, cls)
    raw = {k: v for k, v in raw.items() if k not in provenance}
    merged = _merge(config_to_dict(base) if base is not None else config_to_dict(cls()), raw)
    try:
        cfg = config_from_dict(cls, merged, where=cls.__name__)
        out = _validate_tree(cfg, cls.__name__)
    except ConfigError as e:
        key = e.where or ""
        if key == cls.__name__ or key.startswith(cls.__name__ + "."):
            key = key[len(cls.__name__) + 1:]
        where = f"{p}" + (f", key '{key}'" if key else "")
        raise ConfigError(e.what, where, e.expected, e.hint) from None
    return out if isinstance(out, cls) else cfg


def _validate_tree(cfg: Any, where: str) -> Any:
    """``cfg.validate()`` (where defined) after that of every nested config; errors name the nested path."""
    for f in dataclasses.fields(cfg):
        sub = getattr(cfg, f.name)
        if dataclasses.is_dataclass(sub) and not isinstance(sub, type):
            try:
                _validate_tree(sub, f"{where}.{f.name}")
            except ConfigError as e:
                if e.where and not e.where.startswith(where):
                    raise ConfigError(e.what, f"{where}.{f.name}.{e.where}", e.expected, e.hint) from None
                raise
    validate = getattr(cfg, "validate", None)
    out = validate() if callable(validate) else None
    return out if out is not None else cfg


def _merge(base: dict, over: dict) -> dict:
    """``over`` merged into ``base``, recursively for nested mappings (a partial nested config keeps the rest)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return None


def _like(value: Any, template: Any, where: str, hint: Any = None) -> Any:
    """``value`` shaped like the field's default ``template`` (or, for a ``None`` default, its annotation
    ``hint``): nested configs built, lists made tuples."""
    if dataclasses.is_dataclass(template) and isinstance(value, dict):
        return config_from_dict(type(template), value, where)
    if (isinstance(template, tuple) or _is_tuple_hint(hint)) and isinstance(value, (list, tuple)):
        return _deep_tuple(value)
    if isinstance(template, dict) and isinstance(value, dict) and template:
        sample = next(iter(template.values()))
        return {k: _like(v, template.get(k, sample), f"{where}.{k}") for k, v in value.items()}
    return value


def _is_tuple_hint(hint: Any) -> bool:
    """``tuple``, ``tuple[...]`` or ``Optional`` of one of them."""
    if hint is None:
        return False
    if typing.get_origin(hint) is Union or type(hint).__name__ == "UnionType":
        return any(_is_tuple_hint(a) for a in typing.get_args(hint) if a is not type(None))
    return hint is tuple or typing.get_origin(hint) is tuple


def _deep_tuple(value: Any) -> Any:
    return tuple(_deep_tuple(v) for v in value) if isinstance(value, (list, tuple)) else value


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value

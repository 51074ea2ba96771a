"""Typed, immutable configuration from YAML.

One generic validator walks the frozen dataclasses of :mod:`exo_daemon.config.schema` and the YAML
mapping side by side. Every error is a :class:`ConfigError` that names the key path (``gvf.groups[0].gamma``)
and what is allowed there, so a broken config is fixed from the message alone.

Field metadata understood here:
- ``key``: the YAML spelling when it is not the Python name (``lambda`` for ``lambda_``);
- ``range``: ``(lo, hi)`` inclusive bounds for numbers (either side may be ``None``);
- ``open_lo`` / ``open_hi``: make that bound exclusive;
- ``choices``: allowed strings;
- ``min_len``: minimum length of a tuple.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import stat
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A config value is missing, unknown, of the wrong type or out of range. ``path`` names the key."""

    def __init__(self, path: str, message: str) -> None:
        self.path = path
        self.detail = message
        super().__init__(f"config key '{path or '<root>'}': {message}")


def yaml_key(f: dataclasses.Field[Any]) -> str:
    """The YAML spelling of a dataclass field."""
    return str(f.metadata.get("key", f.name))


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _check_number(value: Any, f: dataclasses.Field[Any] | None, path: str) -> None:
    if f is None:
        return
    lo, hi = f.metadata.get("range", (None, None))
    open_lo, open_hi = f.metadata.get("open_lo", False), f.metadata.get("open_hi", False)
    bad_lo = lo is not None and (value <= lo if open_lo else value < lo)
    bad_hi = hi is not None and (value >= hi if open_hi else value > hi)
    if bad_lo or bad_hi:
        left = "(" if open_lo else "["
        right = ")" if open_hi else "]"
        lo_s = "-inf" if lo is None else repr(lo)
        hi_s = "inf" if hi is None else repr(hi)
        raise ConfigError(path, f"value {value!r} is out of range; allowed: {left}{lo_s}, {hi_s}{right}")


def _convert(tp: Any, value: Any, path: str, f: dataclasses.Field[Any] | None = None) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return _convert(inner[0], value, path, f)
        raise ConfigError(path, "unsupported union type in schema")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(path, f"value {value!r} is not allowed; allowed: {', '.join(map(repr, args))}")
        return value
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return from_mapping(tp, value, path)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(path, f"expected a list, got {type(value).__name__}")
        min_len = f.metadata.get("min_len", 0) if f is not None else 0
        if len(value) < min_len:
            raise ConfigError(path, f"expected at least {min_len} item(s), got {len(value)}")
        item_t = args[0]
        return tuple(_convert(item_t, v, f"{path}[{i}]", None) for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(path, f"expected a mapping, got {type(value).__name__}")
        kt, vt = args
        return types.MappingProxyType(
            {
                _convert(kt, k, _join(path, str(k))): _convert(vt, v, _join(path, str(k)))
                for k, v in value.items()
            }
        )
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, f"expected an integer, got {value!r}")
        _check_number(value, f, path)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(path, f"expected a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:  # an integer too large for a float (YAML allows any length)
            raise ConfigError(path, "number is too large for a float") from None
        if not math.isfinite(value):  # inf would pass a one-sided range and poison the state (NaN)
            raise ConfigError(path, f"{value!r} is not allowed; numbers must be finite")
        _check_number(value, f, path)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, f"expected a string, got {value!r}")
        choices = f.metadata.get("choices") if f is not None else None
        if choices is not None and value not in choices:
            raise ConfigError(path, f"value {value!r} is not allowed; allowed: {', '.join(choices)}")
        return value
    raise ConfigError(path, f"unsupported schema type {_type_name(tp)}")


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """The resolved field types of a schema class (resolving them dominated the loader's run time)."""
    return typing.get_type_hints(cls)


def from_mapping(cls: type[T], data: Any, path: str = "") -> T:
    """Build the frozen dataclass ``cls`` from a mapping; unknown keys and bad values raise ConfigError."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(path, f"expected a mapping, got {type(data).__name__}")
    assert dataclasses.is_dataclass(cls)
    fields = {yaml_key(f): f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(str(k) for k in data if k not in fields)
    if unknown:
        raise ConfigError(_join(path, unknown[0]), f"unknown key; allowed keys: {', '.join(fields)}")
    hints = _type_hints(cls)
    kwargs: dict[str, Any] = {}
    for key, f in fields.items():
        sub = _join(path, key)
        if key in data:
            kwargs[f.name] = _convert(hints[f.name], data[key], sub, f)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(sub, "required key is missing")
    try:
        return cls(**kwargs)
    except ConfigError as err:  # raised by __post_init__ with a path relative to cls
        raise ConfigError(_join(path, err.path), err.detail) from None


def to_mapping(obj: Any) -> Any:
    """The plain YAML/JSON form of a config object (inverse of :func:`from_mapping`)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {yaml_key(f): to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_mapping(v) for k, v in obj.items()}
    return obj


def digest(obj: Any) -> str:
    """A stable SHA-256 of a config object, for checkpoints and status."""
    text = json.dumps(to_mapping(obj), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def parse_yaml(text: str, source: str = "<string>") -> Any:
    """Parse YAML text; a syntax error becomes a ConfigError naming the source and line."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ConfigError(
            "",
            f"{source}:{where} is not valid YAML ({' '.join(str(getattr(err, 'problem', None) or err).split())})",
        ) from None
    except Exception as err:  # PyYAML's constructors: `!!timestamp x`, ints of > 4300 digits, deep nesting
        raise ConfigError("", f"{source}: a value cannot be read ({type(err).__name__}: {err})") from None


def check_file_safety(path: Path, st: os.stat_result, key: str = "", *, secret: bool = False) -> None:
    """Refuse a file others could have altered (docs/security.md "File permissions", as sshd's StrictModes): it must be a
    regular file owned by root or by this process's user and writable by nobody else; a ``secret``
    (private key) must not be readable by others either. The message names the file and the fix."""
    what = "private key" if secret else "file"
    mode = f"{stat.filemode(st.st_mode)} ({stat.S_IMODE(st.st_mode):03o})"
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(key, f"{path} is not a regular {what}: refused")
    fix_mode = "600" if secret else "640"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise ConfigError(
            key,
            f"unsafe permissions {mode} on {path}: writable by group or others, refused; fix: chmod {fix_mode} {path}",
        )
    if secret and st.st_mode & stat.S_IROTH:
        raise ConfigError(
            key,
            f"unsafe permissions {mode} on {what} {path}: readable by others, refused; fix: chmod {fix_mode} {path}",
        )
    uid = os.geteuid()
    if st.st_uid not in (0, uid):
        raise ConfigError(
            key,
            f"{path} is owned by uid {st.st_uid}, neither root nor this process's user (uid {uid}): refused; "
            f"fix: chown root {path} && chmod {fix_mode} {path}",
        )


def read_yaml(path: str | Path) -> Any:
    """Read and parse one YAML file; unreadable files and unsafe permissions become a ConfigError.

    The permission check runs on the opened file (``fstat``), so the file checked is the file read.
    """
    p = Path(path)
    try:
        with p.open("rb") as f:
            check_file_safety(p, os.fstat(f.fileno()))
            text = f.read().decode("utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError("", f"cannot read config file {p}: {err}") from None
    return parse_yaml(text, str(p))

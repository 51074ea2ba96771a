"""Fuzz the config loader: mutated mappings and arbitrary YAML text.

Every outcome is either a valid :class:`Config` or a :class:`ConfigError` naming a key path — never
another exception. A config that loads has only finite numbers and survives the round trip through
its plain form (``to_mapping`` → ``from_mapping``) and ``digest`` unchanged.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

from fuzz_common import FUZZ
from hypothesis import example, given
from hypothesis import strategies as st

from exo_daemon.config import Config, ConfigError, _merge, _packaged_mapping, digest, to_mapping
from exo_daemon.config.loader import from_mapping, parse_yaml

ODD = [
    None, True, False, 0, 1, -1, 2, 7, 255, 2**63, 10**400, 0.5, -0.0, 1e-300, 1e308, -1e308,
    math.inf, -math.inf, math.nan, "", "x", "emg", "even_ground", "stairs_up", "CHANNEL_MISSING", "peer",
    "latent_gvf", "a/b", "*", [], [1], [3, 2, 1], ["a", "a"], ["a", "b"], {}, {"x": 1}, {"name": "s"},
]  # fmt: skip


def _base() -> dict[str, Any]:
    """The packaged defaults with a 2-signal montage (a small, valid mapping to mutate)."""
    m = _packaged_mapping("default")
    m["montage"]["signals"] = m["montage"]["signals"][:2]
    m["safety"]["recovery"] = [{"code": "DEADLINE_MISSES", "recovery_s": 3.0}]
    return m


BASE = _base()


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


PATHS = _paths(BASE)


def _mutate(m: dict[str, Any], path: tuple[Any, ...], op: int, value: Any) -> None:
    if not path:
        return
    parent: Any = m
    for key in path[:-1]:
        parent = parent[key]
    last = path[-1]
    if op == 0:
        parent[last] = value
    elif op == 1:
        del parent[last]
    elif op == 2:
        parent[last] = [parent[last]]
    elif op == 3 and isinstance(parent, dict):
        parent[f"{last}_extra"] = value
    elif op == 3:
        parent.append(copy.deepcopy(parent[last]))
    else:
        parent[last] = {"nested": parent[last]}


def _check_loaded(cfg: Config) -> None:
    plain = to_mapping(cfg)
    assert from_mapping(Config, plain) == cfg
    assert len(digest(cfg)) == 64

    def walk(obj: Any) -> None:
        if isinstance(obj, float):
            assert math.isfinite(obj)
        elif dataclasses.is_dataclass(obj):
            for f in dataclasses.fields(obj):
                walk(getattr(obj, f.name))
        elif isinstance(obj, tuple):
            for v in obj:
                walk(v)

    walk(cfg)


def _load(data: Any) -> None:
    try:
        cfg = from_mapping(Config, data)
    except ConfigError as err:
        assert str(err).startswith(f"config key '{err.path or '<root>'}': ")
        return
    _check_loaded(cfg)


def _value(code: bytes) -> Any:
    """A replacement value from 3 fuzz bytes: an odd constant, an integer, a float or a short text."""
    kind, x = code[0] % 4, int.from_bytes(code[1:3], "little", signed=True)
    if kind == 0:
        return ODD[x % len(ODD)]
    if kind == 1:
        return x * 10 ** (code[0] % 7)
    if kind == 2:
        return x / 997.0
    return code[1:3].decode("latin-1")


def mutations_from(blob: bytes) -> list[tuple[tuple[Any, ...], int, Any]]:
    """Up to 3 (path, op, value) mutations, 6 bytes each (one cheap, shrinkable draw)."""
    out = []
    for i in range(0, min(len(blob), 18) - 5, 6):
        c = blob[i : i + 6]
        out.append((PATHS[int.from_bytes(c[:2], "little") % len(PATHS)], c[2] % 5, _value(c[3:6])))
    return out


@FUZZ
@given(st.binary(min_size=6, max_size=18))
def test_mutated_mapping_loads_or_names_the_bad_key(blob: bytes) -> None:
    m = copy.deepcopy(BASE)
    for path, op, value in mutations_from(blob):
        try:
            _mutate(m, path, op, value)
        except (KeyError, IndexError, TypeError, AttributeError):  # an earlier edit replaced the path
            continue
    _load(m)


FRAGMENTS = [
    "skc:", "  prototypes: ", "  active: [", "]", "montage:", "  signals:", "    - {name: a, kind: emg, ",
    "unit: u, min: 0, max: 1}", "loop: {rate_hz: ", "terrains: [a, b]", "&a ", "*a", "!!binary aGk=",
    "!!python/object:os.system", "!!set {a, b}", "!!timestamp 2001-12-14", "1e999", ".inf", ".nan", "0x1F",
    "0o17", "1_000", "~", "yes", "'", '"', "\t", "  ", "- ", ": ", "{", "}", "[", "?", "%YAML 1.1", "---",
    "...", "#", "\n", "checkpoint: {interval_s: ", "!!timestamp x", "!!int 1.5", "!!float x",
]  # fmt: skip


@FUZZ
@given(st.lists(st.sampled_from(FRAGMENTS) | st.text(max_size=12), max_size=12))
@example(["skc: {prototypes: ", "1" * 5000, "}"])  # int conversion limit (was a ValueError)
@example(["skc: ", "[" * 600])  # deep nesting (RecursionError)
@example(["a: &a [*a, *a]\nb: &b [*a, *a]\nskc: &c [*b, *b]\nterrains: [*c, *c]"])  # alias fan-out
def test_yaml_text_loads_or_raises_config_error(parts: list[str]) -> None:
    text = "".join(parts)
    try:
        data = parse_yaml(text, "fuzz.yaml")
    except ConfigError as err:
        assert "fuzz.yaml" in str(err)
        return
    if isinstance(data, dict):
        try:
            merged = _merge(copy.deepcopy(BASE), data)
        except RecursionError:  # _merge only recurses where the packaged base has keys: bounded
            raise AssertionError("merge recursed without bound") from None
        _load(merged)

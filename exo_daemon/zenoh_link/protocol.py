"""Wire formats of the Zenoh link: pure encode/decode, no I/O (docs/protocol.md is the contract).

Binary messages are little-endian and start with ``version`` (u8) and ``type`` (u8); the tick counter,
model version and tick timestamp sit at the same offsets (8, 12, 16) in every binary output. Decoders
raise :class:`ProtocolError` naming what is wrong; they never raise anything else on bad bytes.
JSON messages (status, query answers) carry a ``"schema"`` tag and never contain NaN (it becomes null).
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

VERSION = 1
TYPE_MODE, TYPE_PROBS, TYPE_PREDICTIONS, TYPE_LABEL = 1, 2, 3, 4
NO_TERRAIN = 0xFF  # terrain index meaning "no decision" (e.g. safe mode before the first decision)

FLAG_MANUAL_OVERRIDE = 0x01  # the published terrain is the user's manual selection
FLAG_SAFE_MODE = 0x02  # the daemon is in safe mode (the terrain is the safe default)
FLAG_FAULT = 0x04  # at least one fault is active (details in the status JSON)
FLAG_AT_CONTACT = 0x08  # a foot made contact on this tick: a terrain change here came at a foot contact
KNOWN_FLAGS = FLAG_MANUAL_OVERRIDE | FLAG_SAFE_MODE | FLAG_FAULT | FLAG_AT_CONTACT

_MODE = struct.Struct("<BBBBfIIQ")  # version, type, flags, terrain, confidence, tick, model, t_ns
_ARRAY_HEAD = struct.Struct("<BBHBBHIIQ")  # version, type, count, groups, 0, 0, tick, model, t_ns
_LABEL = struct.Struct("<BBBB")  # version, type, terrain, 0
MODE_SIZE, ARRAY_HEADER_SIZE, LABEL_SIZE = _MODE.size, _ARRAY_HEAD.size, _LABEL.size
_U32, _U64 = 0xFFFF_FFFF, 0xFFFF_FFFF_FFFF_FFFF


class ProtocolError(ValueError):
    """Bytes or values that do not follow docs/protocol.md."""


@dataclass(frozen=True, slots=True)
class ModeMessage:
    """``<prefix>/terrain/mode``: the decided terrain (24 bytes)."""

    terrain: int  # index into the configured terrains, or NO_TERRAIN
    confidence: float  # policy probability of that terrain, [0, 1]
    tick: int
    model_version: int
    t_ns: int  # tick time, daemon's CLOCK_MONOTONIC in ns
    flags: int = 0

    @property
    def manual_override(self) -> bool:
        return bool(self.flags & FLAG_MANUAL_OVERRIDE)

    @property
    def safe_mode(self) -> bool:
        return bool(self.flags & FLAG_SAFE_MODE)

    @property
    def fault(self) -> bool:
        return bool(self.flags & FLAG_FAULT)

    @property
    def at_contact(self) -> bool:
        return bool(self.flags & FLAG_AT_CONTACT)


@dataclass(frozen=True, slots=True)
class ProbsMessage:
    """``<prefix>/terrain/probs``: the policy's probability per terrain."""

    probs: NDArray[np.float32]
    tick: int
    model_version: int
    t_ns: int


@dataclass(frozen=True, slots=True)
class PredictionsMessage:
    """``<prefix>/gvf/predictions``: GVF predictions (groups × signals, group-major) and actual signals.

    Both arrays are in normalised state units ([0, 1]); predictions are already scaled by (1 − γ)
    (docs/method.md §3) so they compare directly with ``actual``. NaN in ``actual`` means "no valid value".
    """

    predictions: NDArray[np.float32]  # shape (groups, signals)
    actual: NDArray[np.float32]  # shape (signals,)
    tick: int
    model_version: int
    t_ns: int


def mode_flags(
    *, manual_override: bool = False, safe_mode: bool = False, fault: bool = False, at_contact: bool = False
) -> int:
    """The flags byte of a mode message."""
    return (
        (FLAG_MANUAL_OVERRIDE if manual_override else 0)
        | (FLAG_SAFE_MODE if safe_mode else 0)
        | (FLAG_FAULT if fault else 0)
        | (FLAG_AT_CONTACT if at_contact else 0)
    )


def _check_uint(name: str, value: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 0 <= value <= hi:
        raise ProtocolError(f"{name} must be an integer in [0, {hi}]; got {value!r}")


def _check_head(data: bytes, kind: int, name: str, min_size: int) -> None:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError(f"{name}: expected bytes, got {type(data).__name__}")
    if len(data) < min_size:
        raise ProtocolError(f"{name}: {len(data)} bytes is too short (at least {min_size})")
    if data[0] != VERSION:
        raise ProtocolError(f"{name}: unsupported version {data[0]} (this decoder speaks {VERSION})")
    if data[1] != kind:
        raise ProtocolError(f"{name}: message type {data[1]} is not {kind}")


def encode_mode(msg: ModeMessage, n_terrains: int = 255) -> bytes:
    """Pack a mode message; ``n_terrains`` bounds the terrain index."""
    if msg.terrain != NO_TERRAIN:
        _check_uint("terrain", msg.terrain, n_terrains - 1)
    _check_uint("flags", msg.flags, KNOWN_FLAGS)
    if not 0.0 <= msg.confidence <= 1.0:  # also rejects NaN
        raise ProtocolError(f"confidence must be in [0, 1]; got {msg.confidence!r}")
    _check_uint("tick", msg.tick, _U32)
    _check_uint("model_version", msg.model_version, _U32)
    _check_uint("t_ns", msg.t_ns, _U64)
    return _MODE.pack(
        VERSION, TYPE_MODE, msg.flags, msg.terrain, msg.confidence, msg.tick, msg.model_version, msg.t_ns
    )


def decode_mode(data: bytes, n_terrains: int = 255) -> ModeMessage:
    """Unpack a mode message; rejects a wrong version, type, length, terrain index or confidence."""
    _check_head(data, TYPE_MODE, "mode", MODE_SIZE)
    if len(data) != MODE_SIZE:
        raise ProtocolError(f"mode: expected {MODE_SIZE} bytes, got {len(data)}")
    _, _, flags, terrain, conf, tick, model, t_ns = _MODE.unpack(bytes(data))
    if terrain != NO_TERRAIN and terrain >= n_terrains:
        raise ProtocolError(f"mode: terrain index {terrain} is out of range (0..{n_terrains - 1})")
    if not 0.0 <= conf <= 1.0:
        raise ProtocolError(f"mode: confidence {conf!r} is outside [0, 1]")
    return ModeMessage(terrain, conf, tick, model, t_ns, flags & KNOWN_FLAGS)


def _encode_array(
    kind: int, groups: int, arrays: Sequence[NDArray[Any]], count: int, hdr: tuple[int, ...]
) -> bytes:
    tick, model, t_ns = hdr
    _check_uint("tick", tick, _U32)
    _check_uint("model_version", model, _U32)
    _check_uint("t_ns", t_ns, _U64)
    _check_uint("count", count, 0xFFFF)
    head = _ARRAY_HEAD.pack(VERSION, kind, count, groups, 0, 0, tick, model, t_ns)
    body = b"".join(np.ascontiguousarray(a, dtype="<f4").tobytes() for a in arrays)
    return head + body


def _decode_array(data: bytes, name: str, floats: int) -> tuple[NDArray[np.float32], tuple[int, ...]]:
    want = ARRAY_HEADER_SIZE + 4 * floats
    if len(data) != want:
        raise ProtocolError(f"{name}: expected {want} bytes for its header counts, got {len(data)}")
    body = np.frombuffer(bytes(data), dtype="<f4", offset=ARRAY_HEADER_SIZE).astype(np.float32)
    _, _, _, _, _, _, tick, model, t_ns = _ARRAY_HEAD.unpack_from(bytes(data))
    return body, (tick, model, t_ns)


def encode_probs(msg: ProbsMessage) -> bytes:
    """Pack terrain probabilities (float32, finite, in [0, 1])."""
    p = np.asarray(msg.probs, dtype=np.float32).reshape(-1)
    if p.size == 0 or not np.all((p >= 0.0) & (p <= 1.0)):
        raise ProtocolError("probs must be a non-empty array of values in [0, 1]")
    return _encode_array(TYPE_PROBS, 0, [p], p.size, (msg.tick, msg.model_version, msg.t_ns))


def decode_probs(data: bytes, n_terrains: int | None = None) -> ProbsMessage:
    """Unpack terrain probabilities; checks the count against ``n_terrains`` when given."""
    _check_head(data, TYPE_PROBS, "probs", ARRAY_HEADER_SIZE)
    count = struct.unpack_from("<H", data, 2)[0]
    if n_terrains is not None and count != n_terrains:
        raise ProtocolError(f"probs: {count} values, expected one per terrain ({n_terrains})")
    probs, (tick, model, t_ns) = _decode_array(data, "probs", count)
    if not np.all((probs >= 0.0) & (probs <= 1.0)):
        raise ProtocolError("probs: values must be in [0, 1]")
    return ProbsMessage(probs, tick, model, t_ns)


def encode_predictions(msg: PredictionsMessage) -> bytes:
    """Pack GVF predictions (groups × signals) followed by the actual signals."""
    actual = np.asarray(msg.actual, dtype=np.float32).reshape(-1)
    pred = np.asarray(msg.predictions, dtype=np.float32)
    if pred.ndim == 1 and actual.size and pred.size % actual.size == 0:
        pred = pred.reshape(-1, actual.size)  # flat, group-major (as the pipeline gives them)
    if pred.ndim != 2 or pred.shape[1] != actual.size or not 1 <= pred.shape[0] <= 255 or actual.size == 0:
        raise ProtocolError(
            f"predictions shape {pred.shape} does not match {actual.size} signals (1..255 groups)"
        )
    hdr = (msg.tick, msg.model_version, msg.t_ns)
    return _encode_array(TYPE_PREDICTIONS, pred.shape[0], [pred, actual], actual.size, hdr)


def decode_predictions(data: bytes, n_signals: int | None = None) -> PredictionsMessage:
    """Unpack predictions and actual signals; checks the signal count when ``n_signals`` is given."""
    _check_head(data, TYPE_PREDICTIONS, "predictions", ARRAY_HEADER_SIZE)
    count, groups = struct.unpack_from("<HB", data, 2)
    if count == 0 or groups == 0:
        raise ProtocolError("predictions: signal and group counts must be at least 1")
    if n_signals is not None and count != n_signals:
        raise ProtocolError(f"predictions: {count} signals, expected {n_signals}")
    body, (tick, model, t_ns) = _decode_array(data, "predictions", (groups + 1) * count)
    pred = body[: groups * count].reshape(groups, count)
    return PredictionsMessage(pred, body[groups * count :], tick, model, t_ns)


def encode_label(terrain: int, n_terrains: int) -> bytes:
    """The 4-byte binary label (a terrain index)."""
    _check_uint("terrain", terrain, n_terrains - 1)
    return _LABEL.pack(VERSION, TYPE_LABEL, terrain, 0)


def decode_label(data: bytes, terrains: Sequence[str]) -> int:
    """A label from a peer, as a terrain index: JSON ``{"terrain": "<name>"}`` or the 4-byte binary form.

    Payloads starting with ``{`` are JSON; anything else must be the binary layout. Unknown terrain
    names or indices raise :class:`ProtocolError`.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError(f"label: expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if data[:1] == b"{":
        if len(data) > 1024:
            raise ProtocolError(f"label: JSON of {len(data)} bytes is too long (max 1024)")
        try:
            obj = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError) as err:  # deep nesting: RecursionError
            raise ProtocolError(f"label: invalid JSON ({err})") from None
        name = obj.get("terrain") if isinstance(obj, dict) else None
        if not isinstance(name, str):
            raise ProtocolError('label: JSON must be an object {"terrain": "<name>"}')
        if name not in terrains:
            raise ProtocolError(f"label: unknown terrain {name!r}; known: {', '.join(terrains)}")
        return list(terrains).index(name)
    _check_head(data, TYPE_LABEL, "label", LABEL_SIZE)
    if len(data) != LABEL_SIZE:
        raise ProtocolError(f"label: expected {LABEL_SIZE} bytes, got {len(data)}")
    index = data[2]
    if index >= len(terrains):
        raise ProtocolError(f"label: terrain index {index} is out of range (0..{len(terrains) - 1})")
    return index


def _clean(obj: Any) -> Any:
    """JSON-safe copy: NaN/inf → None, tuples and arrays → lists, numpy scalars → Python numbers."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | np.ndarray):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def encode_json(obj: Any) -> bytes:
    """Strict JSON bytes (no NaN) for status and query answers; non-JSON values raise TypeError."""
    return json.dumps(_clean(obj), separators=(",", ":"), allow_nan=False).encode("utf-8")


def decode_json(data: bytes, schema: str | None = None) -> dict[str, Any]:
    """Parse a JSON object; when ``schema`` is given, its ``"schema"`` tag must match."""
    try:
        obj = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, ValueError, TypeError, RecursionError) as err:  # deep nesting: RecursionError
        raise ProtocolError(f"invalid JSON ({err})") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"expected a JSON object, got {type(obj).__name__}")
    if schema is not None and obj.get("schema") != schema:
        raise ProtocolError(f"expected schema {schema!r}, got {obj.get('schema')!r}")
    return obj


STATUS_SCHEMA, INFO_SCHEMA, HEALTH_SCHEMA, CONFIG_SCHEMA = (
    "exo.status.v1",
    "exo.info.v1",
    "exo.health.v1",
    "exo.config.v1",
)


def build_status(
    *,
    tick: int,
    t_ns: int,
    timing: Mapping[str, Any],
    faults: Sequence[str],
    learning: Mapping[str, Any],
    model_version: int,
    terrain: str | None = None,
    safe_mode: bool = False,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The 1 Hz status object (schema ``exo.status.v1``, docs/protocol.md)."""
    status: dict[str, Any] = {
        "schema": STATUS_SCHEMA,
        "tick": int(tick),
        "t_ns": int(t_ns),
        "terrain": terrain,
        "safe_mode": bool(safe_mode),
        "faults": [str(f) for f in faults],
        "timing": dict(timing),
        "learning": dict(learning),
        "model_version": int(model_version),
    }
    if extra:
        status.update(extra)
    return status


@dataclass(frozen=True, slots=True)
class Keys:
    """The key expressions under one prefix (docs/protocol.md, "Key expressions")."""

    prefix: str

    @property
    def mode(self) -> str:
        return f"{self.prefix}/terrain/mode"

    @property
    def probs(self) -> str:
        return f"{self.prefix}/terrain/probs"

    @property
    def label(self) -> str:
        return f"{self.prefix}/terrain/label"

    @property
    def predictions(self) -> str:
        return f"{self.prefix}/gvf/predictions"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    @property
    def alive(self) -> str:
        return f"{self.prefix}/alive"

    def query(self, name: str) -> str:
        """``info``, ``config`` or ``health``."""
        return f"{self.prefix}/query/{name}"

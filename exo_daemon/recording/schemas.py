"""The session file's channels: topic, JSON Schema and the encoding of one record (docs/recording.md).

Every channel is JSON with a JSON Schema (MCAP ``jsonschema`` encoding), which Foxglove and PlotJuggler
read without custom code. NaN and ±inf are not JSON: they are written as ``null`` ("no value").
Values are keyed by signal and terrain name, so a plot's message path reads ``/exo/samples.values.NAME``.
Pure functions: the writer thread calls them, never the loop.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from typing import Any

import can
import numpy as np
from numpy.typing import NDArray

FRAMES = "/can/frames"
SAMPLES = "/exo/samples"
GVF = "/exo/gvf"
PROBS = "/exo/probs"
MODE = "/exo/mode"
FAULTS = "/exo/faults"
SELECTION = "/exo/selection"
TIMING = "/exo/timing"
STATUS = "/recorder/status"
PROFILE = "exo-daemon"  # the MCAP profile, and the name of the session's metadata record

NUM = {"type": ["number", "null"]}
INT = {"type": "integer"}
BOOL = {"type": "boolean"}
STR = {"type": "string"}
OPT_INT = {"type": ["integer", "null"]}
OPT_STR = {"type": ["string", "null"]}


def _obj(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props, "required": list(props)}


def _by_name(description: str) -> dict[str, Any]:
    return {"type": "object", "description": description, "additionalProperties": NUM}


SCHEMAS: dict[str, dict[str, Any]] = {
    FRAMES: _obj(
        "exo.CanFrames",
        {
            "tick": INT,
            "frames": {
                "type": "array",
                "description": "the frames the ingest took in before this tick, in order",
                "items": {
                    "type": "array",
                    "description": "[timestamp: receive time, s (the loop's monotonic clock), id, flags: 1 extended, "
                    "2 remote, 4 error, 8 FD, 16 BRS, 32 ESI, dlc, data: payload, hex]",
                    "prefixItems": [{"type": "number"}, INT, INT, INT, STR],
                    "minItems": 5,
                    "maxItems": 5,
                },
            },
        },
    ),
    SAMPLES: _obj(
        "exo.SampleSet",
        {
            "tick": INT,
            "t": {"type": "number"},
            "values": _by_name("physical units, per montage signal; null: no valid value"),
            "health": {"type": "object", "description": "bus health counters since the previous tick"},
        },
    ),
    GVF: _obj(
        "exo.GvfPredictions",
        {
            "tick": INT,
            "state": _by_name("normalized signals in [0, 1]"),
            "predictions": {"type": "array", "items": NUM, "description": "(1 − γ)·V, group-major"},
        },
    ),
    PROBS: _obj(
        "exo.TerrainProbabilities", {"tick": INT, "probs": _by_name("the deployed net's, per terrain")}
    ),
    MODE: _obj(
        "exo.Mode",
        {
            "tick": INT,
            "mode": INT,
            "terrain": STR,
            "source": {"type": "string", "enum": ["policy", "manual", "safe"]},
            "confidence": NUM,
            "switched": BOOL,
            "model_version": INT,
            "learner_updates": INT,
        },
    ),
    FAULTS: _obj(
        "exo.Faults",
        {
            "tick": INT,
            "count": INT,
            "faults": {"type": "array", "items": STR},
            "details": {"type": "array", "items": STR},
        },
    ),
    SELECTION: _obj(
        "exo.Selection",
        {"tick": INT, "selection": OPT_INT, "terrain": OPT_STR, "age_s": NUM},
    ),
    TIMING: _obj(
        "exo.LoopTiming",
        {
            "tick": INT,
            "t": {"type": "number", "description": "the tick's scheduled time, s (monotonic)"},
            "latency_s": NUM,
            "frames": {"type": "integer", "description": "CAN frames taken in since the previous tick"},
            "misses": INT,
            "misses_in_row": INT,
            "learn_skipped": BOOL,
        },
    ),
    STATUS: _obj(
        "exo.RecorderStatus",
        {"ticks": INT, "dropped": INT, "frames": INT, "file": STR, "bytes": INT},
    ),
}


def schema_bytes(topic: str) -> bytes:
    return json.dumps(SCHEMAS[topic], separators=(",", ":")).encode()


def num(x: float) -> float | None:
    """A JSON number, or ``null`` for NaN/±inf."""
    x = float(x)
    return x if math.isfinite(x) else None


def named(names: Sequence[str], values: NDArray[np.floating] | Iterable[float]) -> dict[str, float | None]:
    a = np.asarray(values, dtype=np.float64)
    if len(names) != a.size:
        raise ValueError(f"{len(names)} names for {a.size} values")
    if np.isfinite(a).all():  # the usual tick: no element to check
        return dict(zip(names, a.tolist(), strict=True))
    return {n: num(v) for n, v in zip(names, a.tolist(), strict=True)}


def numbers(values: NDArray[np.floating]) -> list[float | None]:
    a = np.asarray(values, dtype=np.float64)
    return a.tolist() if np.isfinite(a).all() else [num(v) for v in a.tolist()]


_FLAGS = (
    "is_extended_id",
    "is_remote_frame",
    "is_error_frame",
    "is_fd",
    "bitrate_switch",
    "error_state_indicator",
)


def frame_record(msg: can.Message) -> list[Any]:
    """One received frame, ``[timestamp, id, flags, dlc, data]``: all :func:`frame_from_record` needs
    to rebuild it exactly."""
    flags = sum(1 << i for i, name in enumerate(_FLAGS) if getattr(msg, name))
    return [float(msg.timestamp), int(msg.arbitration_id), flags, int(msg.dlc), bytes(msg.data).hex()]


def frame_from_record(r: list[Any]) -> can.Message:
    timestamp, fid, flags, dlc, data = r
    return can.Message(
        timestamp=float(timestamp),
        arbitration_id=int(fid),
        dlc=int(dlc),
        data=bytes.fromhex(data),
        check=False,
        **{name: bool(flags >> i & 1) for i, name in enumerate(_FLAGS)},
    )


def frames_of(record: dict[str, Any]) -> list[can.Message]:
    """The frames of one ``/can/frames`` message."""
    return [frame_from_record(r) for r in record["frames"]]

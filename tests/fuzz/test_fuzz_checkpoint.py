"""Fuzz the checkpoint loader: the bytes of a real checkpoint file, and the arrays dict.

1. ``CheckpointStore.load_latest`` on a mutated newest file (truncation, byte flips, header edits,
   a forged header length, random bytes, meta edits re-signed with a valid hash) next to a good previous
   one: it never raises, never starts fresh, and what it restores is bit-identical to a file that was
   written — the mutated one only when its content is intact, otherwise the previous.
2. ``load_latest`` under the daemon's meta schema on a newest file whose meta JSON (validly signed) is
   anything: any JSON value, the good meta with keys dropped or replaced by any JSON, or not JSON. It
   never raises; it uses the file only when every key the daemon reads holds its type, else falls back
   to the previous one with a named reason.
3. ``Pipeline.load_state_arrays`` on a mutated arrays dict (a SMALL config: 200 prototypes): it raises
   ValueError or restores a state the pipeline then runs and learns on without an exception.
"""

from __future__ import annotations

import functools
import json
import re
import shutil
import struct
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fuzz_common import FUZZ
from hypothesis import given
from hypothesis import strategies as st
from safetensors.numpy import save as st_save

from exo_daemon.config import Config, config_from_dict
from exo_daemon.daemon.checkpoint import FORMAT_VERSION, REFUSAL_CODES, CheckpointStore, content_hash
from exo_daemon.daemon.service import DAEMON_META, model_digest
from exo_daemon.pipeline import Pipeline
from exo_daemon.sample_set import SampleSet

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")  # casts of the fuzzed values

SMALL = {
    "skc": {"prototypes": 200, "active": [20, 10, 5]},
    "policy": {"encoder": [16, 8], "head": [8]},
    "learner": {
        "buffer_capacity": 48,
        "batch_recent": 4,
        "batch_replay": 4,
        "calibration_samples": 32,
        "requantize_every": 10,
    },
}
Arrays = dict[str, np.ndarray]


def _sample(config: Config, rng: np.random.Generator, t: float) -> SampleSet:
    lo = np.array([s.min for s in config.montage.signals])
    hi = np.array([s.max for s in config.montage.signals])
    return SampleSet.from_values(t, lo + (hi - lo) * rng.random(lo.size))


def _trained(config: Config, ticks: int) -> Pipeline:
    p = Pipeline(config)
    rng = np.random.default_rng(ticks)
    for k in range(ticks):
        p.step(_sample(config, rng, k / 33.0), label=k % len(config.terrains))
    return p


@functools.cache
def _setup() -> tuple[Config, str, bytes, bytes, Arrays, Arrays]:
    """Two real checkpoints of a small trained pipeline: (previous, latest) bytes and arrays."""
    config = config_from_dict(SMALL)
    digest = model_digest(config)
    out = []
    with tempfile.TemporaryDirectory() as d:
        store = CheckpointStore(d)
        for ticks in (30, 45):
            arrays = _trained(config, ticks).state_arrays()
            path = store.save(arrays, {"config_digest": digest, "ticks": ticks})
            out.append((path.read_bytes(), store.load_latest(digest).arrays))
    (prev_bytes, prev_arrays), (good_bytes, good_arrays) = out
    return config, digest, prev_bytes, good_bytes, prev_arrays, good_arrays


@pytest.fixture(scope="module")
def ckpt_dir() -> Any:
    """A directory holding the good previous checkpoint (in RAM when /dev/shm exists: 10 000 writes)."""
    shm = Path("/dev/shm")
    d = Path(tempfile.mkdtemp(prefix="fuzz-ckpt-", dir=shm if shm.is_dir() else None))
    (d / "ckpt-00000001.safetensors").write_bytes(_setup()[2])
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _split(data: bytes) -> tuple[dict[str, Any], bytes]:
    (n,) = struct.unpack("<Q", data[:8])
    return json.loads(data[8 : 8 + n]), data[8 + n :]


def _join(header: dict[str, Any], body: bytes) -> bytes:
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + body


def _header_edit(data: bytes, b: bytes) -> bytes:
    """Change one field of one tensor entry (dtype, shape, offsets) or of the embedded meta."""
    header, body = _split(data)
    names = sorted(k for k in header if k != "__metadata__")
    name = names[b[0] % len(names)]
    entry, choice = header[name], b[1] % 6
    if choice == 0:
        entry["dtype"] = ["F64", "F32", "I64", "I8", "U64", "BOOL", "F16", "XX"][b[2] % 8]
    elif choice == 1:
        entry["shape"] = [int(x) for x in b[2:4]] if b[4] % 2 else list(reversed(entry["shape"]))
    elif choice == 2:
        lo, hi = entry["data_offsets"]
        entry["data_offsets"] = [max(0, lo + b[2] - 128), hi + (b[3] - 128) * (b[4] + 1)]
    elif choice == 3:
        del header[name]
    elif choice == 4:
        header["__metadata__"].pop(["exo_meta", "exo_sha256"][b[2] % 2], None)
    else:
        header["__metadata__"]["exo_sha256"] = "0" * 64
    return _join(header, body)


def _resigned(data: bytes, b: bytes) -> bytes:
    """A meta edit with a freshly computed, valid hash: only the loader's own meta checks can refuse it."""
    header, body = _split(data)
    meta = json.loads(header["__metadata__"]["exo_meta"])
    key = ["format_version", "config_digest", "seq", "ticks", "extra"][b[0] % 5]
    meta[key] = [0, 2, "x", None, 1.5, "f" * 64][b[1] % 6]
    meta_json = json.dumps(meta, sort_keys=True, separators=(",", ":"))
    _, _, _, _, _, good_arrays = _setup()
    header["__metadata__"] = {"exo_meta": meta_json, "exo_sha256": content_hash(meta_json, good_arrays)}
    return _join(header, body)


def mutate(data: bytes, blob: bytes) -> tuple[bytes, bool]:
    """(mutated bytes, re-signed?) from a fuzz blob."""
    op, b = blob[0] % 6, blob[1:].ljust(8, b"\0")
    pos = int.from_bytes(b[:3], "little") % len(data)
    if op == 0:
        return data[:pos], False
    if op == 1:
        out = bytearray(data)
        for i in range(1 + b[3] % 4):
            p = (pos + i * int.from_bytes(b[4:6], "little")) % len(data)
            out[p] ^= b[6 + i % 2] or 1
        return bytes(out), False
    if op == 2:
        return _header_edit(data, b), False
    if op == 3:
        return struct.pack("<Q", int.from_bytes(b[:8], "little")) + data[8:], False
    if op == 4:
        return _resigned(data, b), True
    return b * (1 + b[0] % 64), False


def _same(a: Arrays, b: Arrays) -> bool:
    return a.keys() == b.keys() and all(a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]) for k in a)


@FUZZ
@given(st.binary(min_size=1, max_size=12))
def test_mutated_checkpoint_file_restores_an_intact_state_or_falls_back(ckpt_dir: Path, blob: bytes) -> None:
    _, digest, _, good_bytes, prev_arrays, good_arrays = _setup()
    data, resigned = mutate(good_bytes, blob)
    (ckpt_dir / "ckpt-00000002.safetensors").write_bytes(data)
    res = CheckpointStore(ckpt_dir).load_latest(digest)
    if res.status == "restored":
        assert _same(res.arrays, good_arrays)
        assert resigned or res.meta == json.loads(_split(good_bytes)[0]["__metadata__"]["exo_meta"])
    else:
        assert res.status == "fell_back_to_previous", res.reasons
        assert _same(res.arrays, prev_arrays) and res.reasons[0].startswith("ckpt-00000002")


@functools.cache
def _pipeline() -> Pipeline:
    """One pipeline reused across examples (built once: torch); every example first restores it."""
    return Pipeline(_setup()[0])


EXTREMES = [-1, 0, 1, 3, 47, 48, 10**6, -(2**63), 2**63 - 1]
DTYPES = [np.float64, np.float32, np.int64, np.int8, np.uint64, np.bool_]


def mutate_arrays(arrays: Arrays, blob: bytes) -> Arrays:
    """Up to 3 edits, 4 bytes each: drop, replace, retype, reshape, non-finite, extreme int, extra key."""
    out = dict(arrays)
    names = sorted(arrays)
    for i in range(0, len(blob) - 3, 4):
        b = blob[i : i + 4]
        name = names[int.from_bytes(b[:2], "little") % len(names)]
        a, op = out.get(name, arrays[name]), b[2] % 7
        if op == 0:
            out.pop(name, None)
        elif op == 1:
            shape = a.shape if b[3] % 2 else tuple(int(x) % 64 for x in b[:: 1 + b[3] % 3][: 1 + b[3] % 3])
            out[name] = np.zeros(shape, dtype=DTYPES[b[3] % len(DTYPES)])
        elif op == 2:
            out[name] = a.astype(DTYPES[b[3] % len(DTYPES)])
        elif op == 3:
            out[name] = a.reshape(-1) if b[3] % 2 else a.reshape(-1)[: max(0, a.size - 1 - b[3] % 4)]
        elif op == 4 and a.size and np.issubdtype(a.dtype, np.floating):
            out[name] = a.copy()
            out[name].reshape(-1)[b[3] % a.size] = [np.nan, np.inf, -np.inf, 1e300][b[3] % 4]
        elif op in (4, 5) and a.size and np.issubdtype(a.dtype, np.integer):
            out[name] = a.copy()
            extreme = EXTREMES[b[3] % len(EXTREMES)]
            info = np.iinfo(a.dtype)
            out[name].reshape(-1)[b[3] % a.size] = min(max(extreme, info.min), info.max)
        else:
            out[f"{name}/extra"] = a
    return out


@FUZZ
@given(st.binary(min_size=4, max_size=12))
def test_mutated_arrays_raise_value_error_or_restore_a_working_pipeline(blob: bytes) -> None:
    config, _, _, _, _, good_arrays = _setup()
    p = _pipeline()
    p.load_state_arrays(good_arrays)  # a clean start for every example (and the good state loads)
    arrays = mutate_arrays(good_arrays, blob)
    try:
        p.load_state_arrays(arrays)
    except ValueError:
        return
    rng = np.random.default_rng(len(blob))
    for k in range(2):  # the restored state runs and learns, or refuses a tick with a clear error
        try:  # (finite but absurd weights, e.g. 1e300, give non-finite predictions: the int8 net refuses)
            result = p.step(_sample(config, rng, k / 33.0), label=k)
        except ValueError as err:
            assert "finite" in str(err)
            continue
        assert result.probs.shape == (len(config.terrains),)


# --- the meta JSON: any JSON value, re-signed, under the daemon's own meta schema -------------------

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)
META_KEYS = ["format_version", "created_unix", "seq", "config_digest", *DAEMON_META]


@functools.cache
def _daemon_setup() -> tuple[str, dict[str, Any], Arrays, bytes]:
    """(digest, the good meta the daemon would write, the good arrays, a good previous file's bytes)."""
    config, digest, _, _, prev_arrays, good_arrays = _setup()
    meta = {"config_digest": digest, "montage": config.montage.name, "ticks": 45}
    meta |= {"learner_updates": 45, "model_version": 4}
    with tempfile.TemporaryDirectory() as d:
        path = CheckpointStore(d, meta_schema=DAEMON_META).save(prev_arrays, {**meta, "ticks": 30})
        prev = path.read_bytes()
    full = {**meta, "format_version": FORMAT_VERSION, "created_unix": 1.5e9, "seq": 2}
    return digest, full, good_arrays, prev


def _signed(meta_json: str, arrays: Arrays) -> bytes:
    header = {"exo_meta": meta_json, "exo_sha256": content_hash(meta_json, arrays)}
    return st_save(arrays, metadata=header)


@st.composite
def metas(draw: st.DrawFn) -> str:
    """The good meta with keys dropped or replaced by any JSON, or any JSON value, or not JSON."""
    _, good, _, _ = _daemon_setup()
    kind = draw(st.integers(0, 9))
    if kind == 0:
        return json.dumps(draw(JSON_VALUES))
    if kind == 1:
        return draw(st.text(max_size=20))
    meta = dict(good)
    for key in draw(st.lists(st.sampled_from([*META_KEYS, "extra"]), min_size=1, max_size=3)):
        if draw(st.booleans()):
            meta.pop(key, None)
        else:
            meta[key] = draw(JSON_VALUES)
    return json.dumps(meta)


@pytest.fixture(scope="module")
def daemon_ckpt_dir() -> Any:
    shm = Path("/dev/shm")
    d = Path(tempfile.mkdtemp(prefix="fuzz-meta-", dir=shm if shm.is_dir() else None))
    (d / "ckpt-00000001.safetensors").write_bytes(_daemon_setup()[3])
    yield d
    shutil.rmtree(d, ignore_errors=True)


@FUZZ
@given(metas())
def test_any_meta_json_is_used_only_when_well_formed_else_refused_with_a_named_reason(
    daemon_ckpt_dir: Path, meta_json: str
) -> None:
    digest, good, good_arrays, _ = _daemon_setup()
    (daemon_ckpt_dir / "ckpt-00000002.safetensors").write_bytes(_signed(meta_json, good_arrays))
    store = CheckpointStore(daemon_ckpt_dir, meta_schema=DAEMON_META)
    res = store.load_latest(digest, expected_montage=good["montage"])  # never raises
    if res.status == "restored":
        meta = json.loads(meta_json)
        for key in META_KEYS:  # everything the daemon reads is there, with its JSON type
            assert key in meta and not isinstance(meta[key], bool)
            assert isinstance(meta[key], str if key in ("config_digest", "montage") else (int, float))
        assert meta["config_digest"] == digest and meta["montage"] == good["montage"]
        assert meta["format_version"] == FORMAT_VERSION and _same(res.arrays, good_arrays)
    else:
        assert res.status == "fell_back_to_previous", res.reasons
        assert res.meta["ticks"] == 30 and len(res.reasons) == 1
        code = re.match(r"ckpt-00000002\.safetensors: \[(\w+)\] ", res.reasons[0])
        assert code and code.group(1) in REFUSAL_CODES, res.reasons

"""Crash-safe checkpoints of the learner's arrays: safetensors + embedded JSON meta, sha256-verified.

One file per checkpoint, ``ckpt-<seq>.safetensors``; the JSON meta (format version, config digest,
counters, created time) lives in the safetensors header's ``__metadata__``, next to a sha256 over the
meta and every tensor's name, dtype, shape and bytes. No pickle anywhere.

Save is atomic (temp file in the same directory → write, fsync → rename → fsync the directory) and
keeps the previous ``keep − 1`` checkpoints, so a crash or a full disk never leaves nothing loadable.
Load walks from the newest file back, refusing any that is corrupted, truncated, hash- or
config-mismatched, writable by group or others or owned by another user, or whose meta is not the
object this format writes (not an object, keys missing, wrong types, another montage), and names why:
each refusal is a :class:`CheckpointRefused` with a short ``code`` (:data:`REFUSAL_CODES`), reported in
:attr:`LoadResult.reasons` as ``"<file>: [<code>] <detail>"``. Nothing in loading raises to the caller. Saving does file I/O and fsyncs: call it off the control tick (a writer
thread): logging in the loop stalls it (docs/method.md §8).
"""

from __future__ import annotations

import errno
import hashlib
import json
import logging
import os
import re
import stat
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
_NAME = re.compile(r"^ckpt-(\d{8,})\.safetensors$")
_TMP_PREFIX = ".ckpt-tmp-"
_META_KEY = "exo_meta"
_HASH_KEY = "exo_sha256"
_RESERVED = ("format_version", "created_unix", "seq")

Status = Literal["restored", "fell_back_to_previous", "fresh_start"]

# What the store itself writes into every meta, and the JSON type each must have.
STORE_META: dict[str, tuple[type, ...]] = {
    "format_version": (int,),
    "created_unix": (int, float),
    "seq": (int,),
    "config_digest": (str,),
}
REFUSAL_CODES = (
    "unsafe_file",  # symlink, group/world-writable, another owner
    "unreadable",  # I/O error, too short, header not JSON, not a safetensors file of ours
    "corrupted",  # tensors unreadable or the content hash does not match
    "bad_meta",  # meta is not JSON, or not a JSON object
    "missing_keys",  # a key the store or the daemon writes is absent
    "wrong_types",  # a key holds another JSON type (or a negative counter)
    "format_version",  # a format this code does not read
    "wrong_montage",  # written for another signal montage
    "config_digest",  # written for another configuration of the learned state
    "unusable",  # verified, but the pipeline refused its arrays
)


class CheckpointRefused(ValueError):
    """One checkpoint file is not used; ``code`` (one of :data:`REFUSAL_CODES`) names why."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"[{code}] {detail}")
        self.code = code
        self.detail = detail


def _type_name(value: object) -> str:
    return {bool: "boolean", int: "integer", float: "number", str: "string", list: "array"}.get(
        type(value),
        "object" if isinstance(value, dict) else "null" if value is None else type(value).__name__,
    )


def check_meta(
    meta: object, schema: dict[str, tuple[type, ...]], expected_montage: str | None = None
) -> dict[str, Any]:
    """``meta`` as a dict if it is an object holding every key of ``schema`` with its JSON type.

    JSON ``true``/``false`` are not integers here; integer counters must be >= 0. Raises
    :class:`CheckpointRefused` (bad_meta, missing_keys, wrong_types, format_version, wrong_montage).
    """
    if not isinstance(meta, dict):
        raise CheckpointRefused("bad_meta", f"meta is a JSON {_type_name(meta)}, not an object")
    missing = sorted(k for k in schema if k not in meta)
    if missing:
        raise CheckpointRefused("missing_keys", f"meta lacks {', '.join(missing)}")
    for key, types in schema.items():
        value = meta[key]
        if isinstance(value, bool) or not isinstance(value, types):
            want = " or ".join(_type_name(t()) for t in types)
            raise CheckpointRefused("wrong_types", f"meta {key!r} is a {_type_name(value)}, expected {want}")
        if isinstance(value, int) and value < 0:
            raise CheckpointRefused("wrong_types", f"meta {key!r} is negative ({value})")
    if "format_version" in schema and meta["format_version"] != FORMAT_VERSION:
        raise CheckpointRefused(
            "format_version", f"format version {meta['format_version']}, this code reads {FORMAT_VERSION}"
        )
    if expected_montage is not None and "montage" in meta and meta["montage"] != expected_montage:
        raise CheckpointRefused(
            "wrong_montage",
            f"written for montage {str(meta['montage'])[:40]!r}, running {expected_montage!r}",
        )
    return meta


class CheckpointError(Exception):
    """A checkpoint could not be written (``errno`` set for OS errors such as ENOSPC) or its input is bad."""

    def __init__(self, message: str, errno_: int | None = None) -> None:
        super().__init__(message)
        self.errno = errno_


@dataclass(frozen=True, slots=True)
class LoadResult:
    """Outcome of :meth:`CheckpointStore.load_latest`; ``reasons`` lists every refused file and why."""

    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]
    path: Path | None
    status: Status
    reasons: list[str] = field(default_factory=list)


def content_hash(meta_json: str, arrays: dict[str, np.ndarray]) -> str:
    """sha256 over the canonical meta JSON and each tensor's name, dtype, shape and bytes (sorted by name)."""
    h = hashlib.sha256()
    h.update(meta_json.encode("utf-8"))
    for name in sorted(arrays):
        a = _c_order(arrays[name])
        h.update(b"\0" + name.encode("utf-8") + b"\0" + a.dtype.str.encode() + b"\0")
        h.update(json.dumps(list(a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _c_order(a: np.ndarray) -> np.ndarray:
    """C-contiguous and little-endian (safetensors' layout), shape kept (0-d arrays stay 0-d)."""
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    return a if a.flags.c_contiguous else a.copy(order="C")


def _canonical(meta: dict[str, Any]) -> str:
    try:
        return json.dumps(meta, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"checkpoint meta is not plain JSON: {err}") from None


def _header_metadata(data: bytes) -> dict[str, str]:
    """The ``__metadata__`` map of a safetensors blob (8-byte little-endian length, then JSON)."""
    if len(data) < 8:
        raise ValueError(f"file too short ({len(data)} bytes)")
    (n,) = struct.unpack("<Q", data[:8])
    if n > len(data) - 8:
        raise ValueError(f"header length {n} exceeds file size {len(data)} (truncated?)")
    header = json.loads(data[8 : 8 + n].decode("utf-8"))
    md = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(md, dict):
        raise ValueError("no __metadata__ in header: not an exo-daemon checkpoint")
    return md


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class CheckpointStore:
    """Checkpoints in ``directory``, newest ``keep`` retained (``keep >= 2`` so a fallback exists)."""

    def __init__(
        self, directory: str | Path, keep: int = 2, meta_schema: dict[str, tuple[type, ...]] | None = None
    ) -> None:
        """``meta_schema``: keys (and JSON types) the writer puts in every meta, beyond the store's own
        (:data:`STORE_META`); a file whose meta lacks one or holds another type is refused."""
        if keep < 1:
            raise ValueError(f"keep must be >= 1; got {keep}")
        self.directory = Path(directory)
        self.keep = keep
        self.meta_schema = {**STORE_META, **(meta_schema or {})}

    def checkpoints(self) -> list[Path]:
        """Checkpoint files, newest first (temp files are never listed)."""
        if not self.directory.is_dir():
            return []
        found = [(int(m.group(1)), p) for p in self.directory.iterdir() if (m := _NAME.match(p.name))]
        return [p for _, p in sorted(found, reverse=True)]

    def _next_seq(self) -> int:
        existing = self.checkpoints()
        m = _NAME.match(existing[0].name) if existing else None
        return int(m.group(1)) + 1 if m else 1

    def save(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> Path:
        """Atomically write a checkpoint; ``meta`` must hold ``config_digest`` (str) and JSON values.

        Raises :class:`CheckpointError` (with ``errno``) on any OS failure, e.g. ENOSPC; the previous
        checkpoints are untouched in that case and the partial temp file is removed.
        """
        digest = meta.get("config_digest")
        if not isinstance(digest, str) or not digest:
            raise CheckpointError("checkpoint meta needs a non-empty 'config_digest' string")
        clash = [k for k in _RESERVED if k in meta]
        if clash:
            raise CheckpointError(f"checkpoint meta keys {clash} are set by the store; rename them")
        tensors: dict[str, np.ndarray] = {}
        for name, a in arrays.items():
            if not isinstance(name, str) or not isinstance(a, np.ndarray) or a.dtype.hasobject:
                kind = type(a).__name__
                raise CheckpointError(f"array {name!r}: expected a numeric numpy array, got {kind}")
            tensors[name] = _c_order(a)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            seq = self._next_seq()
        except OSError as err:
            msg = f"cannot use checkpoint directory {self.directory}: {err}"
            raise CheckpointError(msg, err.errno) from None
        full = {**meta, "format_version": FORMAT_VERSION, "created_unix": time.time(), "seq": seq}
        meta_json = _canonical(full)
        try:
            header = {_META_KEY: meta_json, _HASH_KEY: content_hash(meta_json, tensors)}
            blob = st_save(tensors, metadata=header)
        except Exception as err:  # safetensors raises its own error types for unsupported dtypes
            raise CheckpointError(f"cannot serialise arrays: {err}") from None
        final = self.directory / f"ckpt-{seq:08d}.safetensors"
        self._remove_stale_temps()
        tmp = self.directory / f"{_TMP_PREFIX}{seq:08d}-{os.getpid()}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o600)
            try:
                _write_all(fd, blob)
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, final)
            _fsync_dir(self.directory)
        except OSError as err:
            tmp.unlink(missing_ok=True)
            what = "disk full (ENOSPC)" if err.errno == errno.ENOSPC else str(err)
            log.error("checkpoint %s not written: %s; previous checkpoints kept", final.name, what)
            raise CheckpointError(f"checkpoint {final} not written: {what}", err.errno) from None
        self._prune()
        return final

    def _remove_stale_temps(self) -> None:
        for p in self.directory.glob(f"{_TMP_PREFIX}*"):
            try:
                p.unlink()
            except OSError as err:
                log.warning("cannot remove stale checkpoint temp file %s: %s", p, err)

    def _prune(self) -> None:
        for old in self.checkpoints()[self.keep :]:
            try:
                old.unlink()
            except OSError as err:
                log.warning("cannot remove old checkpoint %s: %s", old, err)

    def _read_one(
        self, path: Path, expected_digest: str, expected_montage: str | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Load and verify one file; any problem raises :class:`CheckpointRefused` naming it."""
        try:
            st = path.lstat()
        except OSError as err:
            raise CheckpointRefused("unreadable", str(err)) from None
        if stat.S_ISLNK(st.st_mode):
            raise CheckpointRefused(
                "unsafe_file", "is a symbolic link: refused (checkpoints are regular files)"
            )
        fix = f"if it is trusted: chmod 600 {path}"  # save() writes 0600; anything else was changed
        if st.st_mode & stat.S_IWOTH:
            raise CheckpointRefused(
                "unsafe_file",
                f"unsafe permissions {stat.filemode(st.st_mode)} (world-writable): refused; {fix}",
            )
        if st.st_mode & stat.S_IWGRP:
            raise CheckpointRefused(
                "unsafe_file",
                f"unsafe permissions {stat.filemode(st.st_mode)} (group-writable): refused; {fix}",
            )
        if st.st_uid not in (0, os.geteuid()):
            raise CheckpointRefused(
                "unsafe_file",
                f"owned by uid {st.st_uid}, not this daemon's user (uid {os.geteuid()}): refused; "
                f"if it is trusted: chown {os.geteuid()} {path}",
            )
        try:
            data = path.read_bytes()
            md = _header_metadata(data)
        except (OSError, ValueError, UnicodeDecodeError, RecursionError) as err:
            raise CheckpointRefused("unreadable", str(err)) from None
        meta_json, stored_hash = md.get(_META_KEY), md.get(_HASH_KEY)
        if not isinstance(meta_json, str) or not isinstance(stored_hash, str):
            raise CheckpointRefused("unreadable", "header lacks exo-daemon meta or hash")
        try:
            arrays = st_load(data)
        except Exception as err:  # safetensors' own error type for a malformed body
            raise CheckpointRefused("corrupted", f"unreadable tensors: {err}") from None
        if content_hash(meta_json, arrays) != stored_hash:
            raise CheckpointRefused("corrupted", "content hash mismatch")
        try:
            raw = json.loads(meta_json)
        except (ValueError, RecursionError) as err:
            raise CheckpointRefused("bad_meta", f"meta is not JSON: {err}") from None
        meta = check_meta(raw, self.meta_schema, expected_montage)
        if meta["config_digest"] != expected_digest:
            raise CheckpointRefused(
                "config_digest",
                f"config digest {meta['config_digest'][:12]}… differs from the running "
                f"config {expected_digest[:12]}…",
            )
        return arrays, meta

    def valid(
        self, expected_config_digest: str, reasons: list[str], expected_montage: str | None = None
    ) -> Iterator[tuple[Path, dict[str, np.ndarray], dict[str, Any]]]:
        """Every verified checkpoint for this config, newest first; each refused one appends to ``reasons``.

        The caller may refuse a yielded one too (its arrays do not fit) and go on to the next.
        """
        if self.directory.is_dir() and self.directory.stat().st_mode & stat.S_IWOTH:
            reasons.append(
                f"{self.directory}: [unsafe_file] directory is world-writable: all checkpoints refused"
            )
            log.error("checkpoint: %s", reasons[-1])
            return
        try:
            paths = self.checkpoints()
        except OSError as err:
            reasons.append(f"{self.directory}: [unreadable] {err}")
            log.error("checkpoint: %s", reasons[-1])
            return
        if not paths:
            reasons.append(f"no checkpoint in {self.directory}")
        for path in paths:
            try:
                arrays, meta = self._read_one(path, expected_config_digest, expected_montage)
            except CheckpointRefused as err:
                reasons.append(f"{path.name}: {err}")
                # the text, not the exception: a kept log record would keep its traceback's frames,
                # and with them the refused file's bytes and arrays
                log.warning("checkpoint %s refused: %s", path, str(err))
                continue
            yield path, arrays, meta

    def load_latest(self, expected_config_digest: str, expected_montage: str | None = None) -> LoadResult:
        """The newest valid checkpoint for this config, else the previous one, else a fresh start."""
        reasons: list[str] = []
        for path, arrays, meta in self.valid(expected_config_digest, reasons, expected_montage):
            status: Status = "fell_back_to_previous" if reasons else "restored"
            log.info("checkpoint %s: %s (seq %s)", status, path, meta.get("seq"))
            return LoadResult(arrays, meta, path, status, reasons)
        log.warning("checkpoint: fresh start (%s)", "; ".join(reasons))
        return LoadResult({}, {}, None, "fresh_start", reasons)

"""The daemon's side of the Zenoh link (docs/protocol.md; docs/method.md §9).

Publishes mode / probs / predictions / status, holds the liveliness token ``<prefix>/alive``, answers
``<prefix>/query/{info,config,health}`` and takes labels from ``<prefix>/terrain/label``.
Every publisher uses ``CongestionControl.DROP``, so a slow or dead peer never blocks the loop; no
``publish_*`` call raises — failures are counted in :meth:`ZenohOutputs.stats` and return False.
Query providers and the label callback run on Zenoh's threads: providers must be thread-safe.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import zenoh
from numpy.typing import ArrayLike

from .. import __version__
from ..config import Config, digest, to_mapping
from . import protocol as P
from .labels import LabelInbox

Provider = Callable[[], Mapping[str, Any]]
_ENC_JSON = zenoh.Encoding.APPLICATION_JSON


def _binary(schema: str) -> zenoh.Encoding:
    return zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema(schema)


def publisher_matched(pub: zenoh.Publisher) -> bool:
    """True when at least one subscriber matches ``pub`` (False once it is undeclared)."""
    try:
        return bool(pub.matching_status.matching)  # type: ignore[attr-defined]  # the stub says bool
    except Exception:
        return False


class ZenohOutputs:
    """All Zenoh I/O of one daemon on an open session (the caller owns and closes the session)."""

    def __init__(
        self,
        session: zenoh.Session,
        prefix: str,
        terrains: Sequence[str],
        signal_names: Sequence[str],
        *,
        info: Provider | None = None,
        config: Provider | None = None,
        health: Provider | None = None,
        label_rate_hz: float = 5.0,
        label_queue: int = 32,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.keys = P.Keys(prefix)
        self.terrains = tuple(terrains)
        self.signal_names = tuple(signal_names)
        self._providers = {"info": info, "config": config, "health": health}
        self._clock = clock
        self._lock = threading.Lock()
        self._counts = {"published": 0, "publish_errors": 0, "queries": 0, "query_errors": 0}
        self._last_error = ""
        self._closed = False
        self.labels = LabelInbox(self.terrains, label_rate_hz, label_queue)
        drop = zenoh.CongestionControl.DROP
        self._mode = session.declare_publisher(
            self.keys.mode,
            encoding=_binary("exo.mode.v1"),
            priority=zenoh.Priority.REAL_TIME,
            express=True,
            congestion_control=drop,
        )
        self._probs = session.declare_publisher(
            self.keys.probs,
            encoding=_binary("exo.probs.v1"),
            priority=zenoh.Priority.DATA_HIGH,
            congestion_control=drop,
        )
        self._pred = session.declare_publisher(
            self.keys.predictions, encoding=_binary("exo.predictions.v1"), congestion_control=drop
        )
        self._status = session.declare_publisher(
            self.keys.status, encoding=_ENC_JSON, priority=zenoh.Priority.DATA_LOW, congestion_control=drop
        )
        self._queryables = [
            session.declare_queryable(self.keys.query(name), self._answerer(name)) for name in self._providers
        ]
        self._label_sub = session.declare_subscriber(self.keys.label, self._on_label)
        self._token = session.liveliness().declare_token(self.keys.alive)

    @classmethod
    def from_config(
        cls,
        session: zenoh.Session,
        daemon_config: Config,
        *,
        info: Provider | None = None,
        health: Provider | None = None,
        model_version: Callable[[], int] | None = None,
    ) -> ZenohOutputs:
        """Outputs for a daemon config: its prefix, terrains, montage and label limits; the config
        queryable answers with the YAML form of ``daemon_config``, the info queryable also with the
        daemon's ``name``, ``version``, ``config_digest``, ``montage``, ``net`` and (from
        ``model_version``, the deployed net's int8 builds since start) ``model_version``; ``info``
        may add keys (docs/protocol.md, info JSON)."""
        zc = daemon_config.zenoh
        fixed = {
            "name": "exo-daemon",
            "version": __version__,
            "config_digest": digest(daemon_config),
            "montage": daemon_config.montage.name,
            "net": daemon_config.policy.net,
        }

        def answer_info() -> dict[str, Any]:
            version = {"model_version": int(model_version())} if model_version is not None else {}
            return {**fixed, **version, **(info() if info is not None else {})}

        return cls(
            session,
            zc.prefix,
            daemon_config.terrains,
            daemon_config.montage.names,
            info=answer_info,
            config=lambda: to_mapping(daemon_config),
            health=health,
            label_rate_hz=zc.label_rate_hz,
            label_queue=zc.label_queue,
        )

    # --- outputs (called from the loop; never raise) -------------------------------------------------

    def _put(self, pub: zenoh.Publisher, encode: Callable[[], bytes]) -> bool:
        try:
            if self._closed:
                raise RuntimeError("the Zenoh outputs are closed")
            pub.put(encode())
        except Exception as err:  # a publishing failure must never reach the loop
            with self._lock:
                self._counts["publish_errors"] += 1
                self._last_error = f"{type(err).__name__}: {err}"
            return False
        with self._lock:
            self._counts["published"] += 1
        return True

    def publish_mode(
        self,
        terrain: int | None,
        confidence: float,
        *,
        tick: int,
        t_ns: int,
        model_version: int = 0,
        manual_override: bool = False,
        safe_mode: bool = False,
        fault: bool = False,
    ) -> bool:
        """``<prefix>/terrain/mode``; ``terrain=None`` means no decision (sent as 255)."""
        flags = P.mode_flags(manual_override=manual_override, safe_mode=safe_mode, fault=fault)
        index = P.NO_TERRAIN if terrain is None else terrain
        msg = P.ModeMessage(index, confidence, tick, model_version, t_ns, flags)
        return self._put(self._mode, lambda: P.encode_mode(msg, len(self.terrains)))

    def publish_probs(self, probs: ArrayLike, *, tick: int, t_ns: int, model_version: int = 0) -> bool:
        """``<prefix>/terrain/probs``: one probability per configured terrain."""

        def encode() -> bytes:
            p = np.asarray(probs, dtype=np.float32)
            if p.size != len(self.terrains):
                raise P.ProtocolError(f"probs: {p.size} values for {len(self.terrains)} terrains")
            return P.encode_probs(P.ProbsMessage(p, tick, model_version, t_ns))

        return self._put(self._probs, encode)

    def publish_predictions(
        self, predictions: ArrayLike, actual: ArrayLike, *, tick: int, t_ns: int, model_version: int = 0
    ) -> bool:
        """``<prefix>/gvf/predictions``: predictions (groups × signals, or flat group-major) and actual signals."""

        def encode() -> bytes:
            a = np.asarray(actual, dtype=np.float32)
            if a.size != len(self.signal_names):
                raise P.ProtocolError(
                    f"predictions: {a.size} actual values for {len(self.signal_names)} signals"
                )
            msg = P.PredictionsMessage(
                np.asarray(predictions, dtype=np.float32), a, tick, model_version, t_ns
            )
            return P.encode_predictions(msg)

        return self._put(self._pred, encode)

    def publish_status(self, status: Mapping[str, Any]) -> bool:
        """``<prefix>/status`` (JSON; the caller calls it at 1 Hz). Link counters go under ``"zenoh"``."""
        return self._put(self._status, lambda: P.encode_json({**status, "zenoh": self.stats()}))

    # --- inputs -------------------------------------------------------------------------------------

    def _on_label(self, sample: zenoh.Sample) -> None:
        try:
            self.labels.offer(sample.payload.to_bytes(), self._clock())
        except Exception as err:  # never let a callback thread die
            with self._lock:
                self._last_error = f"label: {type(err).__name__}: {err}"

    def poll_labels(self) -> list[int]:
        """Terrain indices of the labels received since the last poll, oldest first; non-blocking."""
        return self.labels.drain()

    def _base_answer(self, name: str) -> dict[str, Any]:
        if name == "info":
            return {
                "schema": P.INFO_SCHEMA,
                "protocol_version": P.VERSION,
                "prefix": self.keys.prefix,
                "terrains": list(self.terrains),
                "signals": list(self.signal_names),
            }
        if name == "health":
            return {"schema": P.HEALTH_SCHEMA, "zenoh": self.stats()}
        return {"schema": P.CONFIG_SCHEMA}

    def _answerer(self, name: str) -> Callable[[zenoh.Query], None]:
        def answer(query: zenoh.Query) -> None:
            with self._lock:
                self._counts["queries"] += 1
            try:
                provider = self._providers[name]
                if provider is None and name == "config":
                    raise LookupError("no config provider was given")
                body = {**(provider() if provider is not None else {}), **self._base_answer(name)}
                if name == "health":
                    body.setdefault("ok", not body.get("faults"))
                query.reply(self.keys.query(name), P.encode_json(body), encoding=_ENC_JSON)
            except Exception as err:
                with self._lock:
                    self._counts["query_errors"] += 1
                with contextlib.suppress(Exception):
                    query.reply_err(
                        P.encode_json({"error": f"{type(err).__name__}: {err}"}), encoding=_ENC_JSON
                    )

        return answer

    # --- state --------------------------------------------------------------------------------------

    def mode_matched(self) -> bool:
        """True when at least one subscriber matches ``<prefix>/terrain/mode``."""
        return publisher_matched(self._mode)

    def stats(self) -> dict[str, Any]:
        """Link counters: published, publish_errors, queries, query_errors, label counters, last_error."""
        with self._lock:
            out: dict[str, Any] = {**self._counts, "last_error": self._last_error}
        out.update(self.labels.stats())
        return out

    def close(self) -> None:
        """Withdraw the liveliness token, queryables, subscriber and publishers (idempotent)."""
        if self._closed:
            return
        self._closed = True
        entities: list[Any] = [self._token, self._label_sub, *self._queryables]
        entities += [self._mode, self._probs, self._pred, self._status]
        for e in entities:
            with contextlib.suppress(Exception):
                e.undeclare()

"""Fuzz the Zenoh label input: ``decode_label`` and ``LabelInbox.offer``.

Any payload a peer can put on ``<prefix>/terrain/label`` either decodes to a valid terrain index that
matches what was sent, or raises :class:`ProtocolError` (decoder) / is counted as rejected (inbox).
Nothing else escapes, and a flood stays inside the token bucket and the bounded queue.
"""

from __future__ import annotations

import json
import random

from fuzz_common import FUZZ
from hypothesis import given
from hypothesis import strategies as st

from exo_daemon.config.schema import PAPER_TERRAINS
from exo_daemon.zenoh_link.labels import LabelInbox
from exo_daemon.zenoh_link.protocol import LABEL_SIZE, TYPE_LABEL, VERSION, ProtocolError, decode_label

TERRAINS = PAPER_TERRAINS
ODD_VALUES: list[object] = [
    None,
    True,
    0,
    3,
    -1,
    1.5,
    float("nan"),
    "",
    "Stairs_Up",
    "stairs",
    [],
    [TERRAINS[0]],
    {},
]
json_values = st.sampled_from(ODD_VALUES) | st.text(max_size=12)


@st.composite
def label_payloads(draw: st.DrawFn) -> bytes:
    """Raw bytes, near-valid binary labels, JSON objects (valid or not) and deeply nested JSON."""
    kind = draw(st.integers(0, 5))
    if kind == 0:
        return draw(st.binary(max_size=16)) * draw(st.sampled_from([1, 1, 1, 70]))  # up to 1120 bytes
    if kind == 1:  # binary layout with fuzzed fields and length
        head = bytes(
            [
                draw(st.sampled_from([VERSION, 0, 2, 255])),
                draw(st.sampled_from([TYPE_LABEL, 0, 1, 255])),
                draw(st.integers(0, 255)),
                draw(st.integers(0, 255)),
            ]
        )
        return head[: draw(st.integers(0, LABEL_SIZE))] + draw(st.binary(max_size=3))
    if kind == 2:  # well-formed JSON objects with a fuzzed terrain field
        terrain = draw(st.sampled_from(TERRAINS) | json_values)
        obj = {draw(st.text(max_size=6)): draw(json_values)} if draw(st.booleans()) else {}
        obj["terrain"] = terrain
        return json.dumps(obj).encode()
    if kind == 3:  # any JSON text starting with "{" (possibly not an object after all)
        return b"{" + json.dumps(draw(json_values)).encode()
    if kind == 4:  # nesting deep enough to exhaust the parser's recursion (was a RecursionError)
        depth = draw(st.integers(1, 1100))
        return (b'{"terrain":' + b"[" * depth + b"]" * depth + b"}")[:1024]
    return b"{" + draw(st.text(max_size=40)).encode("utf-8", "surrogatepass")


# The inbox fuzz is about sequences, rates and the queue: payloads from a fixed pool keep it fast.
POOL = [
    *(bytes([VERSION, TYPE_LABEL, i, 0]) for i in range(len(TERRAINS) + 2)),
    *(json.dumps({"terrain": t}).encode() for t in (*TERRAINS, "stairs", 3, None)),
    b"",
    b"{",
    b"\x01\x04",
    b"\x02\x04\x00\x00",
    b'{"terrain":' + b"[" * 500 + b"]" * 500 + b"}",
]


def _sent_terrain(payload: bytes) -> int | None:
    """The terrain index a valid payload names (independent of the decoder under test)."""
    if payload[:1] == b"{":
        try:
            obj = json.loads(payload)
        except ValueError:
            return None
        name = obj.get("terrain") if isinstance(obj, dict) else None
        return TERRAINS.index(name) if isinstance(name, str) and name in TERRAINS else None
    ok = len(payload) == LABEL_SIZE and payload[0] == VERSION and payload[1] == TYPE_LABEL
    return payload[2] if ok and payload[2] < len(TERRAINS) else None


@FUZZ
@given(label_payloads())
def test_decode_label_returns_the_sent_terrain_or_raises_protocol_error(payload: bytes) -> None:
    try:
        index = decode_label(payload, TERRAINS)
    except ProtocolError as err:
        assert str(err).startswith("label:")
        return
    assert 0 <= index < len(TERRAINS)
    assert index == _sent_terrain(payload)


def _offers(seed: int, n: int) -> list[tuple[bytes, float]]:
    """``n`` (payload, dt) pairs from ``seed``: pool payloads, short random bytes, bursts and pauses."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        payload = rng.choice(POOL) if rng.random() < 0.8 else rng.randbytes(rng.randint(0, 6))
        out.append((payload, rng.choice([0.0, 0.0, 0.001, 0.05, 0.2, 0.5, rng.random()])))
    return out


@FUZZ
@given(st.integers(0, 2**32 - 1), st.integers(0, 30), st.floats(0.5, 50.0), st.integers(1, 8))
def test_inbox_never_raises_and_stays_bounded(seed: int, n: int, rate_hz: float, capacity: int) -> None:
    offers = _offers(seed, n)
    inbox = LabelInbox(TERRAINS, rate_hz, capacity)
    now, queued = 1000.0, 0
    for payload, dt in offers:
        now += dt
        valid = _sent_terrain(payload) is not None
        taken = inbox.offer(payload, now)
        assert not (taken and not valid)
        queued = min(capacity, queued + int(taken))
    s = {k: v for k, v in inbox.stats().items() if isinstance(v, int)}
    assert s["labels_received"] == len(offers)
    assert s["labels_received"] == s["labels_accepted"] + s["labels_rejected"] + s["labels_rate_limited"]
    elapsed = now - 1000.0
    assert s["labels_accepted"] <= max(1.0, rate_hz) + rate_hz * elapsed + 1e-9
    drained = inbox.drain()
    assert len(drained) == queued == s["labels_queued"] <= capacity
    assert all(0 <= i < len(TERRAINS) for i in drained)
    assert s["labels_dropped"] == s["labels_accepted"] - queued

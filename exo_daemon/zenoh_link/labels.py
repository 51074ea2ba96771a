"""Labels from Zenoh peers: validated, rate-limited, held in a bounded queue until the loop polls them.

The user's manual selections are the learner's labels (docs/method.md §5); a peer flooding the key must
neither grow memory nor starve the loop (docs/method.md §8, bounded hand-offs). Time comes in as an argument,
so the logic is deterministic; :class:`LabelInbox` is safe to feed from Zenoh's callback threads.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Sequence

from .protocol import ProtocolError, decode_label


class TokenBucket:
    """At most ``rate`` events per second on average, bursts up to ``burst`` (≥ 1)."""

    def __init__(self, rate: float, burst: float | None = None) -> None:
        if not rate > 0:
            raise ValueError(f"rate must be > 0; got {rate!r}")
        self.rate = float(rate)
        self.burst = max(1.0, float(rate if burst is None else burst))
        self._tokens = self.burst
        self._last: float | None = None

    def allow(self, now: float) -> bool:
        """Take one token at time ``now`` (seconds, monotonic) if there is one."""
        if self._last is not None and now > self._last:
            self._tokens = min(self.burst, self._tokens + (now - self._last) * self.rate)
        self._last = now if self._last is None else max(self._last, now)
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


class LabelInbox:
    """Decode → reject unknown terrains → rate-limit → bounded queue (the oldest is dropped when full)."""

    def __init__(self, terrains: Sequence[str], rate_hz: float, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1; got {capacity}")
        self.terrains = tuple(terrains)
        self._bucket = TokenBucket(rate_hz)
        self._queue: deque[int] = deque()
        self._capacity = capacity
        self._lock = threading.Lock()
        self.received = 0
        self.accepted = 0
        self.rejected = 0
        self.rate_limited = 0
        self.dropped = 0
        self.last_error = ""

    def offer(self, payload: bytes, now: float) -> bool:
        """Take one raw label payload; True if it was queued. Never raises on bad bytes."""
        try:
            index = decode_label(payload, self.terrains)
        except ProtocolError as err:
            with self._lock:
                self.received += 1
                self.rejected += 1
                self.last_error = str(err)
            return False
        with self._lock:
            self.received += 1
            if not self._bucket.allow(now):
                self.rate_limited += 1
                return False
            if len(self._queue) >= self._capacity:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(index)
            self.accepted += 1
            return True

    def drain(self) -> list[int]:
        """All queued terrain indices, oldest first; non-blocking."""
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def stats(self) -> dict[str, int | str]:
        with self._lock:
            return {
                "labels_received": self.received,
                "labels_accepted": self.accepted,
                "labels_rejected": self.rejected,
                "labels_rate_limited": self.rate_limited,
                "labels_dropped": self.dropped,
                "labels_queued": len(self._queue),
                "label_last_error": self.last_error,
            }

"""A dependency-free client of systemd's notify socket (``sd_notify(3)``) and a loop-driven watchdog.

docs/method.md §8 (systemd): ``Type=notify``; ``READY=1`` once the bus is open and the model loaded;
``WATCHDOG=1`` sent from the control loop itself and only while it is healthy — a thread that pings
regardless defeats the watchdog. Without ``$NOTIFY_SOCKET`` every call is a no-op; a send that fails is
counted, never raised into the loop.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable, Mapping

log = logging.getLogger(__name__)


def _address(value: str) -> str | None:
    """The socket address for ``$NOTIFY_SOCKET``: a path, or ``@name`` for the abstract namespace."""
    if value.startswith("@"):
        return "\0" + value[1:]
    if value.startswith("/"):
        return value
    return None  # vsock: and relative paths are not supported here


def watchdog_interval(environ: Mapping[str, str] | None = None) -> float | None:
    """Seconds from ``$WATCHDOG_USEC`` if the watchdog is meant for this process (``$WATCHDOG_PID``)."""
    env = os.environ if environ is None else environ
    usec = env.get("WATCHDOG_USEC")
    if not usec:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid.strip() != str(os.getpid()):
        return None
    try:
        value = int(usec)
    except ValueError:
        log.warning("ignoring WATCHDOG_USEC=%r: not an integer", usec)
        return None
    return value / 1e6 if value > 0 else None


class Notifier:
    """Sends ``KEY=value`` datagrams to ``$NOTIFY_SOCKET`` (read once at construction).

    ``sent`` and ``failures`` count datagrams; ``last_error`` keeps the latest failure's text.
    """

    def __init__(self, notify_socket: str | None = None) -> None:
        value = os.environ.get("NOTIFY_SOCKET", "") if notify_socket is None else notify_socket
        self.raw = value
        self.address = _address(value) if value else None
        self.enabled = bool(value)
        self.sent = 0
        self.failures = 0
        self.last_error: str | None = None
        self._sock: socket.socket | None = None
        if value and self.address is None:
            self._fail(f"unsupported NOTIFY_SOCKET address {value!r}")

    def _fail(self, text: str) -> bool:
        self.failures += 1
        if self.last_error != text:  # one log line per distinct problem, not one per tick
            log.warning("sd_notify: %s", text)
        self.last_error = text
        return False

    def notify(self, **fields: object) -> bool:
        """Send one datagram of ``KEY=value`` lines (keys upper-cased). True if sent, False otherwise."""
        if not self.enabled:
            return False
        if self.address is None:
            return self._fail("no usable NOTIFY_SOCKET address")
        lines = []
        for key, value in fields.items():
            text = str(int(value)) if isinstance(value, bool) else str(value)
            lines.append(f"{key.upper()}={text.replace(chr(10), ' ')}")
        payload = ("\n".join(lines) + "\n").encode("utf-8", "replace")
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(payload, self.address)
        except OSError as err:
            return self._fail(f"send to {self.address!r} failed: {err}")
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (optionally with a status line)."""
        return self.notify(READY=1, **({"STATUS": status} if status is not None else {}))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the service is alive. Call from the control loop only (see :class:`Watchdog`)."""
        return self.notify(WATCHDOG=1)

    def status(self, text: str) -> bool:
        """``STATUS=...``: a free-form line shown by ``systemctl status``."""
        return self.notify(STATUS=text)

    def stopping(self) -> bool:
        """``STOPPING=1``: shutdown has begun."""
        return self.notify(STOPPING=1)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class Watchdog:
    """Pings ``WATCHDOG=1`` from the loop, at most every ``fraction`` × interval, only while healthy.

    Call :meth:`tick` once per control tick with the loop's own health verdict. With the default
    fraction 0.25 the gap between pings stays under half the interval as long as a tick is shorter than
    a quarter of it (2 s watchdog, 30 ms tick). Disabled (no-op) when the interval is ``None``.
    """

    def __init__(
        self,
        notifier: Notifier,
        interval_s: float | None,
        fraction: float = 0.25,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 0.0 < fraction <= 0.5:
            raise ValueError(f"fraction must be in (0, 0.5]; got {fraction!r}")
        self.notifier = notifier
        self.interval_s = interval_s
        self.ping_every = None if interval_s is None else interval_s * fraction
        self._now = now
        self._last: float | None = None
        self.pings = 0
        self.withheld = 0

    @property
    def enabled(self) -> bool:
        return self.ping_every is not None and self.notifier.enabled

    def tick(self, healthy: bool) -> bool:
        """Ping if healthy and due. Returns True when a ping was sent."""
        if self.ping_every is None or not self.notifier.enabled:
            return False
        if not healthy:
            self.withheld += 1
            return False
        t = self._now()
        if self._last is not None and t - self._last < self.ping_every:
            return False
        self._last = t
        if self.notifier.watchdog():
            self.pings += 1
            return True
        return False


_default: Notifier | None = None


def default_notifier() -> Notifier:
    """The process-wide notifier for the current ``$NOTIFY_SOCKET`` (recreated if it changed)."""
    global _default
    value = os.environ.get("NOTIFY_SOCKET", "")
    if _default is None or _default.raw != value:
        _default = Notifier(value)
    return _default


def notify(**fields: object) -> bool:
    """Module-level :meth:`Notifier.notify` on the default notifier."""
    return default_notifier().notify(**fields)


def ready(status: str | None = None) -> bool:
    return default_notifier().ready(status)


def watchdog() -> bool:
    return default_notifier().watchdog()


def status(text: str) -> bool:
    return default_notifier().status(text)


def stopping() -> bool:
    return default_notifier().stopping()

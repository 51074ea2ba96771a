"""Faults injected on command (the fault matrix of docs/reliability.md), parsed from ``KIND[:key=value,...]``.

Value faults act on the node's reading before it is encoded: ``stuck`` (frozen), ``nan`` (sent as
"invalid"), ``range`` (an out-of-range ``value``), ``noise`` (a Gaussian burst of ``std``).
Frame faults act on what goes on the bus: ``drop`` and ``duplicate`` (probability ``rate``), ``dead``
(node silent), ``counter_jump`` (counter skips ``jump``), ``corrupt`` (one bit flipped after the
checksum, probability ``rate``), ``flood`` (``count`` babbling frames per tick on ``id``), ``reset``
(node silent for the window, then counters restart and the status reports a new boot).
Targets: ``signal=``, ``node=`` or ``message=``; none means every sensor message. Window: ``start``
(s) and ``duration`` (s, default forever).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

VALUE_FAULTS = ("stuck", "nan", "range", "noise")
FRAME_FAULTS = ("drop", "duplicate", "dead", "counter_jump", "corrupt", "flood", "reset")
_NUMBERS = ("start", "duration", "rate", "value", "std", "jump", "count", "id")
_TARGETS = ("signal", "node", "message")


@dataclass(frozen=True, slots=True)
class Fault:
    """One injected fault and where and when it acts."""

    kind: str
    signal: str | None = None
    node: str | None = None
    message: str | None = None
    start: float = 0.0
    duration: float = math.inf
    rate: float = 1.0
    value: float = math.nan  # range: the value sent (default: 1.5 × the signal's max)
    std: float = math.nan  # noise: standard deviation (default: 20 % of the signal's span)
    jump: int = 5
    count: int = 50
    id: int = 0x001

    def active(self, t: float) -> bool:
        return self.start <= t < self.start + self.duration

    def targets(self, node: str, message: str, signal: str | None = None) -> bool:
        """Whether this fault acts on that node / message / signal."""
        if self.node is not None and self.node.upper() != node:
            return False
        if self.message is not None and self.message.upper() != message:
            return False
        return self.signal is None or signal is None or self.signal == signal


def parse_fault(text: str) -> Fault:
    """``"drop:rate=0.2,start=5"`` → :class:`Fault`; malformed text is a ValueError naming the problem."""
    kind, _, rest = text.strip().partition(":")
    if kind not in VALUE_FAULTS + FRAME_FAULTS:
        raise ValueError(
            f"fault {text!r}: unknown kind {kind!r}; known: {', '.join(VALUE_FAULTS + FRAME_FAULTS)}"
        )
    kwargs: dict[str, object] = {}
    for item in filter(None, rest.split(",")):
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"fault {text!r}: expected key=value, got {item!r}")
        if key in _TARGETS:
            kwargs[key] = val.strip()
        elif key in _NUMBERS:
            try:
                num = float(int(val, 0)) if key == "id" else float(val)
            except ValueError:
                raise ValueError(f"fault {text!r}: {key} must be a number, got {val!r}") from None
            kwargs[key] = int(num) if key in ("jump", "count", "id") else num
        else:
            raise ValueError(f"fault {text!r}: unknown key {key!r}; known: {', '.join(_TARGETS + _NUMBERS)}")
    fault = Fault(kind, **kwargs)  # type: ignore[arg-type]
    if not 0.0 <= fault.rate <= 1.0:
        raise ValueError(f"fault {text!r}: rate must be in [0, 1], got {fault.rate}")
    if fault.kind in VALUE_FAULTS and fault.signal is None and fault.node is None:
        raise ValueError(f"fault {text!r}: {fault.kind} needs signal= or node=")
    return fault

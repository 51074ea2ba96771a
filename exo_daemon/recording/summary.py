"""``exo-daemon record-summary``: what a session file holds, in figures and (optionally) a PNG.

Duration, ticks, ticks the recorder dropped (the gaps in the daemon's tick count, and the writer's own
count), mode switches and their sources, faults (ticks per code), and whether the file ends unfinished
(a killed writer). The PNG shows the published mode against the user's selection, and the deployed
net's terrain probabilities, over the session's time (docs/recording.md).
"""

from __future__ import annotations

from collections import Counter
from itertools import pairwise
from pathlib import Path
from typing import Any

from . import schemas as S
from .reader import Session, read_session


def summarize(session: Session) -> dict[str, Any]:
    timing = session.topic(S.TIMING)
    modes = session.topic(S.MODE)[: len(timing)]
    index = [r["tick"] for r in timing]
    gaps = sum(b - a - 1 for a, b in pairwise(index))
    status = session.topic(S.STATUS)
    faults: Counter[str] = Counter()
    for r in session.topic(S.FAULTS)[: len(timing)]:
        faults.update(r["faults"])
    return {
        "file": str(session.path),
        "part": session.metadata.get("part", "0"),
        "duration_s": round(timing[-1]["t"] - timing[0]["t"], 3) if timing else 0.0,
        "ticks": len(timing),
        "dropped": max(gaps, status[-1]["dropped"] if status else 0),
        "frames": len(session.frames),
        "switches": sum(bool(r["switched"]) for r in modes),
        "sources": dict(Counter(r["source"] for r in modes)),
        "faults": dict(faults),
        "deadline_misses": timing[-1]["misses"] if timing else 0,
        "model_version": modes[-1]["model_version"] if modes else 0,
        "truncated": session.truncated,
    }


def format_summary(s: dict[str, Any]) -> str:
    faults = ", ".join(f"{k} {v}" for k, v in sorted(s["faults"].items())) or "none"
    sources = ", ".join(f"{k} {v}" for k, v in sorted(s["sources"].items()))
    end = " (unfinished: read to its last complete chunk)" if s["truncated"] else ""
    return (
        f"{s['file']}{end}\n"
        f"  {s['duration_s']:.1f} s, {s['ticks']} ticks, {s['dropped']} dropped, {s['frames']} CAN frames, "
        f"{s['deadline_misses']} deadline misses\n"
        f"  {s['switches']} mode switches; ticks by source: {sources}\n"
        f"  faults (ticks): {faults}"
    )


def plot(session: Session, out: str | Path) -> Path:
    """Mode and selection (top) and terrain probabilities (bottom) against time, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terrains = session.config().terrains
    timing = session.topic(S.TIMING)
    t0 = timing[0]["t"] if timing else 0.0
    t_of = {r["tick"]: r["t"] - t0 for r in timing}
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    modes = [r for r in session.topic(S.MODE) if r["tick"] in t_of]
    sel = [r for r in session.topic(S.SELECTION) if r["tick"] in t_of and r["selection"] is not None]
    ax1.step(
        [t_of[r["tick"]] for r in modes], [r["mode"] for r in modes], where="post", label="published mode"
    )
    ax1.plot(
        [t_of[r["tick"]] for r in sel], [r["selection"] for r in sel], ".", ms=2, label="user's selection"
    )
    safe = [r for r in modes if r["source"] == "safe"]
    if safe:
        ax1.plot(
            [t_of[r["tick"]] for r in safe],
            [r["mode"] for r in safe],
            "x",
            ms=3,
            color="red",
            label="safe mode",
        )
    ax1.set_yticks(range(len(terrains)), terrains)
    ax1.legend(loc="upper right", fontsize="small")
    probs = [r for r in session.topic(S.PROBS) if r["tick"] in t_of]
    ts = [t_of[r["tick"]] for r in probs]
    for name in terrains:
        ax2.plot(ts, [r["probs"][name] for r in probs], lw=0.8, label=name)
    ax2.set_ylim(0, 1)
    ax2.set_ylabel("probability")
    ax2.set_xlabel("time in the session (s)")
    ax2.legend(loc="upper right", fontsize="small", ncol=3)
    fig.tight_layout()
    path = Path(out)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def record_summary(path: str, png: str | None = None) -> tuple[dict[str, Any], str]:
    """The summary of ``path`` and its text; the PNG too when ``png`` is given."""
    session = read_session(path)
    s = summarize(session)
    if png:
        s["png"] = str(plot(session, png))
    return s, format_summary(s)

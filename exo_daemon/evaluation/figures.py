"""PNG figures of an evaluation, matplotlib with the headless Agg backend.

- ``convergence.png``: prequential accuracy against steps per net, mean ± sd over participants
  (paper Fig. 2);
- ``confusion.png``: end-of-training confusion matrices per net, rows normalized (paper Fig. 3);
- ``gvf_predictions.png``: a GVF's prediction against its actual signal and the true return.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from .report import NET_TITLES
from .scoring import ParticipantResult


def _curves(results: Sequence[ParticipantResult], net: str) -> tuple[np.ndarray, np.ndarray]:
    """Curves padded with NaN to the longest participant, so each step averages who reached it."""
    longest = max(results, key=lambda r: len(r.curve_steps))
    steps = np.asarray(longest.curve_steps)
    table = np.full((len(results), steps.size), np.nan)
    for i, r in enumerate(results):
        c = np.asarray(r.nets[net].curve, dtype=np.float64)
        table[i, : c.size] = c
    return steps, table


def convergence(results: Sequence[ParticipantResult], nets: Sequence[str], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for net in nets:
        steps, table = _curves(results, net)
        with warnings.catch_warnings():  # steps no participant reached are all-NaN columns
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, sd = np.nanmean(table, axis=0), np.nanstd(table, axis=0)
        ax.plot(steps, 100 * mean, label=NET_TITLES.get(net, net))
        ax.fill_between(steps, 100 * (mean - sd), 100 * (mean + sd), alpha=0.2)
    ax.set_xlabel("step (33 Hz ticks)")
    ax.set_ylabel("prequential accuracy (%), trailing window")
    ax.set_ylim(0, 100)
    ax.set_title("Convergence of the policy nets (int8 decisions)")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def confusion(
    results: Sequence[ParticipantResult], nets: Sequence[str], terrains: Sequence[str], path: Path
) -> Path:
    fig, axes = plt.subplots(
        1, len(nets), figsize=(3.6 * len(nets) + 2.2, 4.6), squeeze=False, sharey=True, layout="constrained"
    )
    labels = [t.replace("_", " ") for t in terrains]
    for k, (ax, net) in enumerate(zip(axes[0], nets, strict=True)):
        cm = np.sum([np.asarray(r.nets[net].confusion, dtype=np.float64) for r in results], axis=0)
        rows = cm.sum(axis=1, keepdims=True)
        frac = np.divide(cm, rows, out=np.zeros_like(cm), where=rows > 0)
        im = ax.imshow(frac, vmin=0, vmax=1, cmap="Blues")
        for (i, j), v in np.ndenumerate(frac):
            ax.text(j, i, f"{100 * v:.0f}", ha="center", va="center", fontsize=7,
                    color="white" if v > 0.5 else "black")  # fmt: skip
        ax.set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize=7)
        ax.set_xlabel("predicted")
        if k == 0:
            ax.set_yticks(range(len(labels)), labels, fontsize=7)
            ax.set_ylabel("correct")
        ax.set_title(NET_TITLES.get(net, net), fontsize=9)
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.7, label="share of the correct terrain's ticks (cells: %)")
    return _save(fig, path)


def gvf_predictions(result: ParticipantResult, path: Path) -> Path | None:
    tr = result.trace
    if tr is None or not tr.signals:
        return None
    fig, axes = plt.subplots(
        len(tr.signals), 1, figsize=(8, 1.9 * len(tr.signals)), sharex=True, squeeze=False
    )
    for k, ax in enumerate(axes[:, 0]):
        t = tr.start + np.arange(len(tr.actual[k]))
        ax.plot(t, tr.actual[k], color="0.6", lw=1, label="actual signal")
        ax.plot(t, tr.true_return[k], color="k", lw=1.2, ls="--", label="true return (1−γ)G")
        ax.plot(t, tr.prediction[k], color="C3", lw=1.2, label="GVF prediction (1−γ)V")
        ax.set_ylabel(tr.signals[k], fontsize=8)
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(f"GVF predictions, participant {result.participant} (normalized units)")
    axes[0, 0].legend(fontsize=7, loc="upper right", ncol=3)
    axes[-1, 0].set_xlabel("step (33 Hz ticks)")
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


FIGURES = ("convergence.png", "confusion.png", "gvf_predictions.png")


def write_figures(
    out_dir: str | Path, results: Sequence[ParticipantResult], nets: Sequence[str], terrains: Sequence[str]
) -> list[str]:
    """All figures into ``out_dir``; returns their file names (relative, for report.md)."""
    out = Path(out_dir)
    if not results:
        return []
    made = [
        convergence(results, nets, out / FIGURES[0]),
        confusion(results, nets, terrains, out / FIGURES[1]),
        gvf_predictions(results[0], out / FIGURES[2]),
    ]
    return [p.name for p in made if p is not None]

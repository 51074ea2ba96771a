"""The gate's development sweep: its candidates, its scoring on a recorded stream and its rule."""

from __future__ import annotations

from typing import Any

import numpy as np

from exo_daemon.config import DecisionConfig
from exo_daemon.evaluation import gate_sweep
from exo_daemon.evaluation.gating import gate_modes


def test_candidates_cover_the_grid_and_skip_a_wait_that_does_not_act() -> None:
    grid = {"switch_ticks": (3, 5), "at_contact": (False, True), "contact_wait_s": (0.5, 1.0)}
    got = gate_sweep.candidates(gate_sweep.REFERENCE, grid)
    keys = {(c.switch_ticks, c.at_contact, c.contact_wait_s) for c in got}
    assert len(got) == len(keys) == 2 * (1 + 2)
    assert all(c.manual_hold_s == gate_sweep.REFERENCE.manual_hold_s for c in got)
    assert len(gate_sweep.candidates(gate_sweep.REFERENCE)) == 4 * 4 * 3 * (1 + 2 * 2)


def stream(seed: int = 0) -> dict[str, Any]:
    """Two terrains alternating every 5 s at 33 Hz; noisy but mostly right probabilities."""
    rng = np.random.default_rng(seed)
    labels = np.repeat(np.arange(12) % 2, 165)
    p1 = np.clip(np.where(labels == 1, 0.85, 0.15) + rng.normal(0, 0.25, labels.size), 0.0, 1.0)
    probs = np.stack([1 - p1, p1], axis=1).astype(np.float32)
    contacts = np.zeros(labels.size, dtype=bool)
    contacts[::16] = True
    return {
        "probs": probs, "labels": labels, "contacts": contacts, "has_contacts": np.array(True),
        "rate_hz": np.array(33.0), "dataset": np.array("synthetic"), "montage": np.array("full"),
    }  # fmt: skip


def test_score_candidate_scores_the_replayed_gate() -> None:
    s = stream()
    cand = DecisionConfig(switch_ticks=5, min_dwell_s=0.5, at_contact=True)
    got = gate_sweep.score_candidate(s, cand, ("walk", "stairs"), 0)
    modes = gate_modes(s["probs"], 33.0, cand, 0, s["contacts"])
    assert np.isclose(got["accuracy"], np.mean(modes == s["labels"]))
    assert got["n_changes"] == 11
    assert 0.0 <= got["by_second_contact"] <= 1.0
    slow = gate_sweep.score_candidate(s, DecisionConfig(switch_ticks=30, min_dwell_s=1.5), ("a", "b"), 0)
    assert slow["false_switches_per_min_steady"] <= got["false_switches_per_min_steady"]
    assert slow["transition_accuracy"] < got["transition_accuracy"]


def row(fs: float, trans: float, by2: float, contact: bool = False) -> dict[str, Any]:
    m = {"false_switches_per_min_steady": fs, "transition_accuracy": trans, "by_second_contact": by2}
    return {"params": {"at_contact": contact}, "folds": {}, "mean": m}


def test_choose_applies_the_rule() -> None:
    rows = [
        row(2.0, 0.80, 0.70),  # the reference
        row(0.1, 0.70, 0.90),  # transitional accuracy 10 points down: out
        row(0.2, 0.80, 0.60),  # fewer changes by the 2nd contact: out
        row(0.5, 0.795, 0.70),  # within the 1-point tolerance
        row(0.5, 0.81, 0.75),  # same false switches, better transitions: the winner
    ]
    assert gate_sweep.choose(rows) == 4
    assert gate_sweep.choose(rows[:3]) == 0  # nothing admissible beats the reference
    timed = [*rows, row(0.9, 0.80, 0.70, contact=True), row(0.6, 0.80, 0.70, contact=True)]
    assert gate_sweep.choose(timed) == 4 and gate_sweep.choose(timed, contact_only=True) == 6


def test_sweep_puts_the_reference_first_and_averages_the_folds(tmp_path: Any) -> None:
    streams = {"a": stream(0), "b": stream(1)}
    rows = gate_sweep.sweep(streams, gate_sweep.REFERENCE, {"switch_ticks": (3,)})
    assert len(rows) == 2 and rows[0]["params"] == {"switch_ticks": 5}
    acc = [rows[1]["folds"][k]["accuracy"] for k in "ab"]
    assert np.isclose(rows[1]["mean"]["accuracy"], np.mean(acc))
    path = tmp_path / "a.npz"
    np.savez_compressed(path, **stream(0))
    md = tmp_path / "rows.md"
    assert (
        gate_sweep.main(["sweep", str(path), "--json", str(tmp_path / "rows.json"), "--markdown", str(md)])
        == 0
    )
    assert (tmp_path / "rows.json").exists()
    assert len(md.read_text().splitlines()) == 2 + 1 + len(gate_sweep.candidates(gate_sweep.REFERENCE))


def test_ema_smoothing_matches_a_first_order_filter() -> None:
    from scipy.signal import lfilter

    s = stream(2)
    got = gate_sweep.smoothed(s, "ema:0.2")
    a = 1.0 - np.exp(-1.0 / (33.0 * 0.2))
    p = s["probs"].astype(np.float64)
    # y[i] = (1 − a) y[i−1] + a x[i], started at y[0] = x[0]: lfilter with the initial condition
    ref, _ = lfilter([a], [1.0, -(1.0 - a)], p[1:], axis=0, zi=((1.0 - a) * p[0])[None, :])
    assert np.allclose(got[0], p[0]) and np.allclose(got[1:], ref)
    assert np.array_equal(gate_sweep.smoothed(s, "none"), p)


def test_step_smoothing_is_the_mean_since_the_last_contact() -> None:
    s = stream(3)
    s["contacts"] = np.zeros(s["labels"].size, dtype=bool)
    s["contacts"][[10, 25, 100]] = True  # 75 ticks between the last two: longer than the 1 s cap
    got = gate_sweep.smoothed(s, "step")
    p = s["probs"].astype(np.float64)
    assert np.allclose(got[5], p[:6].mean(axis=0))
    assert np.allclose(got[25], p[10:26].mean(axis=0))  # the contact tick closes its own step
    assert np.allclose(got[30], p[25:31].mean(axis=0))
    assert np.allclose(got[90], p[90 - 33 + 1 : 91].mean(axis=0))  # at most 1 s (33 ticks)
    s["has_contacts"] = np.array(False)
    assert np.array_equal(gate_sweep.smoothed(s, "step"), p)  # no detector: unchanged


def test_smoothing_sweep_starts_from_the_packaged_gate_on_raw_votes() -> None:
    rows = gate_sweep.smoothing_sweep({"a": stream(0)})
    n = len(gate_sweep.SMOOTHINGS) * np.prod([len(v) for v in gate_sweep.SMOOTHING_GRID.values()])
    assert len(rows) == n
    assert rows[0]["params"] == {"smoothing": "none", "confidence_threshold": 0.5, "switch_ticks": 3,
                                 "min_dwell_s": 0.5}  # fmt: skip
    heavy = next(r for r in rows if r["params"]["smoothing"] == "ema:0.35" and r["params"]["switch_ticks"] == 3
                 and r["params"]["confidence_threshold"] == 0.5 and r["params"]["min_dwell_s"] == 0.5)  # fmt: skip
    # smoothing the noisy votes removes false switches and delays the changes
    assert heavy["mean"]["false_switches_per_min_steady"] < rows[0]["mean"]["false_switches_per_min_steady"]
    assert heavy["mean"]["latency_s_median"] > rows[0]["mean"]["latency_s_median"]

"""The GVF design candidates: the prediction inputs each design gives the net, and the adoption rule."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from exo_daemon.config import packaged_config
from exo_daemon.evaluation import gvf_designs, sources
from exo_daemon.training import sense_participant

STEPS = 240


@pytest.fixture(scope="module")
def config() -> Any:
    return packaged_config("default")


def ticks(config: Any, pid: str = "11") -> Any:
    return sources.open_participant("synthetic", "", pid, config, STEPS)


def test_fresh_is_what_training_senses_and_no_gvf_is_zero(config: Any) -> None:
    fresh, _ = gvf_designs.sense(config, ticks(config), "fresh")
    ref = sense_participant(config, ticks(config), "11", STEPS)
    assert np.array_equal(fresh.predictions, ref.predictions)
    assert np.array_equal(fresh.windowed, ref.windowed) and np.array_equal(fresh.labels, ref.labels)
    bare, _ = gvf_designs.sense(config, ticks(config), "no_gvf")
    assert bare.predictions.shape == ref.predictions.shape and not bare.predictions.any()


def test_surprise_appends_the_td_error_and_the_prediction_error(config: Any) -> None:
    rec, _ = gvf_designs.sense(config, ticks(config), "surprise")
    n = len(config.montage.signals)
    v, delta, err = rec.predictions[:, :n], rec.predictions[:, n : 2 * n], rec.predictions[:, 2 * n :]
    fresh, _ = gvf_designs.sense(config, ticks(config), "fresh")
    assert np.array_equal(v, fresh.predictions)
    assert np.allclose(err, v - rec.states)
    # δ_t = Z_t + γV'_t − V_{t−1} in the GVF's own units, V = prediction / (1 − γ); between the ticks
    # the weights move by one TOTD step, so the identity holds to the size of that step
    g = config.gvf.groups[0].gamma
    raw = v / (1.0 - g)
    approx = rec.states[1:] + g * raw[1:] - raw[:-1]
    late = slice(STEPS // 2, None)
    assert np.corrcoef(approx[late].ravel(), delta[1:][late].ravel())[0, 1] > 0.9


def test_horizons_and_contact_widen_the_prediction_inputs(config: Any) -> None:
    n = len(config.montage.signals)
    hor, _ = gvf_designs.sense(config, ticks(config), "horizons")
    assert hor.predictions.shape == (STEPS, n * len(gvf_designs.HORIZONS))
    fresh, _ = gvf_designs.sense(config, ticks(config), "fresh")
    i = gvf_designs.HORIZONS.index(config.gvf.groups[0].gamma)
    assert np.allclose(hor.predictions[:, i * n : (i + 1) * n], fresh.predictions)
    con, _ = gvf_designs.sense(config, ticks(config), "contact")
    extra = con.predictions[:, n:]
    assert extra.shape == (STEPS, 2 * len(gvf_designs.CONTACT_GAMMAS))
    assert extra.any() and np.all(extra >= -0.5) and np.all(extra <= 1.5)  # a contact rate: about [0, 1]


def test_shipped_weights_start_the_next_recording(config: Any) -> None:
    _, end = gvf_designs.sense(config, ticks(config, "11"), "fresh")
    fresh, _ = gvf_designs.sense(config, ticks(config, "12"), "fresh")
    shipped, _ = gvf_designs.sense(config, ticks(config, "12"), "fresh", start=end)
    assert not fresh.predictions[0].any()  # zero weights predict zero
    assert np.abs(shipped.predictions[0]).max() > 0.01

    # a shipped start predicts the new wearer's signals better at first
    def err(rec: Any) -> float:
        return float(np.mean((rec.predictions[:30] - rec.states[:30]) ** 2))

    assert err(shipped) < err(fresh)


def scores(
    trans: float, by2: float, steady: float, balanced: float = 0.8, acc: float = 0.9
) -> dict[str, float]:
    return {"transitional": trans, "gate_by_second_contact": by2, "steady": steady, "accuracy": acc,
            "balanced": balanced, "gate_false_per_min_steady": 1.0}  # fmt: skip


def test_verdict_applies_the_rule() -> None:
    base = {f"f{i}": scores(0.80 + 0.01 * i, 0.7, 0.95) for i in range(4)}
    res = {
        "no_gvf": base,
        # +2 points transitional on every fold (sd 0): earns it
        "fresh": {k: {**v, "transitional": v["transitional"] + 0.02} for k, v in base.items()},
        # +2 points on average but with a spread of 4 points: does not
        "horizons": {
            k: {**v, "transitional": v["transitional"] + (0.06 if i % 2 else -0.02)}
            for i, (k, v) in enumerate(base.items())
        },
        # earns it on changes, but loses 0.5 points in steady state: out
        "surprise": {
            k: {**v, "transitional": v["transitional"] + 0.02, "steady": v["steady"] - 0.005}
            for k, v in base.items()
        },
        # by the 2nd contact alone is enough
        "contact": {
            k: {**v, "gate_by_second_contact": v["gate_by_second_contact"] + 0.05 + 0.001 * i}
            for i, (k, v) in enumerate(base.items())
        },
    }
    v = gvf_designs.verdict(res)
    assert "no_gvf" not in v
    assert v["fresh"]["earns"] and not v["horizons"]["earns"] and not v["surprise"]["earns"]
    assert v["contact"]["earns"]
    assert np.isclose(v["fresh"]["diff"]["transitional"][0], 0.02)
    table = gvf_designs.markdown(res, v)
    assert len(table) == 2 + len(res) and "reference" in table[2]

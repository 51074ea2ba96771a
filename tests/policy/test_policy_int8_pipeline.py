"""int8 quality inside the learning pipeline (issue 2 item 7 follow-up): a Latent-GVF net trained by the
real :class:`Pipeline` on the simulated paper stream, quantized fresh on its replay buffer, must agree
with its float net on >= 99 % of held-out stream ticks; with the default ``requantize_every`` the
deployed int8 net must agree with the float net on >= 98.5 % of the ticks as it learns; and the cheap
:meth:`Int8Policy.requantized` rebuild must equal a full build for unchanged weights."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from exo_daemon.config import config_from_dict
from exo_daemon.pipeline import Pipeline
from exo_daemon.policy.int8 import Int8Policy, torch_logits
from exo_daemon.policy.nets import build_net
from exo_daemon.sample_set import SampleSet
from firmware_sim.gait import simulate, values_by_name
from firmware_sim.participant import participant
from firmware_sim.scenario import load_scenario

N_TICKS, HELD_OUT = 2400, 800  # the last HELD_OUT ticks are evaluated (minus those in the buffer)
SMALL = {"skc": {"prototypes": 500, "active": [50, 10, 3]}, "policy": {"net": "latent_gvf"}}  # smaller SKC


@pytest.fixture(scope="module")
def trained() -> dict[str, Any]:
    """The paper scenario, participant 1, through a Pipeline with the default learner config."""
    config = config_from_dict(SMALL)
    pipe = Pipeline(config, with_fp32=True)
    ticks = list(simulate(load_scenario("paper"), participant(1), config.terrains))[:N_TICKS]
    states, preds, agree = [], [], []
    for tk in ticks:
        r = pipe.step(SampleSet.from_values(tk.t, values_by_name(tk, config.montage.names)), tk.terrain)
        states.append(r.state)
        preds.append(r.predictions)
        agree.append(np.argmax(r.net_probs["latent_gvf"]) == np.argmax(r.net_probs_fp32["latent_gvf"]))
    return {
        "pipe": pipe,
        "states": np.array(states[-HELD_OUT:], dtype=np.float32),
        "preds": np.array(preds[-HELD_OUT:], dtype=np.float32),
        "agree": np.array(agree),
    }


def test_fresh_int8_agrees_with_the_pipeline_trained_net_on_held_out_ticks(trained: dict) -> None:
    unit = trained["pipe"].policies["latent_gvf"]
    buf, n = unit.learner.buffer, trained["pipe"].config.learner.calibration_samples
    assert len(buf) == buf.capacity and n >= len(buf)  # the default calibrates on the whole buffer
    in_buffer = {row.tobytes() for row in buf.signals}
    held = np.array([row.tobytes() not in in_buffer for row in trained["states"]])
    s, p = trained["states"][held], trained["preds"][held]
    assert len(s) > 300
    q = Int8Policy.from_float(unit.net, buf.signals[:n], buf.predictions[:n])
    fl, ql = torch_logits(unit.net, s, p), q.logits_batch(s, p)
    agreement = float((fl.argmax(1) == ql.argmax(1)).mean())
    err = np.abs(fl - ql)
    logit_range = float(fl.max() - fl.min())
    print(
        f"fresh int8 vs float on {len(s)} held-out ticks: agreement {agreement:.4f}; |logit error| "
        f"mean {err.mean():.4f}, p99 {np.quantile(err, 0.99):.3f}, max {err.max():.3f} "
        f"(logit range {logit_range:.1f})"
    )
    assert agreement >= 0.99
    assert err.mean() < 0.005 * logit_range


def test_default_requantization_keeps_the_deployed_net_in_step_with_the_float_net(trained: dict) -> None:
    agree = trained["agree"]
    in_stream = float(agree[N_TICKS // 2 :].mean())
    print(f"in-stream int8/float top-1 agreement over ticks {N_TICKS // 2}-{N_TICKS}: {in_stream:.4f}")
    assert in_stream >= 0.985
    unit = trained["pipe"].policies["latent_gvf"]
    every = trained["pipe"].config.learner.requantize_every
    assert unit.version == unit.learner.updates // every


def test_requantized_equals_a_full_build_for_unchanged_weights(trained: dict) -> None:
    unit = trained["pipe"].policies["latent_gvf"]
    buf = unit.learner.buffer
    q = Int8Policy.from_float(unit.net, buf.signals, buf.predictions)
    again = q.requantized(unit.net)
    a, b = q.state_arrays(), again.state_arrays()
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_requantized_follows_new_weights(trained: dict) -> None:
    unit = trained["pipe"].policies["latent_gvf"]
    buf = unit.learner.buffer
    net = unit.net
    q = Int8Policy.from_float(net, buf.signals, buf.predictions)
    s, p = trained["states"], trained["preds"]
    saved = [m.weight.detach().clone() for m in net.linear_layers()]
    try:
        gen = torch.Generator().manual_seed(0)
        with torch.no_grad():  # as if learning had moved every weight by ~50 %
            for m in net.linear_layers():
                m.weight.mul_(1.0 + 0.5 * torch.randn(m.weight.shape, generator=gen))
        fl = torch_logits(net, s, p)
        stale = float((q.logits_batch(s, p).argmax(1) == fl.argmax(1)).mean())
        fresh = q.requantized(net)
        follows = float((fresh.logits_batch(s, p).argmax(1) == fl.argmax(1)).mean())
        span = float(fl.max() - fl.min())
        err_stale = float(np.abs(q.logits_batch(s, p) - fl).max()) / span
        err_fresh = float(np.abs(fresh.logits_batch(s, p) - fl).max()) / span
        print(
            f"after a weight change: stale build agrees {stale:.3f} (max logit error {err_stale:.3f} of the "
            f"range), requantized {follows:.3f} ({err_fresh:.3f})"
        )
        assert stale < 0.95 and follows >= 0.98, (stale, follows)
        assert err_fresh < 0.5 * err_stale, (err_fresh, err_stale)  # the rebuild tracks the new weights
        one = fresh.logits(s[0].astype(np.float64), p[0].astype(np.float64))
        np.testing.assert_array_equal(one, fresh.logits_batch(s[:1], p[:1])[0])
    finally:
        with torch.no_grad():
            for m, w in zip(net.linear_layers(), saved, strict=True):
                m.weight.copy_(w)


def test_requantized_needs_a_calibrated_build_of_the_same_net(trained: dict) -> None:
    unit = trained["pipe"].policies["latent_gvf"]
    loaded = Int8Policy.from_state_arrays(unit.int8.state_arrays())
    assert not loaded.can_requantize and unit.int8.can_requantize
    with pytest.raises(ValueError, match="calibration"):
        loaded.requantized(unit.net)
    other = build_net("control", unit.net.n_signals, unit.net.n_predictions, 7, trained["pipe"].config.policy)
    with pytest.raises(ValueError, match="same kind"):
        unit.int8.requantized(other)

"""int8 quality inside the learning pipeline (docs/method.md §4): a Latent-GVF net trained by the real
:class:`Pipeline` on the simulated paper stream, quantized fresh on its replay buffer, must agree with
its float net on >= 99 % of held-out stream ticks, with a reduced SKC and with the paper's (5000
prototypes, 500/100/25 active); with the default ``requantize_every`` the deployed int8 net must agree
with the float net on >= 98.5 % of the ticks as it learns; and the cheap :meth:`Int8Policy.requantized`
rebuild must equal a quantizer written here from the equations of :mod:`exo_daemon.policy.quantize`."""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import torch

from exo_daemon.config import config_from_dict
from exo_daemon.pipeline import Pipeline
from exo_daemon.policy.int8 import Int8Policy
from exo_daemon.policy.nets import PolicyNet, build_net, torch_logits
from exo_daemon.sample_set import SampleSet
from firmware_sim.gait import simulate, values_by_name
from firmware_sim.participant import participant
from firmware_sim.scenario import load_scenario

N_TICKS, HELD_OUT = 2400, 800  # the last HELD_OUT ticks are evaluated (minus those in the buffer)
SMALL = {"skc": {"prototypes": 500, "active": [50, 10, 3]}, "policy": {"net": "latent_gvf", "members": 1}}
PAPER = {
    "policy": {"net": "latent_gvf", "members": 1}
}  # the default SKC: the paper's K = 5000, 500/100/25 active


def _run(overrides: dict[str, Any]) -> dict[str, Any]:
    """The paper scenario, participant 1, through a Pipeline with the default learner config."""
    config = config_from_dict(overrides)
    assert config.skc.prototypes == overrides.get("skc", {}).get("prototypes", 5000)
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


@pytest.fixture(scope="module")
def trained() -> dict[str, Any]:
    return _run(SMALL)


@pytest.fixture(scope="module")
def paper() -> dict[str, Any]:
    return _run(PAPER)


@pytest.mark.parametrize("run", ["trained", "paper"])
def test_fresh_int8_agrees_with_the_pipeline_trained_net_on_held_out_ticks(
    run: str, request: pytest.FixtureRequest
) -> None:
    trained = request.getfixturevalue(run)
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
        f"{run}: fresh int8 vs float on {len(s)} held-out ticks: agreement {agreement:.4f}; |logit error| "
        f"mean {err.mean():.4f}, p99 {np.quantile(err, 0.99):.3f}, max {err.max():.3f} "
        f"(logit range {logit_range:.1f})"
    )
    assert agreement >= 0.99
    assert err.mean() < 0.005 * logit_range


@pytest.mark.parametrize("run", ["trained", "paper"])
def test_default_requantization_keeps_the_deployed_net_in_step_with_the_float_net(
    run: str, request: pytest.FixtureRequest
) -> None:
    trained = request.getfixturevalue(run)
    agree = trained["agree"]
    in_stream = float(agree[N_TICKS // 2 :].mean())
    print(f"{run}: in-stream int8/float top-1 agreement over ticks {N_TICKS // 2}-{N_TICKS}: {in_stream:.4f}")
    assert in_stream >= 0.985
    unit = trained["pipe"].policies["latent_gvf"]
    every = trained["pipe"].config.learner.requantize_every
    assert unit.version == unit.learner.updates // every


@contextlib.contextmanager
def _moved_weights(net: PolicyNet, by: float, seed: int) -> Iterator[None]:
    """Every weight moved by about ``by`` (relative), as learning would, and restored afterwards."""
    saved = [m.weight.detach().clone() for m in net.linear_layers()]
    gen = torch.Generator().manual_seed(seed)
    try:
        with torch.no_grad():
            for m in net.linear_layers():
                m.weight.mul_(1.0 + by * torch.randn(m.weight.shape, generator=gen))
        yield
    finally:
        with torch.no_grad():
            for m, w in zip(net.linear_layers(), saved, strict=True):
                m.weight.copy_(w)


def _reference(
    net: PolicyNet, calibrated: PolicyNet, rows: tuple[Any, Any], built: Int8Policy
) -> dict[str, Any]:
    """The int8 arrays of ``net``'s weights on the grids and mean inputs of ``built`` (a build of
    ``calibrated`` on ``rows``), from the equations of :mod:`exo_daemon.policy.quantize`: torch for the
    float pass, ``built``'s literal int8 path for the chain's codes (the builder uses neither)."""
    sig, pred = (torch.from_numpy(np.asarray(r, dtype=np.float64)) for r in rows)
    calibrated = copy.deepcopy(calibrated).double()  # float64, as the builder's own pass
    st = built.state_arrays()
    codes, _ = built.int8_activations_batch(*rows)
    x, in_steps, out_steps, means = sig, [], [], []
    with torch.no_grad():
        for i, m in enumerate(calibrated.linear_layers()):
            step = st["signals/step"] if i == 0 else out_steps[-1]
            if i == built.pred_layer:
                x, step = torch.cat((x, pred), dim=1), np.concatenate((step, st["predictions/step"]))
            in_steps.append(step)
            means.append(x.mean(dim=0).numpy())
            x = torch.relu(m(x))
            top = x.max(dim=0).values.numpy()
            out_steps.append(1.2 / 255 * np.where(top > 0, top, top.max()))
    out: dict[str, Any] = {}
    for i, m in enumerate(net.linear_layers()):
        w, b = m.weight.detach().double().numpy(), m.bias.detach().double().numpy()
        a = np.abs(w * in_steps[i]).max(axis=1) / 127
        wq = np.rint(w * in_steps[i] / a[:, None])
        out[f"layer{i}/weight_q"] = wq
        out[f"layer{i}/bias_q"] = np.rint((w @ means[i] + b) / a - wq @ (codes[i] + 128.0).mean(axis=0))
        if i < len(means) - 1:
            ratio = a / out_steps[i]
            sh = min(40, 21 - int(np.floor(np.log2(ratio.max()))))
            out[f"layer{i}/shift"], out[f"layer{i}/multiplier"] = np.array([sh]), np.rint(ratio * 2.0**sh)
    return out


def test_requantized_equals_the_equations_on_new_weights(trained: dict) -> None:
    """The shortcut rebuild of changed weights against :func:`_reference` (an independent path)."""
    unit = trained["pipe"].policies["latent_gvf"]
    rows = (unit.learner.buffer.signals, unit.learner.buffer.predictions)
    net, calibrated = unit.net, copy.deepcopy(unit.net)
    q = Int8Policy.from_float(net, *rows)
    with _moved_weights(net, 0.2, seed=1):
        got, want = q.requantized(net).state_arrays(), _reference(net, calibrated, rows, q)
        for k, v in want.items():
            diff = np.abs(got[k].astype(np.float64) - v)
            # a value on a .5 boundary may round either way by float order: rarely, by one
            assert diff.max() <= 1 and (diff == 0).mean() > 0.99, (k, diff.max(), (diff == 0).mean())
        assert (got["layer0/weight_q"] != np.asarray(q.state_arrays()["layer0/weight_q"])).any()


def test_requantized_follows_new_weights(trained: dict) -> None:
    unit = trained["pipe"].policies["latent_gvf"]
    buf = unit.learner.buffer
    net = unit.net
    q = Int8Policy.from_float(net, buf.signals, buf.predictions)
    s, p = trained["states"], trained["preds"]
    with _moved_weights(net, 0.5, seed=0):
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
        assert stale < 0.9 and follows >= 0.98, (stale, follows)
        assert err_fresh < 0.5 * err_stale, (err_fresh, err_stale)  # the rebuild tracks the new weights
        one = fresh.logits(s[0].astype(np.float64), p[0].astype(np.float64))
        np.testing.assert_array_equal(one, fresh.logits_batch(s[:1], p[:1])[0])


def test_requantized_needs_a_calibrated_build_of_the_same_net(trained: dict) -> None:
    unit = trained["pipe"].policies["latent_gvf"]
    loaded = Int8Policy(unit.int8.state_arrays())
    assert loaded.calibration is None and unit.int8.calibration is not None
    with pytest.raises(ValueError, match="calibration"):
        loaded.requantized(unit.net)
    other = build_net("control", unit.net.n_signals, unit.net.n_predictions, 7, trained["pipe"].config.policy)
    with pytest.raises(ValueError, match="same kind"):
        unit.int8.requantized(other)

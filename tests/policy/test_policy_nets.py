"""The three policy nets (paper Fig. 1c): shapes, where predictions enter, deterministic init."""

from __future__ import annotations

import pytest
import torch

from exo_daemon.config.schema import PolicyConfig
from exo_daemon.policy.nets import NET_KINDS, PREDICTIONS_JOIN, build_net, probs

CFG = PolicyConfig()


@pytest.mark.parametrize("kind", NET_KINDS)
@pytest.mark.parametrize(("n_s", "n_p"), [(30, 30), (12, 12), (8, 3)])
def test_shapes_and_attributes(kind: str, n_s: int, n_p: int) -> None:
    n_p = n_p if kind != "multiscale_gvf" else 2 * n_s  # two timescales of per-signal predictions
    net = build_net(kind, n_s, n_p, 7, CFG)
    out = net(torch.rand(5, n_s), torch.rand(5, n_p))
    assert out.shape == (5, 7)
    assert (net.kind, net.n_signals, net.n_predictions) == (kind, n_s, n_p)
    first_in = net.encoder[0].in_features
    assert first_in == (n_s + n_p if PREDICTIONS_JOIN[kind] == "input" else n_s)
    head_in = net.head[0].in_features
    assert head_in == CFG.encoder[-1] + (n_p if PREDICTIONS_JOIN[kind] == "latent" else 0)
    p = probs(out)
    torch.testing.assert_close(p.sum(dim=1), torch.ones(5))


def _depends_on_predictions(kind: str, zero: str) -> bool:
    net = build_net(kind, 10, 10, 4, CFG)
    with torch.no_grad():
        linear = net.linear_layers()  # encoder, head, out
        if zero == "encoder_pred_cols":
            linear[0].weight[:, 10:] = 0.0
        elif zero == "head_pred_cols":
            linear[len(CFG.encoder)].weight[:, CFG.encoder[-1] :] = 0.0
    s = torch.rand(16, 10)
    a = net(s, torch.rand(16, 10))
    b = net(s, torch.rand(16, 10) * 5)
    return not torch.equal(a, b)


def test_control_ignores_predictions() -> None:
    assert not _depends_on_predictions("control", "none")


def test_latent_gvf_predictions_enter_after_the_encoder() -> None:
    assert _depends_on_predictions("latent_gvf", "none")
    # cutting the head's prediction columns removes every path from the predictions to the logits
    assert not _depends_on_predictions("latent_gvf", "head_pred_cols")
    net = build_net("latent_gvf", 10, 10, 4, CFG)
    preds = torch.rand(3, 10, requires_grad=True)
    net(torch.rand(3, 10), preds).sum().backward()
    assert preds.grad is not None and preds.grad.abs().sum() > 0


def test_input_gvf_predictions_enter_at_the_input() -> None:
    assert _depends_on_predictions("input_gvf", "none")
    assert not _depends_on_predictions("input_gvf", "encoder_pred_cols")


@pytest.mark.parametrize("kind", NET_KINDS)
def test_init_is_seeded_and_leaves_global_rng_alone(kind: str) -> None:
    state = torch.get_rng_state()
    n_p = 60 if kind == "multiscale_gvf" else 30
    a, b = build_net(kind, 30, n_p, 7, CFG), build_net(kind, 30, n_p, 7, CFG)
    c = build_net(kind, 30, n_p, 7, PolicyConfig(seed=1))
    assert torch.equal(torch.get_rng_state(), state)
    for (ka, va), (_, vb), (_, vc) in zip(
        a.state_dict().items(), b.state_dict().items(), c.state_dict().items(), strict=True
    ):
        assert torch.equal(va, vb), ka
        assert not torch.equal(va, vc), ka


def test_bad_arguments_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="unknown policy net kind"):
        build_net("lstm", 30, 30, 7, CFG)
    with pytest.raises(ValueError, match="strictly decrease"):
        build_net("control", 30, 30, 7, PolicyConfig(encoder=(32, 64)))
    with pytest.raises(ValueError, match="needs n_predictions"):
        build_net("latent_gvf", 30, 0, 7, CFG)

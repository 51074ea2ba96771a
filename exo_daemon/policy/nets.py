"""The three terrain policy nets of the seed paper (§Methods "Policy Network", Fig. 1c; docs/method.md §4).

- ``control``: actual signals only → encoder → head → logits (the paper's control "Policy Net").
- ``input_gvf``: concat(signals, GVF predictions) → encoder → head → logits.
- ``latent_gvf``: signals → encoder → concat(encoding, predictions) → head → logits (the deployed net).
- ``multiscale_gvf`` (not in the paper; docs/results/README.md, "The fourth net"): concat(signals, predictions) → encoder → head, fed
  GVFs at several timescales (``gvf.groups``, e.g. γ = 0.5 / 0.8 / 0.94 / 0.98): a prediction at one γ is
  a discounted average of the signal's next ~1/(1−γ) ticks, so several of them give the net where the
  signal is heading over 1–50 ticks, not just ~17. It needs at least two groups (see docs/results/).
- ``windowed_latent_gvf`` (not in the paper; the deployed net, docs/method.md §4): the Latent-GVF topology
  fed the causal windowed time-domain features of the signals (mean, SD, min, max, waveform length over
  each of ``PolicyConfig.windows``) instead of the signals of one tick: the field's standard input for
  locomotion-mode recognition, with the GVF predictions joining after the encoder as in ``latent_gvf``.

Layer sizes. The paper gives no numbers, only "a series of decreasing-size encoding layers" that compress
the input into a latent code (after Sherstan et al. 2020), so ``PolicyConfig.encoder`` must strictly
decrease. The default ``encoder = (64, 32)``, ``head = (32,)`` is the 30-64-32-7 MLP that docs/method.md §4
timed: a first layer about twice the 30-signal input gives room to mix EMG, insole and goniometer
channels, the 32-wide code is the compressed latent that the 30 predictions join in ``latent_gvf``
(so predictions are about half of the head's input rather than swamped by it), and one 32-wide head
layer keeps a batch-32 learn step well under a millisecond. All hidden layers use ReLU, which also lets
the int8 path (:mod:`.int8`) fuse each activation into its requantization clip.

Initialisation is PyTorch's default Linear init drawn inside ``torch.random.fork_rng`` seeded with
``cfg.seed``: the same config gives the same weights, and the caller's global RNG is left untouched.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn
from torch.nn import functional

from exo_daemon.config.schema import PolicyConfig

NET_KINDS = (
    "control",
    "input_gvf",
    "latent_gvf",
    "multiscale_gvf",
    "windowed_latent_gvf",
)  # index = int8 code
#: Where each kind's predictions join: "input" (layer 0), "latent" (after the encoder) or nowhere.
PREDICTIONS_JOIN = {
    "control": None,
    "input_gvf": "input",
    "latent_gvf": "latent",
    "multiscale_gvf": "input",
    "windowed_latent_gvf": "latent",
}
#: Kinds whose ``signals`` input is the windowed features of the state (:mod:`exo_daemon.features.window`)
#: over ``PolicyConfig.windows``, not the state itself.
WINDOWED_KINDS = frozenset({"windowed_latent_gvf"})


def _linears(sizes: list[int]) -> list[nn.Linear]:
    return [nn.Linear(a, b) for a, b in itertools.pairwise(sizes)]


class PolicyNet(nn.Module):
    """One terrain classifier: ``forward(signals[B, n_s], predictions[B, n_p]) -> logits[B, n_terrains]``.

    ``encoder`` and ``head`` are lists of Linear layers, each followed by ReLU; ``out`` maps to logits.
    Where the predictions join is given by ``kind`` (see the module docstring).
    """

    def __init__(self, kind: str, n_signals: int, n_predictions: int, n_terrains: int, cfg: PolicyConfig):
        super().__init__()
        if kind not in NET_KINDS:
            raise ValueError(f"unknown policy net kind {kind!r}; allowed: {', '.join(NET_KINDS)}")
        if n_signals < 1 or n_predictions < 0 or n_terrains < 2:
            raise ValueError(
                f"need n_signals >= 1, n_predictions >= 0, n_terrains >= 2; "
                f"got {n_signals}, {n_predictions}, {n_terrains}"
            )
        if kind != "control" and n_predictions < 1:
            raise ValueError(f"a {kind} net needs n_predictions >= 1")
        if kind == "multiscale_gvf" and (n_predictions < 2 * n_signals or n_predictions % n_signals):
            raise ValueError(
                f"a multiscale_gvf net needs predictions at >= 2 timescales (a multiple of n_signals = "
                f"{n_signals}, at least twice); got n_predictions = {n_predictions}"
            )
        enc = list(cfg.encoder)
        if any(b >= a for a, b in itertools.pairwise(enc)):
            raise ValueError(f"encoder layer sizes must strictly decrease; got {enc}")
        self.kind = kind
        self.join = PREDICTIONS_JOIN[kind]
        self.n_signals = n_signals
        self.n_predictions = n_predictions
        self.n_terrains = n_terrains
        n_in = n_signals + (n_predictions if self.join == "input" else 0)
        n_code = enc[-1] + (n_predictions if self.join == "latent" else 0)
        head = list(cfg.head)
        enc_layers, head_layers = _linears([n_in, *enc]), _linears([n_code, *head])
        self.encoder = nn.ModuleList(enc_layers)
        self.head = nn.ModuleList(head_layers)
        self.out = nn.Linear(head[-1] if head else n_code, n_terrains)
        # (weight, bias) pairs cached once: Module attribute lookups cost more than these tiny layers
        self._enc_wb = tuple((m.weight, m.bias) for m in enc_layers)
        self._head_wb = tuple((m.weight, m.bias) for m in head_layers)
        self._linears = [*enc_layers, *head_layers, self.out]

    def linear_layers(self) -> list[nn.Linear]:
        """All Linear layers in forward order: encoder, head, output."""
        return list(self._linears)

    def forward(self, signals: Tensor, predictions: Tensor, dropout: float = 0.0) -> Tensor:
        """Logits. ``dropout`` > 0 (offline training only) drops hidden units after every ReLU."""
        x = torch.cat((signals, predictions), dim=1) if self.join == "input" else signals
        # functional.linear on cached parameters skips nn.Module.__call__ (a third of a small layer's time)
        for w, b in self._enc_wb:
            x = functional.dropout(torch.relu(functional.linear(x, w, b)), dropout, dropout > 0)
        if self.join == "latent":
            x = torch.cat((x, predictions), dim=1)
        for w, b in self._head_wb:
            x = functional.dropout(torch.relu(functional.linear(x, w, b)), dropout, dropout > 0)
        return functional.linear(x, self.out.weight, self.out.bias)


def deployed_net(nets: Sequence[str], configured: str) -> str:
    """Which of ``nets`` a run deploys (``train``, ``eval``): the config's ``policy.net`` if it is one of
    them, else ``windowed_latent_gvf`` if it is, else the first."""
    if configured in nets:
        return configured
    return "windowed_latent_gvf" if "windowed_latent_gvf" in nets else nets[0]


def build_net(kind: str, n_signals: int, n_predictions: int, n_terrains: int, cfg: PolicyConfig) -> PolicyNet:
    """A freshly initialised net of ``kind``, deterministic in ``cfg.seed``, global RNG left untouched."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        return PolicyNet(kind, n_signals, n_predictions, n_terrains, cfg)


def prediction_layer(net: PolicyNet) -> int:
    """Index (in :meth:`PolicyNet.linear_layers`) of the layer whose input ends with the predictions, or
    -1 where they join nowhere."""
    return {None: -1, "input": 0, "latent": len(net.encoder)}[net.join]


def probs(logits: Tensor) -> Tensor:
    """Terrain probabilities from logits (softmax over the last axis)."""
    return torch.softmax(logits, dim=-1)


def torch_logits(
    net: PolicyNet, signals: NDArray[np.floating[Any]], predictions: NDArray[np.floating[Any]]
) -> NDArray[np.float32]:
    """float32 logits of the float net for ``[N, ·]`` numpy inputs (reference for tests and benchmarks)."""
    with torch.inference_mode():
        s, p = (torch.as_tensor(np.asarray(a, dtype=np.float32)) for a in (signals, predictions))
        return np.array(net(s, p).numpy())

"""Population training: learn a pipeline's state offline from labelled recordings (docs/models.md).

Two stages, each the daemon's own code:

1. **Label-free stages, streamed.** Every recording runs tick by tick, in order, through
   :meth:`Pipeline.sense` and the GVFs' TOTD step (Algorithm 2), each from the same starting state: the
   fresh GVFs (zero weights) and SKC prototypes of the config (:func:`sense_participant`). Every tick's
   predictions V' are the ones a daemon started on that wearer would have fed its policy. The GVFs are
   the wearer's own and need no labels: a model carries the trained policy and the fresh GVFs, and a
   daemon started from it learns them online on its wearer, as the recordings' did. So each recording's
   label-free stages are computed once and serve every net, seed and fold (docs/models.md).
2. **Policy nets, offline.** Each net is trained on all labelled ticks at once: shuffled minibatches,
   AdamW with a one-cycle learning-rate schedule, dropout, Gaussian input noise and label smoothing
   (regularizers against overfitting the training participants). Its ``signals`` input is standardized
   for training and the affine map is then folded exactly into the first layer
   (W' = W / σ, b' = b − W' μ), so the deployed net takes the daemon's raw inputs. The replay buffer is
   then filled with a class-balanced sample of the training ticks (CLEAR: what the daemon replays while
   it personalizes), and the int8 net is built from it.

Optionally (``training.augment``) each training recording is also seen as other virtual wearers:
copies whose inertial triplets are rotated by a small random rotation (sensor mounting), whose EMG and
insole channels are scaled by a random gain (electrode placement, body weight) and whose goniometers are
offset (calibration). The copies' windowed features are recomputed; their GVF predictions are the
original recording's (the GVFs are not re-run on them).

An ensemble's members (``policy.members``, docs/method.md §4) are trained alike, each from its own seed:
its own initial weights, shuffles, dropout and virtual wearers.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from exo_daemon.config import Config, MontageConfig
from exo_daemon.config.schema import TrainingConfig
from exo_daemon.features.window import window_features
from exo_daemon.pipeline import Pipeline
from exo_daemon.policy.ensemble import MEMBER_SEED_STRIDE, PolicyUnit
from exo_daemon.policy.nets import PolicyNet, build_net

FloatArray = NDArray[np.float64]
Progress = Callable[[int], None]
SD_FLOOR = 0.01


@dataclass(slots=True)
class SensedRecording:
    """The label-free stages' output for one recording, tick by tick."""

    participant: str
    states: FloatArray  # [T, n_signals]
    predictions: FloatArray  # [T, n_gvfs], V' before each tick's TOTD step
    windowed: FloatArray  # [T, n_windowed] (empty columns when no net takes them)
    labels: NDArray[np.int64]  # [T], −1 = unlabelled

    def inputs(self, unit: PolicyUnit) -> tuple[FloatArray, FloatArray]:
        return (self.windowed if unit.windowed else self.states), self.predictions


def sense_recording(
    pipeline: Pipeline, ticks: Iterable[tuple[object, int | None]], participant: str, steps: int,
    progress: Progress | None = None, learn_gvfs: bool = True,
) -> SensedRecording:  # fmt: skip
    """Stream one recording through the label-free stages (GVFs learning unless ``learn_gvfs`` is off)."""
    pipeline.start_recording()
    n_p = pipeline.gvfs.n_gvfs
    n_w = pipeline.windows.size if pipeline.uses_windows else 0
    states = np.zeros((steps, pipeline.normalizer.size))
    preds = np.zeros((steps, n_p))
    windowed = np.zeros((steps, n_w))
    labels = np.full(steps, -1, dtype=np.int64)
    t = 0
    for t, (sample_set, label) in enumerate(ticks):
        sensed = pipeline.sense(sample_set)  # type: ignore[arg-type]
        if learn_gvfs:
            pipeline.learn_gvfs()
        states[t], preds[t], windowed[t] = sensed.state, sensed.predictions, sensed.windowed
        labels[t] = -1 if label is None else label
        if progress is not None and (t + 1) % 1000 == 0:
            progress(1000)
    if progress is not None:
        progress((t + 1) % 1000)
    pipeline.gvfs.drop_pending()
    return SensedRecording(participant, states, preds, windowed, labels)


def sense_participant(
    config: Config, ticks: Iterable[tuple[object, int | None]], participant: str, steps: int,
    progress: Progress | None = None,
) -> SensedRecording:  # fmt: skip
    """One recording's label-free stages from the fresh starting state (a new pipeline, GVFs learning).

    The windowed features are always included (every net kind can then train on the result).
    """
    rec = sense_recording(Pipeline(config), ticks, participant, steps, progress)
    if rec.windowed.shape[1] == 0:
        rec.windowed = windowed_features(config, rec.states)
    return rec


def windowed_features(config: Config, states: FloatArray) -> FloatArray:
    """The policy's windowed features of a whole recording (``policy.windows``, batch form)."""
    return np.concatenate([window_features(states, w) for w in config.policy.windows], axis=1)


def _fold_standardization(net: PolicyNet, n_signals: int, mu: FloatArray, sd: FloatArray) -> None:
    """Make ``net(x)`` equal the trained ``net((x − μ) / σ)`` on its first ``n_signals`` inputs."""
    first = net.encoder[0]
    assert isinstance(first, torch.nn.Linear)
    with torch.no_grad():
        w = first.weight[:, :n_signals] / torch.from_numpy(sd.astype(np.float32))
        first.bias.sub_(w @ torch.from_numpy(mu.astype(np.float32)))
        first.weight[:, :n_signals] = w


def _epochs(
    net: PolicyNet, optim: torch.optim.Optimizer, sched: torch.optim.lr_scheduler.LRScheduler,
    x: torch.Tensor, p: torch.Tensor, y: torch.Tensor, weight: torch.Tensor | None,
    opts: TrainingConfig, gen: torch.Generator,
) -> int:  # fmt: skip
    """The minibatch loop of :func:`fit_net`; returns the number of optimizer steps."""
    steps = 0
    for _ in range(opts.epochs):
        for idx in torch.randperm(len(y), generator=gen).split(opts.batch):
            xb = x[idx] + opts.noise * torch.randn(len(idx), x.shape[1], generator=gen)
            logits = net(xb, p[idx], dropout=opts.dropout)
            loss = torch.nn.functional.cross_entropy(
                logits, y[idx], weight=weight, label_smoothing=opts.label_smoothing
            )
            optim.zero_grad()
            loss.backward()
            optim.step()
            sched.step()
            steps += 1
    return steps


def fit_net(
    unit: PolicyUnit, config: Config, signals: FloatArray, predictions: FloatArray,
    labels: NDArray[np.int64], opts: TrainingConfig, seed: int,
) -> int:  # fmt: skip
    """Train ``unit.net`` offline on labelled ticks (in place); returns the number of optimizer steps."""
    net = unit.net
    n_t = net.n_terrains
    mu = signals.mean(axis=0)
    # a floor: an input that hardly varies in training is not blown up (its folded weights stay in the
    # int8 grid of the others); 0.01 is 1 % of the normalized range
    sd = np.maximum(signals.std(axis=0), SD_FLOOR)
    policy = dataclasses.replace(config.policy, seed=config.policy.seed + unit.member * MEMBER_SEED_STRIDE)
    fresh = build_net(net.kind, net.n_signals, net.n_predictions, n_t, policy)  # as the member's own init
    x = torch.from_numpy(((signals - mu) / sd).astype(np.float32))
    p = torch.from_numpy(predictions.astype(np.float32))
    y = torch.from_numpy(labels)
    counts = np.bincount(labels, minlength=n_t).astype(np.float64)
    weight = None
    if opts.class_balance > 0:
        inv = np.where(counts > 0, counts.sum() / (n_t * np.maximum(counts, 1.0)), 0.0)
        weight = torch.from_numpy((inv**opts.class_balance).astype(np.float32))
    gen = torch.Generator().manual_seed(seed)
    optim = torch.optim.AdamW(fresh.parameters(), lr=opts.lr, weight_decay=opts.weight_decay)
    per_epoch = math.ceil(len(y) / opts.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        optim, max_lr=3 * opts.lr, total_steps=opts.epochs * per_epoch
    )
    with torch.random.fork_rng(devices=[]):  # dropout draws from torch's global generator: seed it here
        torch.manual_seed(seed)
        steps = _epochs(fresh, optim, sched, x, p, y, weight, opts, gen)
    _fold_standardization(fresh, net.n_signals, mu, sd)
    with torch.no_grad():  # copy into the learner's flat parameter views, in place
        for dst, src in zip(net.parameters(), fresh.parameters(), strict=True):
            dst.copy_(src)
    return steps


def _triplets(montage: MontageConfig) -> list[list[int]]:
    """Consecutive x, y, z channels of one inertial sensor (same kind, same name but the last letter)."""
    sig = montage.signals
    out = []
    for i in range(len(sig) - 2):
        a, b, c = sig[i : i + 3]
        if a.kind in ("accelerometer", "gyroscope") and a.kind == b.kind == c.kind:
            stems = {s.name[:-1] for s in (a, b, c)}
            if len(stems) == 1 and [s.name[-1] for s in (a, b, c)] == ["x", "y", "z"]:
                out.append([i, i + 1, i + 2])
    return out


def _rotation(rng: np.random.Generator, sd_rad: float) -> FloatArray:
    """A random rotation matrix (Rodrigues) about a random axis by an angle of SD ``sd_rad`` per axis."""
    v = rng.normal(0.0, sd_rad, 3)
    theta = float(np.linalg.norm(v))
    if theta == 0.0:
        return np.eye(3)
    k = v / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * (kx @ kx)


def augment_states(
    states: FloatArray, montage: MontageConfig, rng: np.random.Generator, opts: TrainingConfig
) -> FloatArray:
    """One virtual wearer: the normalized ``states`` of a recording, transformed as the module says."""
    lo = np.array([s.min for s in montage.signals])
    span = np.array([s.max - s.min for s in montage.signals])
    x = lo + states * span  # physical units
    for tri in _triplets(montage):
        x[:, tri] = x[:, tri] @ _rotation(rng, np.deg2rad(opts.rotate_deg)).T
    for i, s in enumerate(montage.signals):
        if s.kind in ("emg", "insole"):
            x[:, i] = s.min + (x[:, i] - s.min) * np.exp(rng.normal(0.0, opts.gain_sd))
        elif s.kind == "goniometer":
            x[:, i] += rng.normal(0.0, opts.offset_deg)
    return np.asarray(np.clip((x - lo) / span, 0.0, 1.0), dtype=np.float64)


def augmented(
    config: Config, rec: SensedRecording, opts: TrainingConfig, rng: np.random.Generator
) -> list[SensedRecording]:
    """``opts.augment`` virtual-wearer copies of a sensed recording (GVF predictions kept)."""
    out = []
    for _ in range(opts.augment):
        states = augment_states(rec.states, config.montage, rng, opts)
        windowed = windowed_features(config, states) if rec.windowed.shape[1] else rec.windowed
        out.append(SensedRecording(rec.participant, states, rec.predictions, windowed, rec.labels))
    return out


def fill_replay(
    unit: PolicyUnit, signals: FloatArray, predictions: FloatArray, labels: NDArray[np.int64], seed: int
) -> None:
    """Fill the net's replay buffer with a class-balanced sample of the training ticks."""
    buf = unit.learner.buffer
    rng = np.random.default_rng(seed)
    classes = [np.flatnonzero(labels == c) for c in range(unit.net.n_terrains)]
    classes = [c for c in classes if c.size]
    per = buf.capacity // len(classes)
    rows = np.concatenate([rng.choice(c, size=per, replace=c.size < per) for c in classes])
    rows = np.concatenate([rows, rng.choice(labels.size, size=buf.capacity - rows.size)])
    rng.shuffle(rows)
    buf.signals[:] = signals[rows]
    buf.predictions[:] = predictions[rows]
    buf.labels[:] = labels[rows]
    buf.seen = buf.capacity


def train(
    config: Config,
    recordings: Sequence[SensedRecording],
    pipeline: Pipeline,
    opts: TrainingConfig | None = None,
    seed: int = 0,
) -> dict[str, int]:
    """Stage 2 on ``pipeline``'s policies: fit every net, fill replay, build int8 (its GVFs stay as they are).

    Returns each net's optimizer step count. The learner's update counter is set to it, so the
    decision stage treats the net as trained (``safety.min_learner_updates``).
    """
    opts = opts or config.training
    steps: dict[str, int] = {}
    labelled = [r for r in recordings if (r.labels >= 0).any()]
    if not labelled:
        raise ValueError("no labelled ticks to train on")
    # An ensemble's members train from their own seeds: other shuffles and virtual wearers. The nets of
    # one seed share its copies, made once and dropped before the next seed's (they are large).
    by_seed: dict[int, list[str]] = {}
    for name, unit in pipeline.policies.items():
        by_seed.setdefault(seed + unit.member * MEMBER_SEED_STRIDE, []).append(name)
    for s, names in by_seed.items():
        rng = np.random.default_rng(s + 0xA06)
        copies = [c for r in labelled for c in augmented(config, r, opts, rng)] if opts.augment else []
        for name in names:
            steps[name] = _fit_unit(config, [*labelled, *copies], pipeline, name, opts, s)
        del copies
    return steps


def _fit_unit(
    config: Config,
    recs: list[SensedRecording],
    pipeline: Pipeline,
    name: str,
    opts: TrainingConfig,
    seed: int,
) -> int:
    """Fit one policy unit on the labelled ticks of ``recs``, fill its replay, mark it trained (its
    update counter: the optimizer's step count, returned) and build its int8 net."""
    unit = pipeline.policies[name]
    sig = np.concatenate([r.inputs(unit)[0][r.labels >= 0] for r in recs])
    pred = np.concatenate([r.predictions[r.labels >= 0] for r in recs])
    lab = np.concatenate([r.labels[r.labels >= 0] for r in recs])
    unit.learner.updates = fit_net(unit, config, sig, pred, lab, opts, seed + config.policy.seed)
    fill_replay(unit, sig, pred, lab, seed + config.learner.seed)
    unit.version = 0
    pipeline.requantize(name)  # a full build, calibrated on the replay buffer
    return unit.learner.updates

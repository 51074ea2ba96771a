"""The pipeline is pure: identical inputs and seeds give bit-identical results; it learns from labels."""

from __future__ import annotations

import numpy as np

from exo_daemon.bench import synthetic_stream
from exo_daemon.config import config_from_dict
from exo_daemon.pipeline import Pipeline
from exo_daemon.sample_set import SampleSet

# the paper's Latent-GVF net deployed (the windowed net has its own tests in tests/training)
SMALL = {
    "skc": {"prototypes": 600, "active": [60, 20, 5]},
    "learner": {"requantize_every": 20},
    "policy": {"net": "latent_gvf"},
}


def _run(n: int = 160) -> list[tuple[np.ndarray, ...]]:
    config = config_from_dict(SMALL)
    sets, labels = synthetic_stream(config, n, seed=4)
    pipe = Pipeline(config, nets=("control", "input_gvf", "latent_gvf"))
    out = []
    for i, s in enumerate(sets):
        r = pipe.step(s, labels[i] if i % 2 == 0 else None)
        out.append((r.state, r.predictions, r.probs, *r.net_probs.values()))
    return out


def test_identical_inputs_and_seed_give_bit_identical_outputs() -> None:
    a, b = _run(), _run()
    for ra, rb in zip(a, b, strict=True):
        for xa, xb in zip(ra, rb, strict=True):
            assert xa.tobytes() == xb.tobytes()


def test_step_returns_a_complete_record_and_requantizes_as_it_learns() -> None:
    config = config_from_dict({**SMALL, "policy": {"net": "latent_gvf", "members": 1}})  # one net
    sets, labels = synthetic_stream(config, 400, seed=1)
    pipe = Pipeline(config)
    versions = []
    for s, y in zip(sets, labels, strict=True):
        r = pipe.step(s, y)
        versions.append(r.model_version)
    n_sig = len(config.montage.signals)
    assert r.state.shape == (n_sig,) and r.predictions.shape == (n_sig,)
    assert r.probs.shape == (len(config.terrains),) and abs(float(r.probs.sum()) - 1.0) < 1e-5
    assert r.confidence == float(r.probs[r.terrain]) and r.tick == 399
    unit = pipe.policies["latent_gvf"]
    assert unit.learner.updates > 300 and versions[-1] == unit.learner.updates // 20 > versions[0]
    assert pipe.gvfs.steps == 399


def test_missing_values_hold_the_last_state_instead_of_poisoning_it() -> None:
    config = config_from_dict(SMALL)
    pipe = Pipeline(config)
    sets, _ = synthetic_stream(config, 3, seed=2)
    first = pipe.step(sets[0]).state
    broken = sets[1].values.copy()
    broken[[0, 5]] = np.nan
    r = pipe.step(SampleSet.from_values(1.0, broken))
    assert np.isfinite(r.state).all() and np.isfinite(r.predictions).all()
    assert r.state[0] == first[0] and r.state[5] == first[5]


def test_infer_leaves_the_gvf_weights_alone_until_learn_gvfs() -> None:
    """The decision is made on V' with the weights so far; the TOTD step comes after (docs/method.md §3)."""
    config = config_from_dict(SMALL)
    pipe = Pipeline(config)
    sets, _ = synthetic_stream(config, 40, seed=3)
    for s in sets[:-1]:
        pipe.step(s)
    before = pipe.gvfs.groups[0].w.copy()
    pipe.infer(sets[-1])
    assert pipe.gvfs.pending and np.array_equal(pipe.gvfs.groups[0].w, before)
    pipe.learn_gvfs()
    assert not pipe.gvfs.pending and not np.array_equal(pipe.gvfs.groups[0].w, before)
    assert pipe.gvfs.steps == len(sets) - 1


def test_warm_changes_nothing() -> None:
    """:meth:`Pipeline.warm` (the loop's cache warm-up, docs/method.md §9) between every tick of a
    learning run leaves every output and the whole learned state bit for bit as without it."""
    config = config_from_dict({**SMALL, "policy": {"net": "windowed_latent_gvf", "windows": [3, 10]}})
    sets, labels = synthetic_stream(config, 150, seed=5)
    warmed, plain = Pipeline(config, nets=("latent_gvf",)), Pipeline(config, nets=("latent_gvf",))
    warmed.warm()  # before the first tick: nothing to warm, and no error
    for i, s in enumerate(sets):
        label = labels[i] if i % 3 else None
        a, b = warmed.step(s, label), plain.step(s, label)
        for xa, xb in zip((a.state, a.predictions, *a.net_probs.values()),
                          (b.state, b.predictions, *b.net_probs.values()), strict=True):  # fmt: skip
            assert xa.tobytes() == xb.tobytes()
        warmed.warm()
        warmed.warm()  # the loop's second pass (loop.warm_up_passes)
        if i == 75:
            warmed.start_recording()  # windows empty again: warm skips them
            plain.start_recording()
            warmed.warm()
    sa, sb = warmed.state_arrays(), plain.state_arrays()
    assert sa.keys() == sb.keys()
    assert all(np.asarray(sa[k]).tobytes() == np.asarray(sb[k]).tobytes() for k in sa)
    assert warmed.learner_updates() > 50

"""Each stage of the tick saves and restores its own arrays (docs/models.md), and refuses bad ones
before it assigns anything; a policy with no replay row yet is built as at start."""

from __future__ import annotations

import numpy as np
import pytest

from exo_daemon.bench import synthetic_stream
from exo_daemon.config import config_from_dict
from exo_daemon.pipeline import Pipeline

SMALL = {
    "skc": {"prototypes": 200, "active": [20, 10, 5]},
    "policy": {"encoder": [16, 8], "head": [8], "members": 2},
    "learner": {"buffer_capacity": 48, "batch_recent": 4, "batch_replay": 4, "calibration_samples": 32},
}


def _run(n: int, labels: bool) -> Pipeline:
    config = config_from_dict(SMALL)
    pipe = Pipeline(config)
    sets, ys = synthetic_stream(config, n, seed=3)
    for s, y in zip(sets, ys, strict=True):
        pipe.step(s, int(y) if labels else None)
    return pipe


def _equal(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert sorted(a) == sorted(b)
    for k, v in a.items():
        assert b[k].dtype == v.dtype and np.array_equal(b[k], v), k


def test_every_stage_restores_its_own_arrays_into_a_fresh_stage() -> None:
    pipe, fresh = _run(60, labels=True), Pipeline(config_from_dict(SMALL))
    stages = [(pipe.normalizer, fresh.normalizer, "state/"), (pipe.coder, fresh.coder, "skc/")]
    stages += [
        (pipe.gvfs, fresh.gvfs, "gvf/"),
        *((e, fresh.ensembles[n], "policy/") for n, e in pipe.ensembles.items()),
    ]
    for ours, theirs, prefix in stages:
        saved = ours.state_arrays(prefix)
        assert saved and all(k.startswith(prefix) for k in saved)
        theirs.load_state_arrays(saved, prefix)
        _equal(saved, theirs.state_arrays(prefix))
    assert fresh.gvfs.steps == pipe.gvfs.steps == 59 and fresh.gvfs.x is not None


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("gvf/x", np.array([10**9]), "not a valid active-feature set"),
        ("gvf/0/w", None, "non-finite"),
        ("gvf/steps", np.array([-1]), "negative"),
        ("gvf/0/e", np.zeros(3), "has shape"),
    ],
)
def test_the_gvf_bank_refuses_bad_arrays_and_keeps_its_own(
    key: str, value: np.ndarray | None, match: str
) -> None:
    pipe = _run(30, labels=False)
    saved = pipe.gvfs.state_arrays()
    bad, name = dict(saved), key.removeprefix("gvf/")
    bad[name] = value if value is not None else np.full_like(saved[name], np.nan)
    with pytest.raises(ValueError, match=match):
        pipe.gvfs.load_state_arrays(bad)
    _equal(saved, pipe.gvfs.state_arrays())  # nothing assigned


def test_an_ensemble_without_replay_rows_rebuilds_its_start_up_int8_nets_bit_for_bit() -> None:
    pipe = _run(20, labels=False)
    ens = pipe.ensembles[pipe.deployed]
    assert all(len(u.learner.buffer) == 0 for u in ens.units.values()) and len(ens.keys) == 2
    rng = np.random.default_rng(0)
    rows = rng.uniform(0, 1, (8, pipe.windows.size)), rng.uniform(0, 1, (8, pipe.gvfs.n_gvfs))
    before = [u.int8.logits_batch(*rows) for u in ens.units.values()]
    ens.load_state_arrays(ens.state_arrays())  # a restore builds every member at once
    after = [u.int8.logits_batch(*rows) for u in ens.units.values()]
    assert all(np.array_equal(a, b) for a, b in zip(before, after, strict=True))
    assert ens.version == 0  # restored as saved: no build counted before the first label

"""The int8 rebuilds of :meth:`PolicyEnsemble.requantize` (docs/method.md §4): after the first build no learn
step runs a one-shot calibration, each build advances the running :class:`CalibrationRun` by at most
one step and swaps its :class:`Calibration` in on the build it finishes (the one-shot calibration of the
start's weights on the rows as read), restore and training calibrate at once, and the deployed int8 net
tracks the float net in-stream as closely as with the one-shot recalibration on every 16th build."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest

from exo_daemon.bench import synthetic_stream
from exo_daemon.config import config_from_dict
from exo_daemon.pipeline import Pipeline
from exo_daemon.policy import quantize
from exo_daemon.policy.ensemble import CALIBRATION_CHUNK, PolicyEnsemble
from exo_daemon.policy.int8 import Int8Policy
from exo_daemon.sample_set import SampleSet
from firmware_sim.gait import simulate, values_by_name
from firmware_sim.participant import participant
from firmware_sim.scenario import load_scenario

# the deployed windowed net as one net (its ensemble: test_pipeline_ensemble.py), default learner
SMALL = {"skc": {"prototypes": 600, "active": [60, 20, 5]}, "policy": {"members": 1}}


class OneShotEvery16(PolicyEnsemble):
    """:meth:`PolicyEnsemble.requantize` before the incremental calibration: one-shot on every 16th build."""

    def requantize(self, key: str, full: bool = False) -> None:
        unit = self.units[key]
        if full or unit.version % 16 == 0 or unit.int8.calibration is None:
            buf = unit.learner.buffer
            n = min(len(buf), self.cfg.calibration_samples)
            unit.int8 = Int8Policy.from_float(unit.net, buf.signals[:n], buf.predictions[:n])
        else:
            unit.int8 = unit.int8.requantized(unit.net)
        unit.version += 1


def _assert_same_int8(a: Int8Policy, b: Int8Policy) -> None:
    sa, sb = a.state_arrays(), b.state_arrays()
    assert sa.keys() == sb.keys()
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)


def test_builds_advance_one_step_and_swap_in_the_finished_calibration(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    config = config_from_dict(SMALL)
    sets, labels = synthetic_stream(config, 1400, seed=3)
    pipe = Pipeline(config)
    unit = pipe.policies[pipe.deployed]
    one_shot, advances, starts = [], [0], {}
    calibrate, advance, init = (
        quantize.calibrate,
        quantize.CalibrationRun.advance,
        quantize.CalibrationRun.__init__,
    )

    def counting_calibrate(net: Any, *rows: Any) -> quantize.Calibration:
        one_shot.append((unit.version, len(rows[0])))
        return calibrate(net, *rows)

    def counting_advance(self: quantize.CalibrationRun) -> quantize.Calibration | None:
        advances[0] += 1
        return advance(self)

    def recording_init(self: quantize.CalibrationRun, net: Any, *a: Any, **k: Any) -> None:
        init(self, net, *a, **k)
        starts[id(self)] = copy.deepcopy(net)  # the weights of the start

    monkeypatch.setattr(quantize, "calibrate", counting_calibrate)
    monkeypatch.setattr(quantize.CalibrationRun, "advance", counting_advance)
    monkeypatch.setattr(quantize.CalibrationRun, "__init__", recording_init)
    swaps, checked = [], 0
    for s, y in zip(sets, labels, strict=True):
        pipe.infer(s)
        pipe.learn_gvfs()
        before, cal_before, advances[0] = unit.version, unit.int8.calibration, 0
        pipe.learn(y)
        run = unit.recalibration
        if unit.version == before:
            assert advances[0] == 0 and unit.int8.calibration is cal_before
            continue
        assert advances[0] == (before > 0), "a build advanced the recalibration more than one step"
        if before > 0 and unit.int8.calibration is not cal_before:  # this build finished the run
            assert run is not None and run.done and run.advance() is unit.int8.calibration
            swaps.append(before)
            if len(swaps) % 4 == 1:  # the one-shot calibration of the start's weights on the rows as read
                start_net, rows = (
                    starts[id(run)],
                    tuple(np.vstack(part) for part in zip(*run._rows, strict=True)),
                )
                want = calibrate(start_net, *rows)
                got = unit.int8.calibration
                assert got.offsets == want.offsets
                np.testing.assert_array_equal(got.signal_step, want.signal_step)
                pairs = zip(
                    got.mean_inputs + got.hidden_steps, want.mean_inputs + want.hidden_steps, strict=True
                )
                for a, b in pairs:
                    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
                _assert_same_int8(unit.int8, Int8Policy(*quantize.quantize(unit.net, want), want))
                checked += 1
    assert len(one_shot) == 1 and one_shot[0][0] == 0  # the first build only (on its few rows)
    rows = config.learner.calibration_samples
    full_steps = 2 * -(-rows // CALIBRATION_CHUNK) + len(unit.net.linear_layers()) - 1
    gaps = np.diff(swaps)
    print(f"{len(swaps)} recalibrations in {unit.version} builds, {checked} checked; gaps {gaps.tolist()}")
    assert len(swaps) > 20 and checked >= 5
    assert (gaps[-10:] == full_steps).all()  # back to back once the buffer is full: 11 builds each
    assert unit.version == unit.learner.updates // config.learner.requantize_every


def test_restore_and_training_builds_calibrate_at_once() -> None:
    config = config_from_dict(SMALL)
    sets, labels = synthetic_stream(config, 500, seed=5)
    pipe = Pipeline(config)
    for s, y in zip(sets, labels, strict=True):
        pipe.step(s, y)
    unit = pipe.policies[pipe.deployed]
    assert unit.recalibration is not None and not unit.recalibration.done  # a run in progress
    buf = unit.learner.buffer
    held = len(buf)
    assert 16 < held < config.learner.calibration_samples  # the buffer is still filling
    fresh = Int8Policy.from_float(unit.net, buf.signals[:held], buf.predictions[:held])
    arrays, version = pipe.state_arrays(), unit.version
    for target in (Pipeline(config), pipe):  # a new daemon, and a restore over a running one
        target.load_state_arrays(arrays)
        restored = target.policies[target.deployed]
        assert restored.recalibration is None and restored.version == version
        _assert_same_int8(restored.int8, fresh)
    unit.version = 0  # what training does before its final build (exo_daemon.training.train)
    pipe.requantize(pipe.deployed)
    assert unit.recalibration is None
    _assert_same_int8(unit.int8, fresh)


def _agreement(schedule: type[PolicyEnsemble], n_ticks: int) -> tuple[np.ndarray, list[np.ndarray]]:
    config = config_from_dict({"policy": {"members": 1}})  # the deployed windowed net, one; the paper's SKC
    pipe = Pipeline(config, with_fp32=True)
    for ens in pipe.ensembles.values():  # the same nets and builds so far, rebuilt on ``schedule``'s
        ens.__class__ = schedule
    ticks = list(simulate(load_scenario("paper"), participant(1), config.terrains))[:n_ticks]
    agree, fp32 = [], []
    for tk in ticks:
        r = pipe.step(SampleSet.from_values(tk.t, values_by_name(tk, config.montage.names)), tk.terrain)
        agree.append(np.argmax(r.probs) == np.argmax(r.net_probs_fp32[pipe.deployed]))
        fp32.append(r.net_probs_fp32[pipe.deployed])
    return np.array(agree), fp32


def test_in_stream_agreement_matches_the_one_shot_schedule() -> None:
    """The same stream, the same float net (int8 builds never touch learning); int8 vs float top-1."""
    n = 2400
    new, fp_new = _agreement(PolicyEnsemble, n)
    old, fp_old = _agreement(OneShotEvery16, n)
    for a, b in zip(fp_new, fp_old, strict=True):
        assert a.tobytes() == b.tobytes()  # the float nets learned bit for bit alike
    a_new, a_old = float(new[n // 2 :].mean()), float(old[n // 2 :].mean())
    print(
        f"in-stream int8/float top-1 agreement, ticks {n // 2}-{n}: incremental {a_new:.4f}, one-shot every "
        f"16th build {a_old:.4f}; all ticks {new.mean():.4f} vs {old.mean():.4f}"
    )
    assert a_new >= 0.985
    assert a_new >= a_old - 0.003


def test_with_fixed_layers_builds_advance_the_recalibration_every_kth_build(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """From a model (``learner.fixed_layers`` > 0) a build re-quantizes on the last calibration and
    advances the running one only on every ``fixed_recalibrate_every``-th build; untrained, every build."""
    from exo_daemon.model import start_arrays

    config = config_from_dict({**SMALL, "learner": {"fixed_layers": 1, "fixed_recalibrate_every": 3}})
    sets, labels = synthetic_stream(config, 1500, seed=4)
    first = Pipeline(config)
    for s, y in zip(sets[:500], labels[:500], strict=True):
        first.step(s, y)
    assert first.policies[first.deployed].learner.fixed_layers == 0  # untrained: every layer learns
    pipe = Pipeline(config)
    pipe.start_from(start_arrays(first.state_arrays()))
    unit = pipe.policies[pipe.deployed]
    assert unit.learner.fixed_layers == 1
    advance, advances = quantize.CalibrationRun.advance, [0]

    def counting_advance(self: quantize.CalibrationRun) -> quantize.Calibration | None:
        advances[0] += 1
        return advance(self)

    monkeypatch.setattr(quantize.CalibrationRun, "advance", counting_advance)
    swaps, builds = [], 0
    for s, y in zip(sets[500:], labels[500:], strict=True):
        before, prev, advances[0] = unit.version, unit.int8, 0
        pipe.step(s, y)
        if unit.version == before:
            continue
        builds += 1
        assert advances[0] == (before > 0 and before % 3 == 0), before
        if unit.int8.calibration is not prev.calibration:
            swaps.append(before)
        else:  # the fixed layer on the same grids: the same arrays
            np.testing.assert_array_equal(unit.int8.layers[0].bias_q, prev.layers[0].bias_q)
    full_steps = (
        2 * -(-config.learner.calibration_samples // CALIBRATION_CHUNK) + len(unit.net.linear_layers()) - 1
    )
    assert builds > 300 and len(swaps) >= 5
    assert (np.diff(swaps)[-6:] == 3 * full_steps).all()  # once the buffer is full

"""True online TD(λ): the online λ-return equivalence, the bank against the plain Algorithm 2, convergence."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from exo_daemon.config import GVFGroup, SKCConfig
from exo_daemon.features import SelectiveKanervaCoder
from exo_daemon.gvf import GVFBank, TOTDReference


def online_lambda_return(
    phis: NDArray[np.float64], rewards: NDArray[np.float64], alpha: float, gamma: float, lam: float
) -> list[NDArray[np.float64]]:
    """Brute-force online λ-return algorithm (van Seijen et al., JMLR 2016, §3): θ_t for every t.

    At horizon t the weights are recomputed from θ_0 over k = 0..t−1 with the interim λ-return
    G_k^{λ|t} = (1−λ) Σ_{n=1}^{t−k−1} λ^{n−1} G_k^{(n)} + λ^{t−k−1} G_k^{(t−k)}, where the n-step return
    G_k^{(n)} = Σ_{i=1}^{n} γ^{i−1} R_{k+i} + γ^n θ_{k+n−1}ᵀ φ_{k+n} bootstraps on earlier horizons' weights.
    ``phis[k]`` is φ_k, ``rewards[k]`` is R_{k+1}.
    """
    d = phis.shape[1]
    thetas = [np.zeros(d)]

    def n_step(k: int, n: int) -> float:
        ret = sum(gamma ** (i - 1) * rewards[k + i - 1] for i in range(1, n + 1))
        return float(ret + gamma**n * thetas[k + n - 1] @ phis[k + n])

    for t in range(1, len(phis)):
        theta = np.zeros(d)
        for k in range(t):
            h = t - k
            g = (1 - lam) * sum(lam ** (n - 1) * n_step(k, n) for n in range(1, h)) + lam ** (h - 1) * n_step(
                k, h
            )
            theta = theta + alpha * (g - theta @ phis[k]) * phis[k]
        thetas.append(theta)
    return thetas


@pytest.mark.parametrize(("gamma", "lam", "alpha"), [(0.94, 0.5, 0.05), (0.8, 0.9, 0.1), (0.5, 0.0, 0.2)])
def test_reference_equals_the_online_lambda_return_at_every_step(
    gamma: float, lam: float, alpha: float
) -> None:
    rng = np.random.default_rng(11)
    T, d = 25, 6
    phis = rng.random((T + 1, d))  # dense real-valued features: the theorem is for any linear features
    rewards = rng.standard_normal(T)
    expected = online_lambda_return(phis, rewards, alpha, gamma, lam)
    ref = TOTDReference(d, gamma, lam, alpha)
    ref.start(phis[0])
    for t in range(1, T + 1):
        ref.step(phis[t], rewards[t - 1])
        np.testing.assert_allclose(ref.w, expected[t], rtol=1e-9, atol=1e-12)
    assert np.abs(expected[-1]).max() > 1e-3  # the weights really moved


def test_bank_equals_the_online_lambda_return_with_binary_sparse_features() -> None:
    rng = np.random.default_rng(3)
    T, F, n_active = 20, 12, 3
    actives = [np.sort(rng.choice(F, n_active, replace=False)) for _ in range(T + 1)]
    phis = np.zeros((T + 1, F))
    for t, a in enumerate(actives):
        phis[t, a] = 1.0
    z = rng.random((T + 1, 2))
    bank = GVFBank(F, n_active, 2, (GVFGroup(gamma=0.9, lambda_=0.7, alpha=0.3),))
    bank.update(actives[0], z[0])
    expected = [online_lambda_return(phis, z[1:, g], 0.3 / n_active, 0.9, 0.7) for g in range(2)]
    for t in range(1, T + 1):
        bank.update(actives[t], z[t])
        for g in range(2):
            np.testing.assert_allclose(bank.groups[0].w[g], expected[g][t], rtol=1e-9, atol=1e-12)


def test_vectorized_bank_equals_per_gvf_algorithm_2_step_by_step() -> None:
    rng = np.random.default_rng(0)
    F, n_active, n_sig = 90, 9, 4
    groups = (GVFGroup(0.94, 0.5, 0.1), GVFGroup(0.7, 0.9, 0.3))
    bank = GVFBank(F, n_active, n_sig, groups)
    refs = [[TOTDReference(F, g.gamma, g.lambda_, g.alpha / n_active) for _ in range(n_sig)] for g in groups]
    for _ in range(300):
        a = np.sort(rng.choice(F, n_active, replace=False))
        x = np.zeros(F)
        x[a] = 1.0
        z = rng.random(n_sig)
        pred = bank.update(a, z)
        for gi, g in enumerate(groups):
            for s in range(n_sig):
                r = refs[gi][s]
                r.step(x, z[s])
                np.testing.assert_allclose(bank.groups[gi].w[s], r.w, rtol=1e-10, atol=1e-13)
                np.testing.assert_allclose(bank.groups[gi].e, r.e, rtol=1e-10, atol=1e-13)
                assert pred[gi * n_sig + s] == pytest.approx((1 - g.gamma) * r.value(x), rel=1e-10, abs=1e-13)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_the_step_updates_the_weight_rows_in_place(dtype: type[np.floating]) -> None:
    """The gathers and scatters write into ``rows`` itself (C-ordered), its record view and ``w`` stay
    views of that memory, so a restore writing through ``w`` reaches the weights the step uses."""
    bank = GVFBank(200, 10, 3, (GVFGroup(0.94, 0.5, 0.1),), dtype)
    g = bank.groups[0]
    rows = g.rows
    rng = np.random.default_rng(1)
    for _ in range(5):
        bank.update(np.sort(rng.choice(200, 10, replace=False)), rng.random(3))
    assert g.rows is rows and rows.flags.c_contiguous and np.abs(rows).max() > 0
    assert np.shares_memory(g.records, rows) and np.shares_memory(g.w, rows) and g.w.shape == (3, 200)
    g.w[...] = 0.5
    assert (bank.values(np.arange(10)) == 0.5 * 10 * (1 - 0.94)).all()


@pytest.mark.parametrize(("dtype", "rtol"), [(np.float64, 1e-12), (np.float32, 1e-5)])
def test_traces_below_machine_epsilon_are_dropped_without_changing_the_weights(
    dtype: type[np.floating], rtol: float
) -> None:
    """Features active in a block that moves on, so each one goes quiet for hundreds of steps: the
    bank's trace holds no entry in (0, ε) where plain Algorithm 2's decays on, and the weights and
    predictions still match the reference to the dtype's precision."""
    F, n_active, T = 120, 6, 400
    group = GVFGroup(0.94, 0.5, 0.1)
    bank = GVFBank(F, n_active, 1, (group,), dtype)
    ref = TOTDReference(F, group.gamma, group.lambda_, group.alpha / n_active)
    rng = np.random.default_rng(7)
    eps = np.finfo(dtype).eps
    dropped = 0
    for t in range(T):
        start = (t // 5) * 3 % (F - n_active)  # the block moves 3 features every 5 steps
        a = np.arange(start, start + n_active)
        x = np.zeros(F)
        x[a] = 1.0
        z = rng.random(1)
        pred = bank.update(a, z)
        if t == 0:
            ref.start(x)
        else:
            ref.step(x, z[0])
        e = bank.groups[0].e
        assert not ((e != 0) & (np.abs(e) < eps)).any()
        dropped += int(((e == 0) & (ref.e != 0)).sum())
        np.testing.assert_allclose(bank.groups[0].w[0], ref.w, rtol=rtol, atol=rtol * 1e-2)
        assert pred[0] == pytest.approx((1 - group.gamma) * ref.value(x), rel=rtol, abs=rtol * 1e-3)
    assert dropped > 1000  # the reference kept many entries the bank dropped
    assert np.abs(ref.w).max() > 1e-2


def test_prediction_converges_to_the_true_discounted_return_of_a_known_signal() -> None:
    """Gait-like periodic signal, 33 steps a cycle: after learning, (1−γ)V ≈ (1−γ)Σγ^k Z_{t+1+k}."""
    gamma, period, cycles = 0.94, 33, 150
    coder = SelectiveKanervaCoder(2, SKCConfig(prototypes=400, active=(40, 12, 4), seed=1))
    bank = GVFBank(coder.n_features, coder.n_active, 1, (GVFGroup(gamma=gamma, lambda_=0.5, alpha=0.1),))
    phase = 2 * np.pi * np.arange(period * cycles) / period
    states = np.stack([0.5 + 0.45 * np.sin(phase), 0.5 + 0.45 * np.cos(phase)], axis=1)
    z = 0.5 + 0.3 * np.sin(phase + 0.8) + 0.15 * np.sin(2 * phase)  # the cumulant, known in advance
    preds = np.array([bank.update(coder.active(s), z[i : i + 1])[0] for i, s in enumerate(states)])
    # true return from the phase: periodic, so sum over many future cycles
    k = np.arange(period * 40)
    one_cycle = np.array([(1 - gamma) * np.sum(gamma**k * z[(i + 1 + k) % period]) for i in range(period)])
    truth = np.tile(one_cycle, cycles)
    last = slice(-period * 10, None)
    nrmse = float(np.sqrt(np.mean((preds[last] - truth[last]) ** 2)) / np.std(truth[last]))
    first = slice(period, period * 3)
    early = float(np.sqrt(np.mean((preds[first] - truth[first]) ** 2)) / np.std(truth[first]))
    print(f"normalized RMSE of the GVF prediction: first cycles {early:.3f}, last 10 cycles {nrmse:.3f}")
    assert nrmse < 0.1 < early


def test_float32_bank_tracks_the_exact_float64_bank() -> None:
    """The daemon's float32 weights stay within 1e-4 (signal units, on [0, 1]) of the exact bank."""
    coder = SelectiveKanervaCoder(30, SKCConfig(prototypes=1000, active=(100, 20, 5), seed=2))
    groups = (GVFGroup(), GVFGroup(gamma=0.8, lambda_=0.9, alpha=0.2))
    exact = GVFBank(coder.n_features, coder.n_active, 30, groups, np.float64)
    fast = GVFBank(coder.n_features, coder.n_active, 30, groups, np.float32)
    rng = np.random.default_rng(5)
    phase = rng.uniform(0, 2 * np.pi, 30)
    worst = 0.0
    for t in range(3000):
        s = 0.5 + 0.4 * np.sin(2 * np.pi * t / 33 + phase) + 0.05 * rng.standard_normal(30)
        s = np.clip(s, 0.0, 1.0)
        a = coder.active(s)
        worst = max(worst, float(np.abs(exact.update(a, s) - fast.update(a, s)).max()))
    assert fast.groups[0].w.dtype == np.float32
    print(f"float32 vs float64 predictions: max abs difference {worst:.2e} over 3000 steps")
    assert worst < 1e-4


def test_predict_gives_v_prime_before_the_update_and_learn_completes_the_step() -> None:
    """predict → V' = wᵀx' with the weights so far (Algorithm 2's V'); learn → the same weights as update."""
    rng = np.random.default_rng(8)
    F, n_active, n_sig = 60, 6, 3
    groups = (GVFGroup(0.9, 0.6, 0.2), GVFGroup(0.5, 0.9, 0.4))
    split, whole = GVFBank(F, n_active, n_sig, groups), GVFBank(F, n_active, n_sig, groups)
    refs = [[TOTDReference(F, g.gamma, g.lambda_, g.alpha / n_active) for _ in range(n_sig)] for g in groups]
    for t in range(200):
        a = np.sort(rng.choice(F, n_active, replace=False))
        x = np.zeros(F)
        x[a] = 1.0
        z = rng.random(n_sig)
        # the plain per-GVF reference's value of x' before its step is V'
        v_prime = np.array(
            [(1 - g.gamma) * r.value(x) for g, rs in zip(groups, refs, strict=True) for r in rs]
        )
        pred = split.predict(a, z)
        np.testing.assert_allclose(pred, v_prime, rtol=1e-10, atol=1e-13)
        assert split.pending == (t > 0)  # the first state only initializes
        split.learn()
        assert not split.pending
        whole.update(a, z)
        for rs in refs:
            for s, r in enumerate(rs):
                r.step(x, z[s])
        for g_split, g_whole in zip(split.groups, whole.groups, strict=True):
            np.testing.assert_array_equal(g_split.w, g_whole.w)
            np.testing.assert_array_equal(g_split.e, g_whole.e)
    assert split.steps == whole.steps == 199


def test_a_pending_step_is_learned_before_the_next_prediction() -> None:
    """predict twice without learn: the first transition is still learned, so nothing is lost."""
    rng = np.random.default_rng(9)
    F, n_active = 40, 4
    groups = (GVFGroup(0.9, 0.6, 0.2),)
    lazy, eager = GVFBank(F, n_active, 2, groups), GVFBank(F, n_active, 2, groups)
    for _ in range(50):
        a = np.sort(rng.choice(F, n_active, replace=False))
        z = rng.random(2)
        lazy.predict(a, z)  # never calls learn
        eager.update(a, z)
    lazy.learn()
    np.testing.assert_array_equal(lazy.groups[0].w, eager.groups[0].w)
    assert np.abs(eager.groups[0].w).max() > 1e-3


def test_values_is_the_prediction_without_its_side_effects() -> None:
    """``values(x')`` equals what ``predict`` returns for x' and leaves no step pending: a bank asked
    between every transition learns the same weights as one never asked."""
    rng = np.random.default_rng(12)
    F, n_active, n_sig = 50, 5, 3
    groups = (GVFGroup(0.9, 0.6, 0.2), GVFGroup(0.5, 0.9, 0.4))
    asked, plain = GVFBank(F, n_active, n_sig, groups), GVFBank(F, n_active, n_sig, groups)
    for _ in range(120):
        a = np.sort(rng.choice(F, n_active, replace=False))
        z = rng.random(n_sig)
        peek = asked.values(a)
        assert not asked.pending
        pred = asked.predict(a, z)
        np.testing.assert_array_equal(peek, pred)
        np.testing.assert_array_equal(pred, plain.predict(a, z))
        asked.learn()
        asked.values(a)
        plain.learn()
        for g_a, g_p in zip(asked.groups, plain.groups, strict=True):
            np.testing.assert_array_equal(g_a.w, g_p.w)
            np.testing.assert_array_equal(g_a.e, g_p.e)
    assert np.abs(plain.groups[0].w).max() > 1e-3 and asked.steps == plain.steps == 119

"""The paper's statistics against scipy and a hand-written Dunn/Holm-Sidak reference."""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
import pytest
from scipy import stats as ss

from exo_daemon.evaluation import stats

GROUPS = {
    "control": [0.62, 0.66, 0.70, 0.64, 0.69],
    "input_gvf": [0.71, 0.75, 0.73, 0.76, 0.70],
    "latent_gvf": [0.70, 0.74, 0.72, 0.69, 0.73],
}


def _dunn_reference(groups: dict[str, list[float]]) -> dict[tuple[str, str], float]:
    """Dunn (1964) z with tie correction, two-sided p, then Holm-Sidak step-down by hand."""
    names = list(groups)
    pooled = np.concatenate([groups[k] for k in names])
    ranks = ss.rankdata(pooled)
    n_total = pooled.size
    _, ties = np.unique(pooled, return_counts=True)
    sigma2 = n_total * (n_total + 1) / 12 - np.sum(ties**3 - ties) / (12 * (n_total - 1))
    mean_rank, sizes, start = {}, {}, 0
    for k in names:
        n = len(groups[k])
        mean_rank[k], sizes[k] = ranks[start : start + n].mean(), n
        start += n
    raw = {}
    for a, b in combinations(names, 2):
        z = abs(mean_rank[a] - mean_rank[b]) / math.sqrt(sigma2 * (1 / sizes[a] + 1 / sizes[b]))
        raw[(a, b)] = 2 * ss.norm.sf(z)
    order = sorted(raw, key=raw.__getitem__)
    m, adjusted, running = len(order), {}, 0.0
    for i, pair in enumerate(order):
        running = max(running, 1 - (1 - raw[pair]) ** (m - i))
        adjusted[pair] = min(running, 1.0)
    return adjusted


def test_kruskal_matches_scipy() -> None:
    h, p = stats.kruskal_wallis(GROUPS)
    ref = ss.kruskal(*GROUPS.values())
    assert (h, p) == pytest.approx((ref.statistic, ref.pvalue))
    assert p < 0.05


def test_dunn_matches_hand_reference() -> None:
    got = stats.dunn_holm_sidak(GROUPS)
    for (a, b), p in _dunn_reference(GROUPS).items():
        assert got[a][b] == pytest.approx(p)
        assert got[b][a] == pytest.approx(p)


def test_shapiro_matches_scipy_and_handles_tiny_input() -> None:
    w, p = stats.shapiro_wilk(GROUPS["control"])
    ref = ss.shapiro(GROUPS["control"])
    assert (w, p) == pytest.approx((ref.statistic, ref.pvalue))
    assert all(math.isnan(x) for x in stats.shapiro_wilk([0.5, 0.6]))
    assert all(math.isnan(x) for x in stats.shapiro_wilk([0.5, 0.5, 0.5]))


def test_nan_values_are_dropped_and_degenerate_cases_defined() -> None:
    with_nan = {k: [*v, math.nan] for k, v in GROUPS.items()}
    assert stats.kruskal_wallis(with_nan) == pytest.approx(stats.kruskal_wallis(GROUPS))
    same = {k: [1.0, 1.0, 1.0] for k in GROUPS}
    assert stats.kruskal_wallis(same) == (0.0, 1.0)
    assert stats.dunn_holm_sidak(same)["control"]["input_gvf"] == 1.0
    one_empty = {"a": [0.1, 0.2], "b": [0.3, 0.4], "c": [math.nan]}
    d = stats.dunn_holm_sidak(one_empty)
    assert math.isnan(d["a"]["c"]) and math.isfinite(d["a"]["b"])


@pytest.mark.parametrize(("p", "s"), [(0.0005, "***"), (0.005, "**"), (0.03, "*"), (0.2, ""), (math.nan, "")])
def test_stars(p: float, s: str) -> None:
    assert stats.stars(p) == s


PAIRED = {
    "control": [0.62, 0.66, 0.70, 0.64, 0.69, 0.61],
    "input_gvf": [0.71, 0.75, 0.73, 0.76, 0.70, 0.72],
    "latent_gvf": [0.70, 0.74, 0.75, 0.69, 0.73, 0.68],
}


def test_friedman_matches_scipy() -> None:
    p = stats.friedman(PAIRED)
    assert p == pytest.approx(ss.friedmanchisquare(*PAIRED.values()).pvalue)
    assert p < 0.05


def test_friedman_drops_incomplete_rows_and_degenerate_cases() -> None:
    with_nan = {k: [*v, math.nan if k == "control" else 0.5] for k, v in PAIRED.items()}
    assert stats.friedman(with_nan) == pytest.approx(stats.friedman(PAIRED))
    assert math.isnan(stats.friedman({k: PAIRED[k] for k in ("control", "input_gvf")}))
    assert math.isnan(stats.friedman({k: [v[0], math.nan] for k, v in PAIRED.items()}))
    assert math.isnan(stats.friedman({k: [0.5, 0.7, 0.6] for k in PAIRED}))
    with pytest.raises(ValueError, match="differ in length"):
        stats.friedman({"a": [1.0, 2.0], "b": [1.0, 2.0], "c": [1.0]})


def test_holm_hand_example() -> None:
    # Sorted: 0.005·4 = 0.02, 0.01·3 = 0.03, 0.03·2 = 0.06, 0.04·1 = 0.04 → running max 0.06.
    np.testing.assert_allclose(
        stats.holm([0.01, 0.04, 0.03, math.nan, 0.005]), [0.03, 0.06, 0.06, math.nan, 0.02]
    )
    np.testing.assert_allclose(stats.holm([0.5, 0.6]), [1.0, 1.0])  # capped at 1
    assert stats.holm([]).size == 0


def test_min_signed_rank_p_matches_scipy_exact() -> None:
    assert stats.min_signed_rank_p(5) == 0.0625
    assert stats.min_signed_rank_p(0) == 1.0
    for n in range(1, 13):
        d = np.arange(1, n + 1) * 0.01
        assert stats.min_signed_rank_p(n) == pytest.approx(ss.wilcoxon(d, method="exact").pvalue)
        assert stats.min_signed_rank_p(n) == pytest.approx(ss.wilcoxon(-d, method="exact").pvalue)
    with pytest.raises(ValueError):
        stats.min_signed_rank_p(-1)


def test_wilcoxon_holm_against_scipy_and_holm_by_hand() -> None:
    pairs = [("input_gvf", "control"), ("latent_gvf", "control"), ("input_gvf", "latent_gvf")]
    rows = stats.wilcoxon_holm(PAIRED, pairs)
    assert [(r["a"], r["b"]) for r in rows] == pairs
    raw = []
    for r, (a, b) in zip(rows, pairs, strict=True):
        assert set(r) == {"a", "b", "wilcoxon_p", "wilcoxon_p_holm", "diff_mean", "ci95", "n"}
        d = np.subtract(PAIRED[a], PAIRED[b])
        ref = ss.wilcoxon(d, zero_method="zsplit", method="exact").pvalue
        assert r["wilcoxon_p"] == pytest.approx(ref)
        assert r["diff_mean"] == pytest.approx(d.mean())
        assert r["n"] == 6
        ci = r["ci95"]
        assert isinstance(ci, list) and len(ci) == 2
        assert d.min() <= ci[0] <= d.mean() <= ci[1] <= d.max()
        raw.append(ref)
    # Holm (1979) by hand: sort ascending, multiply by m, m-1, ..., running maximum, cap at 1.
    order = sorted(range(3), key=raw.__getitem__)
    running, expected = 0.0, [0.0] * 3
    for i, j in enumerate(order):
        running = max(running, min(1.0, (3 - i) * raw[j]))
        expected[j] = running
    assert [r["wilcoxon_p_holm"] for r in rows] == pytest.approx(expected)
    # All six input_gvf - control differences are positive: the smallest p six pairs can give.
    assert rows[0]["wilcoxon_p"] == pytest.approx(stats.min_signed_rank_p(6))


def test_wilcoxon_five_all_positive_cannot_reach_significance() -> None:
    g = {"a": [2.0, 3.0, 4.0, 5.0, 6.0], "b": [1.0, 1.5, 2.5, 3.0, 2.0]}
    (row,) = stats.wilcoxon_holm(g, [("a", "b")])
    assert row["wilcoxon_p"] == pytest.approx(0.0625)
    assert row["wilcoxon_p_holm"] == pytest.approx(0.0625)  # one pair: Holm changes nothing
    two = stats.wilcoxon_holm(g, [("a", "b"), ("b", "a")])
    assert [r["wilcoxon_p_holm"] for r in two] == pytest.approx([0.125, 0.125])
    assert two[1]["diff_mean"] == pytest.approx(-two[0]["diff_mean"])


def test_wilcoxon_zero_differences_and_missing_values() -> None:
    g = {"a": [0.5, 0.6, 0.7, 0.8, 0.9, math.nan], "b": [0.5, 0.5, 0.6, 0.85, 0.7, 0.1]}
    (row,) = stats.wilcoxon_holm(g, [("a", "b")])
    d = np.array([0.0, 0.1, 0.1, -0.05, 0.2])
    assert row["n"] == 5
    assert row["wilcoxon_p"] == pytest.approx(ss.wilcoxon(d, zero_method="zsplit", method="exact").pvalue)
    same = stats.wilcoxon_holm({"a": [0.4, 0.5, 0.6], "b": [0.4, 0.5, 0.6]}, [("a", "b")])[0]
    assert same["wilcoxon_p"] == 1.0 and same["diff_mean"] == 0.0 and same["ci95"] == [0.0, 0.0]
    empty = stats.wilcoxon_holm({"a": [math.nan], "b": [1.0]}, [("a", "b")])[0]
    assert empty["n"] == 0 and math.isnan(empty["wilcoxon_p"]) and math.isnan(empty["wilcoxon_p_holm"])
    ci = empty["ci95"]
    assert isinstance(ci, list) and all(math.isnan(x) for x in ci)


def test_bootstrap_ci_is_deterministic_and_calibrated() -> None:
    d = np.random.default_rng(11).normal(0.3, 1.0, 60)
    ci = stats.bootstrap_mean_ci(d)
    assert ci == stats.bootstrap_mean_ci(d)  # fixed seed
    # Against the normal-theory interval mean ± 1.96 s/√n: same centre and width within 15 %.
    half = 1.96 * d.std(ddof=1) / math.sqrt(d.size)
    assert (ci[0] + ci[1]) / 2 == pytest.approx(d.mean(), abs=0.1 * half)
    assert (ci[1] - ci[0]) / 2 == pytest.approx(half, rel=0.15)
    assert stats.bootstrap_mean_ci([0.2, 0.2, 0.2]) == pytest.approx([0.2, 0.2])

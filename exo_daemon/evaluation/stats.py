"""The paper's statistics (§Methods, Statistics): Shapiro-Wilk for normality, Kruskal-Wallis across the
nets, Dunn's test with Holm-Sidak correction for the pairwise (per-terrain) comparisons.

For paired designs (the same participants scored under every condition) there are also the Friedman test,
pre-declared Wilcoxon signed-rank comparisons with Holm's correction and a paired bootstrap interval.

Each group is one net's per-participant values. NaN values (a terrain a participant never walked) are
dropped. Degenerate inputs give defined answers instead of warnings: too few values → NaN; all values
identical → no rank difference, ``p = 1``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TypedDict

import numpy as np
import scikit_posthocs as sp
from numpy.typing import ArrayLike, NDArray
from scipy import stats


def _clean(values: ArrayLike) -> NDArray[np.float64]:
    v = np.asarray(values, dtype=np.float64).ravel()
    return v[np.isfinite(v)]


def stars(p: float) -> str:
    """Significance stars as in the paper's Table 1: * p<0.05, ** p<0.01, *** p<0.001."""
    if not math.isfinite(p):
        return ""
    return "***" if p < 0.001 else "**" if p < 0.01 else "*" if p < 0.05 else ""


def shapiro_wilk(values: ArrayLike) -> tuple[float, float]:
    """``(W, p)`` of the Shapiro-Wilk test; NaN for fewer than 3 values or zero range."""
    v = _clean(values)
    if v.size < 3 or np.ptp(v) == 0.0:
        return math.nan, math.nan
    res = stats.shapiro(v)
    return float(res.statistic), float(res.pvalue)


def _usable(groups: Mapping[str, ArrayLike]) -> dict[str, NDArray[np.float64]]:
    return {k: v for k, v in ((k, _clean(g)) for k, g in groups.items()) if v.size}


def kruskal_wallis(groups: Mapping[str, ArrayLike]) -> tuple[float, float]:
    """``(H, p)`` of the Kruskal-Wallis test across the groups (the nets)."""
    g = _usable(groups)
    if len(g) < 2:
        return math.nan, math.nan
    pooled = np.concatenate(list(g.values()))
    if np.ptp(pooled) == 0.0:
        return 0.0, 1.0
    res = stats.kruskal(*g.values())
    return float(res.statistic), float(res.pvalue)


def dunn_holm_sidak(groups: Mapping[str, ArrayLike]) -> dict[str, dict[str, float]]:
    """Pairwise p-values of Dunn's test, Holm-Sidak adjusted: ``{a: {b: p}}`` for every a ≠ b.

    Pairs involving a group without values are NaN.
    """
    names = list(groups)
    out: dict[str, dict[str, float]] = {a: {b: math.nan for b in names if b != a} for a in names}
    g = _usable(groups)
    if len(g) < 2:
        return out
    keys = list(g)
    if np.ptp(np.concatenate(list(g.values()))) == 0.0:
        matrix = np.ones((len(keys), len(keys)))
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            matrix = sp.posthoc_dunn([g[k] for k in keys], p_adjust="holm-sidak").to_numpy()
    for i, a in enumerate(keys):
        for j, b in enumerate(keys):
            if i != j:
                out[a][b] = float(matrix[i, j])
    return out


@dataclass(frozen=True, slots=True)
class Comparison:
    """The paper's test battery on one quantity (overall accuracy, or one terrain's accuracy)."""

    shapiro_p: dict[str, float]
    kruskal_h: float
    kruskal_p: float
    dunn: dict[str, dict[str, float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, object]:
        return {
            "shapiro_p": self.shapiro_p,
            "kruskal_h": self.kruskal_h,
            "kruskal_p": self.kruskal_p,
            "dunn": self.dunn,
        }


def compare(groups: Mapping[str, ArrayLike]) -> Comparison:
    """Shapiro-Wilk per group, Kruskal-Wallis across groups, Dunn/Holm-Sidak between pairs."""
    h, p = kruskal_wallis(groups)
    return Comparison(
        shapiro_p={k: shapiro_wilk(v)[1] for k, v in groups.items()},
        kruskal_h=h,
        kruskal_p=p,
        dunn=dunn_holm_sidak(groups),
    )


#: Paired bootstrap: resamples and seed (fixed, so a report is reproducible).
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
#: Largest number of pairs for which the exact signed-rank distribution is used (as scipy's "auto").
EXACT_MAX_N = 50


class PairedComparison(TypedDict):
    """One pre-declared paired comparison (a plain dict with exactly these keys)."""

    a: str
    b: str
    wilcoxon_p: float
    wilcoxon_p_holm: float
    diff_mean: float
    ci95: list[float]
    n: int


def _paired(groups: Mapping[str, ArrayLike], names: Sequence[str]) -> NDArray[np.float64]:
    """``[n, k]`` matrix of the named groups' values, keeping only rows finite in every column."""
    cols = [np.asarray(groups[k], dtype=np.float64).ravel() for k in names]
    if len({c.size for c in cols}) > 1:
        raise ValueError(f"paired groups differ in length: {[c.size for c in cols]}")
    x = np.column_stack(cols) if cols else np.zeros((0, 0))
    return x[np.isfinite(x).all(axis=1)]


def friedman(groups: Mapping[str, ArrayLike]) -> float:
    """p-value of the Friedman test (Friedman 1937) across >= 3 paired samples.

    Row i of every group is the same participant. Rows with a NaN in any group are dropped. NaN when
    fewer than 3 groups or fewer than 2 complete rows, or when no row varies (the statistic is undefined).
    """
    if len(groups) < 3:
        return math.nan
    x = _paired(groups, list(groups))
    if x.shape[0] < 2 or np.all(np.ptp(x, axis=1) == 0.0):
        return math.nan
    return float(stats.friedmanchisquare(*x.T).pvalue)


def holm(pvalues: ArrayLike) -> NDArray[np.float64]:
    """Holm (1979) step-down adjusted p-values: ``p̃_(i) = max_{j<=i} min(1, (m - j + 1) p_(j))``.

    NaN entries stay NaN and do not count toward the number of tests m.
    """
    p = np.asarray(pvalues, dtype=np.float64).ravel()
    out = np.full(p.size, math.nan)
    idx = np.flatnonzero(np.isfinite(p))
    order = idx[np.argsort(p[idx], kind="stable")]
    m = order.size
    out[order] = np.minimum(np.maximum.accumulate((m - np.arange(m)) * p[order]), 1.0)
    return out


def bootstrap_mean_ci(
    d: ArrayLike, n_resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED
) -> list[float]:
    """95 % percentile bootstrap interval (Efron 1979) of the mean of paired differences ``d``.

    Participants are resampled with replacement; NaN bounds for an empty ``d``.
    """
    v = _clean(d)
    if v.size == 0:
        return [math.nan, math.nan]
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(n_resamples, v.size))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return [float(lo), float(hi)]


def min_signed_rank_p(n: int) -> float:
    """Smallest two-sided exact Wilcoxon signed-rank p reachable with n pairs, ``2 / 2**n`` (capped at 1).

    Reached when all n differences share one sign; e.g. n = 5 gives 0.0625, so five participants can
    never reach p < 0.05.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0; got {n}")
    return min(1.0, 2.0 / 2.0**n)


def _signed_rank_p(d: NDArray[np.float64]) -> float:
    if d.size == 0:
        return math.nan
    if np.all(d == 0.0):
        return 1.0  # no difference at all (the normal approximation would divide by zero)
    method = "exact" if d.size <= EXACT_MAX_N else "asymptotic"
    return float(stats.wilcoxon(d, zero_method="zsplit", alternative="two-sided", method=method).pvalue)


def wilcoxon_holm(
    groups: Mapping[str, ArrayLike],
    pairs: Sequence[tuple[str, str]],
    n_resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> list[PairedComparison]:
    """Pre-declared paired comparisons: Wilcoxon signed-rank (Wilcoxon 1945) per pair, Holm-corrected.

    For each ``(a, b)``, over the participants with both values: the two-sided signed-rank p of the
    differences ``a − b`` (exact null distribution for n <= 50, else the normal approximation), its Holm
    (1979) adjustment across ``pairs``, the mean difference and its paired bootstrap 95 % CI.

    Zero differences use Wilcoxon's "zsplit" rule: they stay in the ranking and their ranks are split
    equally between the positive and negative sums, so a participant with no difference counts as
    evidence of no difference and n stays the number of participants. With zeros or tied magnitudes
    scipy's exact p is conservative (the statistic is rounded away from the tail).

    Returns one dict per pair with keys ``a, b, wilcoxon_p, wilcoxon_p_holm, diff_mean, ci95, n``.
    """
    rows: list[PairedComparison] = []
    raw: list[float] = []
    for a, b in pairs:
        x = _paired(groups, [a, b])
        d = x[:, 0] - x[:, 1]
        p = _signed_rank_p(d)
        raw.append(p)
        rows.append(
            {
                "a": a,
                "b": b,
                "wilcoxon_p": p,
                "wilcoxon_p_holm": math.nan,
                "diff_mean": float(d.mean()) if d.size else math.nan,
                "ci95": bootstrap_mean_ci(d, n_resamples, seed),
                "n": int(d.size),
            }
        )
    for row, p_adj in zip(rows, holm(raw), strict=True):
        row["wilcoxon_p_holm"] = float(p_adj)
    return rows

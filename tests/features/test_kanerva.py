"""Selective Kanerva coding against brute-force full-sort nearest neighbours (paper Algorithm 1)."""

from __future__ import annotations

import numpy as np
import pytest

from exo_daemon.config import SKCConfig
from exo_daemon.features import SelectiveKanervaCoder, brute_force_active


def test_equals_brute_force_full_sort_on_the_papers_configuration() -> None:
    coder = SelectiveKanervaCoder(30, SKCConfig())
    rng = np.random.default_rng(7)
    states = np.vstack([rng.random((150, 30)), rng.choice([0.0, 1.0], size=(10, 30))])  # corners too
    for s in states:
        np.testing.assert_array_equal(coder.active(s), brute_force_active(coder.prototypes, s, coder.levels))


def test_ties_are_broken_by_lower_prototype_index() -> None:
    coder = SelectiveKanervaCoder(3, SKCConfig(prototypes=40, active=(10, 4, 2), seed=3))
    coder.prototypes[20:] = coder.prototypes[:20]  # every prototype has an exact twin
    coder._sq_norms = np.einsum("ij,ij->i", coder.prototypes, coder.prototypes)
    rng = np.random.default_rng(0)
    for s in rng.random((30, 3)):
        got = coder.active(s)
        np.testing.assert_array_equal(got, brute_force_active(coder.prototypes, s, coder.levels))
        # of each tied pair only the lower index (< 20) can be chosen while its twin is outside the set
        level0 = got[:10]
        assert all(i < 20 or (i - 20) in level0 for i in level0)


def test_levels_nest_and_are_offset_by_level_times_k() -> None:
    cfg = SKCConfig()
    coder = SelectiveKanervaCoder(30, cfg)
    s = np.random.default_rng(1).random(30)
    a = coder.active(s)
    assert a.shape == (625,) and coder.n_features == 15000 and coder.n_active == 625
    l0, l1, l2 = a[:500], a[500:600] - cfg.prototypes, a[600:] - 2 * cfg.prototypes
    assert set(l2) <= set(l1) <= set(l0)
    assert l0.min() >= 0 and l0.max() < 5000 and l1.min() >= 0 and l2.max() < 5000
    assert len(set(a)) == 625  # the binary vector has exactly 625 ones
    # the 25 finest are the 25 nearest
    d = ((coder.prototypes - s) ** 2).sum(axis=1)
    assert set(l2) == set(np.argsort(d)[:25])


def test_prototypes_are_reproducible_from_the_seed_and_uniform_in_the_cube() -> None:
    a = SelectiveKanervaCoder(30, SKCConfig(seed=5)).prototypes
    b = SelectiveKanervaCoder(30, SKCConfig(seed=5)).prototypes
    c = SelectiveKanervaCoder(30, SKCConfig(seed=6)).prototypes
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.min() >= 0.0 and a.max() < 1.0
    assert abs(a.mean() - 0.5) < 0.01  # uniform: mean 0.5, sd of the mean ≈ 0.29/sqrt(150000)


@pytest.mark.parametrize("levels", [(1,), (7, 3), (50, 20, 5, 1)])
def test_other_level_layouts(levels: tuple[int, ...]) -> None:
    coder = SelectiveKanervaCoder(4, SKCConfig(prototypes=60, active=levels, seed=2))
    for s in np.random.default_rng(3).random((20, 4)):
        np.testing.assert_array_equal(coder.active(s), brute_force_active(coder.prototypes, s, levels))


def test_nearest_is_ordered_by_distance_then_index_as_a_full_sort() -> None:
    """``nearest`` promises (exact distance, index) order over all c_1, not only each level's set."""
    rng = np.random.default_rng(11)
    paper = SelectiveKanervaCoder(30, SKCConfig())
    twins = SelectiveKanervaCoder(3, SKCConfig(prototypes=40, active=(10, 4, 2), seed=3))
    twins.prototypes[20:] = twins.prototypes[:20]  # exact ties inside the levels, not only at boundaries
    twins._sq_norms = np.einsum("ij,ij->i", twins.prototypes, twins.prototypes)
    for coder, states in ((paper, rng.random((60, 30))), (twins, rng.random((30, 3)))):
        for s in states:
            d = np.einsum("ij,ij->i", coder.prototypes - s, coder.prototypes - s)
            full = np.lexsort((np.arange(coder.n_prototypes), d))[: coder.levels[0]]
            np.testing.assert_array_equal(coder.nearest(s), full)

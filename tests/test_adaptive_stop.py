"""The stop rules of the adaptive grouping (multiscale.coupling.adaptive, "Stopping the splits") on
synthetic strain histories: 10 points H_p(k) = k e0 + c k^2 a_p e1 (a common compression e0 and a shear
e1 that grows quadratically, a_p = p/9), whose relative spread about a group's mean path grows by
about 0.479 c per step (|a_p - mean| <= 0.5, |e1|/|e0| = 1/1.044)."""
import numpy as np
import pytest

from multiscale.coupling.adaptive import AdaptiveGrouping

E0 = np.array([-1.0, 0.3, 0.0, 0.0, 0.0, 0.0]) * 1e-3
E1 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]) * 1e-3
A = np.arange(10) / 9.0


def history(c, steps):
    return [k * E0[None] + c * k * k * A[:, None] * E1[None] for k in range(1, steps + 1)]


def run(grouping, hist):
    counts = []
    for H in hist:
        grouping.regroup(H)
        counts.append(grouping.n_groups)
    return counts


def test_slow_growth_is_held_and_fast_growth_splits_as_before():
    """tolerance 0.05, split_growth 0.5 (split only while the spread grows by more than 0.025 per step):
    * slow (c = 0.0209: the spread grows ~0.01 per step, to ~0.2 = 4 x the tolerance in 20 steps): the
      plain rule splits again and again, the stop rule never splits and records the deviation it left
      (closed form: 0.186, 3.7 x the tolerance);
    * fast (c = 0.25: 0.12 per step): at the first step both split identically (the same groups)."""
    tol = 0.05
    slow = history(0.0209, 20)
    plain = run(AdaptiveGrouping(10, tol), slow)
    ruled_g = AdaptiveGrouping(10, tol, split_growth=0.5)
    ruled = run(ruled_g, slow)
    assert plain[-1] >= 4 and plain == sorted(plain)           # the plain rule goes on splitting
    assert ruled == [1] * 20                                   # the stop rule holds the group
    assert ruled_g.last["held_by_growth"] >= 1 and ruled_g.last["splits_made"] == 0
    # one group from the start: its path is the mean history, so the deviation is c k^2 max|a_p - 1/2| |e1| / S
    S = np.linalg.norm(slow[-1], axis=1).max()
    assert tol < ruled_g.last["max_deviation"] == pytest.approx(0.0209 * 400 * 0.5 * 1e-3 / S, rel=1e-9)
    fast = history(0.25, 1)
    a, b = AdaptiveGrouping(10, tol), AdaptiveGrouping(10, tol, split_growth=0.5)
    a.regroup(fast[0])
    b.regroup(fast[0])
    assert a.n_groups > 1 and [list(g) for g in a.groups] == [list(g) for g in b.groups]


def test_budget_splits_the_worst_fitting_first_and_stops_there():
    """max_cells = 3 on histories the plain rule splits into more groups: never more than 3 groups; the
    two new clusters at the first split hold the points farthest from the group mean (a_p = 0 and 1);
    the held splits are counted; a budget the plain rule never reaches gives the plain groups exactly."""
    tol = 0.05
    hist = history(0.25, 6)
    plain_g = AdaptiveGrouping(10, tol)
    plain = run(plain_g, hist)
    assert plain[-1] > 3
    g = AdaptiveGrouping(10, tol, max_cells=3)
    first = True
    for H in hist:
        g.regroup(H)
        assert g.n_groups <= 3
        if first and g.n_groups > 1:
            new = np.concatenate(g.groups[1:])
            assert 0 in new and 9 in new, g.groups               # the extremes split first
            assert g.last["held_by_budget"] == g.last["splits_wanted"] - g.last["splits_made"]
            first = False
    assert g.n_groups == 3 and g.last["splits_made"] == 0
    assert g.last["max_deviation"] > tol                        # what the budget costs, recorded
    big = AdaptiveGrouping(10, tol, max_cells=plain[-1])
    run(big, hist)
    assert [list(x) for x in big.groups] == [list(x) for x in plain_g.groups]


def test_stop_rules_snapshot_and_bad_values():
    g = AdaptiveGrouping(10, 0.05, max_cells=4, split_growth=0.5)
    for H in history(0.25, 3):
        g.regroup(H)
    h = AdaptiveGrouping.from_state(g.state())
    assert (h.max_cells, h.split_growth) == (4, 0.5)
    assert np.array_equal(h.spread, g.spread) and np.array_equal(h.labels(), g.labels())
    H = history(0.25, 4)[-1]
    g.regroup(H)
    h.regroup(H)
    assert np.array_equal(h.labels(), g.labels())
    with pytest.raises(ValueError, match="max_cells"):
        AdaptiveGrouping(3, 0.05, max_cells=0)
    with pytest.raises(ValueError, match="split_growth"):
        AdaptiveGrouping(3, 0.05, split_growth=-1.0)

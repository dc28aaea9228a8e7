"""Adaptive grouping of quadrature points onto DEM cells (mapping ``"adaptive"``): pure numpy, no DEM.

Points whose strain histories stay close share one cell; a point whose history leaves its group's gets
a cell of its own, cloned from the group cell's committed state, so no history is lost.

Definitions (strains tension positive, Mandel 6-vectors; all norms are the Mandel norm, which is the
Frobenius norm of the strain tensor):

* ``H_p(k)``: the accumulated strain of point p at step k (its converged strain; the FE strain starts
  at 0, so this is the strain since the start of the run);
* ``R_g(k)``: the *path of group g's cell*: the sum over steps of the mean strain increment of the
  group's members that the cell was advanced with (:class:`multiscale.coupling.law.DEMCellLaw` drives a
  cell with the mean increment of its points). A cell cloned at step k starts from its parent's
  ``R(k-1)``;
* the scale ``S(k) = max_q |H_q(k)|`` over all points of the region (the region's largest accumulated
  strain);
* the *deviation* of a member p of g: ``delta_p(k) = |H_p(k) - R_g(k)| / S(k)``.

**The tolerance** (``tolerance`` in ``[material.REGION.dem]``, the single knob) is the largest
deviation allowed: a point stays in its group while ``delta_p(k) <= tolerance`` at every step. It is
relative to the region's current largest strain, so one value means the same at any load level and
any specimen size: 0.05 lets a cell stand for points whose strain histories differ by up to 5 % of the
largest strain in the region. Deviations below ``ROUND_OFF`` (1e-12, the level at which the cell
increments are quantised) count as zero, so points with the same history up to floating-point
round-off always share a cell. ``tolerance = 0`` therefore gives one cell per distinct history (the
results of mapping ``"gauss"``), a huge tolerance (>= 2, the largest possible deviation of a group mean)
one cell for the whole region (mapping ``"region"``).

When the decision is taken: after each converged load step and *before* the cells are advanced with
that step's increments. With the new strains known, each group's prospective path
``R_g(k) = R_g(k-1) + mean(dH)`` over the points that stay is computed; points beyond the tolerance
leave (repeated until the remaining set is consistent, since the mean depends on who stays), and the
points that leave are clustered among themselves by the same rule (greedy: a seed, the points within
the tolerance of the seed's path, shrunk until all fit the mean of the cluster). Every new cluster
gets a clone of the group cell's committed state at step k-1, then all cells are advanced with the
mean increments of their (new) members. A cell with a single point follows that point exactly and is
never split again. Groups never merge: a DEM cell's history (its packing and contact network) cannot
be merged with another's, and a point whose history came back close to another group's would still
carry the deviation of its own cell's past.

Accuracy of a clone: a point that leaves at step k carries the deviation it had at k-1, at most
``tolerance * S(k-1)``, into its new cell for ever; the tolerance bounds the history error of every
cell's points at every step.

**Stopping the splits** (issue 15: on the small band, tolerance 0.05 went on from 4 cells to 12 and the
late splits, at the drop, cost the most while the reference itself repeats only to ~1 %). Two rules,
each off by default (the grouping above is then unchanged, bit for bit), keys of
``[material.REGION.dem]``:

* ``max_cells = N``: a budget of cells for the region. The wanted new clusters of a step are ranked
  by how badly they fit their group kept whole (their worst member's deviation from the group's
  prospective path), worst first, and only as many are made as the budget has room for; the others
  stay in their group. Once the region has N cells it never splits again.
* ``split_growth = r``: a group splits only while its spread grows faster than the tolerance: its
  spread ``sigma_g(k) = max_p |H_p(k) - R_g(k)| / S(k)`` (the group kept whole) must exceed the spread
  it had after the previous step by more than ``r * tolerance``. A group whose members left the
  tolerance slowly (differences that grow no faster than the region's strain, e.g. round-off-sized
  history differences amplified by a drop, or a steady gradient) keeps one cell; the deviation it then
  carries is recorded (``last["max_deviation"]``, the cell log's ``max_deviation``).

With a rule active the tolerance no longer bounds every point's deviation: ``max_deviation`` says by how
much it was exceeded.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROUND_OFF = 1e-12   # relative deviations below this are round-off (the cells' increment quantisation)


@dataclass
class Split:
    """Group ``child`` (new) took ``points`` out of group ``parent`` at a step; its cell is a clone of
    the parent cell's committed state."""

    parent: int
    child: int
    points: np.ndarray


def _norms(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("ij,ij->i", a, a))


def cluster(X: np.ndarray, dH: np.ndarray, thr: float) -> list[np.ndarray]:
    """Partition the members of one group for the coming step.

    ``X[i] = H_i(k) - R(k-1)`` (the member's new accumulated strain relative to the group cell's path
    before the step) and ``dH[i]`` its strain increment of the step, both (m, 6); ``thr`` the absolute
    allowed deviation. A cluster c, driven with ``mean(dH[c])``, fits when every member has
    ``|X[i] - mean(dH[c])| <= thr``. Returns index arrays (sorted, into 0..m-1) covering every member
    once; the first is the cluster that keeps the group's cell (the whole group when it fits).
    """
    X, dH = np.asarray(X, float), np.asarray(dH, float)
    m = X.shape[0]
    remaining = np.arange(m)
    out: list[np.ndarray] = []
    while remaining.size:
        mean = dH[remaining].mean(axis=0)
        dev = _norms(X[remaining] - mean)
        if np.all(dev <= thr):
            out.append(remaining)
            break
        seed = int(remaining[int(np.argmin(dev))])     # the point nearest the remaining points' mean path
        members = remaining[_norms(X[remaining] - dH[seed]) <= thr]
        if seed not in members:
            members = np.union1d(members, [seed])
        while members.size > 1:
            d = _norms(X[members] - dH[members].mean(axis=0))
            bad = d > thr
            if not bad.any():
                break
            is_seed = members == seed
            if bad[~is_seed].any():
                members = members[~bad | is_seed]
            else:   # only the seed is off the mean: drop the member farthest from the seed's own path
                far = _norms(X[members] - dH[seed])
                far[is_seed] = -1.0
                members = np.delete(members, int(np.argmax(far)))
        out.append(np.sort(members))
        remaining = np.setdiff1d(remaining, members, assume_unique=True)
    return out


class AdaptiveGrouping:
    """Groups of ``n_points`` points (indices 0..n-1), all in one group at the start.

    Call :meth:`regroup` once per converged step with the points' accumulated strains (n, 6); it
    returns the splits of that step (new groups are appended, so group indices never change) and
    advances every group's cell path with the mean increment of its members.
    """

    def __init__(self, n_points: int, tolerance: float, max_cells: int | None = None,
                 split_growth: float | None = None):
        tolerance = float(tolerance)
        if not np.isfinite(tolerance) or tolerance < 0:
            raise ValueError(f"adaptive tolerance must be a finite number >= 0, got {tolerance!r}")
        if max_cells is not None and int(max_cells) < 1:
            raise ValueError(f"adaptive max_cells must be a positive integer, got {max_cells!r}")
        if split_growth is not None and (not np.isfinite(split_growth) or split_growth < 0):
            raise ValueError(f"adaptive split_growth must be a finite number >= 0, got {split_growth!r}")
        self.n, self.tolerance = int(n_points), tolerance
        self.max_cells = None if max_cells is None else int(max_cells)
        self.split_growth = None if split_growth is None else float(split_growth)
        self.groups: list[np.ndarray] = [np.arange(self.n)] if self.n else []
        self.path = np.zeros((len(self.groups), 6))     # R_g: accumulated strain each cell has followed
        self.prev = np.zeros((self.n, 6))               # H at the last step
        self.spread = np.zeros(len(self.groups))        # each group's largest deviation after the last step
        self.steps = 0
        self.last: dict = {}                            # what the stop rules did in the last step

    @property
    def n_groups(self) -> int:
        return len(self.groups)

    def labels(self) -> np.ndarray:
        """Group index of every point (n,)."""
        lab = np.empty(self.n, int)
        for i, g in enumerate(self.groups):
            lab[g] = i
        return lab

    def deviations(self, strain=None) -> np.ndarray:
        """delta_p of every point against its group's current path (after the last :meth:`regroup`)."""
        H = self.prev if strain is None else np.asarray(strain, float)
        S = float(_norms(H).max()) if self.n else 0.0
        d = _norms(H - self.path[self.labels()])
        return d / S if S > 0 else np.where(d > 0, np.inf, 0.0)

    def regroup(self, strain) -> list[Split]:
        """Split groups for the step whose converged accumulated strains are ``strain`` (n, 6).

        The stop rules (both off by default; see "Stopping the splits" in the module text) may hold a
        group together although some of its points are beyond the tolerance; ``last`` records how many
        splits were wanted, made and held back by each rule, and the largest deviation left."""
        H = np.asarray(strain, float)
        if H.shape != (self.n, 6):
            raise ValueError(f"adaptive grouping of {self.n} points needs strains of shape ({self.n}, 6), "
                             f"got {H.shape}")
        dH = H - self.prev
        S = float(_norms(H).max()) if self.n else 0.0
        thr = max(self.tolerance, ROUND_OFF) * S
        cand = []            # (score, group, part index, parts) of every wanted new cluster
        held_growth = 0
        parts_of = {}
        for i in range(len(self.groups)):        # only the groups that existed before this step
            g = self.groups[i]
            if g.size < 2:
                continue
            X = H[g] - self.path[i]
            parts = cluster(X, dH[g], thr)
            if len(parts) == 1:
                continue
            if self.split_growth is not None:
                # the group's spread if it stayed whole, against its spread after the last step
                whole = float(_norms(X - dH[g].mean(axis=0)).max()) / S if S > 0 else 0.0
                if whole - self.spread[i] <= self.split_growth * self.tolerance:
                    held_growth += len(parts) - 1
                    continue
            parts_of[i] = parts
            mean_all = dH[g].mean(axis=0)
            for j, part in enumerate(parts[1:], start=1):
                # how badly the cluster fits the group kept whole: its worst member's deviation
                score = float(_norms(X[part] - mean_all).max())
                cand.append((score, i, j))
        wanted = len(cand) + held_growth
        cand.sort(key=lambda c: (-c[0], c[1], c[2]))
        room = len(cand) if self.max_cells is None else max(0, self.max_cells - len(self.groups))
        accepted = {(i, j) for _, i, j in cand[:room]}
        held_budget = len(cand) - min(room, len(cand))
        splits: list[Split] = []
        for i in sorted(parts_of):
            parts = parts_of[i]
            g = self.groups[i]
            keep = [parts[0]] + [p for j, p in enumerate(parts[1:], start=1) if (i, j) not in accepted]
            self.groups[i] = g[np.sort(np.concatenate(keep))]
            for j, part in enumerate(parts[1:], start=1):
                if (i, j) not in accepted:
                    continue
                k = len(self.groups)
                self.groups.append(g[part])
                self.path = np.vstack([self.path, self.path[i]])
                splits.append(Split(parent=i, child=k, points=g[part]))
        for i, g in enumerate(self.groups):
            self.path[i] = self.path[i] + dH[g].mean(axis=0)
        dev = _norms(H - self.path[self.labels()]) / S if S > 0 else np.zeros(self.n)
        self.spread = np.array([float(dev[g].max()) if g.size else 0.0 for g in self.groups])
        self.prev = H.copy()
        self.steps += 1
        self.last = {"splits_wanted": wanted, "splits_made": len(splits), "held_by_growth": held_growth,
                     "held_by_budget": held_budget, "max_deviation": float(dev.max()) if dev.size else 0.0}
        return splits

    # -- snapshot ------------------------------------------------------------------------------------
    def state(self) -> dict:
        """Arrays that restore this grouping exactly (:meth:`from_state`)."""
        return {"labels": self.labels(), "path": self.path.copy(), "prev": self.prev.copy(),
                "tolerance": np.array(self.tolerance), "steps": np.array(self.steps),
                "spread": self.spread.copy(),
                "max_cells": np.array(-1 if self.max_cells is None else self.max_cells),
                "split_growth": np.array(np.nan if self.split_growth is None else self.split_growth)}

    @classmethod
    def from_state(cls, st: dict) -> "AdaptiveGrouping":
        lab = np.asarray(st["labels"], int)
        mc = int(st["max_cells"]) if "max_cells" in st else -1
        sg = float(st["split_growth"]) if "split_growth" in st else np.nan
        g = cls(lab.size, float(st["tolerance"]), None if mc < 0 else mc, None if np.isnan(sg) else sg)
        path = np.asarray(st["path"], float)
        g.groups = [np.nonzero(lab == i)[0] for i in range(path.shape[0])]
        g.path, g.prev, g.steps = path.copy(), np.asarray(st["prev"], float).copy(), int(st["steps"])
        g.spread = (np.asarray(st["spread"], float).copy() if "spread" in st else np.zeros(path.shape[0]))
        return g

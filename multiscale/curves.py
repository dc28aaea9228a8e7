"""Distances between two sampled curves (load curves of two runs, a run against its DNS): pure numpy.

:func:`max_difference` is the one comparison: the records of one curve (or of both) against the other
interpolated linearly there, as the largest absolute difference, optionally over a scale or over the
reference at each abscissa. :func:`compare_curves` applies it to two band runs' histories (the cut at the
common axial strain, the choice of abscissa); :func:`multiscale.coupling.triaxial.compare` to a coupled
triaxial history against its DNS. Unit-free: the differences carry the units of the ordinates, divided
by ``scale`` if given.
"""
from __future__ import annotations

import numpy as np


def max_difference(x_ref, y_ref, x, y, *, both_ways: bool = False, scale: float | None = None,
                   relative_to_point: bool = False) -> float:
    """Largest ``|y - y_ref(x)|`` over the records ``(x, y)``, ``y_ref`` interpolated linearly in
    ``x_ref`` (increasing; held constant beyond its ends). ``both_ways``: the records of the reference
    too, against ``y(x_ref)``, so a feature of either curve is counted in full. ``relative_to_point``:
    every difference over ``|y_ref|`` at its abscissa; ``scale``: all over ``scale`` (e.g. the
    reference's peak)."""
    xa, ya, xb, yb = (np.asarray(v, float) for v in (x_ref, y_ref, x, y))
    if both_ways:
        at = np.concatenate([xa, xb])
        d = np.abs(np.concatenate([np.interp(xa, xb, yb) - ya, yb - np.interp(xb, xa, ya)]))
    else:
        at = xb
        d = np.abs(yb - np.interp(xb, xa, ya))
    if relative_to_point:
        d = d / np.abs(np.interp(at, xa, ya))
    if scale is not None:
        d = d / scale
    return float(np.max(d))


def _increasing(x) -> bool:
    return x.size > 1 and np.all(np.isfinite(x)) and np.all(np.diff(x) > 0)


def _cut(h, key, a_end):
    """``key`` and the stress ratio of history ``h`` up to the axial strain ``a_end``: the records up to
    the last one not beyond it (1e-4 relative: the same end; under path following the axial strain goes
    back and forth around a snap-back, so a run may pass the end and come back), and the state where it
    passes the end for the last time, interpolated linearly in axial strain."""
    e, x, r = (np.asarray(h[k], float) for k in ("axial_strain", key, "stress_ratio"))
    inside = np.nonzero(e <= a_end * (1 + 1e-4))[0]
    i = int(inside[-1]) if inside.size else 0
    if i == e.size - 1:
        return x, r
    x, r = x[:i + 2].copy(), r[:i + 2].copy()
    if e[i] < a_end * (1 - 1e-12):
        w = (a_end - e[i]) / (e[i + 1] - e[i])
        x[i + 1], r[i + 1] = x[i] + w * (x[i + 1] - x[i]), r[i] + w * (r[i + 1] - r[i])
        return x, r
    return x[:i + 1], r[:i + 1]


def compare_curves(ref: dict, other: dict, along: str | None = None, *, relative_to: str = "point",
                   upto: float | None = None) -> dict:
    """Largest difference of the global stress ratio (``stress_ratio``) of two band runs.

    Both runs are cut at the axial strain both reached (a run that stopped early: at its stop; the other one
    interpolated linearly in axial strain to exactly there) and compared
    along ``along``: ``"band_slip"`` or ``"axial_strain"``, which must increase strictly in both; by default
    the slip when it does in both (a path-following run: the axial strain is not monotone across a
    snap-back), else the axial strain. **Every record of both runs** is compared with the other run
    interpolated linearly there (:func:`max_difference` ``both_ways``); beyond the end of the shorter curve
    its last value is held, so a drop that one run shows by the common end and the other not yet is counted
    in full (comparing over the common range only would leave it out). ``upto`` cuts both along ``along``
    (e.g. the reference's peak; records within 1e-4 relative beyond it count as at it).

    ``relative_to``: ``"point"``, each difference over |stress_ratio| of ``ref`` at that abscissa;
    ``"peak"``, all over the largest stress ratio of ``ref``. Returns ``max_relative_difference``,
    ``compared_along``, ``common_axial_strain`` (where both were cut), ``coverage`` (the abscissa ``other``
    reached there over ``ref``'s, at most 1) and ``compared_up_to`` (the larger of the two ends).
    """
    if relative_to not in ("point", "peak"):
        raise ValueError(f"compare_curves: relative_to must be 'point' or 'peak', got {relative_to!r}")
    a_end = min(float(np.asarray(ref["axial_strain"], float)[-1]), float(np.asarray(other["axial_strain"], float)[-1]))
    keys = [along] if along is not None else ["band_slip", "axial_strain"]
    for key in keys:
        if key not in ref or key not in other:
            continue
        (xa, ra), (xb, rb) = _cut(ref, key, a_end), _cut(other, key, a_end)
        if not (_increasing(xa) and _increasing(xb)):
            continue
        coverage = float(min(1.0, xb[-1] / xa[-1])) if xa[-1] != 0 else 1.0
        if upto is not None:
            # 1e-4 relative, as the common end (_cut): a record of a run whose increments are scaled by
            # 1 + 1e-6 (a reference ensemble's member) at the same nominal step is the same point, not beyond
            ka, kb = xa <= upto * (1 + 1e-4 * np.sign(upto)), xb <= upto * (1 + 1e-4 * np.sign(upto))
            xa, ra, xb, rb = xa[ka], ra[ka], xb[kb], rb[kb]
        peak = float(np.max(np.abs(np.asarray(ref["stress_ratio"], float)))) if relative_to == "peak" else None
        d = max_difference(xa, ra, xb, rb, both_ways=True, scale=peak, relative_to_point=relative_to == "point")
        return {"max_relative_difference": d, "compared_along": key,
                "compared_up_to": float(max(xa[-1], xb[-1])), "common_axial_strain": a_end, "coverage": coverage}
    raise ValueError(f"compare_curves: {' nor '.join(keys)} does not increase strictly in both runs")

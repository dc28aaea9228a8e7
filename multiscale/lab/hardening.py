"""A Drucker-Prager hardening law fitted to one element test (a DEM DNS or a lab test with principal data).

:func:`fit_dp_hardening` is what a user calibrating a hardening law on one test would do: piecewise-linear
tables of the friction eta and the plastic dilatancy beta against the deviatoric strain eps_s, averaged over
bins of the strain. Used by the benchmarks that compare the coupled runs with a fitted phenomenological
baseline (``benchmarks/study_speed_accuracy.py``, ``benchmarks/band_fit.py``).

SI units, tension positive; strains logarithmic principal, stresses principal [Pa].
"""
from __future__ import annotations

import numpy as np

from ..dem import measures as M
from ..parameters import TableLaw


def fit_dp_hardening(dns, K, G, knots=0.005):
    """Piecewise-linear DP hardening law fitted to a DNS: friction (eta of the DNS) and plastic dilatancy
    (the DNS's d eps_v / d eps_s with the elastic part removed with K, G [Pa]; the total ratio where the
    plastic shear is below half the shear) against the deviatoric strain eps_s, averaged over bins of
    width ``knots``.

    ``dns``: columns ``eps_s``, ``mu`` (the DP friction q/p), ``eps_xx``, ``eps_yy``, ``eps_zz`` (accumulated
    principal log strains) and ``sig_xx``, ``sig_yy``, ``sig_zz`` [Pa], one row per record. Returns
    ``(law, fit)``: the :class:`multiscale.parameters.TableLaw` against eps_s and the tables
    ``{"eps_s", "friction", "dilatancy"}`` (lists). The dilatancy is capped at the friction (DP rejects more).
    """
    es = np.asarray(dns["eps_s"])
    deps = np.stack([np.diff(dns[f"eps_{a}"]) for a in ("xx", "yy", "zz")], 1)
    dsig = np.stack([np.diff(dns[f"sig_{a}"]) for a in ("xx", "yy", "zz")], 1)
    inc = np.array([M.plastic_increments(de, np.diag(ds), K, G)[:2] + M.vol_dev(de) for de, ds in zip(deps, dsig)])
    mid = 0.5 * (es[1:] + es[:-1])
    mu_rows = np.asarray(dns["mu"])[1:]
    edges = np.arange(0.0, es.max() + knots, knots)
    x, mu, be = [0.0], [float(dns["mu"][0])], []
    for a, b in zip(edges[:-1], edges[1:]):
        m = (mid >= a) & (mid < b)
        if m.sum():
            x.append(float(np.mean(mid[m])))
            mu.append(float(np.mean(mu_rows[m])))
            # ratio of sums over the bin; where the plastic shear is under half the shear, the
            # elastic split is ill-conditioned (it gave beta > friction here): the total ratio
            ev_p, es_p, ev, es_ = (float(np.sum(inc[m, j])) for j in range(4))
            be.append(ev_p / es_p if es_p >= 0.5 * es_ else ev / es_)
    be = [be[0]] + be
    be = np.minimum(np.array(be), np.array(mu))      # DP rejects dilatancy above friction
    return TableLaw(np.array(x), be, np.array(mu), measure="eps_s"), {"eps_s": x, "friction": mu, "dilatancy": list(be)}

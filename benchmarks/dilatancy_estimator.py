"""Error and spread of a probe's plastic dilatancy against probe size and modulus error (issue 16, section 2).

A Drucker-Prager point stands in for the DEM cell, under the probe's boundary conditions (lateral stresses
x, y held, axial strain z imposed; the probe of :class:`multiscale.coupling.law.DEMCellLaw`): its beta is
known exactly, so the error of every estimator is measured against the truth. The stand-in's elasticity is
Hertzian, ``K, G = K0, G0 (p/p0)^(1/3)`` (updated every sub-step), as the moduli of a packing of Hertz
spheres; K0, G0 are those of the DEM demo's consolidated cell (``[elastic] K = 3.524e6 Pa, G = 4.915e6 Pa``
at 100 kPa, demos/dem_triaxial_multiscale.toml).

Measured quantities (printed, and ``--out`` CSV + PNG):

1. the issue's cases: beta with moduli off by a factor, for a mostly elastic probe and one that crosses
   yield far enough (fixed moduli, as the estimator of the consolidated cell);
2. error of beta against the probe size (the plastic fraction grows with it) and the modulus error, for
   four estimators: ``fixed`` (K0, G0, the consolidated cell's, with the ``min_plastic_fraction = 0.1``
   gate: the former default), ``hertz`` (moduli scaled to the probe's pressure, same gate),
   ``robust_hertz`` (hertz moduli, accepted only when the half range of beta over the modulus uncertainty
   is within the tolerance) and ``robust_unloading`` (the compliance of three unloading probes of the
   state, as ``moduli = "unloading"`` measures it on a DEM cell, same acceptance; the default;
   :mod:`multiscale.coupling.dilatancy_estimate`); the modulus error scales the nominal moduli (for
   ``robust_unloading``: the measured stiffness); a rejected probe keeps the cell's last value and is
   charted as not accepted;
3. the spread (std) of beta under measurement noise on the stresses (``--noise`` x p, Gaussian, 200 draws).

Run: .venv/bin/python benchmarks/dilatancy_estimator.py --out docs/figures
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


from multiscale.constitutive.drucker_prager import DruckerPrager  # noqa: E402
from multiscale.constitutive.elasticity import Elasticity  # noqa: E402
from multiscale.coupling.dilatancy_estimate import accept, estimate, path_moduli  # noqa: E402
from multiscale.coupling.upscaling import measurable  # noqa: E402
from multiscale.dem.measures import plastic_increments  # noqa: E402

K0, G0, P0 = 3.524e6, 4.915e6, 1e5
ETA, BETA = 0.9, 0.2


def dp_probe(stress0, de_axial, eta=ETA, beta=BETA, K0=K0, G0=G0, p0=P0, exponent=1.0 / 3.0, substeps=50):
    """Drive a DP point (friction eta, dilatancy beta; K, G = K0, G0 (p/p0)^exponent per sub-step,
    exponent 0: linear elasticity) from principal stress ``stress0`` (3,) [Pa, tension positive, x = y]
    by an axial strain increment ``de_axial`` (< 0: compression) with sigma_xx, sigma_yy held.
    Returns (deps (3,), dsigma (3, 3), stress (3, 3)) as a probe record has them."""
    s = np.zeros((1, 6))
    s[0, :3] = stress0
    deps = np.zeros(3)
    lat = 0.0
    for _ in range(substeps):
        p = -s[0, :3].mean()
        f = (p / p0) ** exponent
        el = Elasticity.from_bulk_shear(K0 * f, G0 * f)
        m = DruckerPrager(el.E, el.nu, allow_dilatancy_above_friction=True)
        dz = de_axial / substeps
        for _it in range(30):
            d = np.array([[lat, lat, dz, 0, 0, 0]])
            up = m.integrate(s, d, np.array([eta]), np.array([beta]))
            r = up.stress[0, 0] - stress0[0]
            if abs(r) < 1e-9 * p0:
                break
            C = up.tangent[0]
            lat -= r / (C[0, 0] + C[0, 1])
        s = up.stress
        deps += d[0, :3]
    return deps, np.diag(s[0, :3] - np.asarray(stress0, float)), np.diag(s[0, :3])


def start_state(ratio_of_yield=0.9, p_lat=P0, eta=ETA):
    """Principal stress (3,) with sigma_xx = sigma_yy = -p_lat and q = ratio_of_yield x the yield q."""
    qy = 3 * eta * p_lat / (3 - eta)
    q = ratio_of_yield * qy
    return np.array([-p_lat, -p_lat, -p_lat - q])


def fixed_beta(rec, factor=1.0):
    evp, esp, es = plastic_increments(rec[0], rec[1], K0 * factor, G0 * factor)
    return evp / esp, esp / es


ESTIMATORS = ("fixed", "hertz", "robust_hertz", "robust_unloading")


def unloading_compliance(stress_diag, exponent=1.0 / 3.0):
    """Compliance (3, 3) of the stand-in at a state from three elastic unloading probes (its elasticity
    K0, G0 (p/p0)^exponent: an unloading probe of a DP point is elastic)."""
    from multiscale.coupling.dilatancy_estimate import compliance_from_probes, unloading_probe
    f = (-np.mean(stress_diag) / P0) ** exponent
    el = Elasticity.from_bulk_shear(K0 * f, G0 * f)
    C = (el.K - 2 * el.G / 3) * np.ones((3, 3)) + 2 * el.G * np.eye(3)
    probes = [unloading_probe(np.diag(stress_diag), 1e-5, k) for k in range(3)]
    return compliance_from_probes(probes, [np.diag(C @ d) for d in probes])


def estimate_beta(rec, kind, err, stress0, delta, tolerance, rng=None, noise=0.0):
    """(beta, accepted) of one probe record by estimator ``kind`` with nominal moduli K0, G0 x (1 + err);
    ``noise``: std of Gaussian noise added to each diagonal stress increment, x the probe's pressure."""
    deps, ds, st = rec
    if noise > 0:
        ds = ds + np.diag(rng.normal(0.0, noise * P0, 3))
    Kn, Gn = K0 * (1 + err), G0 * (1 + err)
    if kind == "robust_unloading":
        # measured at the probe's end state (the cell's new committed state); err: its measurement error
        S = unloading_compliance(np.diag(st)) / (1 + err)
        e = estimate(deps, ds, None, None, delta, compliance=S)
        return e.beta, accept(e, tolerance)
    if kind == "fixed":
        K, G = Kn, Gn
    else:
        K, G = path_moduli(Kn, Gn, P0, np.diag(stress0), np.diag(stress0) + ds, "hertz")
    evp, esp, es = plastic_increments(deps, ds, K, G)
    b = evp / esp if esp > 0 else np.nan
    if kind == "robust_hertz":
        ok = accept(estimate(deps, ds, K, G, delta), tolerance)
    else:
        ok = measurable(esp, es, 0.1)
    return b, ok


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="folder for dilatancy_estimator.csv/.png")
    ap.add_argument("--noise", type=float, default=1e-3, help="std of the stress noise / p0")
    ap.add_argument("--delta", type=float, default=0.1, help="modulus uncertainty of the robust estimator")
    ap.add_argument("--tolerance", type=float, default=0.05, help="beta half-range tolerance")
    ap.add_argument("--draws", type=int, default=200)
    a = ap.parse_args(argv)
    print(f"DP stand-in: eta {ETA}, beta {BETA}, K0 {K0:.4g} Pa, G0 {G0:.4g} Pa at p0 {P0:g} Pa")

    print("\n1. the issue's cases: linear elasticity, moduli x factor (fixed, as today), start at 0.9 x yield q")
    print("   probe |de_z|  plastic_fraction  beta(x0.5)  beta(x0.8)  beta(x1)  beta(x1.2)  beta(x2)  gate_0.1(x1.2)"
          "  robust half range(x1.2)")
    for de in (1.4e-3, 1.5e-3, 1.8e-3, 2e-3, 3e-3, 5e-3, 2e-2):
        rec = dp_probe(start_state(0.9), -de, exponent=0.0)
        row = []
        for f in (0.5, 0.8, 1.0, 1.2, 2.0):
            evp, esp, es = plastic_increments(rec[0], rec[1], K0 * f, G0 * f)
            row.append(evp / esp if esp > 0 else np.nan)
        _, fr = fixed_beta(rec)
        evp, esp, es = plastic_increments(rec[0], rec[1], K0 * 1.2, G0 * 1.2)
        e = estimate(rec[0], rec[1], K0 * 1.2, G0 * 1.2, a.delta)
        print(f"   {de:10.1e}  {fr:16.3f}  " + "  ".join(f"{v:9.3f}" for v in row)
              + f"  {str(measurable(esp, es, 0.1)):>14}  {e.half_width:10.3f}")

    print("\n2. Hertzian stand-in (K, G ~ p^(1/3)), probes from 0.9 x yield q; error of beta (truth 0.2)")
    sizes = np.geomspace(1.2e-3, 3e-2, 10)
    errs = (-0.3, -0.2, 0.0, 0.2, 0.3)
    s0 = start_state(0.9)
    recs = [dp_probe(s0, -d) for d in sizes]
    fracs = [fixed_beta(r)[1] for r in recs]
    rng = np.random.default_rng(1)
    cols = {"probe_size": sizes, "plastic_fraction": np.array(fracs)}
    print("   noise-free: beta - 0.2 [accepted?] per estimator; columns = modulus error")
    for kind in ESTIMATORS:
        for err in errs:
            b = [estimate_beta(r, kind, err, s0, a.delta, a.tolerance) for r in recs]
            cols[f"{kind}_err{err:+.1f}_beta"] = np.array([x[0] for x in b])
            cols[f"{kind}_err{err:+.1f}_accepted"] = np.array([float(x[1]) for x in b])
    for i, d in enumerate(sizes):
        line = f"   |de_z| {d:8.1e} f {fracs[i]:.3f} |"
        for kind in ESTIMATORS:
            line += f" {kind}:" + ",".join(
                f"{cols[f'{kind}_err{e:+.1f}_beta'][i] - BETA:+.3f}{'' if cols[f'{kind}_err{e:+.1f}_accepted'][i] else 'x'}"
                for e in errs) + " |"
        print(line)
    print("   (x: not accepted, the cell keeps its last value)")
    print(f"\n3. spread under stress noise {a.noise:g} x p0 ({a.draws} draws), modulus error 0 and +0.2: "
          "bias (mean - 0.2), std, accepted fraction; robust = over accepted draws")
    for kind in ESTIMATORS:
        for err in (0.0, 0.2):
            m, sd, acc = [], [], []
            for r in recs:
                bb = [estimate_beta(r, kind, err, s0, a.delta, a.tolerance, rng, a.noise) for _ in range(a.draws)]
                v = np.array([x[0] for x in bb])
                ok = np.array([x[1] for x in bb])
                use = v[ok] if ok.any() else np.array([np.nan])
                m.append(np.mean(use) - BETA)
                sd.append(np.std(use))
                acc.append(ok.mean())
            cols[f"{kind}_err{err:+.1f}_noise_bias"] = np.array(m)
            cols[f"{kind}_err{err:+.1f}_noise_std"] = np.array(sd)
            cols[f"{kind}_err{err:+.1f}_noise_accepted"] = np.array(acc)
            print(f"   {kind:6s} err {err:+.1f}: " + "  ".join(
                f"{d:.0e}:{mm:+.3f}/{ss:.3f}/{aa:.2f}" for d, mm, ss, aa in zip(sizes, m, sd, acc)))
    if a.out is not None:
        _write(a, cols, sizes, errs)
    return cols


def _write(a, cols, sizes, errs):
    from multiscale.output import pyplot, write_csv
    a.out.mkdir(parents=True, exist_ok=True)
    write_csv(a.out / "dilatancy_estimator.csv", cols, [
        "benchmarks/dilatancy_estimator.py: DP stand-in cell (eta 0.9, beta 0.2, Hertzian K, G), probes with "
        "sigma_xx, sigma_yy held from 0.9 x yield q at 100 kPa; probe_size = |d eps_zz|; beta of each estimator "
        "at nominal moduli x (1 + err); SI, tension positive, dilation positive",
        f"robust: hertz moduli, accepted when the half range over modulus uncertainty {a.delta} <= {a.tolerance}; "
        f"fixed/hertz: accepted when plastic fraction >= 0.1; noise: {a.noise} x p0 per diagonal stress increment"])
    plt = pyplot()
    fig, axs = plt.subplots(1, 3, figsize=(15, 4.4))
    sty = {"fixed": "--", "hertz": ":", "robust_hertz": "-.", "robust_unloading": "-"}
    for kind in ("fixed", "robust_unloading"):
        for err, c in zip(errs, ("C0", "C1", "k", "C2", "C3")):
            if err not in (-0.2, 0.0, 0.2):
                continue
            b = cols[f"{kind}_err{err:+.1f}_beta"] - BETA
            ok = cols[f"{kind}_err{err:+.1f}_accepted"] > 0
            y = np.where(ok, np.abs(b), np.nan)
            axs[0].loglog(sizes, np.maximum(y, 1e-4), sty[kind], color=c, marker="o" if kind != "fixed" else None,
                          label=f"{kind}, stiffness {err:+.0%}")
    axs[0].axhline(a.tolerance, color="grey", lw=0.8)
    axs[0].set_title("|beta - 0.2| where accepted (noise-free; 1e-4 = exact)", fontsize=10)
    axs[0].set_xlabel("probe size |d eps_zz|")
    axs[0].legend(fontsize=6, ncol=2)
    for kind in ESTIMATORS:
        for err, c in ((0.0, "k"), (0.2, "C2")):
            axs[1].loglog(sizes, cols[f"{kind}_err{err:+.1f}_noise_std"], sty[kind], color=c,
                          label=f"{kind}, moduli {err:+.0%}")
            axs[2].semilogx(sizes, cols[f"{kind}_err{err:+.1f}_noise_accepted"], sty[kind], color=c,
                            label=f"{kind}, moduli {err:+.0%}")
    axs[1].set_title(f"std of beta, stress noise {a.noise:g} p0 (accepted draws)")
    axs[1].set_xlabel("probe size |d eps_zz|")
    axs[1].legend(fontsize=7)
    axs[2].set_title("accepted fraction")
    axs[2].set_xlabel("probe size |d eps_zz|")
    ax2 = axs[2].twiny()
    ax2.set_xscale("log")
    ax2.set_xlim(axs[2].get_xlim())
    ax2.set_xticks(sizes[::2])
    ax2.set_xticklabels([f"{f:.2f}" for f in cols["plastic_fraction"][::2]], fontsize=7)
    ax2.set_xlabel("plastic fraction")
    for ax in axs:
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(a.out / "dilatancy_estimator.png", dpi=120)
    plt.close(fig)
    print(f"\nwrote {a.out / 'dilatancy_estimator.csv'} and .png")


if __name__ == "__main__":
    main()

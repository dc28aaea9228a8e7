"""Does an anisotropic (K0) preparation make the calibrated DEM cell weaker in extension than in compression,
as deposited sand is? (issue 17: the isotropically prepared 1000-grain cells are 15-59 % stronger in triaxial
extension than in compression, the Ottawa F65 sand 10 % weaker; docs/lab.md.)

For a dem-calibrate output (``calibration.json``, ``cell.toml`` or their folder;
:func:`multiscale.lab.dem_predict.read_cell`) the script prepares, per seed of ``--seeds`` and per
preparation of ``--preparations`` (``DEMParams.preparation``: ``isotropic``, all three walls servoed from the
loose lattice; ``k0``, a tall lattice compacted along z with the lateral walls held, then all three walls
servoed, as a deposited specimen is consolidated), the calibrated grains at ``--confining``, and measures

- the contact-normal fabric of the prepared state: ``F = <n n>`` over the grain-grain contacts (the contacts
  dumped by ``DEMCell.dump_grains(contacts=True)``; ``multiscale.dem.measures.contact_fabric``), its
  principal values, and the anisotropy ``a_zz = 15/2 (F_zz - 1/3)`` (Rothenburg & Bathurst's second-order
  coefficient; 0 isotropic, > 0 normals towards z, the deposition direction);
- for ``k0``: the wall stress ratio ``K0 = sigma_h / sigma_v`` at the end of the one-dimensional stage (its
  last thermo row before the ``convergedK`` line of the preparation's log);
- a drained triaxial compression and extension DNS from that state (``DEMCell.triaxial``; radial stress held,
  z shortened or stretched to ``--axial`` at the cell's own rate): peak sigma1/sigma3 of both and TE/TC,
  against the lab's (``--tests``, the peaks of TC and TE at the same confining stress).

``isotropic_phi`` (after ``k0`` in ``--preparations``) is the control of the packing density: an isotropic
preparation at the solid fraction of the k0 cell of the same seed (``target_solid_fraction``; mu_prep
bisected over at most 4 preparations, within 0.005, from ``--phi-mu-prep``), since the K0 compaction also
makes a looser packing. ``k0_dense`` is the other side of that control: the K0 preparation at a compaction
friction mu_prep of 0.05 (``--k0-dense-mu-prep``; the calibration's is 0.3), a denser K0 packing.

Writes in ``--out``: one folder per (preparation, seed) (``prepared/``, ``fabric.json``, ``TC/history.csv``,
``TE/history.csv``; everything finished is reused, so the script resumes), ``fabric_te_tc.csv`` and
``fabric_te_tc.png``. SI units, tension positive inside (the histories say so); sigma1/sigma3 as lab
magnitudes (>= 1; sigma1 radial in extension).

    python benchmarks/study_fabric.py /work/runs/dem_tc100_1000_kp2.5/calibration.json --confining 2e5 \\
        --seeds 1,2,3 --preparations isotropic,k0,isotropic_phi --phi-mu-prep 0.9 --out /work/runs/fabric/study \\
        --tests demos/data/ottawa_f65/TC_e604_s200.csv,demos/data/ottawa_f65/TE_e604_s200.csv
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

PREPS = ("isotropic", "k0", "isotropic_phi", "k0_dense")
#: isotropic_phi: isotropic, at the solid fraction of the k0 cell of the same seed (``target_solid_fraction``:
#: mu_prep bisected, at most this many preparations, within this tolerance)
PHI_TRIALS, PHI_TOL = 4, 0.005
#: k0_dense: the K0 preparation with a lower compaction friction (a denser K0 packing, towards the isotropic
#: cells' solid fraction)
K0_DENSE_MU_PREP = 0.05


def k0_ratio(cell) -> float:
    """sigma_h / sigma_v of the walls at the end of a K0 preparation's one-dimensional stage (nan if the
    preparation had none)."""
    from multiscale.dem import deck, measures as M
    logs = sorted(cell.workdir.glob("runs/*_prepare/log.lammps"))
    text = logs[0].read_text() if logs else ""
    k = text.find("MULTISCALE convergedK")
    if k < 0:
        return float("nan")
    w = M.wall_stresses(deck.parse_thermo(text[:k]))["mean"][-1]
    return float(0.5 * (w[0] + w[1]) / w[2])


def fabric_of(cell) -> dict:
    from multiscale.dem.measures import contact_fabric
    _, rows, _ = cell.dump_grains(contacts=True)
    f = contact_fabric(rows[:, 0:3] - rows[:, 3:6])
    ev = np.linalg.eigvalsh(f["F"])
    rec = cell.state["record"]
    L = cell.lengths
    return {"F_xx": f["F"][0, 0], "F_yy": f["F"][1, 1], "F_zz": f["F"][2, 2], "F_min": ev[0], "F_mid": ev[1],
            "F_max": ev[2], "a_zz": f["a"][2, 2], "contacts": f["count"], "K0": k0_ratio(cell),
            "solid_fraction": rec["solid_fraction"], "coordination": rec["coordination"],
            "aspect_z_over_x": float(L[2] / L[0]), "p_prepared": rec["p"]}


def prepared(base: dict, prep: str, seed: int, confining: float, d: Path, phi_mu_prep: float | None = None,
             k0_dense_mu_prep: float = K0_DENSE_MU_PREP):
    from multiscale.dem.cell import DEMCell
    from multiscale.dem.params import DEMParams
    t0 = time.perf_counter()
    over = dict(confining=confining, preparation="k0" if prep.startswith("k0") else "isotropic")
    if prep == "k0_dense":
        over["mu_prep"] = k0_dense_mu_prep
    if prep == "isotropic_phi":
        k0 = d.parent / f"k0_s{seed}" / "fabric.json"
        if not k0.exists():
            raise SystemExit(f"isotropic_phi needs the k0 cell of seed {seed} first ({k0}): list k0 before it")
        over.update(target_solid_fraction=json.loads(k0.read_text())["solid_fraction"], max_trials=PHI_TRIALS,
                    solid_fraction_tol=PHI_TOL)
        if phi_mu_prep is not None:
            over["mu_prep"] = phi_mu_prep      # where the bisection starts
    cell = DEMCell.open(d / "prepared", DEMParams.from_dict(dict(base, **over)), seed=seed)
    fj = d / "fabric.json"
    if not fj.exists():
        f = dict(fabric_of(cell), prep_wall_s=time.perf_counter() - t0)
        fj.write_text(json.dumps({k: float(v) for k, v in f.items()}, indent=1))
    return cell, json.loads(fj.read_text())


def dns(cell, d: Path, ext: bool, axial: float, confining: float) -> dict:
    from multiscale.lab.dem_calibrate import curve_of_history
    from multiscale.output import read_csv
    hist = d / "history.csv"
    if not hist.exists():
        d.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        run = cell.clone(d / "cell", state=0)
        run.triaxial(axial, confining=confining, rate=cell.strain_rate(confining), extension=ext, n_records=200,
                     history=d / "history.tmp.csv")
        (d / "history.tmp.csv").rename(hist)
        (d / "wall.json").write_text(json.dumps({"wall_s": time.perf_counter() - t0}))
    c = curve_of_history(read_csv(hist), confining, extension=ext)
    i = int(np.argmax(c.sr))
    return {"peak": float(c.sr[i]), "at": float(c.axial[i]), "end": float(c.sr[-1]),
            "eps_v_end": float(c.eps_v[-1]), "wall_s": json.loads((d / "wall.json").read_text())["wall_s"],
            "curve": c}


def lab_rms(test, run, upto: float | None) -> float:
    """RMS of sigma1/sigma3 of ``run`` against ``test`` at the test's points within the run's axial range
    (and up to ``upto``): ``multiscale.lab.dem_calibrate.rms_stress_ratio``, as dem-predict measures a DNS."""
    from multiscale.lab.dem_calibrate import Curve, rms_stress_ratio
    m = test.axial <= (np.inf if upto is None else upto + 1e-12)
    return rms_stress_ratio(Curve(test.axial[m], test.sr[m], test.eps_v[m], test.confining), run)


def plot(rows: list, curves: dict, lab: dict, path: Path) -> None:
    from multiscale.output import pyplot
    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    colour = {"isotropic": "tab:blue", "k0": "tab:red", "isotropic_phi": "tab:green", "k0_dense": "tab:orange"}
    for (prep, seed, path_), c in curves.items():
        ax[0 if path_ == "TC" else 1].plot(100 * c.axial, c.sr, color=colour[prep], lw=1,
                                           label=f"{prep} s{seed}")
    for k, (name, c) in enumerate(sorted(lab.items())):
        ax[0 if name == "compression" else 1].plot(100 * c.axial, c.sr, "k--", lw=1.5, label="lab")
    for a, t in zip(ax[:2], ("drained TC", "drained TE")):
        a.set_xlabel("axial strain magnitude [%]")
        a.set_ylabel("sigma1/sigma3")
        a.set_title(t)
        a.legend(fontsize=7)
    for prep in PREPS:
        r = [x for x in rows if x["preparation"] == prep]
        if r:
            ax[2].plot([x["a_zz"] for x in r], [x["te_tc"] for x in r], "o", color=colour[prep], label=prep)
    if lab:
        ax[2].axhline(lab["extension"].sr.max() / lab["compression"].sr.max(), color="k", ls="--", label="lab")
    ax[2].axhline(1.0, color="grey", ls=":", label="Matsuoka-Nakai")
    ax[2].set_xlabel("fabric anisotropy a_zz = 7.5 (F_zz - 1/3)")
    ax[2].set_ylabel("peak sigma1/sigma3, TE / TC")
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("source", type=Path, help="a dem-calibrate output (calibration.json, cell.toml or the folder)")
    ap.add_argument("--confining", type=float, required=True, help="confining stress magnitude [Pa]")
    ap.add_argument("--axial", type=float, default=0.1, help="axial strain magnitude of the DNS (default 0.1)")
    ap.add_argument("--seeds", default="1", help="packing seeds, e.g. 1,2,3")
    ap.add_argument("--preparations", default="isotropic,k0", help=f"any of {','.join(PREPS)}")
    ap.add_argument("--phi-mu-prep", type=float, default=None, help="isotropic_phi: the compaction friction the "
                    "bisection starts at (default the calibration's mu_prep; 0.9 gave the k0 cells' density)")
    ap.add_argument("--k0-dense-mu-prep", type=float, default=K0_DENSE_MU_PREP, help="k0_dense: its compaction "
                    f"friction (default {K0_DENSE_MU_PREP}; the calibrations' mu_prep is 0.3)")
    ap.add_argument("--tests", default=None, help="TC.csv,TE.csv lab tests at --confining")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--report-only", action="store_true", help="no DEM run: tabulate the finished (preparation, "
                    "seed) folders of --out only")
    a = ap.parse_args(argv)
    preps = [s.strip() for s in a.preparations.split(",") if s.strip()]
    if not preps or any(p not in PREPS for p in preps):
        raise SystemExit(f"--preparations: each one of {PREPS}, got {a.preparations!r}")
    try:
        seeds = [int(s) for s in a.seeds.split(",")]
    except ValueError:
        raise SystemExit(f"--seeds: integers separated by commas, got {a.seeds!r}") from None
    from multiscale.lab.data import read_test
    from multiscale.lab.dem_calibrate import curve_of_test
    from multiscale.lab.dem_predict import read_cell
    from multiscale.output import write_csv
    lab = {}
    for f in filter(None, (a.tests or "").split(",")):
        t = read_test(Path(f), a.confining)
        lab["extension" if t.is_extension else "compression"] = curve_of_test(t)
    base, _, what = read_cell(a.source)
    print(f"[fabric] cell {what}: mu {base['mu']:g}, rolling {base.get('rolling', 0):g}, E {base['E']:g} Pa, "
          f"{base['n_particles']} grains, at {a.confining:g} Pa", flush=True)
    rows, curves = [], {}
    for seed in seeds:
        for prep in preps:
            # a k0_dense cell of another compaction friction is another folder (never a reused one of the default)
            tag = f"_mu{a.k0_dense_mu_prep:g}" if prep == "k0_dense" and a.k0_dense_mu_prep != K0_DENSE_MU_PREP else ""
            d = a.out / f"{prep}{tag}_s{seed}"
            if a.report_only and not (d / "TE" / "history.csv").exists():
                continue
            cell, fab = prepared(base, prep, seed, a.confining, d, a.phi_mu_prep, a.k0_dense_mu_prep)
            res = {name: dns(cell, d / name, name == "TE", a.axial, a.confining) for name in ("TC", "TE")}
            row = dict(preparation=prep, seed=seed, **fab, tc_peak=res["TC"]["peak"], tc_at=res["TC"]["at"],
                       te_peak=res["TE"]["peak"], te_at=res["TE"]["at"], tc_end=res["TC"]["end"],
                       te_end=res["TE"]["end"], te_tc=res["TE"]["peak"] / res["TC"]["peak"],
                       tc_wall_s=res["TC"]["wall_s"], te_wall_s=res["TE"]["wall_s"])
            for name, key in (("TC", "compression"), ("TE", "extension")):
                if key in lab:      # the DNS against the lab test over the DNS's range, and up to 8 %
                    row[f"rms_{name.lower()}"] = lab_rms(lab[key], res[name]["curve"], None)
                    row[f"rms_{name.lower()}_8pct"] = lab_rms(lab[key], res[name]["curve"], 0.08)
            rows.append(row)
            for name in ("TC", "TE"):
                curves[(prep, seed, name)] = res[name]["curve"]
            print(f"[fabric] {prep} seed {seed}: F (xx, yy, zz) = ({fab['F_xx']:.4f}, {fab['F_yy']:.4f}, "
                  f"{fab['F_zz']:.4f}), a_zz {fab['a_zz']:+.3f}, K0 {fab['K0']:.3f}, solid fraction "
                  f"{fab['solid_fraction']:.4f}, Z {fab['coordination']:.2f}; TC peak {row['tc_peak']:.3f} at "
                  f"{100 * row['tc_at']:.1f} %, TE peak {row['te_peak']:.3f} at {100 * row['te_at']:.1f} %, "
                  f"TE/TC {row['te_tc']:.3f}" + (f"; RMS against the lab TC {row['rms_tc']:.3f}, TE "
                  f"{row['rms_te']:.3f} (to 8 %: {row['rms_te_8pct']:.3f})" if len(lab) == 2 else ""), flush=True)
    if lab:
        print(f"[fabric] lab: TC peak {lab['compression'].sr.max():.3f}, TE peak {lab['extension'].sr.max():.3f}, "
              f"TE/TC {lab['extension'].sr.max() / lab['compression'].sr.max():.3f}")
    cols = list(rows[0])
    write_csv(a.out / "fabric_te_tc.csv", {c: [r[c] for r in rows] for c in cols},
              comments=["anisotropic (K0) vs isotropic preparation of the calibrated DEM cell: contact fabric of the "
                      "prepared state and peak sigma1/sigma3 of drained TC and TE DNS; benchmarks/study_fabric.py",
                      f"source {what}; confining {a.confining:g} Pa; SI units; F = <n n> over grain-grain contacts, "
                      "a_zz = 7.5 (F_zz - 1/3); K0 = sigma_h/sigma_v at the end of the 1-D stage; *_at: axial "
                      "strain magnitude at the peak; rms_*: RMS of sigma1/sigma3 of the DNS against the lab test over the DNS's "
                      "axial range (_8pct: up to 8 %); wall times in s"])
    plot(rows, curves, lab, a.out / "fabric_te_tc.png")
    print(f"[fabric] wrote {a.out / 'fabric_te_tc.csv'} and .png")


if __name__ == "__main__":
    main()

"""The Love-Weber stress of a clump assembly from a run of ``study_clumps.py`` (its ``grains.dump`` frames).

The deck's pair pressure (``compute pressure ... pair``) plus the wall term is the *sphere-level* virial: every
contact force times the branch from the *sphere* centre. For rigid clumps the stress is the sum over clumps of
``(x_c - X_b) (x) f_c`` (branch from the clump's centre ``X_b``). The two differ by
``(1/V) sum_s (x_s - X_b) (x) F_s`` (``F_s``: the total contact force on sphere ``s``, the dump's ``fx fy fz``;
``V``: the wall box), the virial of the clumps' internal constraint forces. Spheres of one clump have
consecutive ids (insert/pack inserts a template at a time; checked: their centre distances must equal the
template's spacing), and for the equal-sphere line clumps here ``X_b`` is the mean of the sphere centres.

Prints, per dump frame, the axial strain, the wall sigma1/sigma3, the sphere-level Love-Weber ratio and the
clump-level (corrected) one, and the relative net force per clump (sum_s F_s over the mean |F_s|: small when
the dump's forces are the contact forces of clumps in equilibrium), and the fabric of the clumps' long axes
(``<n_z^2>``: 1/3 isotropic, 0 all horizontal). Writes ``clump_stress.csv`` in the run
folder.

    python benchmarks/clump_stress.py /tmp/clumps/r500_clump2_ar1.4/TC
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from multiscale.dem import deck
from multiscale.dem import measures as M


def frames(path: Path):
    """(step, columns dict) of each frame of a LAMMPS custom dump."""
    lines = path.read_text().splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("ITEM: TIMESTEP"):
            step = int(lines[i + 1])
            n = int(lines[i + 3])
            names = lines[i + 8].split()[2:]
            a = np.array([[float(v) for v in l.split()] for l in lines[i + 9:i + 9 + n]])
            yield step, {k: a[:, j] for j, k in enumerate(names)}
            i += 9 + n
        else:
            i += 1


def clump_correction(f: dict, per: int, spacing: float, V: float) -> tuple[np.ndarray, float]:
    """``(1/V) sum_s (x_s - X_b) (x) F_s`` (3x3, tension positive like the forces' virial) and the median relative
    net force of a clump."""
    order = np.argsort(f["id"])
    x = np.stack([f["x"], f["y"], f["z"]], -1)[order]
    F = np.stack([f["fx"], f["fy"], f["fz"]], -1)[order]
    nb = len(x) // per
    xb = x.reshape(nb, per, 3)
    Fb = F.reshape(nb, per, 3)
    if per > 1:
        dist = np.linalg.norm(xb[:, 1] - xb[:, 0], axis=-1)
        r = np.asarray(f["radius"])[order].reshape(nb, per)[:, 0]
        # spacing is relative to the sphere radius
        if not np.allclose(dist, spacing * r, rtol=1e-4):
            raise SystemExit("consecutive ids are not one clump (centre distances differ from the template)")
    X = xb.mean(axis=1, keepdims=True)
    corr = np.einsum("bsi,bsj->ij", xb - X, Fb) / V
    net = np.linalg.norm(Fb.sum(axis=1), axis=-1) / (np.linalg.norm(Fb, axis=-1).mean(axis=1) + 1e-300)
    if per > 1:
        ax = xb[:, -1] - xb[:, 0]
        ax /= np.linalg.norm(ax, axis=-1, keepdims=True)
        fabric = np.einsum("bi,bi->i", ax, ax) / nb        # <n_x^2>, <n_y^2>, <n_z^2> of the long axes
    else:
        fabric = np.full(3, np.nan)
    return corr, float(np.median(net)), fabric


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    run = Path(argv[0])
    meta = json.loads((run.parent / "meta.json").read_text())
    tpl = np.array(meta["templates"][0])
    per = len(tpl)
    spacing = float(tpl[1, 0] - tpl[0, 0]) / float(tpl[0, 3]) if per > 1 else 0.0
    ext = run.name.startswith("TE")
    t = deck.parse_thermo((run / "log.lammps").read_text())
    t = {k: v[1:] for k, v in t.items()}
    L0 = M.lengths(deck.parse_thermo((run.parent / "prepare" / "log.lammps").read_text()))[-1]
    out = []
    for step, f in frames(run / "grains.dump"):
        k = int(np.argmin(np.abs(t["step"] - step)))
        row = {kk: v[k:k + 1] for kk, v in t.items()}
        L = M.lengths(row)[0]
        V = float(np.prod(L))
        lw = M.love_weber(row)[0]
        corr, net, fab = clump_correction(f, per, spacing, V)
        body = lw + corr
        ws = M.wall_stresses(row)["mean"][0]

        def sr(s):
            s = -np.asarray(s)
            lat = 0.5 * (s[0] + s[1])
            return max(lat / s[2] if ext else s[2] / lat, 1.0)
        eps = np.log(L / L0)
        out.append([step, abs(eps[2]), sr(ws), sr(np.diag(lw)), sr(np.diag(body)), net, int(t["step"][k]), *fab])
    a = np.array(out)
    np.savetxt(run / "clump_stress.csv", a, delimiter=",", comments="",
               header="step,axial,sr_wall,sr_lw_spheres,sr_lw_clumps,net_force_rel_median,thermo_step,nxx,nyy,nzz")
    for r in a:
        print(f"step {int(r[0])}: axial {100 * r[1]:.2f} %, sr walls {r[2]:.3f}, sphere-level LW {r[3]:.3f}, "
              f"clump LW {r[4]:.3f}, clump net force {r[5]:.2g}, long axes <n_z^2> {r[9]:.3f}")
    print(f"peak: walls {a[:, 2].max():.3f}, sphere-level LW {a[:, 3].max():.3f}, clump LW {a[:, 4].max():.3f}")


if __name__ == "__main__":
    main()

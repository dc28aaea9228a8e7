"""Plots of FE runs: stress paths on the deviatoric (pi) plane and the meridian plane (paper Fig. 9)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..constitutive import invariants as inv
from ..output import pyplot, read_csv


def mn_section(phi: float, n: int = 721):
    """Matsuoka-Nakai trace on the pi-plane at unit mean compressive stress: (X, Y) of the curve, with
    X = (c_y - c_x)/sqrt(2), Y = (2 c_z - c_x - c_y)/sqrt(6) for compressive principal stresses c."""
    alpha = inv.mn_alpha(phi)
    th = np.linspace(0.0, 2 * np.pi, n)
    # unit deviatoric directions in the (x, y, z) principal frame
    e1 = np.array([-1.0, 1.0, 0.0]) / np.sqrt(2.0)
    e2 = np.array([-1.0, -1.0, 2.0]) / np.sqrt(6.0)
    d = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
    lo, hi = np.zeros(n), np.full(n, 1.0 / np.maximum(-d.min(1), 1e-12)) * (1 - 1e-12)

    def g(r):
        c = 1.0 + r[:, None] * d
        i1, i2 = c.sum(1), c[:, 0] * c[:, 1] + c[:, 1] * c[:, 2] + c[:, 2] * c[:, 0]
        return i1 * i2 - alpha * c.prod(1)       # < 0 inside, > 0 outside
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        out = g(mid) > 0
        hi = np.where(out, mid, hi)
        lo = np.where(out, lo, mid)
    r = 0.5 * (lo + hi)
    return r * np.cos(th), r * np.sin(th)


def true_triaxial_plots(out: Path, names, bs) -> dict:
    plt = pyplot()
    hs = [read_csv(Path(out) / n / "history.csv") for n in names]
    fig, ax = plt.subplots(figsize=(6, 6))
    phis = []
    for h, b in zip(hs, bs):
        c = -np.vstack([h["sig_xx"], h["sig_yy"], h["sig_zz"]]).T
        p = c.mean(1)
        X = (c[:, 1] - c[:, 0]) / np.sqrt(2) / p
        Y = (2 * c[:, 2] - c[:, 0] - c[:, 1]) / np.sqrt(6) / p
        ax.plot(X, Y, "o-", ms=2, label=f"b = {b:g}")
        S = np.zeros((len(p), 6))
        S[:, 0], S[:, 1], S[:, 2] = h["sig_xx"], h["sig_yy"], h["sig_zz"]
        phis.append(float(np.nanmax(inv.mn_friction_angle(S))))
    phi = max(phis)
    Xs, Ys = mn_section(phi)
    ax.plot(Xs, Ys, "k--", lw=0.8, label=f"Matsuoka-Nakai, phi = {np.degrees(phi):.1f} deg")
    for a in range(3):   # projected principal axes
        t = np.pi / 2 + a * 2 * np.pi / 3
        ax.plot([0, 1.2 * np.cos(t)], [0, 1.2 * np.sin(t)], color="0.7", lw=0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("(sigma_y - sigma_x) / (sqrt2 p)")
    ax.set_ylabel("(2 sigma_z - sigma_x - sigma_y) / (sqrt6 p)")
    ax.set_title("deviatoric plane (compression positive, normalised by p)")
    ax.legend(fontsize=8, loc="lower center")
    fig.tight_layout()
    dev = Path(out) / "deviatoric_plane.png"
    fig.savefig(dev, dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for h, b in zip(hs, bs):
        ax.plot(h["p"] / 1e3, h["q"] / 1e3, label=f"b = {b:g}")
    ax.set_xlabel("p [kPa] (compression positive)")
    ax.set_ylabel("q [kPa]")
    ax.set_title("meridian plane")
    ax.legend()
    fig.tight_layout()
    mer = Path(out) / "meridian_plane.png"
    fig.savefig(mer, dpi=120)
    plt.close(fig)
    return {"deviatoric_plane": str(dev), "meridian_plane": str(mer),
            "peak_mn_friction_deg": [float(np.degrees(v)) for v in phis]}


def history_plot(cols, png: Path, driven, gdim: int, title: str = "") -> Path:
    """``history.png`` of an FE run, beside history.csv: (left) the reaction of every driven boundary
    against its prescribed displacement, both with the sign of the axis (tension/outward positive), in N
    (3D) or N/m per unit thickness (plane strain); (right) the stress ratio -I2/I1 of the volume-averaged
    stress against the axial strain, compression positive [%].

    ``driven``: ``[(boundary, component, displacement(t) [m])]`` of the prescribed non-zero displacements;
    without one (a load-controlled run) the reactions of the supports are plotted against the load
    factor t."""
    plt = pyplot()
    t = np.asarray(cols["t"], float)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    unit = "N" if gdim == 3 else "N/m"
    if driven:
        for b, c, disp in driven:
            key = f"F{'xyz'[c]}_{b}"
            if key in cols:
                u = np.array([disp(v) for v in t])
                ax[0].plot(1e3 * u, np.asarray(cols[key], float), "-", label=f"{key} against u{'xyz'[c]} on {b}")
        ax[0].set_xlabel("prescribed displacement [mm] (sign of the axis)")
    else:
        for key in [k for k in cols if k.startswith("F")]:
            ax[0].plot(t, np.asarray(cols[key], float), "-", label=key)
        ax[0].set_xlabel("load factor t")
    ax[0].set_ylabel(f"reaction int sigma n ds [{unit}]")
    ax[0].legend(fontsize=8)
    ax[0].set_title("reaction against displacement")
    ax[1].plot(-100 * np.asarray(cols["axial_strain"], float), np.asarray(cols["stress_ratio"], float), "-")
    ax[1].set_xlabel("axial strain [%] (compression positive)")
    ax[1].set_ylabel("stress ratio -I2/I1 (volume average)")
    ax[1].set_title("stress ratio against axial strain")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    png = Path(png)
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return png

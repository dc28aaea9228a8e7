"""Outputs of a shear-band run (kind ``shear_band``, tables and DEM versions alike): the history
comments, the final state as XDMF, and the figures of paper section 5.3 (each PNG beside its CSV).

SI units, tension positive; the axial strain is nominal and compression positive (``-u_top/H``).
"""
from __future__ import annotations

import numpy as np

from ..output import write_csv

HISTORY_COMMENTS = [
    "shear_band: SI, tension positive; axial_strain nominal (-u_top/H, compression positive)",
    "stress_ratio = -I2/I1 of the global stress (sig_yy = F_y(top)/W, sig_xx = sigma_lateral, "
    "sig_zz volume average); lvdt_* = (u_x(W,h) - u_x(0,h))/W at the lower/upper LVDT heights",
    "det_probe = min over band normals of det A(n)/det A_el (continuum tangent, H = 0) at the probe "
    "Gauss point (inside the band); det_min_all = the minimum over all Gauss points; "
    "det_probe_table_H the same with H = H_table = pressure * d eta/d gamma_p over the step [Pa]"]


def write_xdmf(res, path):
    """The final state of a run as a one-step XDMF time series (multiscale.fem.output.XDMFWriter: the
    displacement, the cell averages of the state and the cell deviatoric strain, read whole by meshio
    and ParaView)."""
    from ..fem.output import XDMFWriter
    pb = res.problem
    w = XDMFWriter(pb, path, {"all": "drucker_prager"},
                   extra_units={"deviatoric_strain": "-, eps_s of the cell, sqrt(2/3)|dev eps|"})
    try:
        w.write(res.columns["t"][-1], {"deviatoric_strain": np.asarray(res.fields["eps_s_cell"], float)})
    finally:
        w.close()


def long_csv(path, runs, keys, comment):
    """``keys`` of every run's history in one CSV, one block of rows per mesh."""
    cols = {"mesh_cells": [], "step": [], "axial_strain": [], **{k: [] for k in keys}}
    for res in runs.values():
        c = res.columns
        cols["mesh_cells"] += [res.info["cells"]] * len(c["step"])
        cols["step"] += list(c["step"])
        cols["axial_strain"] += list(c["axial_strain"])
        for k in keys:
            cols[k] += list(c[k])
    write_csv(path, cols, [comment, "one block of rows per mesh (mesh_cells = number of elements)"])


def history_plot(out, runs, lab, geom):
    """history.png beside the history_<mesh>.csv files: the top platen force per unit thickness
    (-sig_yy W [N/m], compression positive) against the top displacement (axial_strain H [mm],
    shortening positive), and the global stress ratio against the axial strain, every mesh."""
    from ..output import pyplot
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for n, res in runs.items():
        c = res.columns
        a = np.asarray(c["axial_strain"], float)
        ax[0].plot(1e3 * a * geom.height, -np.asarray(c["sig_yy"], float) * geom.width / 1e3, "-", label=lab(n))
        ax[1].plot(100 * a, c["stress_ratio"], "-", label=lab(n))
    ax[0].set_xlabel("top displacement [mm] (shortening positive)")
    ax[0].set_ylabel("top platen force [kN/m] (compression +)")
    ax[0].set_title("reaction against displacement")
    ax[1].set_xlabel("axial strain [%] (compression positive)")
    ax[1].set_ylabel("stress ratio -I2/I1 (global)")
    ax[1].set_title("stress ratio against axial strain")
    for a_ in ax:
        a_.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "history.png", dpi=120)
    plt.close(fig)
    return "history.png"


def plots(out, runs, mode, geom=None) -> list[str]:
    """Every figure of the runs ``{name: CaseResult}`` (PNG + CSV in ``out``): the history (with ``geom``),
    the global stress ratio (Fig. 20/22), the LVDT strains (Fig. 21), the acoustic determinant (Fig. 19) and
    the deformed meshes (Fig. 18). ``mode``: ``"band"`` or ``"imperfection"`` (labels, file names).
    Returns the PNG names."""
    lab = (lambda n: n.replace("_", " ")) if mode == "band" else (lambda n: f"{n} elements")
    files = [history_plot(out, runs, lab, geom)] if geom is not None else []
    files.append(_stress_ratio_plot(out, runs, mode, lab))
    files.append(_lvdt_plot(out, runs, lab))
    files.append(_determinant_plot(out, runs, lab))
    files.append(_deformed_plot(out, runs, lab))
    return files


def _stress_ratio_plot(out, runs, mode, lab):
    """Fig. 20 / 22: global stress ratio, all meshes on the same axes."""
    from ..output import pyplot
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for n in runs:
        c = runs[n].columns
        ax.plot(100 * c["axial_strain"], c["stress_ratio"], "-o", ms=2, label=lab(n))
    ax.set_xlabel("axial strain [%]")
    ax.set_ylabel("stress ratio -I2/I1")
    ax.set_title("global stress ratio" + (" (coarse vs fine)" if mode == "band" else " (mesh dependence)"))
    ax.legend()
    fn = "stress_ratio.png" if mode == "band" else "stress_ratio_meshes.png"
    long_csv(out / fn.replace(".png", ".csv"), runs, ["stress_ratio", "sig_yy", "sig_zz"],
             "global stress ratio -I2/I1 (sig_yy = F_y(top)/W, sig_xx = sigma_lateral, sig_zz volume average)")
    fig.tight_layout()
    fig.savefig(out / fn, dpi=120)
    plt.close(fig)
    return fn


def _lvdt_plot(out, runs, lab):
    """Fig. 21: LVDT lateral strains."""
    from ..output import pyplot
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for n in runs:
        c = runs[n].columns
        ax.plot(100 * c["axial_strain"], 100 * c["lvdt_upper"], "-", label=f"{lab(n)}: upper")
        ax.plot(100 * c["axial_strain"], 100 * c["lvdt_lower"], "--", label=f"{lab(n)}: lower")
    ax.set_xlabel("axial strain [%]")
    ax.set_ylabel("lateral strain [%] (expansion +)")
    ax.set_title("LVDT-pair lateral strains")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "lvdt_lateral_strains.png", dpi=120)
    plt.close(fig)
    long_csv(out / "lvdt_lateral_strains.csv", runs, ["lvdt_lower", "lvdt_upper"],
             "lateral strains (u_x(W,h) - u_x(0,h))/W, tension (expansion) positive, of the LVDT pairs")
    return "lvdt_lateral_strains.png"


def _determinant_plot(out, runs, lab):
    """Fig. 19: acoustic tensor determinant at the band point."""
    from ..output import pyplot
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for n in runs:
        c = runs[n].columns
        ln, = ax.plot(100 * c["axial_strain"], c["det_probe"], "-o", ms=2, label=f"{lab(n)}, H = 0")
        ax.plot(100 * c["axial_strain"], c["det_probe_table_H"], "--", color=ln.get_color(),
                label=f"{lab(n)}, H from the tables")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("axial strain [%]")
    ax.set_ylabel("min det A / det A_el (band Gauss point)")
    ax.set_title("acoustic tensor of the continuum tangent")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "acoustic_determinant.png", dpi=120)
    long_csv(out / "acoustic_determinant.csv", runs, ["det_probe", "det_probe_table_H", "H_table",
                                                      "band_normal_angle_deg", "det_min_all"],
             "min over normals of det A/det A_el at the band Gauss point: H = 0 and H = H_table [Pa]; "
             "band_normal_angle_deg: critical normal (H = 0) from the x axis")
    plt.close(fig)
    return "acoustic_determinant.png"


def _deformed_plot(out, runs, lab):
    """Fig. 18: deformed meshes coloured by the deviatoric strain at the end of the run."""
    from matplotlib.collections import PolyCollection

    from ..fem.probes import deformed_quads
    from ..output import pyplot
    plt = pyplot()
    names = list(runs)
    fig, axs = plt.subplots(1, len(names), figsize=(3 * len(names) + 1, 5.5))
    axs = np.atleast_1d(axs)
    polys = {n: deformed_quads(runs[n].problem, 1.0) for n in names}
    for ax, n in zip(axs, names):
        res = runs[n]
        pc = PolyCollection(polys[n], array=res.fields["eps_s_cell"], cmap="viridis", edgecolors="k", linewidths=0.3)
        ax.add_collection(pc)
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_title(f"{lab(n)}\naxial strain {100 * res.columns['axial_strain'][-1]:.2f} %", fontsize=9)
        fig.colorbar(pc, ax=ax, label="deviatoric strain eps_s")
    fig.tight_layout()
    fn = "deviatoric_strain_deformed.png"
    fig.savefig(out / fn, dpi=120)
    cols = {"mesh_cells": [], "cell": [], "x_deformed": [], "y_deformed": [], "eps_s": []}
    for n in names:
        m = polys[n].mean(axis=1)
        k = len(m)
        cols["mesh_cells"] += [k] * k
        cols["cell"] += list(range(k))
        cols["x_deformed"] += list(m[:, 0])
        cols["y_deformed"] += list(m[:, 1])
        cols["eps_s"] += list(runs[n].fields["eps_s_cell"])
    write_csv(out / "deviatoric_strain_deformed.csv", cols,
              ["deviatoric strain eps_s = sqrt(2/3)|dev eps| per cell (cell average) at the end of each run; "
               "x/y_deformed: deformed cell centroid [m]"])
    plt.close(fig)
    return fn

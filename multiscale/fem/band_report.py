"""What the band of a plane-strain FE run does: ``OUT/band.json`` and ``OUT/band.png`` from the run's
``results.h5`` and ``history.csv`` (no dolfinx; rank 0 only).

* the localization onset (first record with det A <= 0 somewhere; :mod:`multiscale.fem.localization_field`);
* the band's inclination measured from the field of deviatoric strain eps_s of the elements
  (:func:`multiscale.band_angle.find_band`, strip two elements wide holding at least ``nx`` elements), from
  the accumulated field at the end and from its increment since the reference record (the onset; without
  an onset, the peak of the reaction);
* against the Coulomb, Roscoe and Arthur angles of the band elements' mobilised friction and dilatancy at
  the reference record (in-plane principal stresses; plastic strain increments = the step's strain increment minus
  the elastic part of its stress increment, isotropic E, nu), and the cells' Drucker-Prager eta, beta there;
* the reaction on the driven boundary against its displacement, and the volume change.

SI units, tension positive inside; the JSON states the conventions. Angles in degrees from +x.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..band_angle import classical_angles, find_band, fold, mobilised_angles
from ..output import pyplot, read_csv, write_summary


def _steps(h5):
    names = sorted(h5["steps"], key=int)
    return [(float(h5["steps"][n].attrs["time"]), h5["steps"][n]) for n in names]


def _eps_s(strain9: np.ndarray) -> np.ndarray:
    e = strain9.reshape(-1, 3, 3)
    d = e - np.trace(e, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3.0
    return np.sqrt(2.0 / 3.0) * np.sqrt(np.einsum("kij,kij->k", d, d))


def band_report(out: Path, elastic: tuple[float, float], driven: tuple[str, int, float],
                cells_xy: tuple[int, int] | None = None, plot: bool = True) -> dict:
    """Write ``out/band.json`` (+ ``band.png``); returns the report. ``elastic`` = (E [Pa], nu),
    ``driven`` = (boundary, component, displacement [m] as a function of the load time t), ``cells_xy`` = elements across x and y
    (strip width and minimum count; default: from the element count and the specimen's aspect)."""
    import h5py
    out = Path(out)
    h = read_csv(out / "history.csv")
    E, nu = elastic
    with h5py.File(out / "results.h5", "r") as f:
        X = f["mesh/geometry"][()][:, :2]
        T = f["mesh/topology"][()]
        st = _steps(f)
        times = np.array([t for t, _ in st])
        strain = [g["strain"][()] for _, g in st]
        stress = [g["stress"][()] for _, g in st]
        fric = [g["friction"][()] for _, g in st]
        dil = [g["dilatancy"][()] for _, g in st]
        det = [g["acoustic_det_min"][()] for _, g in st] if "acoustic_det_min" in st[0][1] else None
    xy = X[T].mean(axis=1)
    span = X.max(0) - X.min(0)
    if cells_xy is None:
        nx = max(1, int(round(np.sqrt(len(T) * span[0] / span[1]))))
        cells_xy = (nx, max(1, int(round(len(T) / nx))))
    nx, ny = cells_xy
    hel = float(max(span[0] / nx, span[1] / ny))
    width = 2.0 * hel
    rep: dict = {"conventions": "SI units; tension-positive stresses and strains inside; angles in degrees from +x "
                                "(band inclinations in [0, 180), a band rising to the right < 90; 'folded' in [0, 90]); "
                                "eps_s = sqrt(2/3)|dev eps| per element; forces per unit thickness [N/m]"}
    onset = rep["onset"] = _onset(h)
    # band from the final accumulated eps_s, and from its increment since the onset (or the peak)
    es_end = _eps_s(strain[-1])
    b_end = find_band(xy, es_end, width, nx)
    # the reference record: the onset, else the peak of the reaction (no band detected by the tensor)
    bnd, comp, disp = driven
    key = f"F{'xyz'[comp]}_{bnd}"
    if onset is not None:
        ref_t, ref_name = onset["t"], "onset"
    elif key in h:
        ref_t, ref_name = float(h["t"][int(np.argmax(np.abs(np.asarray(h[key], float))))]), "peak reaction"
    else:
        ref_t, ref_name = 0.0, "start"
    j0 = int(np.argmin(np.abs(times - ref_t)))
    rep["reference_record"] = {"what": ref_name, "t": float(times[j0])}
    es_inc = _eps_s(strain[-1] - strain[j0])
    b_inc = find_band(xy, es_inc, width, nx)
    for name, b in (("band_end", b_end), ("band_increment_since_reference", b_inc)):
        rep[name] = {k: v for k, v in b.items() if k != "members"}
        rep[name]["folded_deg"] = float(fold(b["inclination_deg"]))
        rep[name]["elements"] = int(b["count"])
    rep["strip_width_m"] = width
    # mobilised angles of the band elements at the onset (the step after the onset record)
    j1 = min(j0 + 1, len(st) - 1)
    if j1 > j0:
        rep.update(_angles_at_reference(b_inc["members"], j0, j1, times, strain, stress, fric, dil, E, nu,
                                        rep["band_increment_since_reference"]["folded_deg"]))
    # reaction and volume change
    u = np.array([float(disp(t)) for t in np.asarray(h["t"], float)])
    R = np.asarray(h[key], float) if key in h else None
    rep["reaction"] = {"column": key, "displacement_m": u.tolist(), "force_N_per_m": None if R is None else R.tolist(),
                       "peak_force_N_per_m": None if R is None else float(R[np.argmax(np.abs(R))]),
                       "peak_at_displacement_m": None if R is None else float(u[np.argmax(np.abs(R))]),
                       "eps_v": np.asarray(h["eps_v"], float).tolist()}
    write_summary(out / "band.json", rep)
    if plot:
        rep["plot"] = str(_plot(out, X, T, es_end, es_inc, det, b_end, b_inc, u, R, h, key))
    return rep


def _onset(h: dict) -> dict | None:
    """The first history record with det A <= 0 somewhere (its step, time, strain, place, critical
    inclination and localized points), from the history's localization columns; None without one."""
    if "acoustic_det_min" not in h:
        return None
    k = np.nonzero(np.asarray(h["acoustic_det_min"], float) <= 0.0)[0]
    if not k.size:
        return None
    i = int(k[0])
    return {"step": int(h["step"][i]), "t": float(h["t"][i]), "axial_strain": float(h["axial_strain"][i]),
            "where_m": [float(h["det_min_x"][i]), float(h["det_min_y"][i])],
            "band_inclination_deg": float(h["det_min_band_inclination_deg"][i]),
            "localized_points": int(h["localized_points"][i])}


def _angles_at_reference(mem, j0, j1, times, strain, stress, fric, dil, E, nu, measured_folded) -> dict:
    """Mobilised friction and plastic dilatancy angles [deg] of the band elements ``mem`` over the records
    j0 -> j1 (plastic strain increment = strain increment minus the elastic part of the stress increment,
    isotropic E [Pa], nu), the cells' eta, beta there, and the classical band angles of those."""
    dsig = (stress[j1] - stress[j0]).reshape(-1, 3, 3)
    deps = (strain[j1] - strain[j0]).reshape(-1, 3, 3)
    G, lam = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
    tr = np.trace(dsig, axis1=1, axis2=2)
    deps_e = (dsig - lam / (3 * lam + 2 * G) * tr[:, None, None] * np.eye(3)) / (2 * G)
    phi, psi = mobilised_angles(stress[j1].reshape(-1, 3, 3)[mem], (deps - deps_e)[mem])
    ph, ps = float(np.nanmean(phi)), float(np.nanmean(psi))
    return {"band_elements_at_reference": {
                "record_times": [float(times[j0]), float(times[j1])],
                "phi_mobilised_deg": ph, "psi_plastic_deg": ps,
                "cells_eta": float(np.mean(fric[j1][mem])), "cells_beta": float(np.mean(dil[j1][mem])),
                **classical_angles(ph, ps)},
            "measured_vs_classical": {"measured_folded_deg": measured_folded, **classical_angles(ph, ps)}}


def _line(ax, X, b, **kw):
    a = np.radians(b["inclination_deg"])
    t = np.array([np.cos(a), np.sin(a)])
    nrm = np.array([-np.sin(a), np.cos(a)])
    c = nrm * b["offset_m"]
    L = float(np.linalg.norm(X.max(0) - X.min(0)))
    p = np.array([c - L * t, c + L * t])
    ax.plot(p[:, 0], p[:, 1], **kw)


def _plot(out, X, T, es_end, es_inc, det, b_end, b_inc, u, R, h, key):
    from matplotlib.collections import PolyCollection
    plt = pyplot()
    fig, axs = plt.subplots(1, 4, figsize=(15, 5.5))
    for ax, v, b, title in ((axs[0], es_end, b_end, "eps_s at the end"),
                            (axs[1], es_inc, b_inc, "eps_s since the reference record")):
        pc = PolyCollection(X[T], array=v, cmap="viridis")
        ax.add_collection(pc)
        fig.colorbar(pc, ax=ax, shrink=0.8)
        _line(ax, X, b, color="w", ls="--", lw=1)
        ax.set_title(f"{title}\nband {b['inclination_deg']:.1f} deg", fontsize=9)
    if det is not None:
        pc = PolyCollection(X[T], array=np.minimum(det[-1], 1.0), cmap="coolwarm_r")
        axs[2].add_collection(pc)
        fig.colorbar(pc, ax=axs[2], shrink=0.8)
        axs[2].set_title("min det A / det A_el at the end\n(<= 0: a band can form)", fontsize=9)
    for ax in axs[:3]:
        ax.set_xlim(X[:, 0].min(), X[:, 0].max())
        ax.set_ylim(X[:, 1].min(), X[:, 1].max())
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
    ax = axs[3]
    if R is not None:
        ax.plot(-u * 1e3, -R / 1e3, "k.-", label=f"-{key} [kN/m]")
    ax.set_xlabel("top displacement [mm] (shortening positive)")
    ax.set_ylabel("reaction [kN/m], compression positive")
    ax2 = ax.twinx()
    ax2.plot(-u * 1e3, np.asarray(h["eps_v"], float) * 100, "b.-", ms=3)
    ax2.set_ylabel("eps_v [%] (dilation positive)", color="b")
    ax.set_title("reaction and volume change", fontsize=9)
    fig.tight_layout()
    p = Path(out) / "band.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p

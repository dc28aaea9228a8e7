"""The simple-shear element test of issue 16 §1: the DNS of a YADE cell in simple shear at constant
normal stress against the multiscale material point driven by one sheared YADE cell on the same path.

One cell is prepared (``--n`` grains, ``--seed``, shear stresses servoed to 0: an isotropic start) or
copied (``--cell``). Its elastic moduli K, G come from two uncommitted 1e-5 probes
(:func:`multiscale.coupling.sheared_law.elastic_moduli`) and are the continuum's. Then:

* **DNS**: ``YadeCell.simple_shear``: ``velGrad[x, y]`` at the quasi-static rate, ``sigma_yy`` held at
  ``--normal``, x and z lengths fixed, to ``--gamma`` (not committed);
* **multiscale element**: :func:`multiscale.coupling.simple_shear.run_element_test`: one point
  (Drucker-Prager or Matsuoka-Nakai, ``--model``, ``--mode``) in ``--steps`` equal steps to ``--gamma``
  with ``eps_xx = eps_zz = 0``, ``sigma_yy`` held, friction and dilatancy from a clone of the same cell
  advanced by the point's strain increments (the whole increment, no spin) and probed by the same
  increment with yy held. ``--spin``: the cell gets the point's spin too, i.e. the simple-shear
  displacement gradient ``[[0, dgamma], [0, deps_yy]]`` (the DNS's kinematics); without it the stretch
  only (what a continuum region's cells get).

Measures (section 5.2): tau/sigma_n and the volume change at a few shear strains, their mean absolute
differences over the path, and the CPU seconds (this process and its YADE children,
:func:`multiscale.clock.cpu_s`). Writes
``yade_shear_element[_mn][_spin].csv`` (both curves on the element's steps) and ``.png`` into ``--out``.

    python benchmarks/bench_yade_shear_element.py --n 300 --seed 1 --gamma 0.2 --steps 20 --out docs/figures

Conventions: SI, tension positive inside; gamma = F_xy (DNS) = 2 eps_xy (element); tau = sigma_xy;
sigma_n = -sigma_yy; eps_v = ln det F (DNS), tr eps (element), dilation positive.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from multiscale.clock import cpu_s
from multiscale.coupling.sheared_law import elastic_moduli
from multiscale.coupling.simple_shear import run_element_test
from multiscale.dem import DEMParams
from multiscale.output import pyplot, write_csv
from multiscale.yade import YadeCell, YadeParams

LEVELS = (0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--gamma", type=float, default=0.1)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--normal", type=float, default=1.0e5)
    ap.add_argument("--model", default="drucker_prager", choices=("drucker_prager", "matsuoka_nakai"))
    ap.add_argument("--mode", default="independent", choices=("independent",))
    ap.add_argument("--dilatancy", default="plastic", choices=("plastic", "total"))
    ap.add_argument("--spin", action="store_true",
                    help="give the cell the point's spin too (H = [[0, dgamma], [0, deps_yy]], the DNS's kinematics)")
    ap.add_argument("--cell", type=Path, default=None, help="a prepared YADE cell folder to copy")
    ap.add_argument("--out", type=Path, default=Path("bench_out"))
    ap.add_argument("--work", type=Path, default=None)
    a = ap.parse_args(argv)
    work = a.work or Path(tempfile.mkdtemp(prefix="yade_el_"))
    work.mkdir(parents=True, exist_ok=True)
    d = work / "base"
    c0 = cpu_s()
    if a.cell is not None:
        shutil.copytree(a.cell, d)
        base = YadeCell.load(d)
    elif YadeCell.holds_cell(d):
        base = YadeCell.load(d)
    else:
        base = YadeCell.prepare(d, YadeParams.from_dem(DEMParams(n_particles=a.n, confining=a.normal),
                                                       prep_shear_servo=True), seed=a.seed)
    cpu_prep = cpu_s() - c0   # cpu_s counts the waited-for YADE children already (multiscale.clock)
    K, G = elastic_moduli(base)
    print(f"cell: N = {base.state['record']['n_particles']}, phi0 = {base.state['record']['solid_fraction']:.4f}, "
          f"K = {K:.4g} Pa, G = {G:.4g} Pa (1e-5 probes); preparation CPU {cpu_prep:.1f} s", flush=True)

    # DNS
    # (kept in WORK/dns_GAMMA_NORMAL.json: a second element run with the same --work reuses it)
    import json
    cache = work / f"dns_{a.gamma:g}_{a.normal:g}.json"
    if cache.exists():
        dns = json.loads(cache.read_text())
        cpu_dns = dns["_cpu_s"]
        print(f"DNS: read from {cache} (CPU {cpu_dns:.1f} s when it ran)", flush=True)
    else:
        w0, c0 = time.perf_counter(), cpu_s()
        dns = base.simple_shear(a.gamma, normal_stress=a.normal, n_records=200)
        cpu_dns = cpu_s() - c0
        print(f"DNS: {dns['_meta']['steps']} steps, CPU {cpu_dns:.1f} s, wall {time.perf_counter() - w0:.0f} s",
              flush=True)
        keep = {k: np.asarray(dns[k]).tolist() for k in ("gamma", "stress_ratio", "eps_v", "tau", "sigma_n")}
        cache.write_text(json.dumps(dict(keep, _cpu_s=cpu_dns, _steps=int(dns["_meta"]["steps"]))))

    # multiscale element
    w0, c0 = time.perf_counter(), cpu_s()
    el = work / ("element" + ("_mn" if a.model == "matsuoka_nakai" else "") + ("_spin" if a.spin else ""))
    h, law = run_element_test(base, el, a.model, K, G, a.normal, a.gamma, a.steps, mode=a.mode,
                              cfg_kw={"dilatancy": a.dilatancy}, resume=el.exists(), spin=a.spin)
    cpu_el = cpu_s() - c0
    print(f"element: {a.steps} steps, CPU {cpu_el:.1f} s (this segment), wall {time.perf_counter() - w0:.0f} s", flush=True)

    g_d, r_d, v_d = (np.asarray(dns[k]) for k in ("gamma", "stress_ratio", "eps_v"))
    g_e, r_e, v_e = (np.asarray(h[k]) for k in ("gamma", "tau_over_sigma_n", "eps_v"))
    rd_on_e, vd_on_e = np.interp(g_e, g_d, r_d), np.interp(g_e, g_d, v_d)
    print("gamma | tau/sigma_n DNS / element | eps_v DNS / element [%]")
    for lv in LEVELS:
        if lv <= min(g_d[-1], g_e[-1]) + 1e-12:
            print(f"{lv:5.3f} | {np.interp(lv, g_d, r_d):.3f} / {np.interp(lv, g_e, r_e):.3f} | "
                  f"{100 * np.interp(lv, g_d, v_d):+.2f} / {100 * np.interp(lv, g_e, v_e):+.2f}")
    kd, ke = int(np.argmax(r_d)), int(np.argmax(r_e))
    err_r = float(np.mean(np.abs(r_e[1:] - rd_on_e[1:])))
    err_v = float(np.mean(np.abs(v_e[1:] - vd_on_e[1:])))
    print(f"peak tau/sigma_n: DNS {r_d[kd]:.3f} at gamma {g_d[kd]:.3f}, element {r_e[ke]:.3f} at gamma {g_e[ke]:.3f}")
    print(f"mean |difference| over the element's steps: tau/sigma_n {err_r:.3f}, eps_v {100 * err_v:.2f} %")
    print(f"CPU: DNS {cpu_dns:.1f} s, element {cpu_el:.1f} s (ratio {cpu_el / cpu_dns:.2f}); "
          f"frame angle of the increments (max) {np.nanmax(h.get('cell_frame_angle_max_deg', [np.nan])):.1f} deg")

    a.out.mkdir(parents=True, exist_ok=True)
    cols = {"gamma": g_e, "tau_over_sigma_n_dns": rd_on_e, "tau_over_sigma_n_element": r_e,
            "eps_v_dns": vd_on_e, "eps_v_element": v_e, "mu_element": np.asarray(h["mu"]),
            "beta_element": np.asarray(h["beta"])}
    stem = "yade_shear_element" + ("_mn" if a.model == "matsuoka_nakai" else "") + ("_spin" if a.spin else "")
    write_csv(a.out / f"{stem}.csv", cols, [
        "simple-shear element test (benchmarks/bench_yade_shear_element.py): YADE DNS against one multiscale "
        f"point ({a.model}, {a.mode}, dilatancy {a.dilatancy}) driven by one YADE cell "
        f"({'with' if a.spin else 'without'} the spin); N = "
        f"{base.state['record']['n_particles']}, seed {a.seed}, sigma_n = {a.normal!r} Pa; SI units, tension positive; "
        "gamma = F_xy = 2 eps_xy, tau = sigma_xy, sigma_n = -sigma_yy, eps_v dilation positive (DNS: ln det F, "
        "element: tr eps); DNS values interpolated at the element's steps",
        f"CPU seconds: preparation {cpu_prep:.1f}, DNS {cpu_dns:.1f}, element {cpu_el:.1f}"])
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(g_d, r_d, label="DNS (YADE cell)")
    ax[0].plot(g_e, r_e, "o-", ms=3, label=f"multiscale point ({a.model}, {'with' if a.spin else 'no'} spin)")
    ax[1].plot(g_d, 100 * v_d, label="DNS")
    ax[1].plot(g_e, 100 * v_e, "o-", ms=3, label="multiscale point")
    ax[0].set(xlabel="shear strain gamma", ylabel="tau / sigma_n",
              title=f"simple shear at {a.normal / 1e3:g} kPa, N = {base.state['record']['n_particles']}")
    ax[1].set(xlabel="shear strain gamma", ylabel="volumetric strain [%] (dilation +)")
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(a.out / f"{stem}.png", dpi=120)
    print(f"wrote {a.out / stem}.csv and .png")


if __name__ == "__main__":
    main()

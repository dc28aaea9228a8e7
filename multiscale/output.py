"""Result files shared by every kind of run: history CSV, summary.json, PNG plots.

``history.csv`` starts with ``#`` comment lines stating units and sign conventions, then a header row.
Everything is written by MPI rank 0 only (callers pass ``rank``); numbers use ``repr`` precision.
"""
from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

HISTORY_HEADER = [
    "units: SI (Pa, m/m); stresses and strains tension positive, except p",
    "p = -tr(sigma)/3 is the pressure, compression positive; q = sqrt(3/2)|s|",
    "eps_v = tr(eps) (dilation positive); eps_s = sqrt(2/3)|dev eps|; stress_ratio = -I2/I1 = -|s|/tr(sigma)",
]


def write_csv(path: Path, columns: Mapping[str, Sequence], comments: Iterable[str] = ()) -> Path:
    """Write equal-length columns with a header row, preceded by ``# comment`` lines."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = list(columns)
    cols = [np.asarray(columns[k]) for k in names]
    n = {len(c) for c in cols}
    if len(n) > 1:
        raise ValueError(f"columns of unequal length: { {k: len(c) for k, c in zip(names, cols)} }")
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        for c in comments:
            f.write(f"# {c}\n")
        w = csv.writer(f)
        w.writerow(names)
        for row in zip(*cols):
            w.writerow([_fmt(v) for v in row])
    os.replace(tmp, path)
    return path


def _fmt(v):
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """Read a CSV written by :func:`write_csv` (or any CSV with ``#`` comments) into float columns."""
    with open(path) as f:
        rows = [r for r in csv.reader(line for line in f if not line.startswith("#"))]
    names, data = rows[0], rows[1:]
    out = {}
    for j, k in enumerate(names):
        try:
            out[k] = np.array([float(r[j]) for r in data])
        except ValueError:
            out[k] = np.array([r[j] for r in data])
    return out


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o


def write_summary(path: Path, summary: Mapping) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    os.replace(tmp, path)
    return path


def pyplot():
    """matplotlib.pyplot with the non-interactive Agg backend (no display needed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _figure(v) -> str | None:
    """A scalar of a summary as shown on the terminal (None: not a headline figure)."""
    if isinstance(v, bool) or isinstance(v, np.bool_):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.4g}"
    return None


def headline(summary: Mapping, width: int = 110) -> list[str]:
    """The figures of a summary.json for the terminal, compactly: top-level numbers (and short strings)
    one a line as ``key: value``, then one line per nested table with its numbers, as
    ``independent: max_stress_ratio_error 0.0035, cost_relative_to_dns 2.21, ...``. Numbers with four
    significant digits; lists, long strings and tables nested deeper are left to summary.json."""
    lines = []
    nested = []
    for k, v in summary.items():
        if isinstance(v, Mapping):
            nested.append((k, v))
            continue
        f = _figure(v)
        if f is None and isinstance(v, str) and len(v) <= 40:
            f = v
        if f is not None:
            lines.append(f"  {k}: {f}")
    for k, v in nested:
        items = [f"{kk} {f}" for kk, vv in v.items() if (f := _figure(vv)) is not None]
        line = f"  {k}: "
        for i, item in enumerate(items):          # wrapped between items, never inside one
            sep = ", " if i < len(items) - 1 else ""
            if len(line) + len(item) > width and line.strip() and not line.endswith(": "):
                lines.append(line.rstrip())
                line = "      "
            line += item + sep
        if items:
            lines.append(line)
    return lines


def long_columns(curves: Iterable[tuple[Mapping, Mapping]], keys: Sequence[str]) -> dict[str, list]:
    """Long-format CSV columns of several curves: ``curves`` yields ``(labels, columns)``, ``labels`` the
    scalar columns naming the curve (repeated on each of its rows), ``columns`` arrays of which ``keys``
    are written. Returns ``{label..., key...: list}`` for :func:`write_csv`."""
    out: dict[str, list] = {}
    for labels, cols in curves:
        m = len(np.asarray(cols[keys[0]]))
        for k, v in labels.items():
            out.setdefault(k, []).extend([v] * m)
        for k in keys:
            out.setdefault(k, []).extend(list(np.asarray(cols[k])))
    return out


def two_panel_plot(path: Path, lines: Iterable[tuple], xlabel: str, ylabels: tuple[str, str], title: str) -> Path:
    """PNG of two panels against one abscissa (a stress ratio and a volumetric strain, say): ``lines``
    yields ``(x, y_left, y_right, style, label)``; the title goes over the left panel, the legend in it."""
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for x, y0, y1, style, label in lines:
        ax[0].plot(x, y0, style, label=label)
        ax[1].plot(x, y1, style, label=label)
    ax[0].set(xlabel=xlabel, ylabel=ylabels[0], title=title)
    ax[1].set(xlabel=xlabel, ylabel=ylabels[1])
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)

"""Reader for drained triaxial test files (the format of ``demos/data/ottawa_f65``).

A test file is a CSV with ``#`` comment lines, then a header with (at least) the columns

    eps_a_pct   axial strain [%], **compression positive** (negative in an extension test)
    sr          sigma1'/sigma3', major over minor effective principal stress (>= 1)
    eps_v_pct   volumetric strain [%], **compression positive** (dilation negative)

This is the geotechnical convention of the data. The reader converts everything, once, to the package's
convention: tension positive, SI (m/m, Pa), axial direction z, radial x = y.

The path is read from the file: if the axial strain ends negative (lengthening in the data's convention)
the test is a triaxial **extension** (radial stress held, axial stress reduced; sigma1' is radial), else a
triaxial **compression** (radial stress held, axial shortening; sigma1' is axial). In both the held
radial stress is the confining stress given by the caller (``confining``, a positive magnitude in Pa).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import MultiscaleError

COLUMNS = ("eps_a_pct", "sr", "eps_v_pct")
COMPRESSION, EXTENSION = "triaxial_compression", "triaxial_extension"


class LabDataError(MultiscaleError, ValueError):
    """A test file that cannot be read as a drained triaxial test; the message names file and row."""


@dataclass
class LabTest:
    """One drained triaxial test, tension positive, SI.

    eps_zz  (m,) axial strain (negative = shortening)
    eps_v   (m,) volumetric strain tr(eps) (positive = dilation)
    sr      (m,) sigma1/sigma3 of the compressive principal stresses (>= 1)
    """

    path: Path
    path_kind: str
    confining: float
    eps_zz: np.ndarray
    eps_v: np.ndarray
    sr: np.ndarray
    comments: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.path.stem

    @property
    def is_extension(self) -> bool:
        return self.path_kind == EXTENSION

    def __len__(self):
        return self.eps_zz.size

    # -- strains -----------------------------------------------------------------------------
    @property
    def eps_rr(self) -> np.ndarray:
        """Radial strain eps_xx = eps_yy = (eps_v - eps_zz)/2."""
        return 0.5 * (self.eps_v - self.eps_zz)

    @property
    def axial(self) -> np.ndarray:
        """|eps_zz|: the axial strain magnitude, increasing along the test."""
        return np.abs(self.eps_zz)

    @property
    def eps_s(self) -> np.ndarray:
        """sqrt(2/3)|dev eps| = (2/3)|eps_zz - eps_rr|."""
        return (2.0 / 3.0) * np.abs(self.eps_zz - self.eps_rr)

    def strain(self) -> np.ndarray:
        """(m, 6) Mandel strain."""
        e = np.zeros((len(self), 6))
        e[:, 0] = e[:, 1] = self.eps_rr
        e[:, 2] = self.eps_zz
        return e

    # -- stresses (tension positive, Pa) ------------------------------------------------------
    @property
    def sig_rr(self) -> np.ndarray:
        return np.full(len(self), -self.confining)

    @property
    def sig_zz(self) -> np.ndarray:
        """Axial stress: -sr*confining in compression, -confining/sr in extension."""
        if self.is_extension:
            return -self.confining / self.sr
        return -self.confining * self.sr

    def stress(self) -> np.ndarray:
        """(m, 6) Mandel stress."""
        s = np.zeros((len(self), 6))
        s[:, 0] = s[:, 1] = self.sig_rr
        s[:, 2] = self.sig_zz
        return s

    @property
    def p(self) -> np.ndarray:
        """Pressure -tr(sigma)/3, compression positive [Pa]."""
        return -(2.0 * self.sig_rr + self.sig_zz) / 3.0

    @property
    def q(self) -> np.ndarray:
        """q = |sigma_zz - sigma_rr| [Pa] (axisymmetric)."""
        return np.abs(self.sig_zz - self.sig_rr)


def _fail(path, msg):
    raise LabDataError(f"{path}: {msg}")


def read_test(path: str | Path, confining: float) -> LabTest:
    """Read one test file; ``confining`` is the held radial stress magnitude [Pa] (> 0)."""
    path = Path(path)
    if not (isinstance(confining, (int, float)) and math.isfinite(confining) and confining > 0):
        _fail(path, f"confining stress must be a positive number of Pa, got {confining!r}")
    if not path.is_file():
        _fail(path, "test file not found")
    comments, rows = [], []
    try:
        with open(path, newline="", encoding="utf-8") as f:
            for line in f:
                if line.startswith("#"):
                    comments.append(line[1:].strip())
                elif line.strip():
                    rows.append(line)
    except UnicodeDecodeError as e:
        _fail(path, f"not a text file (byte {e.start} is not UTF-8); a test file is a CSV with the columns "
                    f"{', '.join(COLUMNS)}")
    except OSError as e:
        _fail(path, f"cannot read the test file: {e.strerror or e}")
    if not rows:
        _fail(path, "no header row")
    table = list(csv.reader(rows))
    header = [h.strip() for h in table[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        _fail(path, f"missing column(s) {', '.join(missing)}; need {', '.join(COLUMNS)} "
                    f"(got {', '.join(header)})")
    idx = [header.index(c) for c in COLUMNS]
    data = []
    for i, r in enumerate(table[1:], start=2):
        if len(r) > len(header):
            _fail(path, f"data row {i} has {len(r)} values but the header has {len(header)} columns "
                        f"({', '.join(header)}): {','.join(r)!r}")
        try:
            vals = [float(r[j]) for j in idx]
        except (ValueError, IndexError):
            _fail(path, f"data row {i}: not three numbers: {','.join(r)!r}")
        if not all(math.isfinite(v) for v in vals):
            _fail(path, f"data row {i}: non-finite value")
        data.append(vals)
    if len(data) < 10:
        _fail(path, f"only {len(data)} data rows; a test needs at least 10")
    a = np.array(data)
    ea, sr, ev = a[:, 0], a[:, 1], a[:, 2]
    sign = np.sign(ea[np.argmax(np.abs(ea))])
    if sign == 0:
        _fail(path, "axial strain is zero throughout")
    mag = sign * ea
    if np.any(np.diff(mag) <= 0):
        i = int(np.nonzero(np.diff(mag) <= 0)[0][0]) + 3
        _fail(path, f"axial strain must change monotonically (no unloading); it does not at data row {i}")
    if abs(ea[0]) > 0.05 * abs(ea).max():
        _fail(path, f"the test must start at (near) zero axial strain, first value {ea[0]}%")
    if np.any(sr < 0.95):
        _fail(path, f"sr = sigma1'/sigma3' must be >= 1, min {sr.min()}")
    sr = np.maximum(sr, 1.0)
    # shift to start exactly at zero strain (the tests start from the consolidated state)
    ea, ev = ea - ea[0], ev - ev[0]
    kind = EXTENSION if sign < 0 else COMPRESSION
    return LabTest(path=path, path_kind=kind, confining=float(confining),
                   eps_zz=-ea / 100.0, eps_v=-ev / 100.0, sr=sr, comments=comments)

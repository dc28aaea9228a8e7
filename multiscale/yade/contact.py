"""The YADE contact law on two spheres, for checking it against LIGGGHTS' formulas (SI units)."""
from __future__ import annotations

from pathlib import Path

from . import script
from .runner import YadeRunner


def two_spheres(workdir, *, E: float = 1.0e8, nu: float = 0.3, r: float = 5.0e-4, overlap1: float = 1.0e-6,
                shear: float = 1.0e-8, overlap2: float = 4.0e-6, binary: str = "yade") -> dict:
    """Run :func:`multiscale.yade.script.render_two_spheres` in ``workdir``: returns ``Fn1`` [N], ``kn1``,
    ``ks1`` [N/m] at ``overlap1``; ``Fs_sheared`` [N] after the tangential ``shear``; ``Fs_closed``,
    ``ks2``, ``Fn2`` after closing to ``overlap2`` (the tangential force then tells an incremental
    shear law, ``ks1 shear``, from a total one, ``ks2 shear``)."""
    res = YadeRunner(binary, timeout=600).calculate(Path(workdir), script.render_two_spheres(
        E, nu, r, overlap1, shear, overlap2))
    return res.result

"""Which module runs which scenario ``kind`` (one module per kind in :mod:`multiscale.scenarios`).

Each entry is ``"module:function"``; the function has the signature
``run_scenario(root: Table, out: Path, *, resume: Path | None = None, check_only: bool = False) -> dict``
and returns the summary it also wrote to ``out/summary.json``; with ``check_only`` it reads and validates
the scenario (every key, and the files it names), then returns None having run and written nothing
(``multiscale check``). Imports are lazy, so a kind that needs dolfinx or LIGGGHTS costs
nothing to the others.

Under ``mpirun`` only the kind ``fem`` is distributed over the ranks; the kinds in :data:`SERIAL` run on
rank 0 alone while the other ranks wait (:func:`multiscale.parallel.on_rank0`): one set of files, one
LIGGGHTS process per cell, the serial result.
"""
from __future__ import annotations

import importlib

KINDS = {
    "material_point": "multiscale.scenarios.material_point:run_scenario",
    "lab_prediction": "multiscale.scenarios.lab_prediction:run_scenario",
    "fem": "multiscale.scenarios.fem:run_scenario",
    "dem_triaxial": "multiscale.scenarios.dem_triaxial:run_scenario",
    "dem_multiscale_triaxial": "multiscale.scenarios.dem_multiscale_triaxial:run_scenario",
    "shear_band": "multiscale.scenarios.shear_band:run_scenario",
}


# serial kinds -> modules whose import is collective (PETSc initialises on COMM_WORLD), for those that
# build an FE mesh (on MPI.COMM_SELF)
SERIAL = {"material_point": (), "lab_prediction": (), "dem_triaxial": (),
          "dem_multiscale_triaxial": ("dolfinx",), "shear_band": ("dolfinx",)}


def runner(kind: str):
    mod, fn = KINDS[kind].split(":")
    run = getattr(importlib.import_module(mod), fn)
    if kind not in SERIAL:
        return run

    def on_rank0(root, out, **kw):     # resume, check_only
        from .parallel import on_rank0 as _on_rank0
        return _on_rank0(run, root, out, collective_imports=SERIAL[kind], **kw)
    return on_rank0

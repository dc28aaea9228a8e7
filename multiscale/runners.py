"""Which module runs which scenario ``kind``.

Each entry is ``"module:function"``; the function has the signature
``run_scenario(root: Table, out: Path, *, resume: Path | None = None, check_only: bool = False) -> dict``
and returns the summary it also wrote to ``out/summary.json``; with ``check_only`` it reads and validates
the scenario (every key, and the files it names), then returns None having run and written nothing
(``multiscale check``). Imports are lazy, so a kind that needs dolfinx or LIGGGHTS costs
nothing to the others.
"""
from __future__ import annotations

import importlib

KINDS = {
    "material_point": "multiscale.material_point:run_scenario",
    "lab_prediction": "multiscale.lab.scenario:run_scenario",
    "fem": "multiscale.fem.scenario:run_scenario",
    "dem_triaxial": "multiscale.dem.scenario:run_scenario",
    "dem_multiscale_triaxial": "multiscale.coupling.triaxial:run_scenario",
    "shear_band": "multiscale.shear_band.scenario:run_scenario",
}


def runner(kind: str):
    mod, fn = KINDS[kind].split(":")
    return getattr(importlib.import_module(mod), fn)

"""The shipped demos reduced to test size: fewer steps, smaller meshes, smaller DEM cells, their structure
kept (kind, regions, loads, modes, sweeps). Used by tests/test_demos_mpi.py (serial against 2 ranks) and by
tools/compare_outputs.py (outputs before and after a refactoring). Plain Python: no pytest needed.
"""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEMOS = ROOT / "demos"
DATA = DEMOS / "data"

# demo -> (substitutions (regex, replacement) on the TOML text, needs LIGGGHTS)
REDUCE = {
    "biaxial": ([(r"cells = \[40, 80\]", "cells = [8, 16]"), (r"steps = 60", "steps = 6"),
                 (r"value = -0.12 ", "value = -0.024 "), (r"every = 5", "every = 3")], False),
    "single_element_triaxial": ([(r"steps = 200", "steps = 20"), (r"every = 10", "every = 5")], False),
    "true_triaxial": ([(r"steps = 160", "steps = 4")], False),
    "material_point_triaxial": ([(r"steps = 500", "steps = 50")], False),
    "ottawa_f65_lab": ([(r"step = 1e-3 ", "step = 1e-2 ")], False),
    "shear_band": ([(r"steps = 70", "steps = 6"), (r"axial_strain = 0.07", "axial_strain = 0.012")], False),
    "shear_band_imperfection": ([(r"steps = 70", "steps = 4"), (r"axial_strain = 0.07", "axial_strain = 0.008")],
                                False),
    "dem_triaxial": ([(r"n_particles = 1000", "n_particles = 150"), (r"axial_strain = 0.25", "axial_strain = 0.01"),
                      (r"n_records = 125", "n_records = 5")], True),
    "dem_triaxial_multiscale": ([(r"n_particles = 1000", "n_particles = 150"),
                                 (r"axial_strain = 0.10 ", "axial_strain = 0.004 "), (r"steps = 25 ", "steps = 2 ")],
                                True),
    "biaxial_dem": ([(r"cells = \[8, 16\]", "cells = [2, 2]"), (r"box = \[\[0.0, 0.0375\], \[0.00625, 0.04375\]\]",
                                                                        "box = [[0.0, 0.0], [0.025, 0.05]]"),
                     (r"n_particles = 400", "n_particles = 150"), (r"steps = 24 ", "steps = 2 "),
                     (r"value = -0.008 ", "value = -0.0005 ")], True),
    "shear_band_dem": ([(r"n_particles = 400", "n_particles = 150"), (r"steps = 70", "steps = 2"),
                        (r"axial_strain = 0.07", "axial_strain = 0.002")], True),
}
def reduced(name: str, folder: Path) -> Path:
    """The demo's TOML with the substitutions of REDUCE and absolute data paths, in ``folder``."""
    text = (DEMOS / f"{name}.toml").read_text()
    for pat, rep in REDUCE[name][0]:
        text, n = re.subn(pat, rep, text)
        if n < 1:
            raise ValueError(f"{name}: {pat!r} not found: the demo changed, update REDUCE")
    text = text.replace('"data/', f'"{DATA}/')
    f = folder / f"{name}.toml"
    f.write_text(text)
    return f

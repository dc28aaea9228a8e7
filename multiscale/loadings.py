"""TOML text of the standard loadings of an ``fem`` scenario, for the tests, the benchmarks and any
script that writes scenarios: the tail after ``[mesh]`` and ``[material]`` (``[initial_stress]``,
``[[dirichlet]]``, ``[[traction]]``, ``[stepping]``). SI units, tension positive (a negative top
displacement shortens the specimen; the pressures push on the faces).
"""
from __future__ import annotations


def biaxial_loading(top: float, steps: int, shear: float | None = None) -> str:
    """Plane-strain compression of a rectangle: isotropic 100 kPa, the base (ymin) fixed, the top
    (ymax) moved by ``top`` [m] in y (negative: shortening) and held in x (or moved by ``shear`` [m] in x:
    rough platens that shear), 100 kPa on the sides (xmin, xmax), ``steps`` load steps."""
    sx = "" if shear is None else f"value = {shear!r}\n"
    return f"""[initial_stress]
type = "isotropic"
pressure = 100e3
[[dirichlet]]
boundary = "ymin"
component = "all"
[[dirichlet]]
boundary = "ymax"
component = "x"
{sx}[[dirichlet]]
boundary = "ymax"
component = "y"
value = {top!r}
[[traction]]
boundary = "xmin"
pressure = 100e3
[[traction]]
boundary = "xmax"
pressure = 100e3
[stepping]
steps = {steps}
"""


def triaxial_box_loading(top: float, steps: int, *, xdmf: bool = True) -> str:
    """Triaxial compression of the unit box: isotropic 100 kPa, rollers on xmin/ymin/zmin,
    the top (zmax) moved by ``top`` [m] (negative: shortening), 100 kPa held on xmax and ymax, ``steps``
    load steps; ``xdmf = False`` writes no XDMF."""
    text = f"""[initial_stress]
type = "isotropic"
pressure = 100e3
[[dirichlet]]
boundary = "xmin"
component = "x"
[[dirichlet]]
boundary = "ymin"
component = "y"
[[dirichlet]]
boundary = "zmin"
component = "z"
[[dirichlet]]
boundary = "zmax"
component = "z"
value = {top!r}
[[traction]]
boundary = "xmax"
pressure = 100e3
[[traction]]
boundary = "ymax"
pressure = 100e3
[stepping]
steps = {steps}
"""
    return text if xdmf else text + "[output]\nxdmf = false\n"

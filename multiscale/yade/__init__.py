"""A second DEM engine: YADE's periodic cell, which takes any velocity gradient (shear and rotation
included). Only this package knows YADE script syntax (:mod:`multiscale.yade.script`). SI units,
tension positive."""
from .cell import YadeCell
from .params import YadeParams

__all__ = ["YadeCell", "YadeParams"]

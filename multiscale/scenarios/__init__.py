"""The scenario kinds, one module per kind (:data:`multiscale.runners.KINDS`): each reads its TOML
(:class:`multiscale.scenario.Table`), runs the libraries below it (``fem``, ``dem``, ``coupling``,
``lab``, :mod:`multiscale.material_point`) and writes its outputs. Nothing below imports this package.
"""

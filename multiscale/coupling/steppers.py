"""Continuum steppers for the coupled loop (:func:`multiscale.coupling.run.run_steps`).

A stepper solves one load step with frozen per-point friction and dilatancy and exposes the converged
point state. :class:`multiscale.material_point.MaterialPoint` is one; :class:`FEStepper` wraps an FE
:class:`multiscale.fem.problem.MechanicsProblem` (any mesh), and :func:`triaxial_brick` builds the
paper's section 5.2 element: one 8-node brick, rollers on x/y/z-min, confining traction on the
lateral faces, the top face displaced (SI units, tension positive, ``axial_strain`` < 0 shortens).
"""
from __future__ import annotations

import numpy as np


class FEStepper:
    """Load steps k = 1..steps of a :class:`MechanicsProblem` whose loads ramp over t in [0, 1].

    Automatic cut-back happens inside a step (the sub-steps use the same frozen parameters). ``eps`` and
    ``sig`` are the volume averages (1, 6), for histories; ``n_points`` the local quadrature points.
    """

    def __init__(self, problem, steps: int, newton=None):
        from ..fem.newton import LoadStepper, NewtonOptions, StepperOptions
        self.pb = problem
        self.steps = steps
        self.stepper = LoadStepper(problem, newton or NewtonOptions(), StepperOptions(dt=1.0 / steps))
        self.iterations = 0

    @property
    def n_points(self) -> int:
        return self.pb.qmap.n

    @property
    def eps(self):
        return self.pb.qmap.average("strain")[None]

    @property
    def sig(self):
        return self.pb.qmap.average("stress")[None]

    def step(self, k: int, friction, dilatancy):
        q = self.pb.qmap
        q.set_parameters(friction=np.asarray(friction, float), dilatancy=np.asarray(dilatancy, float))
        it0 = self.stepper.iterations
        self.stepper.advance(k / self.steps, hook=False)   # commits the converged (sub-)steps
        self.iterations = self.stepper.iterations - it0
        c = q.committed
        return c["strain"].copy(), c["stress"].copy(), c["gamma_p"].copy()

    def commit(self):
        """The FE stepper commits inside :meth:`step` (a cut-back step may be several sub-steps)."""

    def save(self) -> dict:
        ck = self.pb.checkpoint()
        out = {"u": ck["u"], "t": np.array(ck["t"])}
        out.update({f"q_{k}": v for k, v in ck["q"].items()})
        return out

    def load(self, d: dict):
        q = {k[2:]: np.array(v) for k, v in d.items() if k.startswith("q_")}
        self.pb.restore({"u": np.array(d["u"]), "t": float(d["t"]), "q": q})


def triaxial_brick(model, confining: float, axial_strain: float, steps: int, law=None,
                   path: str = "triaxial_compression"):
    """The section 5.2 element (one 8-node brick, 8 Gauss points) in drained triaxial compression (or
    ``path = "triaxial_extension"``: ``axial_strain`` > 0, the top stretched), radial pressure
    ``confining`` [Pa, magnitude], top displacement ``axial_strain`` x height (tension positive)."""
    from mpi4py import MPI
    from ..fem.drivers import specimen
    from ..parameters import Constant
    # one element on one process: the kind that uses it runs on rank 0 alone under mpirun
    pb = specimen(model, law or Constant(0.0, 0.0), path, confining, axial_strain,
                  comm=MPI.COMM_SELF)
    return FEStepper(pb, steps)

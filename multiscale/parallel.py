"""MPI job control: a failure on any rank ends the whole job, and serial kinds run on rank 0 only.

Under ``mpirun -n N multiscale run ...`` every rank runs the command line. Two rules keep such a job
from hanging or clobbering its own files:

* **A failure ends the job.** An exception that reaches the command line on one rank would leave the
  other ranks waiting for ever in their next collective call. :func:`expected_error` (a
  :class:`~multiscale.errors.MultiscaleError`: one line, no traceback, exit code 2) first waits up to
  :data:`AGREE_S` seconds for every other rank to fail too (a scenario error found identically on all
  ranks): then rank 0 prints the message once and every rank exits with 2. If the other ranks do not
  follow, the failing rank prints its message (naming its rank) and aborts the communicator.
  :func:`unexpected_error` (any other exception, a bug) prints the traceback with the rank and
  aborts at once. Serially both behave as before (print and return 2; re-raise).
* **Serial kinds run on rank 0.** Kinds that are not distributed (material point, lab prediction,
  DEM triaxial, the multiscale triaxial, the shear band) are run by :func:`on_rank0`: rank 0 does the
  work alone (on ``MPI.COMM_SELF`` wherever an FE mesh is built) and writes every file, including the
  one LIGGGHTS working folder (PETSc, which initialises on the whole job, is imported on every rank
  first where the kind builds an FE mesh); the other ranks wait without spinning (polled every :data:`POLL_S` s) and then
  return rank 0's summary. While they wait they serve rank 0: work it hands out with :func:`call_on`
  (the DEM cells of the cell farm, so that a serial kind's cells run on every rank) is run there. An expected error on rank 0 is raised on
  every rank, so it is reported once and the job exits 2.

The messages of this module travel on three duplicates of ``COMM_WORLD`` made by :func:`start` (one for
the error agreement, one for :func:`on_rank0`, one for the work served to rank 0), so they can never be matched by a collective call of
the computation nor by each other. :func:`start` is collective: the command line
calls it on every rank before any work.
"""
from __future__ import annotations

import pickle
import sys
import time
import traceback

POLL_S = 0.05     # s between two tests of a pending non-blocking barrier
AGREE_S = 10.0    # s a failing rank waits for the other ranks to fail too before it aborts the job

_control = None   # duplicate of COMM_WORLD for the error agreement (made by start())
_serial = None    # another one for on_rank0, so that its messages never meet the error agreement's
_farm = None      # a third one for the work that rank 0 hands to the waiting ranks (call_on / serve)
_leading = False  # True on rank 0 while it runs a serial kind in on_rank0 (the other ranks serve)
TAG_CALL, TAG_RESULT = 11, 12


def _mpi():
    try:
        from mpi4py import MPI
        return MPI
    except ImportError:   # mpi4py missing: serial
        return None


def rank() -> int:
    MPI = _mpi()
    return MPI.COMM_WORLD.rank if MPI is not None else 0


def size() -> int:
    MPI = _mpi()
    return MPI.COMM_WORLD.size if MPI is not None else 1


def start():
    """Collective, on every rank before any work: the private communicator of this module."""
    global _control, _serial, _farm
    if _control is None and size() > 1:
        _control = _mpi().COMM_WORLD.Dup()
        _serial = _mpi().COMM_WORLD.Dup()
        _farm = _mpi().COMM_WORLD.Dup()


def _wait(req, timeout: float | None = None) -> bool:
    """Poll a request until it completes (True) or ``timeout`` seconds pass (False), sleeping between
    tests so that a waiting rank leaves its core to the ranks (and LIGGGHTS processes) at work."""
    end = None if timeout is None else time.monotonic() + timeout
    while not req.Test():
        if end is not None and time.monotonic() > end:
            return False
        time.sleep(POLL_S)
    return True


def _abort(code: int):
    sys.stdout.flush()
    sys.stderr.flush()
    _mpi().COMM_WORLD.Abort(code)


def expected_error(message: str, code: int = 2) -> int:
    """Report an expected failure (one line, no traceback) and return the exit code ``code``.

    Under MPI: if every rank fails within :data:`AGREE_S` s, rank 0 prints each distinct message once
    and all ranks return ``code``; otherwise this rank prints its message and aborts the job."""
    n = size()
    if n == 1:
        print(message, file=sys.stderr, flush=True)
        return code
    r = rank()
    if _control is None or not _wait(_control.Ibarrier(), AGREE_S):
        print(f"{message} (rank {r} of {n}; ending the job)", file=sys.stderr, flush=True)
        _abort(code)
    msgs = _control.allgather(message)
    if r == 0:
        distinct = list(dict.fromkeys(msgs))
        for m in distinct:
            ranks = [i for i, x in enumerate(msgs) if x == m]
            tag = "" if len(distinct) == 1 else f" (rank{'s' if len(ranks) > 1 else ''} {', '.join(map(str, ranks))})"
            print(m + tag, file=sys.stderr, flush=True)
    return code


def unexpected_error(code: int = 1):
    """Under MPI: print the current exception's traceback with this rank's number and abort the job
    (the other ranks may be waiting in a collective call). Serially: do nothing (the caller re-raises
    and Python prints the traceback)."""
    n = size()
    if n == 1:
        return
    print(f"multiscale: unexpected error on rank {rank()} of {n}; ending the job:", file=sys.stderr)
    traceback.print_exc()
    _abort(code)


def helper_ranks() -> list[int]:
    """The ranks that serve rank 0 while it runs a serial kind (:func:`on_rank0`): ``[1, ..., N-1]`` on
    rank 0 inside :func:`on_rank0` under ``mpirun -n N``, else ``[]``. Work goes to them with
    :func:`call_on` (the cell farm, :mod:`multiscale.coupling.farm`, does so for the DEM cells)."""
    return list(range(1, size())) if _leading else []


def call_on(dest: int, target: str, payload) -> None:
    """Rank 0, inside :func:`on_rank0`: ask helper rank ``dest`` to run ``target(payload)``
    (``"module:function"``, imported there; ``payload`` pickled) and to send back its result, which
    :func:`result_of` collects. Does not wait."""
    if dest not in helper_ranks():
        raise ValueError(f"rank {dest} is not serving (helper ranks: {helper_ranks()})")
    _farm.send(("call", target, payload), dest=dest, tag=TAG_CALL)


def result_of(src: int):
    """The result of the last :func:`call_on` to rank ``src`` (waits without spinning)."""
    while not _farm.Iprobe(source=src, tag=TAG_RESULT):
        time.sleep(POLL_S / 10)
    return _farm.recv(source=src, tag=TAG_RESULT)


def _serve():
    """A rank other than 0 inside :func:`on_rank0`: run what rank 0 sends (:func:`call_on`) until it
    says it is done. An exception here is a bug (expected failures travel in the results): the job
    ends with its traceback (:func:`unexpected_error`)."""
    import importlib
    while True:
        while not _farm.Iprobe(source=0, tag=TAG_CALL):
            time.sleep(POLL_S / 10)     # a short wait: rank 0 waits for the answer of every cell update
        msg = _farm.recv(source=0, tag=TAG_CALL)
        if msg[0] == "done":
            return
        try:
            mod, name = msg[1].split(":")
            out = getattr(importlib.import_module(mod), name)(msg[2])
        except BaseException:
            unexpected_error()
            raise
        _farm.send(out, dest=0, tag=TAG_RESULT)


def on_rank0(fn, *args, collective_imports=(), **kwargs):
    """``fn(*args, **kwargs)`` on rank 0 only; its result is returned on every rank.

    ``collective_imports``: modules whose import is collective over ``COMM_WORLD`` and that ``fn`` uses
    (``petsc4py.PETSc``, hence ``dolfinx``: PETSc initialises on the world communicator), imported on
    every rank first. The other ranks then wait (sleeping) for rank 0. An expected error of rank 0 (a
    :class:`~multiscale.errors.MultiscaleError` or ``FileNotFoundError``, what the command line prints
    as one line) is raised on every rank; any other exception aborts the job from rank 0 with its
    traceback (:func:`unexpected_error`). Serially this is just ``fn(*args, **kwargs)``."""
    if size() == 1:
        return fn(*args, **kwargs)
    import importlib
    from .errors import MultiscaleError
    start()                      # collective: every rank is here
    for m in collective_imports:
        importlib.import_module(m)
    ctl = _serial
    global _leading
    if rank() == 0:
        _leading = True
        try:
            outcome = ("ok", fn(*args, **kwargs))
        except (MultiscaleError, FileNotFoundError) as e:
            outcome = ("error", e)
        except Exception:
            unexpected_error()      # the other ranks wait in this function: end the job here
            raise
        finally:
            _leading = False
        for r in range(1, size()):
            _farm.send(("done",), dest=r, tag=TAG_CALL)
        try:
            pickle.dumps(outcome)
        except Exception:         # an unpicklable summary or exception: send what the others need
            outcome = ("error", MultiscaleError(str(outcome[1]))) if outcome[0] == "error" else ("ok", None)
        _wait(ctl.Ibarrier())
        ctl.bcast(outcome, root=0)
    else:
        _serve()
        _wait(ctl.Ibarrier())
        outcome = ctl.bcast(None, root=0)
    if outcome[0] == "error":
        raise outcome[1]
    return outcome[1]

"""The worker process of the library engine: one LIGGGHTS instance, decks run command by command.

Started by :mod:`multiscale.dem.engine` as ``python .../multiscale/dem/worker.py SLOT REPLY_FD LIBRARY``
(a script, so that it imports only :mod:`multiscale.dem.library`, not the package and numpy)
(its own session, parent-death signal SIGKILL). Requests arrive as JSON lines on stdin, replies
leave as JSON lines on the file descriptor ``REPLY_FD``:

* start: ``{"ready": true, "pid", "rss_kb", "malloc_tuned"}`` (:func:`keep_freed_memory`) once the instance is open (or ``{"ready": false,
  "error"}`` if the library cannot be loaded);
* ``{"op": "run", "seq", "dir", "deck", "log", "screen"}``: in directory ``dir`` (the worker changes
  into it: decks name their files relative to it), the log of the run goes to ``log`` (LIGGGHTS
  ``log`` command), its screen output (C ``stdout``, where an instance opened without ``-screen``
  prints; Open MPI's messages on ``stderr`` too) to ``screen``, as with the ``liggghts`` binary; the
  deck's commands run one by one (:func:`multiscale.dem.library.run_commands`); then the log is
  closed and ``clear`` drops the cell, so that nothing of it stays between runs. Two optional keys
  make a cell *resident* (:mod:`multiscale.dem.engine`): ``"keep": TOKEN`` leaves the instance as
  the deck ended (no ``clear``; the end state of an advance, which the parent is about to commit),
  and ``"resume": {"file", "token"}`` runs the commands of ``file`` (the continuation that
  :func:`multiscale.dem.deck.resident_plan` cut from the deck) instead of the deck when the instance
  still holds the state kept under ``token``; otherwise the deck runs whole, after a ``clear`` of
  whatever was held. Reply ``{"seq", "ok", "error", "resumed", "held", "rss_kb", "hwm_kb",
  "exec_s", "cpu_s", "cpu_run_s"}``; ``rss_kb`` is the resident size at the end of the deck, before
  ``clear`` (the instance holding the cell); ``cpu_s`` the worker's CPU seconds for the request,
  ``cpu_run_s`` those inside the deck's ``run`` commands. A *restore* (the committed state set up
  again after a probe, :func:`multiscale.dem.deck.restore_deck`) is an ordinary run with ``keep``,
  which the parent sends without waiting for its reply;
* ``{"op": "quit"}``.

Before each command, its index is written to the shared slot (the file ``SLOT``, mapped: 8 bytes run
sequence, 8 bytes command index), so that the parent names the command during which the worker
died (a LIGGGHTS ``ERROR`` ends this process; so does a kill).

Between runs LIGGGHTS keeps its input state across ``clear`` (``Input`` and its variables are not
reset): every variable a deck defined is deleted before the next run (a loop variable left by a loop
that ended early would otherwise make the next ``variable itR loop N`` a no-op), so each run starts
as a fresh process does.
"""
from __future__ import annotations

import ctypes
import json
import mmap
import os
import struct
import sys
import time

if __package__:
    from . import library
else:   # run as a script (how engine.Worker starts it): no import of the multiscale package (numpy, ...)
    import library

SLOT_SIZE = 16


def _status_kb(key: str) -> int:
    try:
        with open("/proc/self/status") as f:
            for ln in f:
                if ln.startswith(key + ":"):
                    return int(ln.split()[1])
    except OSError:
        pass
    return 0


def _libc():
    libc = ctypes.CDLL(None)
    libc.fflush.argtypes = [ctypes.c_void_p]
    return libc


# glibc mallopt parameters (malloc.h)
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
#: keep freed memory in the process: every run rebuilds the cell (meshes, neighbour lists, atom
#: arrays) and ``clear`` frees it again; with glibc's defaults the large blocks are mmap'ed and
#: unmapped each time, and every run pays their page faults again (measured: 0.25 M minor faults and
#: ~1 s of system time per 400 deck heads, ~2x the head's cost). Placement only: no arithmetic changes
#: (the engines' bit-for-bit parity tests hold).
MALLOC_TUNING = ((M_MMAP_THRESHOLD, 32 << 20), (M_TRIM_THRESHOLD, 1 << 30), (M_TOP_PAD, 64 << 20))


def keep_freed_memory(libc) -> bool:
    """Apply :data:`MALLOC_TUNING` (before the instance allocates anything); False if the C library
    refused (not glibc), which costs only time."""
    try:
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        return all(libc.mallopt(p, v) == 1 for p, v in MALLOC_TUNING)
    except AttributeError:
        return False


def _quiet_stdio(libc) -> int:
    """C ``stdout`` line-buffered (LIGGGHTS' screen: a line printed right before an abort is kept), file
    descriptors 1 and 2 to ``/dev/null`` between runs; returns that descriptor."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        stdout_p = ctypes.c_void_p.in_dll(libc, "stdout")
        libc.setvbuf.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_size_t]
        libc.setvbuf(stdout_p, None, 1, 0)   # _IOLBF
    except (ValueError, AttributeError):
        pass
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    return devnull


class _Cell:
    """The worker's instance and what it holds between runs (see the module docstring)."""

    def __init__(self, inst, libc, slot, devnull: int):
        self.inst, self.libc, self.slot, self.devnull = inst, libc, slot, devnull
        self.variables: set[str] = set()
        self.held = None       # token of the run whose end state the instance holds (a resident cell), or None
        self.dirty = False     # the instance holds something (not cleared since its last run)
        self.resumed = False   # the current run continues the held state
        self.cpu_run = 0.0     # CPU seconds of the current run's `run` commands

    def _commands(self, req: dict):
        """The commands to run for ``req``: the continuation if it resumes the held state, else the deck
        (after a ``clear`` of whatever is held); :attr:`resumed` says which."""
        resume = req.get("resume")
        if resume and self.held is not None and resume.get("token") == self.held:
            text = open(resume["file"]).read()      # the instance holds this deck's start state
            self.resumed = True
        else:
            text = open(req["deck"]).read()
            if self.dirty:                          # a held (or failed) state: start afresh
                self.inst.command("clear")
                self.dirty = False
        self.held = None
        cmds = library.deck_commands(text)
        library.check_deck(cmds)
        return cmds

    def _execute(self, req: dict, cmds) -> tuple[str | None, bool]:
        """Run ``cmds`` with the run's screen and log files; (error, fatal)."""
        inst = self.inst
        for name in sorted(self.variables):
            inst.command(f"variable {name} delete")
        for _, c in cmds:
            w = library._first_words(c)
            if len(w) >= 2 and w[0] == "variable":
                self.variables.add(w[1])
        fd = os.open(req["screen"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.libc.fflush(None)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        inst.command(f"log {req['log']}")
        self.dirty = True
        err, fatal = None, False
        # CPU seconds inside the `run` commands (time stepping and each run's set-up), for the replies
        is_run = [library._first_words(c)[:1] == ["run"] for _, c in cmds]
        clock = [None, 0.0]              # command being executed, its start [CPU s]

        def at(k):
            struct.pack_into("q", self.slot, 8, k)
            t = time.process_time()
            if clock[0] is not None and is_run[clock[0]]:
                self.cpu_run += t - clock[1]
            clock[0], clock[1] = k, t
        try:
            library.run_commands(inst, cmds, at=at)
        except RuntimeError as e:
            err, fatal = str(e), True    # LIGGGHTS is still scanning for a label: replace the worker
        at(-2)
        inst.command("log none")
        return err, fatal

    def run(self, req: dict) -> dict:
        """One ``run`` request: the reply."""
        seq = int(req["seq"])
        struct.pack_into("qq", self.slot, 0, seq, -1)
        t0 = time.perf_counter()
        err, fatal = None, False
        self.resumed = False
        self.cpu_run = 0.0
        c0 = time.process_time()
        try:
            os.chdir(req["dir"])
            cmds = self._commands(req)
            err, fatal = self._execute(req, cmds)
        except (OSError, ValueError) as e:
            err = str(e)
        finally:
            self.libc.fflush(None)
            os.dup2(self.devnull, 1)
            os.dup2(self.devnull, 2)
        rss = _status_kb("VmRSS")
        keep = req.get("keep")
        if not fatal and self.dirty:
            if keep and err is None:
                self.held = str(keep)    # the end state stays; the parent resumes it only once committed
            else:
                self.inst.command("clear")
                self.dirty = False
        return {"seq": seq, "ok": err is None, "error": err, "fatal": fatal, "resumed": self.resumed,
                "held": self.held is not None, "rss_kb": rss,
                "hwm_kb": _status_kb("VmHWM"), "rss_after_clear_kb": _status_kb("VmRSS"),
                "exec_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "cpu_run_s": self.cpu_run}


def main(argv):
    slot_path, reply_fd, libpath = argv[0], int(argv[1]), argv[2]
    reply = os.fdopen(reply_fd, "w", buffering=1)

    def send(obj):
        reply.write(json.dumps(obj) + "\n")
        reply.flush()

    libc = _libc()
    tuned = keep_freed_memory(libc)
    devnull = _quiet_stdio(libc)
    with open(slot_path, "r+b") as f:
        slot = mmap.mmap(f.fileno(), SLOT_SIZE)
    try:
        lib = library.Library(libpath)
    except OSError as e:
        send({"ready": False, "error": str(e)})
        return 3
    rewind = slot_path + ".in"            # 'jump SELF' rewinds the instance's input file: an empty one
    open(rewind, "w").close()
    inst = lib.open(["-in", rewind, "-log", "none", "-echo", "none"])
    send({"ready": True, "pid": os.getpid(), "rss_kb": _status_kb("VmRSS"), "malloc_tuned": tuned})
    cell = _Cell(inst, libc, slot, devnull)
    for line in sys.stdin:
        req = json.loads(line)
        if req.get("op") == "quit":
            break
        rep = cell.run(req)
        send(rep)
        if rep["fatal"]:
            return 4
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

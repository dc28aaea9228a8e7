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
  "exec_s"}``; ``rss_kb`` is the resident size at the end of the deck, before ``clear`` (the
  instance holding the cell);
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


def main(argv):
    slot_path, reply_fd, libpath = argv[0], int(argv[1]), argv[2]
    reply = os.fdopen(reply_fd, "w", buffering=1)

    def send(obj):
        reply.write(json.dumps(obj) + "\n")
        reply.flush()

    devnull = os.open(os.devnull, os.O_WRONLY)
    libc = _libc()
    tuned = keep_freed_memory(libc)
    # LIGGGHTS' screen is C stdout: line-buffered, so that a line printed right before an abort is kept
    try:
        stdout_p = ctypes.c_void_p.in_dll(libc, "stdout")
        libc.setvbuf.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_size_t]
        libc.setvbuf(stdout_p, None, 1, 0)   # _IOLBF
    except (ValueError, AttributeError):
        pass
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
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
    variables: set[str] = set()
    held = None       # token of the run whose end state the instance holds (a resident cell), or None
    dirty = False     # the instance holds something (not cleared since its last run)
    for line in sys.stdin:
        req = json.loads(line)
        if req.get("op") == "quit":
            break
        seq = int(req["seq"])
        struct.pack_into("qq", slot, 0, seq, -1)
        t0 = time.perf_counter()
        err = None
        fatal = False
        resume, keep = req.get("resume"), req.get("keep")
        resumed = False
        try:
            os.chdir(req["dir"])
            if resume and held is not None and resume.get("token") == held:
                text = open(resume["file"]).read()      # the instance holds this deck's start state
                resumed = True
            else:
                text = open(req["deck"]).read()
                if dirty:                               # a held (or failed) state: start afresh
                    inst.command("clear")
                    dirty = False
            held = None
            cmds = library.deck_commands(text)
            library.check_deck(cmds)
            for name in sorted(variables):
                inst.command(f"variable {name} delete")
            for _, c in cmds:
                w = library._first_words(c)
                if len(w) >= 2 and w[0] == "variable":
                    variables.add(w[1])
            fd = os.open(req["screen"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            libc.fflush(None)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            os.close(fd)
            inst.command(f"log {req['log']}")
            dirty = True
            try:
                library.run_commands(inst, cmds, at=lambda k: struct.pack_into("q", slot, 8, k))
            except RuntimeError as e:
                err, fatal = str(e), True    # LIGGGHTS is still scanning for a label: replace the worker
            struct.pack_into("q", slot, 8, -2)
            inst.command("log none")
        except (OSError, ValueError) as e:
            err = str(e)
        finally:
            libc.fflush(None)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
        rss = _status_kb("VmRSS")
        if not fatal and dirty:
            if keep and err is None:
                held = str(keep)         # the end state stays; the parent resumes it only once committed
            else:
                inst.command("clear")
                dirty = False
        send({"seq": seq, "ok": err is None, "error": err, "fatal": fatal, "resumed": resumed,
              "held": held is not None, "rss_kb": rss,
              "hwm_kb": _status_kb("VmHWM"), "rss_after_clear_kb": _status_kb("VmRSS"),
              "exec_s": time.perf_counter() - t0})
        if fatal:
            return 4
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

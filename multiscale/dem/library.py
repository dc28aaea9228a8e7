"""LIGGGHTS as a library (``libliggghts.so.3``, Debian package ``libliggghts3``), through ctypes.

This module is loaded by the worker process (:mod:`multiscale.dem.worker`), never by the process that
drives the cells: a LIGGGHTS ``ERROR`` inside the library ends the calling process (``Error::all``
closes the log, calls ``MPI_Finalize`` and ``exit(1)``; ``Error::one`` calls ``MPI_Abort``).

What it holds:

* :class:`Library` / :class:`Instance`: ``lammps_open_no_mpi``, ``lammps_command``, ``lammps_close``.
* :func:`deck_commands`: a deck's text cut into the commands LIGGGHTS' own reader would hand to its
  parser (``Input::file`` of 3.8.0: a line whose last non-blank character is ``&`` continues on the
  next one, the ``&`` being overwritten by that line; trailing blanks are cut). Comments, quotes and
  ``$`` substitution are left to LIGGGHTS (``Input::one`` parses each command exactly as the file
  reader does).
* :func:`run_commands`: the commands executed one by one, with ``jump SELF label`` (the decks' relaxation
  loops) done as the file reader does it: LIGGGHTS sets its label scan itself (``Input::jump``);
  the reader then starts again at the top of the file and LIGGGHTS skips every command until the
  label. Whether a ``jump`` (also one inside an ``if``) took effect is seen with a probe command that
  LIGGGHTS skips only while scanning for a label (``variable <name> delete``, a no-op otherwise).
* :func:`check_deck`: refuses what only a file reader can do (``include``, ``jump FILE``,
  ``jump SELF`` without a label) with a clear message, before any work.

Pure Python apart from the library calls; no LIGGGHTS deck is written here (that is
:mod:`multiscale.dem.deck`).
"""
from __future__ import annotations

import ctypes
import re

LIBRARY = "libliggghts.so.3"
INSTALL_HINT = ("install it with: apt-get update && DEBIAN_FRONTEND=noninteractive "
                "apt-get install -y --no-install-recommends libliggghts3")

_C_SPACE = " \t\n\v\f\r"      # C isspace() in the "C" locale
PROBE = "variable __multiscale_label_probe__ delete"


def deck_commands(text: str) -> list[tuple[int, str]]:
    """``[(first line number (1-based), command line)]`` as ``Input::file`` reads ``text``: every line
    (blank and comment lines included: LIGGGHTS parses them to nothing), ``&`` continuations joined."""
    out = []
    pieces = text.splitlines(keepends=True)
    i, n = 0, len(pieces)
    while i < n:
        first = i + 1
        buf = ""
        m = 0
        while True:
            if i >= n:                      # fgets() == NULL: the buffer as it stands (m > 0)
                cmd = buf
                break
            buf = buf[:m] + pieces[i]
            i += 1
            if not buf.endswith("\n"):      # last line without a newline: the next fgets() ends it
                cmd = buf
                break
            m = len(buf) - 1
            while m >= 0 and buf[m] in _C_SPACE:
                m -= 1
            if m < 0 or buf[m] != "&":
                cmd = buf[:m + 1]
                break
            # continuation: the next line overwrites the '&'
        out.append((first, cmd))
    return out


def _first_words(cmd: str) -> list[str]:
    """The words of a command before comments (quotes kept together), for the checks only."""
    q, cut = "", len(cmd)
    for k, ch in enumerate(cmd):
        if ch == "#" and not q:
            cut = k
            break
        if ch == q:
            q = ""
        elif not q and ch in "\"'":
            q = ch
    return re.findall(r'"[^"]*"|\'[^\']*\'|\S+', cmd[:cut])


def check_deck(commands) -> None:
    """ValueError naming the line for commands that need LIGGGHTS' file reader: ``include``, ``jump``
    to another file or without a label (also inside ``if`` clauses)."""
    for line, cmd in commands:
        w = _first_words(cmd)
        if not w:
            continue
        clauses = [w]
        if w[0] == "if":
            clauses = [_first_words(c.strip("\"'")) for c in w[2:] if c.startswith(("\"", "'"))]
        for c in clauses:
            if not c:
                continue
            if c[0] == "include":
                raise ValueError(f"line {line}: 'include' is not supported by the library engine "
                                 f"(put the file's commands in the deck, or use engine = \"process\")")
            if c[0] == "jump" and (len(c) != 3 or c[1] != "SELF"):
                raise ValueError(f"line {line}: only 'jump SELF <label>' is supported by the library "
                                 f"engine, got {' '.join(c)!r} (or use engine = \"process\")")


class Library:
    """The loaded shared library (``RTLD_GLOBAL``: its styles load further symbols)."""

    def __init__(self, path: str = LIBRARY):
        try:
            lib = ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
        except OSError as e:
            raise OSError(f"LIGGGHTS library {path!r} cannot be loaded ({e}); {INSTALL_HINT}") from None
        lib.lammps_open_no_mpi.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_char_p),
                                           ctypes.POINTER(ctypes.c_void_p)]
        lib.lammps_open_no_mpi.restype = None
        lib.lammps_command.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
        lib.lammps_command.restype = ctypes.c_char_p
        lib.lammps_close.argtypes = [ctypes.c_void_p]
        lib.lammps_close.restype = None
        lib.lammps_get_natoms.argtypes = [ctypes.c_void_p]
        lib.lammps_get_natoms.restype = ctypes.c_int
        self.lib = lib

    def open(self, args) -> "Instance":
        argv = [b"liggghts"] + [str(a).encode() for a in args]
        arr = (ctypes.c_char_p * len(argv))(*argv)
        ptr = ctypes.c_void_p()
        self.lib.lammps_open_no_mpi(len(argv), arr, ctypes.byref(ptr))
        return Instance(self.lib, ptr)


class Instance:
    """One LIGGGHTS instance (a ``LAMMPS`` object)."""

    def __init__(self, lib, ptr):
        self.lib, self.ptr = lib, ptr

    def command(self, cmd: str) -> str | None:
        """``lammps_command``: the command's name, or None if it parsed to nothing or was skipped
        (label scan)."""
        r = self.lib.lammps_command(self.ptr, cmd.encode())
        return None if r is None else r.decode(errors="replace")

    def scanning(self) -> bool:
        """True while LIGGGHTS skips commands looking for a label (after a ``jump``)."""
        return self.command(PROBE) is None

    def natoms(self) -> int:
        return int(self.lib.lammps_get_natoms(self.ptr))

    def close(self):
        if self.ptr:
            self.lib.lammps_close(self.ptr)
            self.ptr = None


def run_commands(inst: Instance, commands, at=None) -> None:
    """Execute ``commands`` (:func:`deck_commands`) in ``inst`` as LIGGGHTS' file reader would;
    ``at(k)`` is called with the index of each command before it is handed over. A ``jump`` that
    took effect restarts at the top (LIGGGHTS skips to the label). RuntimeError if the deck ends while
    a label is still being looked for (the file reader's "Label wasn't found in input script")."""
    k, n = 0, len(commands)
    while k < n:
        if at is not None:
            at(k)
        name = inst.command(commands[k][1])
        k += 1
        if name in ("jump", "if") and inst.scanning():
            k = 0                         # jump SELF: rewind; LIGGGHTS skips up to the label
    if inst.scanning():
        raise RuntimeError("Label wasn't found in input script")

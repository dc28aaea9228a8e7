"""How much of a finished run's LIGGGHTS CPU is time stepping: the ceiling of what the engine can save.

Replays a random sample of the decks of a finished run (its ``runs/*/in.lmp``, each from its committed
restart, in a scratch copy of its run folder) in one LIGGGHTS library instance, as the library worker
does (same malloc tuning), and prints the CPU time (``time.process_time``, robust on a shared machine)
spent in the decks' ``run N`` commands (time stepping, with each run's set-up) against the whole deck
(restart read, meshes, fixes, restart write). Nothing of the run is changed.

Usage: python benchmarks/band_step_share.py RUN_FOLDER [N_DECKS=40]
(e.g. the library variant of ``benchmarks/bench_band_engines.py``: /work/bench_band/library/20_elements)."""
import ctypes
import os
import pathlib
import random
import re
import shutil
import sys
import tempfile
import time

from multiscale.dem import library, worker

root = pathlib.Path(sys.argv[1])
n = int(sys.argv[2]) if len(sys.argv) > 2 else 40
worker.keep_freed_memory(ctypes.CDLL(None))
decks = sorted(root.rglob("in.lmp"))
if not decks:
    sys.exit(f"no decks (runs/*/in.lmp) under {root}")
random.seed(1)
sample = random.sample(decks, min(n, len(decks)))
lib = library.Library()
rewind = tempfile.mkstemp(suffix=".in")[1]
inst = lib.open(["-in", rewind, "-log", "none", "-echo", "none", "-screen", "/dev/null"])
tot_run = tot = 0.0
for d in sample:
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="ss_"))
    for f in d.parent.iterdir():
        if f.suffix in (".lmp", ".stl"): shutil.copy2(f, tmp / f.name)
    os.chdir(tmp)
    cmds = library.deck_commands((tmp / "in.lmp").read_text())
    for v in list(re.findall(r"^variable\s+(\S+)", (tmp/"in.lmp").read_text(), re.M)):
        inst.command(f"variable {v} delete")
    t0 = time.process_time(); k = 0
    while k < len(cmds):
        c = cmds[k][1]; ta = time.process_time()
        name = inst.command(c)
        dt = time.process_time() - ta
        if c.strip().startswith("run"): tot_run += dt
        k += 1
        if name in ("jump", "if") and inst.scanning(): k = 0
    inst.command("clear")
    tot += time.process_time() - t0
    shutil.rmtree(tmp)
print(f"{len(sample)} decks of {len(decks)}: CPU {tot:.2f} s, in 'run' commands {tot_run:.2f} s "
      f"({tot_run / tot:.1%}); everything else {(tot - tot_run) / len(sample) * 1e3:.1f} ms per deck")

"""Running YADE on one script, as :mod:`multiscale.dem.runner` runs LIGGGHTS on one deck: write the
input, run, read the results. Only the command line of YADE is known here (the script syntax lives in
:mod:`multiscale.yade.script`).

This is the ``"process"`` engine; :mod:`multiscale.yade.engine` runs the same scripts in long-lived YADE
workers (``"library"``, the default), with the same failure test (:func:`failure`).

A run is ``yade -n -x -j1 script.py`` in its own directory (``-n``: no GUI, ``-x``: exit when the
script ends, ``-j1``: one thread; headless, no display needed), its stdout and stderr kept in
``log.txt``. The script writes ``result.json`` as its very last action, so a run succeeded exactly when
the process exited with 0, the log holds no Python traceback and ``result.json`` exists. Every failure
(missing binary with the install command, non-zero exit, traceback, missing result, timeout) raises
:class:`multiscale.errors.DEMError` with the script path and the tail of the log. Children never
outlive the run (own session, parent-death signal, :mod:`multiscale.interrupt`), as for LIGGGHTS.
"""
from __future__ import annotations

import json
import os
import resource
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from .. import interrupt
from ..errors import DEMError
from ..dem.runner import BinaryRunner, die_with_parent, log_tail

INSTALL_HINT = ("install it with: apt-get update && DEBIAN_FRONTEND=noninteractive "
                "apt-get install -y --no-install-recommends yade python3-yade")


@dataclass
class YadeResult:
    script: Path
    log: Path
    result: dict
    wall_time: float      # s
    cpu_time: float       # s, user + system of the YADE process


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def failure(log: Path, returncode: int, wrote_result: bool) -> str | None:
    """What failed in a YADE run, from its log (``log.txt``), exit code and whether it wrote
    ``result.json``; None if it succeeded. The same test for both engines (this runner and the worker,
    :mod:`multiscale.yade.engine`): a Python traceback (its last line; a ``MultiscaleFailure:`` line's
    message if the script printed one), a non-zero exit code, or no ``result.json``."""
    text = log.read_text(errors="replace") if log.exists() else ""
    if "Traceback (most recent call last)" in text:
        err = [ln for ln in text.splitlines() if ln and not ln.startswith(" ")]
        what = "Python error in the script: " + (err[-1] if err else "traceback")
        for ln in text.splitlines():
            if ln.startswith("MultiscaleFailure:"):
                what = ln[len("MultiscaleFailure:"):].strip()
        return what
    if returncode != 0:
        return f"exit code {returncode}"
    if not wrote_result:
        return "the script wrote no result.json"
    return None


class YadeRunner(BinaryRunner):
    """Runs one YADE script in its directory: ``script.py`` -> ``log.txt`` + ``result.json``."""

    program = "YADE"
    install_hint = INSTALL_HINT
    input_name = "script.py"
    engine = "process"        # one yade process per run (multiscale.yade.engine: "library", the worker)

    def __init__(self, binary: str | os.PathLike = "yade", timeout: float = 3600.0, threads: int = 1):
        self.binary, self.timeout, self.threads = str(binary), float(timeout), int(threads)

    def run(self, script: Path, timeout: float | None = None) -> tuple[Path, float, float]:
        """Run YADE on ``script`` inside its directory: ``(log path, wall s, cpu s)``; DEMError on failure."""
        exe = self.executable()
        script = Path(script)
        wd = script.parent
        log = wd / "log.txt"
        res = wd / "result.json"
        if res.exists():
            res.unlink()
        if interrupt.stopping():
            raise interrupt.Interrupted(f"run interrupted: {script} not started")
        env = dict(os.environ, OMP_NUM_THREADS=str(self.threads), MPLBACKEND="Agg")
        env.pop("DISPLAY", None)
        t0, c0 = time.perf_counter(), _children_cpu()
        lim = timeout or self.timeout
        with open(log, "w") as out:
            proc = subprocess.Popen([exe, "-n", "-x", f"-j{self.threads}", script.name], cwd=wd, stdout=out,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                    start_new_session=True, preexec_fn=die_with_parent())
            interrupt.register(proc)
            try:
                proc.wait(timeout=lim)
            except subprocess.TimeoutExpired:
                interrupt.kill_child(proc)
                proc.wait()
                raise DEMError(f"YADE timed out after {lim:g} s (raise the timeout parameter)\n"
                               f"script: {script}\nlog tail:\n{log_tail(log)}") from None
            except BaseException:
                interrupt.kill_child(proc)
                proc.wait()
                raise
            finally:
                interrupt.unregister(proc)
        if interrupt.stopping():
            raise interrupt.Interrupted(f"run interrupted: {script} killed")
        wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
        what = failure(log, proc.returncode, res.exists())
        if what:
            raise DEMError(f"YADE failed: {what}\nscript: {script}\nlog tail:\n{log_tail(log)}")
        return log, wall, cpu

    def calculate(self, directory: Path, text: str, timeout: float | None = None) -> YadeResult:
        """write_input + run + read ``result.json``."""
        p = self.write_input(directory, text)
        log, wall, cpu = self.run(p, timeout)
        try:
            result = json.loads((p.parent / "result.json").read_text())
        except (OSError, ValueError) as e:
            raise DEMError(f"YADE result unreadable ({e})\nscript: {p}\nlog tail:\n{log_tail(log)}") from None
        return YadeResult(p, log, result, wall, cpu)

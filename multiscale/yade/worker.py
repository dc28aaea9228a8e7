"""The YADE worker process: one long-lived ``yade -n -x -j1 worker.py REPLY_FD`` that runs the cells'
rendered ``script.py`` files on request (:mod:`multiscale.yade.engine` is its parent side). The scripts
are the very files the process engine runs (``yade -n -x script.py``, still runnable by hand).

Started by YADE's launcher, which executes this file in its ``__main__`` namespace (the one holding
``O``, ``utils`` and every YADE class); this file then loads itself as a module of its own name and
serves from there, so that the requests can reset ``__main__`` freely. It imports nothing of the
multiscale package (no numpy either).

Requests arrive as JSON lines on stdin, replies leave as JSON lines on the descriptor ``REPLY_FD``:

* start: ``{"ready": true, "pid", "rss_kb", "version"}``;
* ``{"op": "run", "seq", "dir", "script", "log"}``: chdir to ``dir``; file descriptors 1 and 2 to
  ``log`` (truncated; so C++ and Python output land where the process engine puts them); ``O.reset()``
  (a new empty scene: bodies, interactions, engines, cell, materials, iteration count, time step);
  ``__main__``'s namespace restored to the launcher's names as they were at start (the scripts' own
  names and PyRunner commands live there: YADE runs PyRunner commands in ``__main__``); ``sys.argv =
  [script]``; the script text compiled and executed in that namespace. An exception prints its
  traceback to the log (as the launcher does, which then exits with 1); ``SystemExit`` ends the script
  with its code. Then the output is flushed, 1 and 2 go back to ``/dev/null``, the scene is reset again
  (its memory freed) and ``__main__`` restored. Reply ``{"seq", "returncode", "cpu_s", "wall_s",
  "rss_kb", "hwm_kb"}``: ``returncode`` what the process would have exited with (0, 1 after a
  traceback, a ``SystemExit`` code), ``cpu_s`` this process's CPU seconds (user + system, all threads)
  for the request, ``rss_kb`` the resident size at the script's end (before the reset), ``hwm_kb`` the
  peak so far. What counts as a failure (traceback, ``MultiscaleFailure``, no ``result.json``) is decided
  by the parent from the log, as for the process engine (:func:`multiscale.yade.runner.failure`);
* ``{"op": "quit"}`` or the end of stdin: exit 0.
"""
import sys

if __name__ == "__main__":   # run by YADE's launcher (yade -n -x worker.py REPLY_FD), in its namespace
    import importlib.util as _iu
    _spec = _iu.spec_from_file_location("multiscale_yade_worker", sys.argv[0])
    _mod = _iu.module_from_spec(_spec)
    _spec.loader.exec_module(_mod)
    sys.exit(_mod.serve(globals(), sys.argv[1:]))

import ctypes  # noqa: E402  (the serving module's own imports)
import json  # noqa: E402
import os  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402

#: names of the bootstrap above, not part of the namespace the scripts see
_BOOT = ("_iu", "_spec", "_mod")


def _status_kb(key: str) -> int:
    try:
        with open("/proc/self/status") as f:
            for ln in f:
                if ln.startswith(key + ":"):
                    return int(ln.split()[1])
    except OSError:
        pass
    return 0


class _Server:
    def __init__(self, main: dict):
        self.main = main
        self.base = {k: v for k, v in main.items() if k not in _BOOT}
        self.O = main["O"]
        self.libc = ctypes.CDLL(None)
        self.libc.fflush.argtypes = [ctypes.c_void_p]
        self.devnull = os.open(os.devnull, os.O_WRONLY)
        self.home = os.getcwd()

    def _redirect(self, fd: int) -> None:
        """fds 1 and 2 to ``fd`` (after flushing what was written so far)."""
        for s in (sys.stdout, sys.stderr):
            try:
                s.flush()
            except (OSError, ValueError):
                pass
        self.libc.fflush(None)
        os.dup2(fd, 1)
        os.dup2(fd, 2)

    def _fresh(self) -> None:
        """An empty scene and the launcher's namespace, as a new ``yade`` process has them."""
        self.O.reset()
        self.main.clear()
        self.main.update(self.base)

    def _execute(self, path: str) -> int:
        """Run the script ``path`` in ``__main__``: its exit code as the launcher would give it."""
        with open(path) as f:
            text = f.read()
        sys.argv = [os.path.basename(path)]
        try:
            exec(compile(text, path, "exec"), self.main)
        except SystemExit as e:
            code = e.code
            return code if isinstance(code, int) else (0 if code is None else 1)
        except BaseException:   # noqa: BLE001 - printed to the run's log, as the launcher does
            traceback.print_exc()
            return 1
        return 0

    def run(self, req: dict) -> dict:
        t0, c0 = time.perf_counter(), time.process_time()
        rc = 1
        try:
            os.chdir(req["dir"])
            fd = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            self._redirect(fd)
            os.close(fd)
            sys.stderr.write(f"Running script {req['script']} in the YADE worker (pid {os.getpid()}, "
                             f"request {req['seq']})\n")
            self._fresh()
            rc = self._execute(req["script"])
        except OSError as e:
            sys.stderr.write(f"YADE worker: {e}\n")
        finally:
            self._redirect(self.devnull)
            rss = _status_kb("VmRSS")
            self._fresh()
            os.chdir(self.home)
        return {"seq": req["seq"], "returncode": rc, "cpu_s": time.process_time() - c0,
                "wall_s": time.perf_counter() - t0, "rss_kb": rss, "hwm_kb": _status_kb("VmHWM")}


def serve(main: dict, argv) -> int:
    reply = os.fdopen(int(argv[0]), "w", buffering=1)
    server = _Server(main)
    server._redirect(server.devnull)
    reply.write(json.dumps({"ready": True, "pid": os.getpid(), "rss_kb": _status_kb("VmRSS"),
                            "version": str(main.get("version", "?"))}) + "\n")
    reply.flush()
    for line in sys.stdin:
        req = json.loads(line)
        if req.get("op") == "quit":
            break
        reply.write(json.dumps(server.run(req)) + "\n")
        reply.flush()
    return 0

"""benchmarks/ uses only public names of the package and no script imports another (issue 18, section 4).

Read with ``ast`` (nothing is imported or run): every ``benchmarks/*.py``

* inserts nothing into ``sys.path`` (``sys.path.insert/append/extend``, ``sys.path = ...``, ``+=``);
* imports no other benchmark script (its module name is a file of ``benchmarks/``);
* imports no ``_private`` name from ``multiscale`` (``from multiscale.x import _y``, ``import multiscale._x``)
  and reads no ``_private`` attribute (``M._y``, ``cell._run``).

The known exceptions are listed in :data:`KNOWN` with the reason and the part of the work that removes
them; each must still occur (a fixed one has to leave the list), so the list can only shrink.
"""
from __future__ import annotations

import ast
from pathlib import Path


BENCH = Path(__file__).resolve().parents[1] / "benchmarks"

#: (script, private name) -> why it is still there
KNOWN: dict[tuple[str, str], str] = {}


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def violations(source: str, scripts: set[str]) -> list[tuple[int, str, str]]:
    """``[(line, kind, name)]`` of one script's source; ``scripts`` the module names of the benchmarks."""
    out = []
    for n in ast.walk(ast.parse(source)):
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and ast.unparse(n.func.value) == "sys.path":
            out.append((n.lineno, "sys.path", f"sys.path.{n.func.attr}"))
        elif isinstance(n, (ast.Assign, ast.AugAssign)):
            targets = n.targets if isinstance(n, ast.Assign) else [n.target]
            if any(ast.unparse(t) == "sys.path" for t in targets):
                out.append((n.lineno, "sys.path", "sys.path ="))
        elif isinstance(n, ast.Import):
            for a in n.names:
                parts = a.name.split(".")
                if parts[0] in scripts:
                    out.append((n.lineno, "script", a.name))
                if parts[0] == "multiscale" and any(_private(p) for p in parts):
                    out.append((n.lineno, "private", a.name))
        elif isinstance(n, ast.ImportFrom):
            mod = n.module or ""
            parts = mod.split(".")
            if n.level == 0 and parts[0] in scripts:
                out.append((n.lineno, "script", mod))
            if n.level > 0:
                out.append((n.lineno, "script", "." * n.level + mod))
            if parts[0] == "multiscale":
                for p in parts:
                    if _private(p):
                        out.append((n.lineno, "private", p))
                for a in n.names:
                    if _private(a.name):
                        out.append((n.lineno, "private", a.name))
        elif isinstance(n, ast.Attribute) and _private(n.attr):
            out.append((n.lineno, "private", n.attr))
    return out


def _all():
    scripts = {p.stem for p in BENCH.glob("*.py")}
    return {p.name: violations(p.read_text(), scripts) for p in sorted(BENCH.glob("*.py"))}


def test_the_checker_finds_what_it_must():
    """The checker on a source with one of each violation (so the test below can fail)."""
    src = ("import sys\nsys.path.insert(0, 'x')\nsys.path += ['y']\nimport band_fit\nfrom study_x import f\n"
           "from multiscale.a import _b, c\nimport multiscale._p\nfrom multiscale.dem import measures as M\n"
           "M._q(1)\nfrom multiscale.clock import cpu_s as _cpu\n")
    got = {(k, n) for _, k, n in violations(src, {"band_fit", "study_x"})}
    assert got == {("sys.path", "sys.path.insert"), ("sys.path", "sys.path ="), ("script", "band_fit"),
                   ("script", "study_x"), ("private", "_b"), ("private", "multiscale._p"), ("private", "_q")}


def test_benchmarks_use_public_names_only():
    bad = [(f, line, kind, name) for f, v in _all().items() for line, kind, name in v
           if (f, name) not in KNOWN]
    assert not bad, "benchmarks/ reaches past the package's public names:\n" + "\n".join(
        f"  {f}:{line}: {kind} {name}" for f, line, kind, name in bad)


def test_known_exceptions_still_occur():
    """A fixed exception leaves :data:`KNOWN` (the list only shrinks; it is empty now)."""
    found = _all()
    gone = [key for key in sorted(KNOWN) if not any(n == key[1] for _, _, n in found[key[0]])]
    assert not gone, f"{gone} are gone; remove them from KNOWN"

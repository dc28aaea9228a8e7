"""The package's layers (docs/GUIDE: constitutive -> fem / dem -> coupling -> scenarios -> CLI), read from
the source with ``ast``: every ``import`` of every module of ``multiscale/``, at module level and inside
functions (the lazy ones count: they run too).

* dolfinx (and ufl, basix) is imported only in ``multiscale/fem``, and its objects' API (dofmaps, index
  maps, geometry, ``u.x.array``) is used only there;
* ``multiscale.fem`` imports nothing of ``coupling``, ``shear_band``, ``lab``, ``material_point`` or
  ``scenarios`` (a solver does not know what it solves; parameter laws reach it as objects, the DEM law
  through the registry :data:`multiscale.materials.LAWS`);
* nothing outside ``multiscale/scenarios`` imports the scenario kinds (``runners.KINDS`` names them as
  strings);
* no import cycle between the subpackages and top-level modules of ``multiscale`` (a cycle inside one
  subpackage is that package's business).

Each check is also run on a small hand-made module graph that breaks it, so that a check that cannot fail
fails here.
"""
import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "multiscale"
DOLFINX = {"dolfinx", "ufl", "basix"}
# attributes only dolfinx objects have here: a module using them works on dolfinx objects
DOLFINX_API = {"dofmap", "index_map", "index_map_bs", "function_space", "_dof36"}
# attributes of a dolfinx mesh's geometry/topology (a plain ``.geometry``, e.g. the band's BandGeometry, is not)
DOLFINX_CHAINED = {"geometry": {"x", "dofmap", "cmap", "cmaps", "input_global_indices"},
                   "topology": {"dim", "connectivity", "create_connectivity", "create_entities", "cell_type",
                                "index_map"}}
KNOWN_DOLFINX: set = set()   # modules outside multiscale/fem allowed to use dolfinx: none (issue 18 section 1)
FEM_MUST_NOT_IMPORT = ("coupling", "shear_band", "lab", "material_point", "scenarios")


def module_name(path: Path, root: Path = PKG) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def parse_imports(path: Path, name: str, known: set) -> tuple[set, set, set]:
    """(imported multiscale modules, imported top-level third-party names, dolfinx API attributes used)
    of the module ``name`` at ``path``; ``known``: every module name of the package (to tell a module from
    a name imported from a package)."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    inner, outer, api = set(), set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                (inner if a.name.split(".")[0] == "multiscale" else outer).add(
                    a.name if a.name.split(".")[0] == "multiscale" else a.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "multiscale":
                outer.add(mod.split(".")[0])
                continue
            for a in node.names:   # from pkg import submodule: the submodule
                sub = f"{mod}.{a.name}"
                inner.add(sub if sub in known else mod)
        elif isinstance(node, ast.Attribute):
            if node.attr in DOLFINX_API:
                api.add(node.attr)
            elif node.attr == "array" and isinstance(node.value, ast.Attribute) and node.value.attr == "x":
                api.add("x.array")
            elif isinstance(node.value, ast.Attribute) and node.attr in DOLFINX_CHAINED.get(node.value.attr, ()):
                api.add(f"{node.value.attr}.{node.attr}")
    return inner, outer, api


def package_graph(root: Path = PKG) -> dict:
    """{module: (imports, third-party names, dolfinx API)} of every module under ``root``."""
    files = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    known = set(files)
    return {m: parse_imports(p, m, known) for m, p in files.items()}


def unit(module: str) -> str | None:
    """The subpackage or top-level module of ``multiscale`` a module belongs to (None: the package)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def dolfinx_outside_fem(graph: dict) -> list[str]:
    bad = []
    for m, (_, outer, api) in graph.items():
        if unit(m) == "fem" or m in KNOWN_DOLFINX:
            continue
        if outer & DOLFINX:
            bad.append(f"{m} imports {sorted(outer & DOLFINX)}")
        if api:
            bad.append(f"{m} uses dolfinx objects ({', '.join(sorted(api))})")
    return bad


def fem_upward(graph: dict) -> list[str]:
    return [f"{m} imports {i}" for m, (inner, _, _) in graph.items() if unit(m) == "fem"
            for i in sorted(inner) if unit(i) in FEM_MUST_NOT_IMPORT]


def scenarios_imported_below(graph: dict) -> list[str]:
    return [f"{m} imports {i}" for m, (inner, _, _) in graph.items() if unit(m) != "scenarios"
            for i in sorted(inner) if unit(i) == "scenarios"]


def unit_cycles(graph: dict) -> list[list[str]]:
    """Strongly connected components (more than one unit) of the graph between units, each with the
    module imports that make it."""
    edges: dict = {}
    why: dict = {}
    for m, (inner, _, _) in graph.items():
        a = unit(m)
        for i in inner:
            b = unit(i)
            if a and b and a != b:
                edges.setdefault(a, set()).add(b)
                why.setdefault((a, b), []).append(f"{m} -> {i}")
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):   # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return [c + sorted(e for a in c for b in c if (a, b) in why for e in why[(a, b)]) for c in comps]


@pytest.fixture(scope="module")
def graph():
    return package_graph()


def test_dolfinx_only_in_fem(graph):
    assert dolfinx_outside_fem(graph) == []


def test_fem_imports_no_upper_layer(graph):
    assert fem_upward(graph) == []


def test_scenario_kinds_are_the_top(graph):
    assert scenarios_imported_below(graph) == []


def test_no_import_cycle_between_subpackages(graph):
    assert unit_cycles(graph) == []


def test_the_checks_catch_what_they_forbid(tmp_path):
    """A hand-made package with one of each violation: every check reports it (the checks can fail)."""
    root = tmp_path / "multiscale"
    files = {
        "__init__.py": "",
        "fem/__init__.py": "",
        "fem/scenario.py": "from ..coupling.region_law import DEMRegionLaw\n",
        "coupling/__init__.py": "",
        "coupling/region_law.py": "def f():\n    from ..fem import problem\n",
        "fem/problem.py": "import dolfinx\n",
        "lab/__init__.py": "",
        "lab/x.py": "import dolfinx.fem\nfrom multiscale.scenarios import fem\n\ndef g(V):\n    return V.dofmap\n",
        "scenarios/__init__.py": "",
        "scenarios/fem.py": "from ..fem import problem\n",
    }
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    g = package_graph(root)
    assert g["multiscale.coupling.region_law"][0] == {"multiscale.fem.problem"}   # a lazy import counts
    assert dolfinx_outside_fem(g) == ["multiscale.lab.x imports ['dolfinx']",
                                      "multiscale.lab.x uses dolfinx objects (dofmap)"]
    assert fem_upward(g) == ["multiscale.fem.scenario imports multiscale.coupling.region_law"]
    assert scenarios_imported_below(g) == ["multiscale.lab.x imports multiscale.scenarios.fem"]
    cycles = unit_cycles(g)
    assert len(cycles) == 1 and cycles[0][:2] == ["coupling", "fem"]


# --- small functions (issue 18: no function over 80 lines but the commented numeric kernels) -----------
MAX_FUNCTION_LINES = 80
#: (module path under multiscale/, function) -> why it is longer; the kernels stay whole on purpose, the
#: list only shrinks: a function split below the limit must leave it
LONG_FUNCTIONS = {
    ("constitutive/drucker_prager.py", "_dp_block"): "kernel: the vectorised return map of one block, commented",
    ("constitutive/matsuoka_nakai.py", "_eig_sym"): "kernel: closed-form symmetric 3x3 eigen-decomposition",
    ("constitutive/matsuoka_nakai.py", "_integrate_block"): "kernel: the vectorised MN return map",
}


def long_functions(root: Path = PKG, limit: int = MAX_FUNCTION_LINES) -> dict:
    """``{(path relative to root, name): lines}`` of every function (or method) longer than ``limit``."""
    out = {}
    for p in sorted(root.rglob("*.py")):
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > limit:
                out[(p.relative_to(root).as_posix(), n.name)] = n.end_lineno - n.lineno + 1
    return out


def test_no_long_function_but_the_listed():
    found = long_functions()
    new = {k: v for k, v in found.items() if k not in LONG_FUNCTIONS}
    assert not new, f"functions over {MAX_FUNCTION_LINES} lines (split them): {new}"
    gone = [k for k in LONG_FUNCTIONS if k not in found]
    assert not gone, f"{gone} are {MAX_FUNCTION_LINES} lines or shorter now: remove them from LONG_FUNCTIONS"
    # the standard: a long numeric kernel says why in its own code, not only in this list
    for (path, name) in LONG_FUNCTIONS:
        tree = ast.parse((PKG / path).read_text())
        fn = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == name)
        head = "\n".join((PKG / path).read_text().splitlines()[fn.lineno - 1:fn.lineno + 8])
        assert "over 80 lines on purpose" in head, f"{path}:{name}: no comment saying why it is long"


def test_long_function_check_can_fail(tmp_path):
    (tmp_path / "m.py").write_text("def f():\n" + "    x = 1\n" * 85 + "\ndef g():\n    return 1\n")
    assert long_functions(tmp_path) == {("m.py", "f"): 86}

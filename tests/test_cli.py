"""The command line as a new user meets it (issue 13, sections 3 and 5): bad inputs are refused before any
work with a message (exit 2, no traceback, nothing written), progress lines, quiet form compilation,
the summary figures, ``--version``, ``demos`` and ``check``."""
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT, run_cli

import multiscale
from multiscale.output import headline
from multiscale.progress import ProgressLine
from multiscale.scenario import MAX_STEPS, Table

MP = """kind = "material_point"
[material]
model = "drucker_prager"
E = 100e6
nu = 0.3
friction = 0.8
dilatancy = 0.2
[loading]
path = "triaxial_compression"
confining = 100e3
axial_strain = -0.02
steps = 200
"""
TC100 = ROOT / "demos" / "data" / "ottawa_f65" / "TC_e604_s100.csv"
BINARY = bytes(range(256)) * 4          # 0x80.. are not UTF-8


def scenario(tmp_path, text=MP, name="s.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


def refused(p, *msgs):
    """Exit 2, every message in stderr, no traceback."""
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    for m in msgs:
        assert m in p.stderr, p.stderr


def tree(path):
    return sorted(str(p.relative_to(path)) for p in Path(path).rglob("*"))


# -- --out checked before the run -------------------------------------------------------------------

def test_out_that_is_a_file_is_refused_before_the_run(tmp_path):
    f = scenario(tmp_path)
    out = tmp_path / "taken"
    out.write_text("mine\n")
    p = run_cli("run", f, "--out", out, check=False)
    refused(p, f"--out {out}: exists and is a file")
    assert out.read_text() == "mine\n"
    assert tree(tmp_path) == ["s.toml", "taken"]          # no history, no summary anywhere
    assert "[material_point]" not in p.stdout             # no step was run


def test_out_under_proc_or_under_a_file_is_refused(tmp_path):
    f = scenario(tmp_path)
    refused(run_cli("run", f, "--out", "/proc/multiscale_out", check=False), "lies under /proc")
    (tmp_path / "file").write_text("x")
    p = run_cli("run", f, "--out", tmp_path / "file" / "sub", check=False)
    refused(p, "is a file, so no folder can be made under it")
    assert tree(tmp_path) == ["file", "s.toml"]


def test_lab_commands_check_their_out_first(tmp_path):
    p = run_cli("lab-calibrate", TC100, "--confining", "100e3", "--out", "/proc/calib.json", check=False)
    refused(p, "lies under /proc")
    (tmp_path / "d").mkdir()
    refused(run_cli("lab-calibrate", TC100, "--confining", "100e3", "--out", tmp_path / "d", check=False),
            "is a folder; give the name of the file")
    cal = tmp_path / "cal.json"
    run_cli("lab-calibrate", TC100, "--confining", "100e3", "--out", cal)
    (tmp_path / "pred").write_text("x")
    p = run_cli("lab-predict", TC100, "--confining", "100e3", "--calibration", cal, "--out", tmp_path / "pred",
                check=False)
    refused(p, "exists and is a file")
    assert tree(tmp_path) == ["cal.json", "d", "pred"]


def test_dem_calibrate_bad_input_is_refused_before_any_run(tmp_path):
    """dem-calibrate: a bad --start, too few runs, an extension test, --resume of nothing, an --out that
    is a file: one clear line each (exit 2, no traceback) and no DEM run (nothing written)."""
    base = ["dem-calibrate", TC100, "--confining", "100e3"]
    refused(run_cli(*base, "--out", tmp_path / "a", "--start", "mu=0.5,phi=3", check=False),
            "'phi=3' is not NAME=VALUE")
    refused(run_cli(*base, "--out", tmp_path / "a", "--start", "rolling=5", check=False),
            "start value of rolling must be a number in [0.005, 1]")
    refused(run_cli(*base, "--out", tmp_path / "a", "--max-runs", "3", check=False), "max_runs must be an integer >= 5")
    refused(run_cli("dem-calibrate", TC100.parent / "TE_e604_s200.csv", "--confining", "200e3", "--out",
                    tmp_path / "a", check=False), "an extension test")
    refused(run_cli(*base, "--out", tmp_path / "a", "--resume", check=False), "holds no calibration")
    (tmp_path / "f").write_text("x")
    refused(run_cli(*base, "--out", tmp_path / "f", check=False), "--out")
    assert tree(tmp_path) == ["f"]


def test_dem_predict_bad_input_is_refused_before_any_run(tmp_path):
    """dem-predict: a test without its confining stress, a missing calibration, a JSON without cell_params,
    a bad step, --resume of nothing: one clear line each (exit 2, no traceback), nothing written."""
    te = f"{TC100.parent / 'TE_e604_s200.csv'}:2e5"
    (tmp_path / "c.json").write_text('{"cell_params": {"n_particles": 200}, "setup": {"seed": 1}}')
    (tmp_path / "x.json").write_text("{}")
    refused(run_cli("dem-predict", tmp_path / "c.json", TC100, "--out", tmp_path / "a", check=False), "FILE:PA")
    refused(run_cli("dem-predict", tmp_path / "none.json", te, "--out", tmp_path / "a", check=False),
            "calibration not found")
    refused(run_cli("dem-predict", tmp_path / "x.json", te, "--out", tmp_path / "a", check=False), "cell_params")
    refused(run_cli("dem-predict", tmp_path / "c.json", te, "--out", tmp_path / "a", "--step", "0", check=False),
            "step (axial strain per coupled step)")
    refused(run_cli("dem-predict", tmp_path / "c.json", te, "--out", tmp_path / "a", "--resume", check=False),
            "holds no prediction")
    assert tree(tmp_path) == ["c.json", "x.json"]


# -- binary files ----------------------------------------------------------------------------------

def test_binary_scenario_and_binary_lab_files_are_clear_errors(tmp_path):
    b = tmp_path / "b.toml"
    b.write_bytes(BINARY)
    for cmd in ("run", "check"):
        refused(run_cli(cmd, b, "--out", tmp_path / "o", check=False) if cmd == "run" else
                run_cli(cmd, b, check=False), f"{b}: not a text file")
    csv = tmp_path / "b.csv"
    csv.write_bytes(BINARY)
    refused(run_cli("lab-calibrate", csv, "--confining", "1e5", "--out", tmp_path / "c.json", check=False),
            f"{csv}: not a text file")
    cal = tmp_path / "cal.bin"
    cal.write_bytes(BINARY)
    refused(run_cli("lab-predict", TC100, "--confining", "1e5", "--calibration", cal, "--out", tmp_path / "p",
                    check=False), f"{cal}: not a text file")
    # a lab scenario naming a binary test file: refused by check and by run, before any work
    f = demo_copy(tmp_path, "ottawa_f65_lab.toml", '"data/ottawa_f65/TE_e604_s200.csv"', f'"{csv}"')
    refused(run_cli("check", f, check=False), f"{csv}: not a text file")
    refused(run_cli("run", f, "--out", tmp_path / "o", check=False), f"{csv}: not a text file")
    assert tree(tmp_path) == ["b.csv", "b.toml", "cal.bin", "ottawa_f65_lab.toml"]


# -- near misses -----------------------------------------------------------------------------------

def test_misspelt_keys_are_named_with_their_near_miss(tmp_path):
    f = scenario(tmp_path, MP.replace("nu = 0.3", "nuu = 0.3"))
    p = run_cli("run", f, "--out", tmp_path / "o", check=False)
    refused(p, "[material] nu: missing (required); the file has 'nuu': a misspelling of 'nu'?")
    assert not (tmp_path / "o").exists()        # the marker of a run refused by its reader is withdrawn
    f = scenario(tmp_path, MP.replace("dilatancy = 0.2", "dilatancy = 0.2\nallow_dilatancy_above_frictoin = true"))
    refused(run_cli("check", f, check=False),
            "allow_dilatancy_above_frictoin: unknown key; did you mean 'allow_dilatancy_above_friction'?")


def test_table_suggestions_only_for_near_misses():
    t = Table({"nuu": 0.3, "E": 1.0}, "material", "s.toml")
    with pytest.raises(Exception, match=r"nu: missing \(required\); the file has 'nuu'"):
        t.number("nu")
    t = Table({"E": 1.0, "zzz": 2}, "material", "s.toml")
    with pytest.raises(Exception) as e:
        t.number("nu")
    assert str(e.value) == "s.toml: [material] nu: missing (required)"     # nothing close: no hint
    t = Table({"confining": 1.0, "confinig": 2.0, "qqq": 3}, "loading", "s.toml")
    t.number("confining")
    with pytest.raises(Exception) as e:
        t.finish()
    assert str(e.value) == ("s.toml: [loading] confinig: unknown key; did you mean 'confining'? "
                            "(also: 'qqq')")


# -- refused combinations --------------------------------------------------------------------------

def test_lab_csv_row_with_more_values_than_columns(tmp_path):
    lines = TC100.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("0.30039"))
    lines[i] += ",7"
    f = tmp_path / "t.csv"
    f.write_text("\n".join(lines) + "\n")
    p = run_cli("lab-calibrate", f, "--confining", "1e5", "--out", tmp_path / "c.json", check=False)
    refused(p, "has 4 values but the header has 3 columns (eps_a_pct, sr, eps_v_pct)")
    assert not (tmp_path / "c.json").exists()


def test_out_and_resume_of_different_folders_and_missing_resume(tmp_path):
    f = scenario(tmp_path)
    p = run_cli("run", f, "--out", tmp_path / "A", "--resume", tmp_path / "B", check=False)
    refused(p, "name different folders")
    p = run_cli("run", f, "--resume", tmp_path / "B", check=False)
    refused(p, f"--resume {tmp_path / 'B'}: no such folder")
    assert tree(tmp_path) == ["s.toml"]


def test_a_folder_holds_one_kind_of_run(tmp_path):
    f = scenario(tmp_path)
    out = tmp_path / "o"
    p = run_cli("run", f, "--out", out)
    rec = json.loads((out / "run.json").read_text())
    assert rec["kind"] == "material_point" and rec["source"] == str(f.resolve())
    before = {q: q.stat().st_mtime_ns for q in out.iterdir()}
    # another kind: refused before any work (dem_triaxial would start LIGGGHTS)
    p = run_cli("run", ROOT / "demos" / "dem_triaxial.toml", "--out", out, check=False)
    refused(p, "holds a run of kind 'material_point'", "of kind 'dem_triaxial'")
    p = run_cli("run", ROOT / "demos" / "dem_triaxial.toml", "--resume", out, check=False)
    refused(p, "holds a run of kind 'material_point'")
    # the same kind again without --resume: refused as dem_multiscale_triaxial does
    refused(run_cli("run", f, "--out", out, check=False), "already holds a material_point run",
            f"--resume {out}")
    assert {q: q.stat().st_mtime_ns for q in out.iterdir()} == before
    # ... and with --resume it runs (a material point re-runs)
    run_cli("run", f, "--resume", out)
    # a folder written before the marker existed is known by its summary.json
    (out / "run.json").unlink()
    refused(run_cli("run", ROOT / "demos" / "dem_triaxial.toml", "--out", out, check=False),
            "holds a run of kind 'material_point'")


# -- steps bounded ---------------------------------------------------------------------------------

STEPS_KEYS = [("material_point_triaxial.toml", "steps = 500", "[loading] steps"),
              ("single_element_triaxial.toml", "steps = 200", "[stepping] steps"),
              ("dem_triaxial_multiscale.toml", "steps = 25", "[test] steps"),
              ("shear_band.toml", "steps = 70", "[loading] steps"),
              ("dem_triaxial.toml", "n_records = 125", "[triaxial] n_records")]


def demo_copy(tmp_path, demo, old, new):
    """A demo with one line changed, in tmp_path, its data paths made absolute."""
    text = (ROOT / "demos" / demo).read_text()
    assert old in text
    text = text.replace(old, new).replace('"data/', f'"{ROOT / "demos"}/data/')
    return scenario(tmp_path, text, demo)


@pytest.mark.parametrize("demo,line,where", STEPS_KEYS, ids=[s[0] for s in STEPS_KEYS])
def test_every_steps_key_is_bounded(tmp_path, demo, line, where):
    f = demo_copy(tmp_path, demo, line, f"{line.split()[0]} = 1000000000000")
    refused(run_cli("check", f, cwd=tmp_path, check=False), where, f"must be <= {MAX_STEPS}")
    refused(run_cli("run", f, "--out", tmp_path / "o", cwd=tmp_path, check=False), where,
            f"must be <= {MAX_STEPS}")
    assert tree(tmp_path) == [demo]


def test_lab_step_is_bounded_below(tmp_path):
    f = demo_copy(tmp_path, "ottawa_f65_lab.toml", "step = 1e-3 ", "step = 1e-12 ")
    refused(run_cli("check", f, cwd=tmp_path, check=False), "[prediction] step: must be >= 1e-06")


# -- progress --------------------------------------------------------------------------------------

class Clock:
    """A clock the test sets (seconds)."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_progress_line_throttles_and_estimates():
    # 100000 steps of 0.01 s each: at most one line per 2 % and per second, first and last always
    s, c = io.StringIO(), Clock()
    pl = ProgressLine(100000, "x", stream=s, clock=c)
    for k in range(1, 100001):
        c.t = 0.01 * k
        pl.step(k, "v")
    lines = s.getvalue().splitlines()
    assert lines[0].startswith("[x] step 1/100000 (0 %") and lines[-1].startswith("[x] step 100000/100000 (100 %")
    assert 45 <= len(lines) <= 52, len(lines)
    # linear estimate: after step k at 0.01 s per step, (100000 - k) x 0.01 s are left
    c.t = 500.0
    assert pl.eta(50000) == pytest.approx(500.0, rel=1e-12)
    mid = next(ln for ln in lines if ln.startswith("[x] step 50001/"))
    assert "(50 %, 8 min 20 s, about 8 min 19 s left)" in mid, mid     # 499.99 s left
    # a resumed run (first step seen: 901) estimates from its own steps
    s, c = io.StringIO(), Clock()
    pl = ProgressLine(1000, "r", stream=s, clock=c, min_interval=0.0, every=0.0)
    for k in range(901, 1001):
        c.t = 2.0 * (k - 900)
        pl.step(k)
    assert "step 950/1000 (95 %, 1 min 40 s, about 1 min 40 s left)" in s.getvalue()
    # at most one line per step when steps are slow
    s, c = io.StringIO(), Clock()
    pl = ProgressLine(10, "slow", stream=s, clock=c)
    for k in range(1, 11):
        c.t = 5.0 * k
        pl.step(k)
    assert len(s.getvalue().splitlines()) == 10


def test_material_point_and_lab_predict_print_progress(tmp_path):
    p = run_cli("run", scenario(tmp_path), "--out", tmp_path / "o")
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("[material_point]")]
    assert lines and lines[-1].startswith("[material_point] step 200/200 (100 %")
    assert len(lines) <= 51
    cal = tmp_path / "cal.json"
    run_cli("lab-calibrate", TC100, "--confining", "100e3", "--out", cal)
    p = run_cli("lab-predict", TC100, "--confining", "100e3", "--calibration", cal, "--out", tmp_path / "p")
    n = json.loads((tmp_path / "p" / "summary.json").read_text())["steps"]
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("[lab-predict matsuoka_nakai]")]
    assert lines[-1].startswith(f"[lab-predict matsuoka_nakai] step {n}/{n} (100 %") and len(lines) <= 51


# -- quiet form compilation ------------------------------------------------------------------------

def test_form_compilation_is_quiet_unless_verbose(tmp_path):
    """dolfinx 0.5.2's FFCx logs every compilation at INFO on the root logger (28 lines per FE run):
    gone without -v, back with it. dolfinx 0.9's FFCx compiles without those records, so there only the
    quiet half can be checked (and is)."""
    import dolfinx
    logs_compilation = tuple(int(x) for x in dolfinx.__version__.split(".")[:2]) < (0, 8)
    text = (ROOT / "demos" / "single_element_triaxial.toml").read_text().replace("steps = 200", "steps = 2")
    f = scenario(tmp_path, text)
    for verbose, cache in ((False, "c1"), (True, "c2")):
        env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / cache))     # an empty cache: forms compile
        cmd = [sys.executable, "-m", "multiscale", *(["-v"] if verbose else []), "run", str(f),
               "--out", str(tmp_path / f"o{cache}")]
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
        assert p.returncode == 0, p.stderr
        assert any((tmp_path / cache / "fenics").rglob("*.so"))             # forms were compiled here
        assert ("INFO:root:running build_ext" in p.stderr) == (verbose and logs_compilation), p.stderr[-2000:]


# -- the terminal summary --------------------------------------------------------------------------

def test_headline_prints_nested_figures_compactly():
    s = {"kind": "dem_multiscale_triaxial", "steps": 25, "confining": 100000.0, "long": "x" * 80,
         "independent": {"wall_time_s": 36.91234, "max_stress_ratio_error": 0.0034987,
                         "cost_relative_to_dns": 2.2099, "deep": {"a": 1.0}, "curve": [1, 2]},
         "dns": {"wall_time_s": 16.7, "label": "DNS"}, "empty": {"deep": {"a": 1}}}
    assert headline(s) == ["  kind: dem_multiscale_triaxial", "  steps: 25", "  confining: 1e+05",
                           "  independent: wall_time_s 36.91, max_stress_ratio_error 0.003499, "
                           "cost_relative_to_dns 2.21",
                           "  dns: wall_time_s 16.7"]
    wide = {"t": {f"key_{i}": float(i) for i in range(30)}}
    lines = headline(wide, width=60)
    assert len(lines) > 1 and all(len(ln) <= 60 for ln in lines)
    assert ", ".join(ln.strip().rstrip(",") for ln in lines).replace("t: ", "") == \
        ", ".join(f"key_{i} {float(i):.4g}" for i in range(30))


def test_run_prints_the_summary_figures(tmp_path):
    p = run_cli("run", scenario(tmp_path), "--out", tmp_path / "o")
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert f"  peak_stress_ratio: {s['peak_stress_ratio']:.4g}" in p.stdout.splitlines()


# -- --version, demos, check -----------------------------------------------------------------------

def test_version():
    p = run_cli("--version")
    assert p.stdout.strip() == f"multiscale {multiscale.__version__}"


def test_demos_lists_every_demo_with_its_run_time(tmp_path):
    p = run_cli("demos", cwd=tmp_path)
    files = sorted((ROOT / "demos").glob("*.toml"))
    assert len(files) >= 10
    for f in files:   # run from elsewhere, the paths shown are absolute, so they can be typed as shown
        line = next((ln for ln in p.stdout.splitlines() if ln.startswith(f"{ROOT / 'demos' / f.name} ")), None)
        assert line is not None, f"{f.name} not listed:\n{p.stdout}"
        cols = line.split("  ")
        assert " ? " not in f" {line} " and any(c.strip().endswith(("s (2 cores)", "min (2 cores)"))
                                                 for c in cols), line
    assert tree(tmp_path) == []


def test_check_validates_every_demo_without_running(tmp_path):
    for f in sorted((ROOT / "demos").glob("*.toml")):
        p = run_cli("check", f, cwd=tmp_path)
        assert "checked only, nothing run or written" in p.stdout, p.stdout
    assert tree(tmp_path) == []          # no results/ folder, no cell, no mesh file
    bad = scenario(tmp_path, MP.replace("E = 100e6", "E = -1"))
    refused(run_cli("check", bad, cwd=tmp_path, check=False), "[material] E: must be > 0")


TWO_DEM_REGIONS = """kind = "fem"
[mesh]
type = "box"
upper = [1.0, 1.0, 2.0]
cells = [1, 1, 2]
[regions.low]
box = [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]
[regions.high]
box = [[0.0, 0.0, 1.0], [1.0, 1.0, 2.0]]
[material.low]
model = "drucker_prager"
E = 40e6
nu = 0.2
[material.low.dem]
engine = "process"
[material.high]
model = "drucker_prager"
E = 40e6
nu = 0.2
[material.high.dem]
"""


def test_dem_regions_must_agree_on_the_engine(tmp_path):
    """The DEM engine is one per run: two regions that name different engines (one by default) are
    refused when the tables are read, before any cell is prepared (nothing is written)."""
    from conftest import triaxial_box_loading
    f = scenario(tmp_path, TWO_DEM_REGIONS + triaxial_box_loading(-0.004, 2, xdmf=False), "two.toml")
    out = tmp_path / "o"
    refused(run_cli("run", f, "--out", out, check=False), "[material.high] dem: engine is 'library' here",
            "but 'process' in region 'low'", "set the same engine in every [material.REGION.dem] table")
    assert not out.exists() or tree(out) == []

"""The contact model string: the whitelisted (optimised) kernel without rolling resistance, and cell
folders prepared with another model string refused before any LIGGGHTS run."""
import json
import shutil

import numpy as np
import pytest

from multiscale.dem import DEMCell, DEMParams
from multiscale.dem import deck
from multiscale.dem.boundary import PeriodicBoundary, WallBoundary
from multiscale.errors import ContactModelError, DEMError

pytestmark = pytest.mark.dem

HAVE_LIGGGHTS = shutil.which("liggghts") is not None
needs_liggghts = pytest.mark.skipif(not HAVE_LIGGGHTS, reason="liggghts binary not installed")
OPTIMISED = "hertz tangential history"


def _deck(boundary, params):
    meta = {"skin": 3e-4, "dt": 1e-6, "box": 0.01, "r_mean": 5e-4}
    plan = deck.WallPlan(lo=-np.ones(3) * 1e-3, hi=np.ones(3) * 1e-3, servo=[1e5, None, None])
    import tempfile
    from pathlib import Path
    with tempfile.TemporaryDirectory() as d:
        return boundary.deck(Path(d), title="t", start="read_data x", params=params, meta=meta, mu=0.5,
                             plan=plan, run_block="run 1", thermo_every=10)


@pytest.mark.parametrize("boundary", [WallBoundary(), PeriodicBoundary()], ids=["walls", "periodic"])
def test_deck_without_rolling_has_the_whitelisted_model(boundary):
    """rolling = 0: the pair (and wall) model is exactly 'hertz tangential history' and no rolling
    coefficient is defined; rolling > 0: rolling_friction <model> on every model line, coefficient set."""
    text = _deck(boundary, DEMParams())
    lines = [ln for ln in text.splitlines() if " model " in ln]
    assert lines[0] == f"pair_style      gran model {OPTIMISED}"
    assert len(lines) == (2 if not boundary.periodic else 1)
    assert all(ln.split(" model ")[1].startswith(OPTIMISED + (" mesh" if "wall/gran" in ln else ""))
               for ln in lines)
    assert "rolling" not in text.lower()
    text = _deck(boundary, DEMParams(rolling=0.1, rolling_model="epsd"))
    lines = [ln for ln in text.splitlines() if " model " in ln]
    assert all(f"model {OPTIMISED} rolling_friction epsd" in ln for ln in lines)
    assert "coefficientRollingFriction peratomtypepair 2 0.1 " in text
    assert "coefficientRollingViscousDamping" in text
    # the stable laws (docs/dem.md, "Rolling resistance"): torsionTorque on the pair style only (the walls
    # refuse it there and have no rolling resistance); epsd3 defines its stiffness prefactor and damping
    text = _deck(boundary, DEMParams(rolling=0.1, rolling_model="epsd2", rolling_torsion=True))
    lines = [ln for ln in text.splitlines() if " model " in ln]
    assert lines[0] == f"pair_style      gran model {OPTIMISED} rolling_friction epsd2 torsionTorque on"
    assert all("torsionTorque" not in ln for ln in lines[1:])
    text = _deck(boundary, DEMParams(rolling=0.2, rolling_model="epsd3", rolling_stiffness=3.0, rolling_damping=0.4))
    assert "rollingStiffness scalar 3.0" in text and "coefficientRollingViscousDamping peratomtypepair 2 0.4 " in text


def test_model_strings():
    assert deck.contact_model(0.0, "epsd2") == OPTIMISED
    assert deck.contact_model(0.2, "cdt") == "hertz tangential history rolling_friction cdt"
    assert deck.legacy_contact_model("epsd2") == "hertz tangential history rolling_friction epsd2"
    assert deck.contact_model(0.1, "epsd3") == "hertz tangential history rolling_friction epsd3"
    assert deck.contact_model(0.1, "epsd2", True) == "hertz tangential history rolling_friction epsd2 torsionTorque on"
    assert deck.contact_model(0.0, "epsd2", True) == OPTIMISED
    with pytest.raises(ValueError, match="rolling_model"):
        deck.contact_model(0.1, "luding")


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    if not HAVE_LIGGGHTS:
        pytest.skip("liggghts binary not installed")
    return DEMCell.prepare(tmp_path_factory.mktemp("kernel") / "cell", DEMParams(n_particles=150), seed=2)


@needs_liggghts
def test_new_cell_stores_its_model_and_runs_the_optimised_kernel(cell, tmp_path):
    assert json.loads((cell.workdir / "cell.json").read_text())["meta"]["contact_model"] == OPTIMISED
    c = cell.clone(tmp_path / "c")
    rec = c.advance([0.0, 0.0, -1e-3])
    logs = [cell.workdir / "runs" / "0000_prepare" / "log.lammps", rec["rundir"] / "log.lammps"]
    for log in logs:
        text = log.read_text()
        assert "Loop time" in text                    # the log is a whole run's
        assert "whitelist" not in text, log           # LIGGGHTS warns for a model outside its whitelist


def _old_folder(cell, path):
    """A folder as the code before the model string wrote it: no 'contact_model' in cell.json, so its
    model is inferred as the former 'hertz tangential history rolling_friction epsd2'."""
    c = cell.clone(path)
    d = json.loads((c.workdir / "cell.json").read_text())
    del d["meta"]["contact_model"]
    (c.workdir / "cell.json").write_text(json.dumps(d))
    return c.workdir


@needs_liggghts
def test_old_folder_is_refused_before_any_run(cell, tmp_path):
    wd = _old_folder(cell, tmp_path / "old")
    old = DEMCell.load(wd)                    # reading an old folder's states is still possible
    assert old.committed_states()[0]["op"] == "prepare"
    before = old.digest()
    with pytest.raises(ContactModelError) as e:
        old.advance([0.0, 0.0, -1e-3])
    msg = str(e.value)
    assert str(wd) in msg
    assert "'hertz tangential history rolling_friction epsd2'" in msg and f"run '{OPTIMISED}'" in msg
    assert "cannot be migrated" in msg and "prepare the cell again" in msg
    assert isinstance(e.value, DEMError)
    assert old.digest() == before and not any((wd / "runs").iterdir())    # no LIGGGHTS run, nothing kept
    with pytest.raises(ContactModelError, match="prepare the cell again"):
        DEMCell.open(wd, DEMParams(n_particles=150), seed=2)
    with pytest.raises(ContactModelError):   # a clone of it carries the same model
        DEMCell.open(tmp_path / "clone_of_old", clone_of=wd)


@needs_liggghts
def test_changed_rolling_is_refused(cell, tmp_path):
    c = cell.clone(tmp_path / "c")
    c.update_params(rolling=0.1)
    with pytest.raises(ContactModelError, match=r"prepared with the contact model 'hertz tangential history' "
                                                r"\(stored in its cell.json\)"):
        c.probe([0.0, 0.0, -1e-3])
    assert DEMCell.load(c.workdir).params.rolling == 0.1      # update_params wrote cell.json

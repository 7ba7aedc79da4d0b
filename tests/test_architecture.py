"""The joints of the code base: no import circle, lazy effects, registries that hold what they
name. (Physics lives in the other tests; these guard the structure they rely on.)"""
import subprocess
import sys
from pathlib import Path

import pytest

from fem_skin.effects.base import Effect
from fem_skin.effects.registry import EFFECTS, build_order, effect_class
from fem_skin.config.schema import ListOfTables, Table
from fem_skin.sliding.anchor_updates import UPDATERS

ROOT = Path(__file__).resolve().parents[1]


def python_ok(code: str) -> str:
    """Runs ``code`` in a fresh interpreter (its own sys.modules) at the root; its stdout."""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def test_no_import_circle():
    r = subprocess.run([sys.executable, "scripts/check_imports.py"], cwd=ROOT, capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stdout


def test_the_checker_finds_a_circle(tmp_path):
    """The checker is not vacuous: two modules importing each other lazily are reported."""
    pkg = tmp_path / "fem_skin"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from fem_skin import b\n")
    (pkg / "b.py").write_text("from fem_skin.a import f\n")
    for name in ("forms", "meshes", "studies"):
        (tmp_path / name).mkdir()
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import check_imports
        assert check_imports.main(tmp_path) == 1
    finally:
        sys.path.pop(0)


@pytest.mark.parametrize("name", sorted(EFFECTS))
def test_every_registered_effect_declares_its_contract(name):
    cls = effect_class(name)
    assert issubclass(cls, Effect) and cls.NAME == name
    assert isinstance(cls.SCHEMA, (Table, ListOfTables))
    assert isinstance(cls.ORDER, int)


def test_build_order_puts_rest_maps_and_skin_before_elasticity():
    order = build_order(["elasticity", "skin", "activation", "retarget", "inertia"])
    assert order.index("retarget") < order.index("activation") < order.index("elasticity")
    assert order.index("skin") < order.index("elasticity")


@pytest.mark.parametrize("name", sorted(UPDATERS))
def test_every_anchor_updater_is_registered_under_its_name(name):
    updater = UPDATERS[name]
    assert updater.name == name and callable(updater.update)


def test_an_anchor_updater_loads_only_its_own_algorithm():
    """Each updater imports its algorithm when built: a projection run never loads the walks."""
    python_ok("import sys\nimport numpy as np\n"
              "from fem_skin.sliding.anchor_updates import UPDATERS\n"
              "UPDATERS['projection'](np.array([[0, 1, 2]]), np.full((1, 3), -1), 3, {})\n"
              "bad = [m for m in ('fem_skin.trimesh.raywalk', 'fem_skin.trimesh.transport') if m in sys.modules]\n"
              "assert not bad, bad\n")


def test_a_box_scene_imports_no_skin_module_numba_or_contact():
    # Modules dolfinx itself loads don't count: 0.9's dolfinx.utils imports numba when present.
    code = ("import sys, dolfinx\nbase = set(sys.modules)\n"
            "from fem_skin.run.simulation import Simulation\n"
            "sim = Simulation('scenes/stretch_box.toml')\n"
            "bad = [m for m in set(sys.modules) - base if m.split('.')[0] in ('numba', 'ipctk')\n"
            "       or m.startswith(('fem_skin.sliding', 'fem_skin.trimesh.raywalk', 'fem_skin.contact'))]\n"
            "print(sorted(sim.effects), bad)\nassert not bad, bad\n")
    assert "['attachments', 'elasticity']" in python_ok(code)

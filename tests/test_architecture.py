"""The joints of the code base: no import circle, lazy effects, registries that hold what they
name. (Physics lives in the other tests; these guard the structure they rely on.)"""
import subprocess
import sys
from pathlib import Path

import pytest

from fem_skin.effects.base import Effect
from fem_skin.effects.registry import EFFECTS, build_order, effect_class
from fem_skin.config.schema import ListOfTables, Table
from fem_skin.sliding.updaters import UPDATERS

ROOT = Path(__file__).resolve().parents[1]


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
def test_every_anchor_updater_is_importable_by_its_name(name):
    import importlib
    module = importlib.import_module(f"fem_skin.sliding.updaters.{UPDATERS[name]}")
    assert module.UPDATER.name == name and callable(module.UPDATER.update)


def test_a_box_scene_imports_no_skin_module_numba_or_contact():
    # Modules dolfinx itself loads don't count: 0.9's dolfinx.utils imports numba when present.
    code = ("import sys, dolfinx\nbase = set(sys.modules)\n"
            "from fem_skin.run.simulation import Simulation\n"
            "sim = Simulation('scenes/stretch_box.toml')\n"
            "bad = [m for m in set(sys.modules) - base if m.split('.')[0] in ('numba', 'ipctk')\n"
            "       or m.startswith(('fem_skin.sliding', 'fem_skin.trimesh.raywalk', 'fem_skin.contact'))]\n"
            "print(sorted(sim.effects), bad)\nassert not bad, bad\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "['attachments', 'elasticity']" in r.stdout


def test_every_model_has_a_closed_form_in_the_oracle():
    """A new constitutive model takes its forms/ file, its line in forms/models.py and its closed
    form in oracles/closed_forms.CLOSED_FORMS: the patch and derivative tests measure it there."""
    import numpy as np
    from forms import models
    from oracles import closed_forms
    missing = sorted(set(models.MODELS) - set(closed_forms.CLOSED_FORMS))
    assert not missing, f"no closed form in oracles/closed_forms.CLOSED_FORMS for {missing}"
    for name in models.MODELS:
        for dim in (2, 3):
            assert np.isfinite(closed_forms.rest_energy(name, dim, 1.0, 0.3)), (name, dim)

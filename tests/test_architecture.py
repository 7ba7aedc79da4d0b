"""The joints of the code base: no import circle, lazy effects, registries that hold what they
name. (Physics lives in the other tests; these guard the structure they rely on.)"""
import subprocess
import sys
from pathlib import Path

import pytest

from fem_skin.effects.base import Effect
from fem_skin.effects.registry import build_order, effect_class, effect_names
from fem_skin.config.schema import ListOfTables, Table
from fem_skin.sliding.anchor_updates import UPDATERS
from tests.support.paths import ROOT



def python_ok(code: str) -> str:
    """Runs ``code`` in a fresh interpreter (its own sys.modules) at the root; its stdout."""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def test_no_import_circle():
    r = subprocess.run([sys.executable, "scripts/check_imports.py"], cwd=ROOT, capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stdout


def _check_planted(tmp_path, files: dict) -> tuple[int, str]:
    """check_imports.main on a tree of ``files`` (path → source); its exit code and output."""
    import contextlib
    import io
    for name in ("fem_skin", "forms", "meshes", "oracles", "studies"):
        (tmp_path / name).mkdir(exist_ok=True)
    for path, text in files.items():
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text(text)
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import check_imports
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            code = check_imports.main(tmp_path)
        return code, out.getvalue()
    finally:
        sys.path.pop(0)


def test_the_checker_finds_a_circle(tmp_path):
    """The checker is not vacuous: two modules importing each other lazily are reported."""
    code, out = _check_planted(tmp_path, {"fem_skin/__init__.py": "",
                                          "fem_skin/a.py": "def f():\n    from fem_skin import b\n",
                                          "fem_skin/b.py": "from fem_skin.a import f\n"})
    assert code == 1 and "import circle" in out


def test_the_checker_finds_a_type_only_circle_and_an_import_up_the_layers(tmp_path):
    code, out = _check_planted(tmp_path, {
        "fem_skin/__init__.py": "", "fem_skin/fem/__init__.py": "", "fem_skin/run/__init__.py": "",
        "fem_skin/fem/a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from fem_skin.fem import b\n",
        "fem_skin/fem/b.py": "from fem_skin.fem import a\n",
        "fem_skin/fem/c.py": "def f():\n    from fem_skin.run import d\n",
        "fem_skin/run/d.py": ""})
    assert code == 1
    assert "import circle: fem_skin.fem.a ↔ fem_skin.fem.b" in out
    assert "import up the layers: fem_skin.fem.c → fem_skin.run.d" in out


@pytest.mark.parametrize("name", effect_names())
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


@pytest.mark.parametrize("scene", ["scenes/stretch_box.toml", "skin"])
def test_scenes_without_usd_import_no_pxr(scene, tmp_path):
    """USD lives in fem_skin.usd and fem_skin.io.usd_export, imported only by scenes and commands
    that use it: a box scene and a generator-driven skin scene run without loading pxr."""
    if scene == "skin":
        scene = tmp_path / "skin.toml"
        scene.write_text('[mesh]\ngenerator = "rigid_sheet"\nparams = { n = [3, 3], nframes = 2 }\n'
                         '[[materials]]\nmodel = "arap"\nyoungs_modulus = 1.0\npoisson_ratio = 0.3\n'
                         '[time]\nframes = 2\n[effects.elasticity]\n[effects.skin]\n'
                         '[output]\npng_frames = []\n')
    code = ("import sys\n"
            "from fem_skin.run.simulation import Simulation\n"
            f"sim = Simulation({str(scene)!r})\n"
            f"sim.run({str(tmp_path / 'out')!r}, progress=False)\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'pxr' or m.startswith('fem_skin.usd')"
            " or m == 'fem_skin.io.usd_export')\n"
            "print(sorted(sim.effects), bad)\nassert not bad, bad\n")
    python_ok(code)


# -- each kind of extension takes the files the README's Layout section says, and is picked up ----

DUMMY_EFFECT = '''
from fem_skin.config.schema import Table, number
from fem_skin.effects.base import Effect
from tests.support.paths import ROOT


class Dummy(Effect):
    NAME = "dummy_push"
    SCHEMA = Table({}, {"calls": number()})

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        self.solves = 0

    def before_solve(self, t):
        self.solves += 1


EFFECT = Dummy
'''


def test_a_new_effect_is_one_file_found_by_its_name(tmp_path, monkeypatch, scene_file):
    import fem_skin.effects
    from fem_skin.effects.registry import effect_names
    from fem_skin.run.simulation import Simulation
    (tmp_path / "dummy_push.py").write_text(DUMMY_EFFECT)
    monkeypatch.setattr(fem_skin.effects, "__path__", [*fem_skin.effects.__path__, str(tmp_path)])
    monkeypatch.delitem(sys.modules, "fem_skin.effects.dummy_push", raising=False)
    assert "dummy_push" in effect_names()
    sim = Simulation(scene_file({"effects": {"dummy_push": {}}, "time": {"frames": 2}}))
    list(sim.frames())
    assert sim.effects["dummy_push"].solves == 2
    sys.modules.pop("fem_skin.effects.dummy_push", None)


def test_a_new_constitutive_model_is_one_file_plus_its_registry_line(monkeypatch, scene_file):
    import types
    from forms import models, neohookean
    from fem_skin.run.simulation import Simulation
    dummy = types.SimpleNamespace(**{k: getattr(neohookean, k) for k in
                                     ("psi", "parameters", "needs_svd", "CITATION")}, NAME="dummy_nh")
    monkeypatch.setitem(models.MODELS, "dummy_nh", dummy)
    sim = Simulation(scene_file({"materials": [{"model": "dummy_nh", "youngs_modulus": 1.0,
                                                "poisson_ratio": 0.3}]}))
    assert [m.model for m in sim.materials] == ["dummy_nh"]
    assert "elastic" in " ".join(sim.problem.energies)


def test_a_new_gmsh_shape_is_one_builder_in_the_table(monkeypatch):
    from fem_skin.io import meshing
    from meshes import gmsh_shapes

    def _build_slab(length: float = 1.0, h: float = 0.5) -> None:
        gmsh_shapes.BUILDERS["box"](length, length, 0.2 * length, h)

    monkeypatch.setitem(gmsh_shapes.BUILDERS, "slab", _build_slab)
    assert meshing.is_generator("slab") and "slab" in meshing.generator_names()
    data = meshing.generate("slab", {"h": 0.5}, "test: key 'mesh.params'")
    assert data.cells.shape[1] == 4 and data.points[:, 2].max() == pytest.approx(0.2)


def test_a_new_anchor_update_is_one_adapter_in_the_table(monkeypatch, scene_file):
    """An updater that keeps every anchor where it is, named by a scene, is built and called
    (the skin effect's module is loaded first: its schema must read the table at check time)."""
    import fem_skin.effects.skin  # noqa: F401
    from fem_skin.run.simulation import Simulation
    from fem_skin.sliding.anchor_updates import UPDATERS, UpdateResult

    class Stay:
        name = "stay"

        def __init__(self, faces, neighbors, n_vertices, cfg):
            self.calls = 0

        def update(self, X, face, bary, points, targets):
            self.calls += 1
            return UpdateResult(face.copy(), bary.copy())

    monkeypatch.setitem(UPDATERS, "stay", Stay)
    sim = Simulation(scene_file({
        "mesh": {"generator": "rigid_sheet", "params": {"n": [4, 4], "nframes": 3}},
        "materials": [{"model": "arap", "youngs_modulus": 1.0, "poisson_ratio": 0.3}],
        "time": {"frames": 2}, "effects": {"skin": {"anchor_update": "stay"}}}))
    assert all(r.ok for r in sim.frames())
    assert sim.effects["skin"].skin.updater.calls > 0


def test_solver_options_import_no_petsc():
    """The scene schema validates against fem_skin.solver.options' lists: reading them must not
    load PETSc."""
    python_ok("import sys\nimport fem_skin.solver.options\n"
              "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'petsc4py')\n"
              "assert not bad, bad\n")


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


def test_a_new_study_is_its_folder_plus_its_registry_line(tmp_path, monkeypatch):
    import studies
    from fem_skin import cli
    from studies import registry
    (tmp_path / "dummy_study").mkdir()
    (tmp_path / "dummy_study" / "__init__.py").write_text("")
    (tmp_path / "dummy_study" / "study.py").write_text(
        '"""Does a study run? Writes one file."""\nfrom pathlib import Path\n\n\n'
        'def run(out_dir, comm):\n    Path(out_dir).mkdir(parents=True, exist_ok=True)\n'
        '    Path(out_dir, "ran.txt").write_text(str(comm.size))\n')
    monkeypatch.setattr(studies, "__path__", [*studies.__path__, str(tmp_path)])
    monkeypatch.setitem(registry.STUDIES, "dummy_study", registry.Study("dummy_study"))
    try:
        cli.main(["study", "dummy_study", "--out", str(tmp_path / "out")])
    finally:
        sys.modules.pop("studies.dummy_study.study", None)
        sys.modules.pop("studies.dummy_study", None)
    assert (tmp_path / "out" / "ran.txt").read_text() == "1"

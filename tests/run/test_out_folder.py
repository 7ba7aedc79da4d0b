"""What a run may write and delete (issue 17): only inside --out, only what a fem-skin run
recorded as its own (the manifest, stats.json 'files'). A non-empty folder that is not a run
folder is refused unless --force; the scene's name is a plain file name; an empty --out and a
scene file the run would overwrite are refused; a malformed record or checkpoint is a clean
error on --resume. Every case runs the real command line in-process."""
import json
import os

import numpy as np
import pytest

from fem_skin.cli import main
from fem_skin.io.run_folder import FORMAT
from tests.support.scenes import to_toml

SCENE = to_toml({
    "name": "t", "mesh": {"generator": "grid_box", "params": {"n": [2, 1, 1]}},
    "materials": [{"model": "snh", "youngs_modulus": 10.0, "poisson_ratio": 0.3}],
    "solver": {"max_iterations": 4}, "time": {"frames": 4}, "output": {"png_frames": [0, -1]},
    "effects": {"elasticity": {}, "attachments": [
        {"where": "x[0] < 1e-9"},
        {"where": "x[0] > 1 - 1e-9", "components": [0], "displacement": ["0.05 * t"]}]}})
# frames 0 and 1 converge, frame 2 needs more Newton iterations than allowed
FAILS_AT_2 = SCENE.replace('["0.05 * t"]', '["0.05 * t + 1.5 * (t > 0.6)"]')


def tree(root):
    """{relative path: bytes or 'dir'} of everything under root."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        for d in dirs:
            out[os.path.relpath(os.path.join(dirpath, d), root)] = "dir"
        for f in files:
            p = os.path.join(dirpath, f)
            out[os.path.relpath(p, root)] = open(p, "rb").read()
    return out


def run(capsys, *argv):
    code = main([str(a) for a in argv] + ["--quiet"])
    return code, capsys.readouterr().err


def one_error(err, *names):
    assert "Traceback" not in err and err.startswith("fem-skin: error: ") and err.count("\n") == 1, err
    for n in names:
        assert str(n) in err, (n, err)


@pytest.fixture
def scene(tmp_path):
    p = tmp_path / "scene.toml"
    p.write_text(SCENE)
    return p


def user_files(out):
    (out / "frames").mkdir(parents=True)
    (out / "checkpoint").mkdir()
    (out / "frames" / "0000.h5").write_bytes(b"my frame 0")
    (out / "frames" / "0099.h5").write_bytes(b"my frame 99")
    (out / "checkpoint" / "mine.npz").write_bytes(b"my checkpoint")
    (out / "notes.txt").write_text("my notes")


def test_a_completed_runs_manifest_names_every_file_it_left(scene, tmp_path, capsys):
    out = tmp_path / "out"
    code, err = run(capsys, "run", scene, "--out", out)
    assert code == 0, err
    stats = json.loads((out / "stats.json").read_text())
    assert stats["format"] == FORMAT and stats["status"] == "complete"
    made = {p if kind != "dir" else p + "/" for p, kind in
            ((p, "dir" if v == "dir" else "file") for p, v in tree(out).items())}
    assert made == set(stats["files"]), (made ^ set(stats["files"]))
    assert "checkpoint/" not in stats["files"] and not (out / "checkpoint").exists()


def test_a_non_empty_folder_that_is_no_run_folder_is_refused_and_untouched(scene, tmp_path, capsys,
                                                                              monkeypatch):
    """Refused before anything is built (the mesh, the forms)."""
    from fem_skin.run import simulation
    monkeypatch.setattr(simulation.Simulation, "__init__", lambda *a, **k: pytest.fail("built"))
    out = tmp_path / "out"
    user_files(out)
    (out / "stats.json").write_text('{"mine": true}')
    before = tree(out)
    code, err = run(capsys, "run", scene, "--out", out)
    assert code == 2
    one_error(err, out, "not a fem-skin run folder", "--force")
    assert tree(out) == before
    code, err = run(capsys, "run", scene, "--out", out, "--resume")
    assert code == 2
    one_error(err, "stats.json", "is not a fem-skin run record")
    assert tree(out) == before


def test_force_writes_into_it_and_no_run_ever_deletes_what_it_did_not_make(scene, tmp_path, capsys):
    out = tmp_path / "out"
    user_files(out)
    code, err = run(capsys, "run", scene, "--out", out, "--force")
    assert code == 0, err
    files = json.loads((out / "stats.json").read_text())["files"]
    assert (out / "notes.txt").read_text() == "my notes"
    assert (out / "frames" / "0099.h5").read_bytes() == b"my frame 99"
    assert (out / "frames" / "0000.h5").read_bytes() != b"my frame 0"      # --force: replaced
    assert "frames/0099.h5" not in files and "notes.txt" not in files
    assert "frames/" not in files and "checkpoint/" not in files           # folders it found
    # the completed run dropped its checkpoints only, and the next fresh run (a run folder now,
    # no --force) deletes the manifest's files only
    assert sorted(p.name for p in (out / "checkpoint").iterdir()) == ["mine.npz"]
    assert (out / "checkpoint" / "mine.npz").read_bytes() == b"my checkpoint"
    code, err = run(capsys, "run", scene, "--out", out, "--set", "time.frames=2")
    assert code == 0, err
    assert (out / "notes.txt").read_text() == "my notes"
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["0000.h5", "0001.h5", "0099.h5"]
    assert (out / "checkpoint" / "mine.npz").read_bytes() == b"my checkpoint"
    assert not (out / "t_frame0003.png").exists() and (out / "t_frame0001.png").exists()


@pytest.mark.parametrize("name", ["../escape", "/tmp/fem-skin-escape", "a/../../escape", "..", ".x", "a b",
                                  "x" * 101, "ｅscape"])
def test_the_name_is_a_plain_file_name(scene, tmp_path, capsys, name):
    out = tmp_path / "deep" / "out"
    before = tree(tmp_path)
    code, err = run(capsys, "run", scene, "--out", out, "--set", f"name={json.dumps(name)}")
    assert code == 2
    one_error(err, "'name'", "plain file name")
    assert tree(tmp_path) == before and not os.path.exists("/tmp/fem-skin-escape.xdmf")


def test_a_scene_file_stem_that_is_no_plain_name_needs_a_name(tmp_path, capsys):
    p = tmp_path / "my scene.toml"
    p.write_text(SCENE.replace('name = "t"\n', ""))
    code, err = run(capsys, "run", p, "--out", tmp_path / "out")
    assert code == 2
    one_error(err, p, "named after the scene file", "set name")


def test_an_empty_out_is_refused(scene, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = tree(tmp_path)
    for out in ("", "  "):
        code, err = run(capsys, "run", scene, "--out", out)
        assert code == 2
        one_error(err, "--out", "is empty")
    assert tree(tmp_path) == before


def test_a_scene_file_the_run_would_overwrite_is_refused_even_with_force(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    for name in ("stats.json", "t.xdmf", "t.h5"):
        p = out / name
        p.write_text(SCENE)
        for extra in ([], ["--force"]):
            code, err = run(capsys, "run", p, "--out", out, *extra)
            assert code == 2
            one_error(err, p)
            assert p.read_text() == SCENE
        p.unlink()


def test_a_tampered_manifest_deletes_nothing_outside_the_folder(scene, tmp_path, capsys):
    out, victim = tmp_path / "out", tmp_path / "victim.txt"
    assert run(capsys, "run", scene, "--out", out)[0] == 0
    victim.write_text("keep me")
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "victim.txt").write_text("keep me too")
    (out / "link").symlink_to(outside)
    stats = json.loads((out / "stats.json").read_text())
    for files in (["../victim.txt"], [str(victim)], ["frames/../../victim.txt"]):
        (out / "stats.json").write_text(json.dumps({**stats, "files": stats["files"] + files}))
        code, err = run(capsys, "run", scene, "--out", out)
        assert code == 2
        one_error(err, "not a fem-skin run folder", "'files' is not a list of paths inside the folder")
    (out / "stats.json").write_text(json.dumps({**stats, "files": stats["files"] + ["link/victim.txt"]}))
    assert run(capsys, "run", scene, "--out", out)[0] == 0
    assert victim.read_text() == "keep me" and (outside / "victim.txt").read_text() == "keep me too"


@pytest.fixture
def failed_run(tmp_path, capsys):
    """A run that failed at frame 2: stats.json and the checkpoint of frame 1 to resume from."""
    p = tmp_path / "fail.toml"
    p.write_text(FAILS_AT_2)
    out = tmp_path / "out"
    code, err = run(capsys, "run", p, "--out", out)
    assert code == 2 and "frame 2" in err
    assert (out / "checkpoint" / "0001.npz").exists()
    return p, out


@pytest.mark.parametrize("text,why", [
    ("{", "is not readable JSON"),
    ("[]", "a list, not a table"),
    ('"x"', "a str, not a table"),
    ("{}", "no 'format'"),
    # refused by its depth, not by the interpreter's recursion limit (Python 3.13 parses this)
    ("[" * 5000 + "]" * 5000, "is not readable JSON (nested 5000 levels deep, more than 100)"),
    ("[" * 101 + "]" * 101, "nested 101 levels deep"),
    # brackets inside strings (one after an escaped quote) are no nesting
    ('{"x": "\\"' + "[" * 200 + '"}', "no 'format'"),
])
def test_resume_with_a_malformed_stats_json_is_a_clean_error(failed_run, capsys, text, why):
    p, out = failed_run
    (out / "stats.json").write_text(text)
    before = tree(out)
    code, err = run(capsys, "run", p, "--out", out, "--resume")
    assert code == 2
    one_error(err, out / "stats.json", why)
    assert tree(out) == before


@pytest.mark.parametrize("edit,why", [
    ({"frames_completed": 7}, "'frames_completed' = 7"),
    ({"frames_completed": -1}, "'frames_completed' = -1"),
    ({"frames_completed": "2"}, "'frames_completed' = '2'"),
    ({"frames": {"0": {}}}, "'frames' is not a list"),
    ({"frames": [{"frame": 1}, {"frame": 0}]}, "not frames 0, 1, 2"),
    ({"scene_hash": 3}, "'scene_hash' or 'status'"),
    ({"status": "done"}, "'scene_hash' or 'status'"),
    ({"files": "stats.json"}, "'files' is not a list"),
])
def test_resume_with_a_malformed_record_is_a_clean_error(failed_run, capsys, edit, why):
    p, out = failed_run
    stats = json.loads((out / "stats.json").read_text())
    (out / "stats.json").write_text(json.dumps({**stats, **edit}))
    before = tree(out)
    code, err = run(capsys, "run", p, "--out", out, "--resume")
    assert code == 2
    one_error(err, "stats.json", why)
    assert tree(out) == before


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty", "other_mesh", "missing_key"])
def test_resume_with_a_corrupt_checkpoint_is_a_clean_error(failed_run, capsys, damage):
    p, out = failed_run
    ck = out / "checkpoint" / "0001.npz"
    good = dict(np.load(ck))
    if damage == "garbage":
        ck.write_bytes(os.urandom(300))
    elif damage == "truncated":
        ck.write_bytes(ck.read_bytes()[:200])
    elif damage == "empty":
        ck.write_bytes(b"")
    elif damage == "other_mesh":
        np.savez(ck, **{**good, "vertex/u": np.zeros((5, 3))})
    else:
        np.savez(ck, **{k: v for k, v in good.items() if k != "vertex/u"})
    before = tree(out)
    code, err = run(capsys, "run", p, "--out", out, "--resume")
    assert code == 2
    one_error(err, "--resume", "checkpoint")
    assert tree(out) == before


def test_a_folder_of_an_earlier_version_is_reused_and_nothing_in_it_deleted(scene, tmp_path, capsys):
    """Its stats.json has no manifest: it is a run folder (no --force needed, `make demo` runs
    again into an old out/demo), but nothing of it is known to be the run's, so nothing goes."""
    out = tmp_path / "out"
    assert run(capsys, "run", scene, "--out", out)[0] == 0
    stats = json.loads((out / "stats.json").read_text())
    (out / "stats.json").write_text(json.dumps({k: v for k, v in stats.items() if k not in ("format", "files")}))
    (out / "frames" / "0009.h5").write_bytes(b"an old frame")
    code, err = run(capsys, "run", scene, "--out", out, "--set", "time.frames=2")
    assert code == 0, err
    assert (out / "frames" / "0009.h5").read_bytes() == b"an old frame"
    assert (out / "t_frame0003.png").exists()                # the old run's render is kept too
    assert json.loads((out / "stats.json").read_text())["format"] == FORMAT

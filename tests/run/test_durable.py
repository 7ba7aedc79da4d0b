"""No lost work: every completed frame is on disk (HDF5 per frame, XDMF index, stats.json) before
the next starts, whatever kills the run; a failed or interrupted run keeps its frames and records
why; ``--resume`` continues from the last completed frame and repeats the uninterrupted run.

The runs go through the command line in subprocesses, the way a user (or a batch system's kill)
meets them."""
import json
import os
import random
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import meshio
import numpy as np
import pytest
from tests.support.held_run import HeldRun
from tests.support.mpi import mpirun_major
from tests.support.paths import ROOT
from tests.support.scenes import FAILS_AT_3, SWINGING_BOX, edited, make_scene

RACCOON = ROOT / "scenes" / "raccoon.toml"
# A small raccoon skin (about 400 triangles) sliding on its kinematic surface for 12 frames.
SKIN_SET = ["mesh.params.n_triangles=400", "mesh.params.nframes=12", "time.frames=12",
            "output.png_frames=[]"]

def _env():
    # a clean environment: this process's own MPI singleton must not leak into the children
    return {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_"))}


def _cmd(scene, out, *extra, ranks=None):
    cmd = [sys.executable, "-m", "fem_skin", "run", str(scene), "--out", str(out), "--quiet", *extra]
    if ranks:
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", str(ranks), *cmd]
    return cmd


def _run(scene, out, *extra, ranks=None):
    return subprocess.run(_cmd(scene, out, *extra, ranks=ranks), capture_output=True, text=True,
                          timeout=600, env=_env(), cwd=Path(out).parent)


def _stats(out):
    return json.loads((Path(out) / "stats.json").read_text())


def _held(scene, out, extra, point, ranks=None) -> HeldRun:
    """A run of ``scene`` into ``out`` held at ``point`` (``start``, ``frame-N``) on every rank."""
    return HeldRun(_cmd(scene, out, *extra, ranks=ranks), point, Path(out).parent / f"{Path(out).name}-hold",
                   env=_env(), cwd=Path(out).parent, ranks=ranks or 1).wait()


def _start_and_signal(scene, out, extra, frame, sig, ranks=None):
    """Start a run, send ``sig`` while every rank is held after frame ``frame`` (frames
    completed: ``frame`` + 1, whatever the machine's speed); its exit code and stderr."""
    return _held(scene, out, extra, f"frame-{frame}", ranks).signal(sig)


def _read_index(out, name):
    """The frames the XDMF index names, read back through meshio (h5py underneath):
    [(time, {field: array})]."""
    frames = []
    with meshio.xdmf.TimeSeriesReader(Path(out) / f"{name}.xdmf") as r:
        r.read_points_cells()
        for k in range(r.num_steps):
            t, point_data, cell_data = r.read_data(k)
            frames.append((t, {**point_data, **{n: v[0] for n, v in cell_data.items()}}))
    return frames


def _frame_arrays(out, frame):
    with h5py.File(Path(out) / "frames" / f"{frame:04d}.h5", "r") as h:
        return {k: h[k][()] for k in h}


def _assert_frames_equal(out, ref, frames, tol=1e-12):
    for f in frames:
        a, b = _frame_arrays(out, f), _frame_arrays(ref, f)
        assert sorted(a) == sorted(b)
        for name in a:
            scale = max(np.abs(b[name]).max(), 1.0)
            assert np.abs(a[name] - b[name]).max() <= tol * scale, (f, name)


def _assert_records_equal(out, ref):
    a, b = _stats(out)["frames"], _stats(ref)["frames"]
    assert [r["frame"] for r in a] == [r["frame"] for r in b]
    for ra, rb in zip(a, b):
        assert ra["newton_iterations"] == rb["newton_iterations"]
        assert abs(ra["energy"] - rb["energy"]) <= 1e-12 * max(abs(rb["energy"]), 1.0)


def _no_leftovers(out):
    left = [p for p in Path(out).rglob("*") if p.name.endswith(".tmp") or p.name.startswith(".partial")]
    assert not left, left


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    """The box scene and its uninterrupted run."""
    d = tmp_path_factory.mktemp("box")
    scene = make_scene(d, SWINGING_BOX, "box")
    r = _run(scene, d / "straight")
    assert r.returncode == 0, r.stderr
    return scene, d / "straight"


def test_sigkill_at_a_random_frame_keeps_every_completed_frame_and_resume_repeats_the_run(box, tmp_path):
    scene, straight = box
    k = random.randint(1, 20)
    out = tmp_path / "killed"
    rc, _ = _start_and_signal(scene, out, [], k, signal.SIGKILL)
    assert rc == -signal.SIGKILL
    stats = _stats(out)
    n = stats["frames_completed"]
    assert n == k + 1 and stats["status"] == "running", (k, n)
    assert [r["frame"] for r in stats["frames"]] == list(range(n))
    # the manifest is written ahead: whatever the kill left, the run's record names it (a file
    # cut short by the kill, under NAME.tmp, by NAME)
    made = {p.relative_to(out).as_posix().removesuffix(".tmp") + ("/" if p.is_dir() else "")
            for p in out.rglob("*")}
    assert made <= set(stats["files"]), made - set(stats["files"])
    # exactly the completed frames are indexed, readable, and already equal the straight run
    index = _read_index(out, "box")
    assert len(index) == n
    assert np.allclose([t for t, _ in index], [0.05 * (f + 1) for f in range(n)], rtol=1e-14)
    _assert_frames_equal(out, straight, range(n))
    assert (out / "checkpoint" / f"{n - 1:04d}.npz").exists()

    r = _run(scene, out, "--resume")
    assert r.returncode == 0, r.stderr
    stats = _stats(out)
    assert stats["status"] == "complete" and stats["frames_completed"] == 60
    assert stats["resumed_from"] == n and stats["failure"] is None
    assert len(_read_index(out, "box")) == 60
    _assert_frames_equal(out, straight, range(60))
    _assert_records_equal(out, straight)
    assert not (out / "checkpoint").exists()
    _no_leftovers(out)


def test_resume_refuses_a_changed_scene_and_a_completed_run_has_nothing_to_do(box, tmp_path):
    scene, straight = box
    out = tmp_path / "killed"
    _start_and_signal(scene, out, [], 2, signal.SIGKILL)
    before = _stats(out)
    r = _run(scene, out, "--resume", "--set", "time.dt=0.04")
    assert r.returncode == 2 and "another scene or other --set overrides" in r.stderr
    assert "Traceback" not in r.stderr
    assert _stats(out) == before                       # nothing touched
    r = _run(scene, straight, "--resume")
    assert r.returncode == 0 and "all 60 frames were completed already" in r.stderr
    assert _stats(straight)["frames_completed"] == 60


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupt_records_the_failure_exits_with_one_line_and_resumes(box, tmp_path, sig, code):
    scene, straight = box
    out = tmp_path / "interrupted"
    rc, err = _start_and_signal(scene, out, [], 2, sig)
    assert rc == code, err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("fem-skin:")]
    assert len(lines) == 1 and f"interrupted ({signal.Signals(sig).name})" in lines[0], err
    stats = _stats(out)
    n = stats["frames_completed"]
    assert stats["status"] == "interrupted" and n == 3
    assert stats["failure"]["reason"] == "INTERRUPTED" and stats["failure"]["frame"] == n
    assert signal.Signals(sig).name in stats["failure"]["message"]
    assert len(_read_index(out, "box")) == n
    r = _run(scene, out, "--resume")
    assert r.returncode == 0, r.stderr
    _assert_frames_equal(out, straight, range(60))
    _no_leftovers(out)


def test_failure_at_frame_3_keeps_frames_0_to_2(tmp_path):
    scene = make_scene(tmp_path, FAILS_AT_3, "fail")
    out = tmp_path / "out"
    r = _run(scene, out)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "did not converge" in r.stderr
    stats = _stats(out)
    assert stats["status"] == "failed" and stats["frames_completed"] == 3
    assert stats["failure"]["frame"] == 3 and stats["failure"]["reason"] == "DIVERGED_MAX_IT"
    assert str(scene) in stats["failure"]["message"]
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["0000.h5", "0001.h5", "0002.h5"]
    index = _read_index(out, "fail")
    with h5py.File(out / "fail.h5", "r") as h:
        X = h["geometry"][()]
    right = np.abs(X[:, 0] - 1.0) < 1e-9
    for f, (t, fields) in enumerate(index):
        assert t == pytest.approx((f + 1) / 5)
        # the pulled face sits exactly where the attachment put it, the fixed one stays
        assert np.allclose(fields["displacement"][right, 0], 0.05 * t, rtol=1e-12)
        assert np.allclose(fields["displacement"][X[:, 0] < 1e-9], 0.0, atol=1e-12)
        assert np.array_equal(fields["displacement"], _frame_arrays(out, f)["displacement"])
    # a resume retries frame 3 from the checkpoint of frame 2 and fails the same way
    r = _run(scene, out, "--resume")
    assert r.returncode == 2 and "frame 3" in r.stderr
    assert _stats(out)["frames_completed"] == 3 and len(_read_index(out, "fail")) == 3


def test_a_fresh_run_clears_what_the_runs_manifest_names_and_nothing_else(box, tmp_path):
    """A fresh run in a run folder deletes the previous run's files (its manifest, stats.json
    'files'), their temporary names and dead staging folders of earlier versions, and keeps
    everything else: a frame file and a note someone else put there (issue 17: a fresh run used
    to delete every frames/ and checkpoint/ folder, whoever made them)."""
    scene, straight = box
    out = tmp_path / "out"
    assert _run(scene, out, "--set", "time.frames=5").returncode == 0
    files = _stats(out)["files"]
    assert "frames/0004.h5" in files and "stats.json" in files and "box.xdmf" in files
    dead = out / ".partial-999999999"          # staging folder of an earlier version's dead run
    dead.mkdir()
    (dead / "box.h5").write_bytes(b"not hdf5")
    (out / "frames" / "0099.h5").write_bytes(b"left by another run")
    (out / "frames" / "0002.h5.tmp").write_bytes(b"half a frame of this run")
    (out / "stats.json.tmp").write_text("{")
    (out / "notes.txt").write_text("mine")
    r = _run(scene, out, "--set", "time.frames=3")
    assert r.returncode == 0, r.stderr
    assert not dead.exists()
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["0000.h5", "0001.h5", "0002.h5", "0099.h5"]
    assert (out / "frames" / "0099.h5").read_bytes() == b"left by another run"
    assert (out / "notes.txt").read_text() == "mine"
    assert "frames/0099.h5" not in _stats(out)["files"] and "notes.txt" not in _stats(out)["files"]
    _assert_frames_equal(out, straight, range(3))
    _no_leftovers(out)


@pytest.mark.heavy
def test_skin_sigkill_and_resume_repeat_the_run(tmp_path):
    """Anchors (vertex and face), relaxation, the walk's frame counter and the velocity all come
    back from the checkpoint: the resumed skin equals the straight run."""
    straight, out = tmp_path / "straight", tmp_path / "killed"
    r = _run(RACCOON, straight, *[a for s in SKIN_SET for a in ("--set", s)])
    assert r.returncode == 0, r.stderr
    k = random.randint(1, 8)
    extra = [a for s in SKIN_SET for a in ("--set", s)]
    rc, _ = _start_and_signal(RACCOON, out, extra, k, signal.SIGKILL)
    assert rc == -signal.SIGKILL
    n = _stats(out)["frames_completed"]
    assert n == k + 1 and len(_read_index(out, "raccoon")) == n
    r = _run(RACCOON, out, "--resume", *extra)
    assert r.returncode == 0, r.stderr
    _assert_frames_equal(out, straight, range(12))
    _assert_records_equal(out, straight)
    a, b = _stats(out)["frames"], _stats(straight)["frames"]
    assert [x["anchors"]["faces_crossed"] for x in a] == [x["anchors"]["faces_crossed"] for x in b]
    assert sum(x["anchors"]["faces_crossed"] for x in b) > 0        # the anchors really walked
    assert (out / "raccoon_kinematic.xdmf").exists()


@pytest.mark.mpi
@pytest.mark.heavy
def test_two_ranks_sigterm_and_resume_on_two_or_one_rank(box, tmp_path):
    """Checkpoints are in input order: a 2-rank run stopped by SIGTERM (mpirun forwards it)
    resumes on 2 ranks to the uninterrupted 2-rank run and on 1 rank to the serial run (both to
    round-off: partitions sum in another order)."""
    scene, serial = box
    short = []
    straight, out = tmp_path / "straight", tmp_path / "stopped"
    assert _run(scene, straight, *short, ranks=2).returncode == 0
    _start_and_signal(scene, out, short, 2, signal.SIGTERM, ranks=2)
    stats = _stats(out)
    n = stats["frames_completed"]
    # mpirun forwards SIGTERM to every rank and kills them 1 s later; rank 1 keeps computing
    # (here: stays held) until rank 0 has recorded the interrupt
    assert stats["ranks"] == 2 and stats["status"] == "interrupted" and n == 3
    assert (out / "checkpoint" / f"{n - 1:04d}.npz").exists()
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    assert _run(scene, out, "--resume", *short, ranks=2).returncode == 0
    # dolfinx partitions differently from run to run: two uninterrupted 2-rank runs agree to
    # round-off only, not bit for bit
    _assert_frames_equal(out, straight, range(60), tol=1e-9)
    r = _run(scene, copy, "--resume", *short)
    assert r.returncode == 0, r.stderr
    _assert_frames_equal(copy, serial, range(60), tol=1e-9)


def test_a_kept_solver_after_new_frame_computes_what_a_new_solver_computes():
    """The run keeps one Solver across frames; a resumed run starts with a new one. Both must
    take the next frame to the same result: ``Solver.new_frame`` drops GAMG's aggregation of the
    earlier tangents (kept, u differs by 1e-10 here)."""
    from studies.bench.bench import _fem_skin_box
    from fem_skin.fem.mesh import SimMesh, grid_box
    from fem_skin.solver.newton import Solver
    from fem_skin.solver.options import SolverOptions
    mesh = SimMesh(grid_box((10, 5, 5), (2.0, 1.0, 1.0)))
    p, end = _fem_skin_box(mesh)
    kept = Solver(p, SolverOptions(rtol=1e-3))
    assert kept.linear_solver == "cg-gamg"
    end.value = 1 / 3
    kept.solve(1)
    u1 = p.u.x.array.copy()
    results = []
    for solver in (kept, Solver(p, SolverOptions(rtol=1e-3))):
        p.u.x.array[:] = u1
        p.u.x.scatter_forward()
        solver.restore_state(kept.state())            # what the checkpoint carries
        solver.new_frame()
        end.value = 2 / 3
        solver.solve(2)
        results.append(p.u.x.array.copy())
    # Debian 12: the same bits; Debian 13's PETSc 3.22 at times ends one rounding step away
    # (5.6e-17). A solver that kept GAMG's aggregation drifts 1e-10 here: a loose rtol stops
    # Newton where the linear solves' differences are not yet squared away.
    assert np.abs(results[0] - results[1]).max() <= 1e-13 * np.abs(results[1]).max()


# -- issue 17: every way a run ends leaves a final status, exit 0, 2, 130 or 143, one line --------

@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_while_starting_up_is_one_line_and_its_exit_code(box, tmp_path, sig, code):
    """Sent while the command line is held at its start (its handlers installed, dolfinx not yet
    imported, no scene read): 0.3 s into a run SIGTERM gave -15 and no message, SIGINT a
    KeyboardInterrupt traceback."""
    scene, _ = box
    rc, err = _held(scene, tmp_path / "out", [], "start").signal(sig)
    assert rc == code, err
    assert "Traceback" not in err
    assert err.strip() == (f"fem-skin: interrupted ({signal.Signals(sig).name}); completed frames are "
                           f"kept (--resume continues)")
    assert not (tmp_path / "out").exists()        # it never got to the folder


def test_a_signal_inside_an_import_counts_as_the_signal():
    """A signal while a C extension initialises reaches Python as 'ImportError: initialization
    failed' raised from our Interrupted (or from a KeyboardInterrupt): the command line sees the
    signal in the chain."""
    from fem_skin.cli import _signal_in
    from fem_skin.run.interrupt import Interrupted
    for cause, name in [(Interrupted("SIGTERM"), "SIGTERM"), (KeyboardInterrupt(), "SIGINT")]:
        try:
            try:
                raise cause
            except BaseException as e:
                raise ImportError("initialization failed") from e
        except ImportError as e:
            assert _signal_in(e) == name
    assert _signal_in(ImportError("no module")) is None


def test_a_held_run_released_goes_on_to_the_uninterrupted_result(box, tmp_path):
    """The hold (fem_skin.run.hold) only waits: released, the run ends as the straight run."""
    scene, straight = box
    out = tmp_path / "held"
    held = _held(scene, out, ["--set", "time.frames=6"], "frame-2")
    assert _stats(out)["frames_completed"] == 3 and _stats(out)["status"] == "running"
    held.release()
    rc, err = held.finish()
    assert rc == 0, err
    assert _stats(out)["status"] == "complete" and not list((tmp_path / "held-hold").iterdir())
    _assert_frames_equal(out, straight, range(6))


def test_the_hold_is_read_from_the_environment_only(box, tmp_path):
    """A run without FEM_SKIN_TEST_HOLD, or with it naming another point, never waits (a scene
    cannot name it: the scene's keys are checked, and this is no key)."""
    from fem_skin.run.hold import ENV
    scene, _ = box
    env = {**_env(), ENV: f"frame-99@{tmp_path}"}
    r = subprocess.run(_cmd(scene, tmp_path / "out", "--set", "time.frames=2"), capture_output=True,
                       text=True, timeout=600, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    bad = make_scene(tmp_path, edited(SWINGING_BOX, {"hold": "frame-0@" + str(tmp_path)}), "bad")
    r = _run(bad, tmp_path / "bad")
    assert r.returncode == 2 and "'hold'" in r.stderr, r.stderr


def test_a_signal_while_drawing_the_pngs_is_recorded_and_the_resume_draws_them(tmp_path, capsys,
                                                                                monkeypatch):
    """The SIGTERM arrives from the operating system while the second PNG is drawn (it left
    status 'running' before): interrupted, after the last frame; --resume completes the run."""
    from fem_skin.cli import main
    from fem_skin.io import png
    scene = make_scene(tmp_path, edited(SWINGING_BOX, {"time.frames": 4, "output.png_frames": [0, 1, 2, 3]}), "box")
    out = tmp_path / "out"
    drawn = []
    real = png.render_png

    def render(path, *a, **kw):
        drawn.append(path)
        if len(drawn) == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(path, *a, **kw)
    monkeypatch.setattr(png, "render_png", render)
    monkeypatch.setattr("fem_skin.run.renders.render_png", render)
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 143
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1].startswith("fem-skin: interrupted (SIGTERM)") and "Traceback" not in err
    stats = _stats(out)
    assert stats["status"] == "interrupted" and stats["frames_completed"] == 4
    assert stats["failure"]["reason"] == "INTERRUPTED" and "after the last frame" in stats["failure"]["message"]
    assert not list(out.glob("*.tmp")) and len(list(out.glob("box_frame*.png"))) <= 1
    monkeypatch.setattr("fem_skin.run.renders.render_png", real)
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--resume"]) == 0
    assert _stats(out)["status"] == "complete"
    assert sorted(p.name for p in out.glob("box_frame*.png")) == [f"box_frame000{k}.png" for k in range(4)]
    _no_leftovers(out)


def test_an_input_error_found_while_running_is_recorded(tmp_path):
    """A target that is 0 up to t = 0.6 and overflows at frame 3 (t = 0.8: exp(1e5)): status
    failed, reason INPUT_ERROR, the key named, frames 0 to 2 kept (it left 'running' and no
    failure before)."""
    scene = make_scene(tmp_path, edited(FAILS_AT_3, {
        "solver.max_iterations": 20, "effects.attachments[1].displacement": ["0.05 * t"],
        "effects.constraints": [{"where": "x[2] > 1 - 1e-9", "stiffness": 1.0,
                                 "displacement": ["0.0", "0.0", "1e-3 * x[2] * exp(1e6 * (t - 0.7))"]}]}),
        "over")
    out = tmp_path / "out"
    r = _run(scene, out)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("fem-skin: error: ") and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "effects.constraints[0].displacement" in r.stderr and "overflow" in r.stderr
    stats = _stats(out)
    assert stats["status"] == "failed" and stats["failure"]["reason"] == "INPUT_ERROR"
    assert stats["frames_completed"] == 3 and stats["failure"]["frame"] == 3
    assert "effects.constraints[0].displacement" in stats["failure"]["message"]


def test_a_full_disk_is_recorded_with_no_leftover_and_no_ignored_exception(box, tmp_path):
    """Files may grow to 40 kB (RLIMIT_FSIZE: writes past it fail with EFBIG, as on a full disk):
    stats.json fits, the first checkpoint does not. Before: status running, failure null,
    'Exception ignored in ZipFile.__del__' and checkpoint/png/*.tmp.npz left."""
    import resource
    scene = make_scene(tmp_path, edited(SWINGING_BOX, {"mesh.params.n": [12, 6, 6], "time.frames": 3,
                                                       "output": {"png_frames": [0], "xdmf": False}}), "big")
    warm = _run(scene, tmp_path / "warm")           # forms compiled and cached without the limit
    assert warm.returncode == 0, warm.stderr

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (40_000, 40_000))
    out = tmp_path / "out"
    # PMIx keeps its MPI start-up data in a shared-memory file larger than the limit: in memory;
    # Open MPI 5 (Debian 13) also sizes a shared-memory segment for its "sm" transport past the
    # limit (ftruncate: File too large, a banner on stderr): one process needs only "self"
    env = {**_env(), "PMIX_MCA_gds": "hash", "OMPI_MCA_btl": "self"}
    r = subprocess.run(_cmd(scene, out), capture_output=True, text=True, timeout=600, env=env,
                       cwd=tmp_path, preexec_fn=limit)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("fem-skin: error: ") and r.stderr.count("\n") == 1, r.stderr
    assert "File too large" in r.stderr and "Exception ignored" not in r.stderr
    stats = _stats(out)
    assert stats["status"] == "failed" and stats["failure"]["reason"] == "IO_ERROR"
    assert stats["frames_completed"] == 0
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]
    r = _run(scene, out, "--resume")                 # with room again, the run completes
    assert r.returncode == 0, r.stderr
    assert _stats(out)["status"] == "complete"


# Open MPI's mpirun (4.1), measured: a rank's non-zero exit becomes mpirun's exit status (the first
# rank to exit non-zero), and "-q" drops mpirun's own banner about it. SIGINT or SIGTERM sent to
# mpirun reaches every rank as SIGTERM (its ranks sit in process groups of their own, so a
# terminal's Ctrl-C reaches mpirun only), SIGKILL follows 1 s later, and mpirun exits 1 whatever
# the ranks return; it cannot be told to forward SIGINT or SIGTERM as they are
# (ess_base_forward_signals refuses both).
def _lines(err):
    return [ln for ln in err.splitlines() if ln.startswith("fem-skin:")]


@pytest.mark.mpi
@pytest.mark.heavy
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_two_ranks_interrupted_through_mpirun_record_it_with_one_line(box, tmp_path, sig):
    """Ctrl-C or kill on mpirun: every rank gets SIGTERM; rank 0 records the interrupt and prints
    the one line, saying SIGTERM and that it may have been a SIGINT to mpirun (before: one line per
    rank, and sometimes no record). mpirun's exit status is its own (1 with Open MPI 4.1)."""
    scene, _ = box
    out = tmp_path / "out"
    rc, err = _start_and_signal(scene, out, [], 2, sig, ranks=2)
    assert rc != 0 and "Traceback" not in err
    line = ["fem-skin: interrupted (SIGTERM); completed frames are kept (--resume continues)"]
    if mpirun_major() >= 5:
        # Open MPI 5's mpirun (PRRTE 3.0, Debian 13) drops whatever the ranks write after it got the
        # signal (measured: a rank's print in its SIGTERM handler never shows), so the line may be
        # lost there; the record below is what must hold.
        assert _lines(err) in ([], line), err
    else:
        assert _lines(err) == line, err
    stats = _stats(out)
    assert stats["status"] == "interrupted" and stats["failure"]["reason"] == "INTERRUPTED"
    assert stats["frames_completed"] == 3 and stats["failure"]["frame"] == 3
    assert "mpirun passes SIGINT and SIGTERM to the ranks as SIGTERM" in stats["failure"]["message"]


@pytest.mark.mpi
@pytest.mark.heavy
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_two_ranks_signalled_themselves_exit_through_mpirun_with_the_signals_code(box, tmp_path, sig, code):
    """A signal sent to the ranks (a batch system that signals every task, kill on their pids):
    mpirun exits with rank 0's 130 / 143, the record and the one line name the signal itself."""
    scene, _ = box
    out = tmp_path / "out"
    held = _held(scene, out, [], "frame-1", ranks=2)
    rc, err = held.signal(sig, pids=held.rank_pids())
    assert rc == code and "Traceback" not in err, err
    name = signal.Signals(sig).name
    assert _lines(err) == [f"fem-skin: interrupted ({name}); completed frames are kept (--resume continues)"], err
    stats = _stats(out)
    assert stats["status"] == "interrupted" and stats["frames_completed"] == 2
    assert f"interrupted by {name} during frame 2" in stats["failure"]["message"]


@pytest.mark.mpi
def test_two_ranks_failed_solve_exits_2_through_mpirun_with_one_line(tmp_path):
    """A solve that fails on every rank: mpirun exits 2 (the ranks' code), one line from rank 0,
    and with mpirun -q nothing else."""
    scene = make_scene(tmp_path, FAILS_AT_3, "fail")
    out = tmp_path / "out"
    cmd = _cmd(scene, out, ranks=2)
    quiet = mpirun_major() < 5          # Open MPI 5's mpirun has no -q: its banner stays
    if quiet:
        cmd.insert(cmd.index("-n"), "-q")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=_env(), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert len(_lines(r.stderr)) == 1 and _lines(r.stderr)[0].startswith("fem-skin: error: "), r.stderr
    assert r.stderr.count("\n") == 1 or not quiet, r.stderr
    assert "did not converge" in r.stderr and "Traceback" not in r.stderr
    stats = _stats(out)
    assert stats["status"] == "failed" and stats["frames_completed"] == 3 and stats["ranks"] == 2


@pytest.mark.mpi
@pytest.mark.parametrize("setting", ['effects.attachments[0].where="sqrt(x[0] - 0.5) < 1"',
                                     'materials[0].youngs_modulus=-1.0'])
def test_two_ranks_refuse_bad_input_with_one_line(box, tmp_path, setting):
    """Found when reading (every rank) or while building on the ranks' own vertices (raised on
    every rank, none left waiting): exit 2 through mpirun and one line, from rank 0."""
    scene, _ = box
    r = _run(scene, tmp_path / "out", "--set", setting, ranks=2)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("fem-skin:")]
    assert len(lines) == 1 and lines[0].startswith("fem-skin: error: ") and "Traceback" not in r.stderr

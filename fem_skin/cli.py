"""fem-skin command line: run scenes, the default demo, studies and benchmarks.

    fem-skin run SCENE --out DIR [--resume] [--force] [--anchor-update raywalk|projection] [--set key=value ...]
    fem-skin export DIR --usd OUT.usd
    fem-skin demo --out DIR
    fem-skin study NAME --out DIR
    fem-skin bench --out DIR [--large] [--no-skin] [--repeat N]
    fem-skin models

Every command runs under ``mpirun -n N`` (the mesh is distributed; studies spread their cases).
"""
from __future__ import annotations

import argparse
import logging
import os
import re
import signal
import sys
import tomllib
from pathlib import Path

from fem_skin.run.hold import hold
from fem_skin.run.interrupt import Interrupted


_SET_PART = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*(\[\d+\])?")


def _parse_set(items):
    """--set solver.linear_solver=cg-gamg → nested dict (values parsed as TOML);
    ``materials[0].model=...`` addresses one element of an array of tables."""
    from fem_skin.run.scene import SceneError
    out = {}
    for item in items or []:
        if "=" not in item:
            raise SceneError(f"--set needs KEY=VALUE, got {item!r}")
        key, val = item.split("=", 1)
        parts = key.strip().split(".")
        bad = next((p for p in parts if not _SET_PART.fullmatch(p)), None)
        if bad is not None:
            raise SceneError(f"--set {item!r}: {bad!r} is not a key (keys are dotted names, "
                             f"an array element as name[i], e.g. materials[0].model)")
        try:
            value = tomllib.loads(f"v = {val}")["v"]
        except tomllib.TOMLDecodeError:
            value = val
        except (RecursionError, ValueError) as e:     # 3,000 nested brackets; 5,000 digits
            raise SceneError(f"--set {item[:60]!r}{'...' if len(item) > 60 else ''}: the value is "
                             f"not readable TOML ({'nested too deeply' if isinstance(e, RecursionError) else e})") from None
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
            if not isinstance(d, dict):
                raise SceneError(f"--set {item!r}: {p!r} is also set to a value by another --set")
        d[parts[-1]] = value
    return out


def _check_out_dir(out, scene, args) -> None:
    """--out must be a folder we can write, known before any work: empty, new or a run folder
    (or --force: fem_skin.io.run_folder says what a run may use), created here (with its
    parents), and a probe file written and removed. An empty --out is refused (Path("") is the
    current folder, which a run would then fill)."""
    from fem_skin.io.run_folder import RunFolder
    from fem_skin.run.scene import SceneError
    if not str(out).strip():
        raise SceneError(f"--out {out!r} is empty: name the output folder (use --out . for the "
                         f"current one)")
    from mpi4py import MPI
    RunFolder(out, scene.name, MPI.COMM_SELF).check(args.resume, args.force, scene.inputs())
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise SceneError(f"--out {out}: is a file, not a folder")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise SceneError(f"--out {out}: {parent} is a file, not a folder")
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".write-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise SceneError(f"--out {out}: cannot write there ({e.strerror or e})") from None


def cmd_run(args):
    from fem_skin.run.scene import SceneError, load_scene
    from fem_skin.run.simulation import Simulation
    overrides = _parse_set(args.set)
    if args.anchor_update:
        overrides.setdefault("effects", {}).setdefault("skin", {})["anchor_update"] = args.anchor_update
    scene = load_scene(args.scene, overrides)
    if args.anchor_update and "skin" not in scene.effects:
        raise SceneError(f"{args.scene}: --anchor-update needs a scene with [effects.skin]")
    from mpi4py import MPI
    out = Path(args.out).absolute()
    # the folders made for --out, as rank 0 saw them before any rank made one
    created = MPI.COMM_WORLD.bcast([q for q in [out, *out.parents] if not q.exists()]
                                   if MPI.COMM_WORLD.rank == 0 else None)
    _check_out_dir(args.out, scene, args)
    try:
        sim = Simulation(scene)
    except BaseException:
        # nothing was run: leave no empty --out folder behind (rank 0, every rank failing alike)
        if MPI.COMM_WORLD.rank == 0:
            for q in created:
                try:
                    q.rmdir()                 # only while empty
                except OSError:
                    break
        raise
    files = sim.run(args.out, progress=not args.quiet, resume=args.resume, force=args.force)
    if sim.comm.rank == 0:
        print(f"{args.out}: {len(sim.stats)} frames; files:")
        for f in files:
            print(f"  {f}")


def cmd_export(args):
    from fem_skin.io.usd_export import export_usd
    out = export_usd(args.run_dir, args.usd)
    print(f"{out}: the kept frames of {args.run_dir}")


# Seconds a rank other than 0 lives on after a signal (see _on_signal).
RANK_GRACE_S = 10
SIGNALS = (signal.SIGTERM, signal.SIGINT)


def _rank() -> int:
    """This process's MPI rank from the launcher's environment (known before MPI starts)."""
    for key in ("OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK"):
        if os.environ.get(key, "").isdigit():
            return int(os.environ[key])
    return 0


def _on_signal(signum, frame):
    """SIGTERM (kill, a batch system's time limit, mpirun) and SIGINT end a run with its record:
    rank 0 raises ``Interrupted`` wherever it is, the run writes status and failure to
    stats.json without collective calls and the CLI prints one line. Further signals are ignored
    while that happens. Under mpirun every rank gets the signal (mpirun sends SIGTERM for both);
    the other ranks keep computing, so that a rank 0 waiting for them in a collective call gets
    back to Python and records the interrupt before mpirun's SIGKILL, and end by SIGALRM
    RANK_GRACE_S later if nothing else ends them first."""
    for s in SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    if _rank() != 0:
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.alarm(RANK_GRACE_S)
        return
    raise Interrupted(signal.Signals(signum).name)


def cmd_demo(args):
    from mpi4py import MPI
    from studies import demo as report
    path = report.run_demo(args.out)
    if MPI.COMM_WORLD.rank == 0:
        print(f"demo outputs in {args.out}/ (ray-walk and projection runs, XDMF for ParaView; the "
              f"ray-walk run as USD: {Path(args.out) / 'raccoon.usd'}); side-by-side report: {path}")


def cmd_study(args):
    from mpi4py import MPI
    from studies.registry import STUDIES, WITH_FULL, entry
    if args.name not in STUDIES:
        raise SystemExit(f"unknown study {args.name!r}; known: {', '.join(sorted(STUDIES))}")
    if args.full and args.name not in WITH_FULL:
        raise SystemExit(f"study {args.name!r} has no --full variant; those with one: "
                         f"{', '.join(WITH_FULL)}")
    entry(args.name)(args.out, MPI.COMM_WORLD, **({"full": True} if args.full else {}))


def cmd_bench(args):
    from studies.bench import bench
    bench.run(args.out, large=args.large, skin=not args.no_skin, repeat=args.repeat)


def cmd_models(args):
    from forms import models
    for name, m in sorted(models.MODELS.items()):
        print(f"{name:12s} {m.CITATION}")
        for key, spec in models.extra_parameters(name).items():
            need = "required" if spec.required else f"default {spec.default!r}"
            print(f"{'':14s}{key}: {spec.doc} ({need})")


def main(argv=None):
    # The handlers come first: a signal during the imports below (dolfinx takes seconds) ends
    # with the one line too, never a KeyboardInterrupt traceback or a silent -15.
    previous = {s: signal.signal(s, _on_signal) for s in SIGNALS}
    warnings = _warnings_to_stderr()
    # The form compiler's C build logs 'INFO:root:running build_ext' through a root handler that
    # ffcx installs, after setuptools lowered the root level: no INFO line reaches stderr.
    disabled = logging.root.manager.disable
    logging.disable(logging.INFO)
    code, interrupted = 0, False
    try:
        code = _main(argv)
    except BaseException as e:
        name = _signal_in(e)
        if name is None:
            raise
        code, interrupted = _interrupted(name), True
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        logger = logging.getLogger("fem_skin")
        logger.removeHandler(warnings)
        logger.propagate = warnings.propagated
        logging.disable(disabled)
    if interrupted and "mpi4py.MPI" in sys.modules:
        from mpi4py import MPI
        if MPI.COMM_WORLD.size > 1:
            # the other ranks may sit in a collective call: MPI_Finalize at exit would wait
            sys.stderr.flush()
            os._exit(code)
    return code


def _signal_in(exc: BaseException) -> str | None:
    """The signal an exception stands for: ``Interrupted``, KeyboardInterrupt, or either as the
    cause of another (a signal while a C extension initialises becomes 'ImportError:
    initialization failed', raised from ours)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, Interrupted):
            return exc.signal_name
        if isinstance(exc, KeyboardInterrupt):
            return "SIGINT"
        exc = exc.__cause__ or exc.__context__
    return None


def _interrupted(name: str) -> int:
    if _rank() == 0:
        print(f"fem-skin: interrupted ({name}); completed frames are kept (--resume continues)",
              file=sys.stderr)
    return 128 + signal.Signals[name].value


def _warnings_to_stderr() -> logging.Handler:
    """fem_skin's warnings (a mesh file's re-oriented tets, png_frames past the end) as
    'fem-skin: warning: …' lines on rank 0."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setLevel(logging.WARNING if _rank() == 0 else logging.CRITICAL + 1)
    handler.setFormatter(logging.Formatter("fem-skin: warning: %(message)s"))
    logger = logging.getLogger("fem_skin")
    logger.addHandler(handler)
    handler.propagated = logger.propagate
    logger.propagate = False          # a library may have configured the root logger as well
    return handler


def _main(argv):
    hold("start", _rank())        # tests only (fem_skin.run.hold): before any heavy import
    # An empty PETSC_DIR (left by some shells' profiles) makes petsc4py look for PETSc in the
    # working folder; unset it before anything imports PETSc (here, not at import time).
    if os.environ.get("PETSC_DIR", "x").strip() == "":
        del os.environ["PETSC_DIR"]
    ap = argparse.ArgumentParser(prog="fem-skin", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scene file and write XDMF, stats.json and PNGs to --out")
    r.add_argument("scene", help="scene TOML file")
    r.add_argument("--out", required=True,
                   help="output folder (created; every completed frame is written before the next "
                        "starts); it must be empty, new or a fem-skin run folder (see --force)")
    r.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last completed frame (same scene and --set)")
    r.add_argument("--force", action="store_true",
                   help="write into a non-empty --out that is not a fem-skin run folder (nothing "
                        "in it is deleted; files with the run's names are replaced)")
    from fem_skin.sliding.anchor_updates import UPDATERS
    r.add_argument("--anchor-update", choices=sorted(UPDATERS),
                   help="override effects.skin.anchor_update")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scene key, e.g. --set solver.linear_solver=\"cg-gamg\"")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)
    e = sub.add_parser("export", help="a run folder's kept frames as one USD file (skin, flesh, bones, "
                                      "primvars, solver figures)")
    e.add_argument("run_dir", metavar="DIR", help="a run folder (fem-skin run ... --out DIR)")
    e.add_argument("--usd", required=True, metavar="OUT.usd",
                   help="the USD file to write (.usd or .usdc binary, .usda text)")
    e.set_defaults(func=cmd_export)
    d = sub.add_parser("demo", help="the default scene (raccoon skin, ray-walk vs projection) and its report")
    d.add_argument("--out", default="out/demo")
    d.set_defaults(func=cmd_demo)
    s = sub.add_parser("study", help="run a study from studies/ (CSV + plots)")
    from studies.registry import STUDIES, WITH_FULL   # the list only: a study is imported when it runs
    s.add_argument("name", choices=sorted(STUDIES), metavar="NAME",
                   help=f"one of: {', '.join(sorted(STUDIES))}")
    s.add_argument("--out", required=True)
    s.add_argument("--full", action="store_true",
                   help=f"the bigger variant ({', '.join(WITH_FULL)})")
    s.set_defaults(func=cmd_study)
    b = sub.add_parser("bench", help="timing benchmarks (JSON), separate from the tests")
    b.add_argument("--out", default="out/bench")
    b.add_argument("--large", action="store_true",
                   help="add the 69,984-tet box and the 80k-triangle skin (in `make bench`)")
    b.add_argument("--no-skin", action="store_true", help="the tet box only")
    b.add_argument("--repeat", type=int, default=1, metavar="N",
                   help="tet rows: N rounds of every row in turn, each row's fastest kept")
    b.set_defaults(func=cmd_bench)
    m = sub.add_parser("models", help="list the constitutive models and their sources")
    m.set_defaults(func=cmd_models)
    args = ap.parse_args(argv)
    from fem_skin.run.scene import SceneError
    from fem_skin.solver.options import SolverError
    try:
        args.func(args)
    except (SceneError, SolverError, OSError) as e:
        # bad input, a failed solve, the output folder gone or the disk full mid-run: one line
        _error(str(e))
        return 2
    except MemoryError:
        _error("out of memory (the frames completed before are kept; --resume continues)")
        return 2
    return 0


def _error(text: str) -> None:
    if _rank() == 0:
        lines = text.strip().splitlines() or ["(no message)"]
        print(f"fem-skin: error: {' '.join(ln.strip() for ln in lines)}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())

"""Child runs for the tests: N MPI ranks, or one serial process, of this interpreter running a
script of tests/support, in the same environment, so that the serial and the parallel run of a
case run the same code."""
import os
import re
import shutil
import subprocess
import sys

from tests.support.paths import ROOT


def child_env() -> dict:
    """This process's environment less its own MPI singleton (it must not leak into mpirun), with
    PYTHONPATH naming this checkout: the children import it, and its ``tests.support`` (a script's
    own folder comes first on sys.path, and an editable install elsewhere would otherwise win)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_"))}
    env["OMPI_MCA_rmaps_base_oversubscribe"] = "1"
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    return env


def mpirun(n, *args, timeout=300):
    exe = shutil.which("mpirun")
    cmd = [exe, "--allow-run-as-root", "--oversubscribe", "-n", str(n), sys.executable, "-m", "mpi4py", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=child_env(), cwd=ROOT)


def serial_run(*args, timeout=300):
    """One process, no mpirun: ``python SCRIPT ARGS``."""
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout,
                          env=child_env(), cwd=ROOT)


def mpirun_major() -> int:
    """The major version of Open MPI's mpirun (0 where it says none): Debian 12 has 4.1, Debian 13
    5.0, whose mpirun is PRRTE's prterun."""
    out = subprocess.run([shutil.which("mpirun"), "--version"], capture_output=True, text=True).stdout
    m = re.search(r"\(Open MPI\) (\d+)\.", out)
    return int(m.group(1)) if m else 0

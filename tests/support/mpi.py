"""mpirun for the tests: N ranks of this interpreter running a script of tests/support."""
import os
import shutil
import subprocess
import sys

from tests.support.paths import ROOT


def mpirun(n, *args):
    exe = shutil.which("mpirun")
    cmd = [exe, "--allow-run-as-root", "--oversubscribe", "-n", str(n), sys.executable, "-m", "mpi4py", *args]
    # PYTHONPATH: the ranks import this checkout (a script's own folder comes first on sys.path,
    # and an editable install elsewhere would otherwise win)
    env = dict(os.environ, OMPI_MCA_rmaps_base_oversubscribe="1",
               PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)

"""scripts/simd_features.py names only features numpy accepts in NPY_DISABLE_CPU_FEATURES on this
CPU, and a process started with them runs numpy's baseline kernels (what `make test-simd` relies on)."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = str(ROOT / "scripts" / "simd_features.py")


def run(*args, env=None):
    return subprocess.run([sys.executable, SCRIPT, *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **(env or {})})


def test_the_listed_features_are_dispatched_ones_this_cpu_has_and_disabling_them_takes_effect():
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import simd_features
    finally:
        sys.path.pop(0)
    umath = simd_features._umath()
    listed = run().stdout.split()
    assert listed == simd_features.dispatched_features()
    assert all(umath.__cpu_features__[f] and f in umath.__cpu_dispatch__ for f in listed)
    assert not set(listed) & set(umath.__cpu_baseline__)  # numpy refuses to disable its baseline
    checked = run("--check", env={"NPY_DISABLE_CPU_FEATURES": " ".join(listed)})
    assert checked.returncode == 0, checked.stderr
    assert "refuse" not in checked.stderr.lower() and "cannot" not in checked.stderr.lower(), checked.stderr
    probe = subprocess.run([sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv[1]); import simd_features; "
                            "print(' '.join(simd_features.dispatched_features()))", str(ROOT / "scripts")],
                           capture_output=True, text=True, timeout=120,
                           env={**os.environ, "NPY_DISABLE_CPU_FEATURES": " ".join(listed)})
    assert probe.stdout.split() == []  # nothing dispatched is left: the baseline path

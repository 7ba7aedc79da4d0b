#!/usr/bin/env bash
# Idempotent set-up on Debian 12/13 as root: Debian's FEniCSx stack from apt, then a venv on
# /usr/bin/python3 that sees those packages, with the project installed editable.
# A second run with everything in place only checks and returns (about a second).
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(python3-dolfinx python3-gmsh python3-meshio python3-scipy python3-matplotlib
              python3-numba python3-pytest python3-tqdm python3-venv python3-h5py python3-setuptools
              python3-wheel
              openmpi-bin)

missing=()
for p in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "[install] apt packages missing: ${missing[*]}"
    if [ "$(id -u)" -ne 0 ]; then
        echo "[install] run as root (or install them yourself): apt-get install ${missing[*]}" >&2
        exit 1
    fi
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# The first python3 on PATH may be another interpreter that cannot import Debian's dolfinx.
PY=/usr/bin/python3
# A stray PETSC_DIR breaks dolfinx.pth.
unset PETSC_DIR || true
if [ ! -x .venv/bin/python ]; then
    echo "[install] creating .venv on $PY with system site packages"
    "$PY" -m venv --system-site-packages .venv
fi
# Pin Debian's numpy so no wheel can replace it (a numpy 2 wheel breaks dolfinx and petsc4py).
echo "numpy==$("$PY" -c 'import numpy; print(numpy.__version__)')" > constraints.txt
VENV_PY="$PWD/.venv/bin/python"
# Check from another folder: the checkout itself is on sys.path when run from here.
if ! (cd / && "$VENV_PY" -c "import fem_skin, forms, meshes, oracles, studies; assert oracles.__file__" 2>/dev/null); then
    echo "[install] installing fem_skin (editable)"
    .venv/bin/pip install -q --no-deps --no-build-isolation -c constraints.txt -e .
fi
# IPC contact (fem_skin.contact): ipctk's manylinux wheel (cp311 on Debian 12, cp313 on 13), kept
# beside Debian's numpy. ipctk 1.6.1's cp313 wheel uses AVX-512 and dies of SIGILL in
# CollisionMesh on CPUs without it, so a wheel that cannot build one is replaced by 1.6.0's.
IPCTK_VERSION=1.6.1
IPCTK_FALLBACK=1.6.0
ipctk_runs() {   # the redirection on the body also silences bash's "Illegal instruction" notice
    "$VENV_PY" -c "import numpy as np, ipctk
ipctk.CollisionMesh(np.eye(3), np.array([[0, 1], [1, 2], [2, 0]]), np.array([[0, 1, 2]]))"
} 2>/dev/null
if ! ipctk_runs; then
    echo "[install] installing ipctk $IPCTK_VERSION (contact)"
    .venv/bin/pip install -q -c constraints.txt "ipctk==$IPCTK_VERSION"
fi
if ! ipctk_runs; then
    echo "[install] ipctk $IPCTK_VERSION does not run on this CPU; installing $IPCTK_FALLBACK"
    .venv/bin/pip install -q -c constraints.txt "ipctk==$IPCTK_FALLBACK"
    ipctk_runs || { echo "[install] ipctk $IPCTK_FALLBACK does not run either" >&2; exit 1; }
fi
# USD in and out (fem_skin.usd, fem_skin.io.usd_export): Pixar's usd-core wheel (cp311 on Debian 12,
# cp313 on 13), kept beside Debian's numpy like ipctk. Only scenes and commands that use USD import it.
USD_CORE_VERSION=26.11
usd_runs() {
    "$VENV_PY" -c "import numpy as np
from pxr import Usd, UsdGeom, UsdValidation, Vt
s = Usd.Stage.CreateInMemory()
UsdGeom.TetMesh.Define(s, '/t').CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.eye(3, dtype=np.float32)))"
} 2>/dev/null
if ! usd_runs; then
    echo "[install] installing usd-core $USD_CORE_VERSION (USD input and export)"
    .venv/bin/pip install -q -c constraints.txt "usd-core==$USD_CORE_VERSION"
    usd_runs || { echo "[install] usd-core $USD_CORE_VERSION does not import" >&2; exit 1; }
fi
.venv/bin/python -c "import dolfinx, fem_skin; print('[install] ok: dolfinx', dolfinx.__version__)"

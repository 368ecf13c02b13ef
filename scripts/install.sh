#!/usr/bin/env bash
# Install granfem's stack on a Debian 12 machine (run as root): Debian's PETSc 3.18
# (MUMPS, SuperLU, hypre, GAMG) with petsc4py/mpi4py, a virtual environment in
# .venv that sees them, and granfem itself in editable mode.
# Idempotent: when everything is present it only checks, in about a second.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$here/.venv"
petsc_dir=/usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real
debs=(python3-petsc4py python3-petsc4py-real python3-mpi4py python3-scipy
      python3-numpy python3-venv openmpi-bin libopenmpi-dev python3-matplotlib
      python3-lammps liblammps0 liblammps-dev   # LAMMPS: the generator's engine = "lammps"
                                                # (-dev brings the liblammps.so it loads)
      gcc libc6-dev liblapack3 libblas3         # granfem/native/kernels.c
      libtbb12)   # not used: numba's TBB layer, present where ParaView/VTK/Yade are, so
                  # that every machine and CI test granfem's choice of layer beside it

missing=()
for p in "${debs[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "install.sh: installing Debian packages: ${missing[*]}" >&2
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# Debian's petsc4py is compiled for Debian's python3 and numpy 1.24: the venv must
# be made from /usr/bin/python3 and see the system site-packages.
if [ ! -x "$venv/bin/python" ]; then
    /usr/bin/python3 -m venv --system-site-packages "$venv"
fi
site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
echo "$petsc_dir/lib/python3/dist-packages" > "$site/petsc-debian.pth"

stamp="$venv/.granfem-installed"
if [ ! -f "$stamp" ] || [ "$here/pyproject.toml" -nt "$stamp" ]; then
    # --no-deps on granfem keeps pip away from Debian's numpy/petsc4py (a numpy 2
    # would break petsc4py's ABI); the pure-Python extras come from PyPI.
    "$venv/bin/pip" install -q --disable-pip-version-check \
        "meshio==5.3.5" "h5py>=3.8" "pytest>=7" "pytest-xdist==3.9.0" "numba==0.68.1" "ruff==0.17.7" \
        "numpy==$("$venv/bin/python" -c 'import numpy; print(numpy.__version__)')"
    # ruff into the venv itself, even where a user-wide copy exists (CI has none)
    [ -x "$venv/bin/ruff" ] || "$venv/bin/pip" install -q --disable-pip-version-check \
        --ignore-installed "ruff==0.17.7"
    "$venv/bin/pip" install -q --disable-pip-version-check --no-deps --no-build-isolation -e "$here"
    touch "$stamp"
fi
# the native kernels (C: hop sets and patch solves) against the machine's LAPACK/BLAS
lib="$here/granfem/native/_kernels.so"
if [ ! -f "$lib" ] || [ "$here/granfem/native/kernels.c" -nt "$lib" ]; then
    "$venv/bin/python" -c "from granfem import native; native.build()"
fi
"$venv/bin/python" -c "import petsc4py, mpi4py, meshio, h5py, lammps, granfem" \
    || { echo "install.sh: the environment in $venv is broken; remove it and run again" >&2; exit 1; }

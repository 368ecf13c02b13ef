"""granfem's native kernels (C, granfem/native/kernels.c) through ctypes.

The hop sets of Fig. 2 and the per-patch solves of Section 3 run over every particle of a
packing; in C they load in milliseconds (a JIT's import and on-disk cache cost a
sub-assembly run a few tenths of a second, measured in docs/benchmarks.md). The library is
built by scripts/install.sh with the machine's gcc and LAPACK/BLAS (the ones numpy and
PETSc use), and rebuilt here, atomically, if it is missing or older than its source.
"""

from __future__ import annotations

import ctypes
import functools
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "kernels.c"
LIBRARY = HERE / "_kernels.so"
COMPILE = ["gcc", "-O3", "-march=native", "-fPIC", "-shared", "-std=c99"]
LINK = ["-l:liblapack.so.3", "-l:libblas.so.3", "-lm"]

I64 = np.ctypeslib.ndpointer(np.int64, flags="C_CONTIGUOUS")
I32 = np.ctypeslib.ndpointer(np.int32, flags="C_CONTIGUOUS")
F64 = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
INT, DOUBLE = ctypes.c_int64, ctypes.c_double


def build(target: Path = LIBRARY) -> Path:
    """Compile kernels.c into ``target`` (atomically: a temporary file renamed in)."""
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".kernels-", suffix=".so")
    os.close(fd)
    try:
        subprocess.run([*COMPILE, str(SOURCE), "-o", tmp, *LINK], check=True,
                       capture_output=True, text=True)
        os.chmod(tmp, 0o755)
        os.replace(tmp, target)
    except subprocess.CalledProcessError as exc:
        raise RuntimeError(f"building {target} failed: {exc.stderr.strip()}") from None
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return target


@functools.cache
def library() -> ctypes.CDLL:
    """The loaded kernels (built first if missing or stale)."""
    if not LIBRARY.exists() or LIBRARY.stat().st_mtime < SOURCE.stat().st_mtime:
        build()
    lib = ctypes.CDLL(str(LIBRARY))
    lib.hop_sets.restype = INT
    lib.hop_sets.argtypes = [INT, I64, I64, INT, I64, INT, INT, I64, I64, I64, I64]
    lib.solve_patches.restype = None
    lib.solve_patches.argtypes = [INT, I64, I64, I64, I64, INT, INT, I32, I32, F64, F64, INT,
                                  INT, DOUBLE, F64, I64, I64, F64, F64, INT]
    lib.patch_matrix.restype = None
    lib.patch_matrix.argtypes = [I64, I64, INT, INT, I32, I32, F64, INT, F64]
    lib.factor_patches.restype = None
    lib.factor_patches.argtypes = [INT, I64, I64, I64, INT, INT, I32, I32, F64, INT, INT,
                                   DOUBLE, I64, F64, I64, I64]
    lib.apply_patches.restype = None
    lib.apply_patches.argtypes = [INT, I64, I64, INT, INT, INT, I64, F64, I64, F64, F64, F64]
    lib.cholesky_upper.restype = ctypes.c_int
    lib.cholesky_upper.argtypes = [F64, INT]
    return lib

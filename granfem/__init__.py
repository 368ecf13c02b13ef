"""granfem: elastic moduli of granular packings (disks, spheres) from their contact networks.

Implements Kruyt, Agnolin, Luding & Rothenburg, "Micromechanical study of elastic moduli of
loose granular materials" (JMPS). The layout follows the computation:

    scene -> packing -> model (elements, affine load) -> solvers (PETSc) -> moduli -> output

and its packages are layers, lowest first; a module imports only from its own layer or lower
ones, and no modules import each other round a cycle (tests/test_layout.py checks both and
lists the breaches still to fix):

    errors, keys, timing,      errors naming the input, a scene key's declaration, phases of
    native, dimension          a run, the C kernels, the dimension as data (what d means for
                               nodes, loadings, elements and moduli: every layer asks it)
    packing                    packings as data: files, readers, filtering, tiling, lattices
    model                      elements, the network, loadings, Section 4's residual
    solvers                    the global solve (PETSc), the sub-assemblies, thread counts
    generator                  makes packings (granfem's DEM, LAMMPS): writes packings, measures
                               them with the model's residual, sets numba's threads by solvers'
    moduli                     stress, energy, K, G, the tensor
    output                     result files, the output folder, XDMF fields
    scene, resources,          a run: the scene (it checks [packing.generate] with the
    methods, study             generator's parameters, hence its place), its memory estimate,
                               the methods, the runner
    paper, cli, __main__       the commands
"""

__version__ = "0.1.0"


def source_digest(folder) -> str:
    """A digest of every Python source under ``folder``: its path, size and modification
    time (a changed file changes it; stat only, no reading: under a millisecond)."""
    import hashlib
    from pathlib import Path

    folder = Path(folder)
    digest = hashlib.sha1()
    for path in sorted(folder.rglob("*.py")):
        stat = path.stat()
        digest.update(f"{path.relative_to(folder).as_posix()} {stat.st_size} "
                      f"{stat.st_mtime_ns}\n".encode())
    return digest.hexdigest()[:16]


def _numba_cache_dir() -> None:
    """Keep numba's compiled kernels per version of granfem's sources.

    numba's ``cache=True`` checks only the timestamp of the file that defines a kernel, not
    of the modules it calls or inlines, so after an update of granfem (a ``git pull``, a
    merge) a kernel cached against the old code of another module was loaded and crashed
    the process (segmentation faults in the DEM, seen here). The cache therefore lives in a
    folder named by :func:`source_digest` of the package (``__pycache__/numba-<digest>``
    beside this file; the others are removed), read once per process before numba is
    imported. A ``NUMBA_CACHE_DIR`` of the user's wins."""
    import os
    import shutil
    from pathlib import Path

    if "NUMBA_CACHE_DIR" in os.environ:
        return
    here = Path(__file__).resolve().parent
    home = here / "__pycache__"
    folder = home / f"numba-{source_digest(here)}"
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    try:
        for old in home.glob("numba-*"):
            if old != folder:
                shutil.rmtree(old, ignore_errors=True)
    except OSError:
        pass  # a read-only install: numba falls back to a cache of its own choosing


_numba_cache_dir()

"""The generation cache of scene-requested packings: one file per resolved parameter set
and version of the generator's protocol."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from granfem.generator.params import PROTOCOL_VERSION, resolve_params
from granfem.generator.protocol import generate
from granfem.packing.io import write_packing


def params_key(params: dict) -> str:
    """A short hash of the fully resolved parameters and of :data:`PROTOCOL_VERSION` (a
    changed protocol makes new files instead of reusing old ones)."""
    p = resolve_params(params)
    text = json.dumps({"protocol_version": PROTOCOL_VERSION, "params": p}, sort_keys=True,
                      default=float)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def generate_cached(params: dict, cache_dir, progress=True, comm=None) -> Path:
    """Path of the packing for ``params`` in ``cache_dir``, generating it on first request.

    The file name carries :func:`params_key`; a checkpoint beside it lets an interrupted
    generation resume. With a communicator every rank calls this and gets the path: the
    numba engine runs on rank 0, the LAMMPS engine on all the ranks; an error on rank 0 is
    raised on every rank (no rank is left waiting).
    """
    p = resolve_params(params)
    cache_dir = Path(cache_dir)
    key = params_key(p)
    path = cache_dir / f"packing_{p['protocol']}_N{p['n']}_{key}.h5"
    rank = comm.Get_rank() if comm is not None else 0
    exists = path.exists() if rank == 0 else None
    if comm is not None:
        exists = comm.bcast(exists, root=0)
    if exists:
        return path
    ckpt = cache_dir / f".{path.stem}.ckpt.npz"
    error = None
    if p["engine"] == "lammps":  # every rank runs LAMMPS
        packing = generate(p, progress=progress and rank == 0, comm=comm)
        if rank == 0:
            write_packing(path, packing)
    elif rank == 0:
        try:
            write_packing(path, generate(p, progress=progress, checkpoint=ckpt))
        except Exception as exc:  # noqa: BLE001 - re-raised below, on every rank
            error = f"{type(exc).__name__}: {exc}"
            if comm is None:
                raise
    if comm is not None:
        error = comm.bcast(error, root=0)
    if error is not None:
        raise RuntimeError(f"packing generation failed on rank 0: {error}")
    return path

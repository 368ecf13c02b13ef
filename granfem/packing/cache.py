"""The generation cache of scene-requested packings: one file per resolved parameter set
and version of the generator's protocol."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from granfem.packing.io import write_packing
from granfem.packing.params import PROTOCOL_VERSION, resolve_params
from granfem.packing.protocol import generate


def params_key(params: dict) -> str:
    """A short hash of the fully resolved parameters and of :data:`PROTOCOL_VERSION` (a
    changed protocol makes new files instead of reusing old ones)."""
    p = resolve_params(params)
    text = json.dumps({"protocol_version": PROTOCOL_VERSION, "params": p}, sort_keys=True,
                      default=float)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def generate_cached(params: dict, cache_dir, progress=True) -> Path:
    """Path of the packing for ``params`` in ``cache_dir``, generating it on first request.

    The file name carries :func:`params_key`; a checkpoint beside it lets an interrupted
    generation resume.
    """
    p = resolve_params(params)
    cache_dir = Path(cache_dir)
    key = params_key(p)
    path = cache_dir / f"packing_{p['protocol']}_N{p['n']}_{key}.h5"
    if path.exists():
        return path
    packing = generate(p, progress=progress, checkpoint=cache_dir / f".{path.stem}.ckpt.npz")
    write_packing(path, packing)
    return path

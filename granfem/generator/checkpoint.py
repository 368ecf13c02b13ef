"""Progress lines and atomic checkpoints of a generation (the DEM state and the search's).

A checkpoint belongs to its parameters: it stores their digest
(:func:`granfem.generator.params.params_digest`, which includes the protocol's version), and
:func:`load_checkpoint` refuses one of other parameters (an InputError naming the file)
instead of starting afresh over it; a file that is not a checkpoint is refused the same
way, never overwritten."""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

from granfem.errors import InputError
from granfem.generator.dem import DEM
from granfem.generator.params import params_digest


class Progress:
    """One status line at intervals (a rewritten line on a terminal)."""

    def __init__(self, enabled=True, every=5.0, stream=None):
        self.enabled = enabled
        self.every = every
        self.stream = stream or sys.stderr
        self.t0 = time.time()
        self.last = -np.inf
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def __call__(self, text, force=False):
        if not self.enabled:
            return
        now = time.time()
        if force or now - self.last >= self.every:
            self.last = now
            line = f"[generate {now - self.t0:7.1f}s] {text}"
            if self.tty:
                self.stream.write("\r" + line[:150].ljust(150))
                if force:
                    self.stream.write("\n")
            else:
                self.stream.write(line + "\n")
            self.stream.flush()


STATE_FIELDS = ("x", "v", "w", "box", "pi", "pj", "ut")


def snapshot(dem: DEM) -> dict:
    """Copies of the DEM's state arrays (positions, velocities, box, Verlet list, springs)."""
    return {k: getattr(dem, k).copy() for k in STATE_FIELDS}


def restore(dem: DEM, snap: dict):
    """Put a :func:`snapshot` back; the Verlet list is rebuilt, the forces recomputed."""
    for k in STATE_FIELDS:
        setattr(dem, k, snap[k].copy())
    dem._rebuild()  # the saved list may be older than the saved positions: rebuild it
    dem.update_forces()


def save_checkpoint(path: Path, params: dict, stage: str, dem: DEM, extra: dict):
    """Atomic checkpoint (npz): the DEM state, the driver's saved states and its stage."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"dem_{k}": v for k, v in snapshot(dem).items()}
    meta = {"params": params, "params_digest": params_digest(params), "stage": stage,
            "steps": dem.steps, "info": {}}
    for name, item in extra.items():
        if isinstance(item, dict) and "snap" in item:
            for k, v in item["snap"].items():
                arrays[f"{name}_{k}"] = v
            meta["info"][name] = {k: v for k, v in item.items() if k != "snap"}
        else:
            meta["info"][name] = item
    arrays["meta_json"] = np.array(json.dumps(meta))
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp.npz")
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def load_checkpoint(path: Path, params: dict | None = None):
    """(meta, snapshots by name) of a checkpoint written by :func:`save_checkpoint`;
    ``(None, None)`` when there is no file. With ``params``, a checkpoint written for other
    parameters is an InputError (it is another run's progress: never reused, never
    overwritten), as is a file that is not a checkpoint."""
    path = Path(path)
    if not path.exists():
        return None, None
    if not path.is_file():
        raise InputError(path, "checkpoint", "a checkpoint file (a regular file), got a "
                         "folder or a device")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta_json")))
        snaps = {}
        for key, v in arrays.items():
            name, field = key.split("_", 1)
            snaps.setdefault(name, {})[field] = v
        if not isinstance(meta, dict) or "dem" not in snaps or not all(
                k in meta for k in ("params", "stage", "steps", "info")):
            raise ValueError("not the fields of a generator checkpoint")
    except (OSError, ValueError, KeyError, EOFError, RecursionError, zipfile.BadZipFile) as exc:
        raise InputError(path, "checkpoint", f"a checkpoint written by granfem's generator "
                         f"(unreadable: {type(exc).__name__}: {str(exc)[:160]}); remove it "
                         f"or choose another --checkpoint") from None
    if params is not None:
        want = params_digest(params)
        have = meta.get("params_digest")
        if have is None:  # written before checkpoints carried the digest
            try:
                have = params_digest(meta["params"])
            except ValueError:
                have = "?"
        if have != want:
            raise InputError(path, "checkpoint", f"a checkpoint of these parameters (digest "
                             f"{want}), but it belongs to other parameters (digest {have}: "
                             f"{_describe(meta['params'])}); it is kept: remove it or choose "
                             f"another --checkpoint")
    return meta, snaps


def _describe(params) -> str:
    if not isinstance(params, dict):
        return "unreadable"
    return ", ".join(f"{k} = {params[k]}" for k in ("protocol", "n", "seed", "pressure")
                     if k in params)

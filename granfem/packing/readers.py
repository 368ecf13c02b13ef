"""Read packings written by other codes: LAMMPS ``dump custom`` files and plain ``x y r`` text.

Neither format carries contacts, so they are detected from the geometry
(:func:`detect_contacts`): a pair (p, q) is a contact when its nearest-image gap
``|l| - (r_p + r_q)`` is at most ``tol * (r_p + r_q) / 2`` (``tol`` relative to the mean radius
of the pair; ``tol = 0`` keeps overlapping or exactly touching pairs only). Other codes write
positions with finite precision, so touching disks may show a tiny gap: a small positive
``tol`` (default 1e-6) keeps them.

``read_any(path, **opts)`` dispatches on the extension: ``.h5``/``.hdf5``/``.npz`` (granfem's
own format), ``.dump``/``.lammpstrj``/``.lammps`` (LAMMPS), ``.txt``/``.dat``/``.csv``/``.xyr``
(plain text, which needs ``box=(Lx, Ly)`` unless the file has a ``# box Lx Ly`` line).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from granfem.errors import InputError
from granfem.packing.neighbours import neighbour_pairs
from granfem.packing.io import Packing, read_packing

DEFAULT_TOL = 1e-6


def detect_contacts(x, r, box, tol=DEFAULT_TOL):
    """Contacts of disks (x, r) in the periodic ``box`` from their overlap.

    Returns ``(contacts (M, 2) int64, shift (M, 2) int64, gap (M,))`` with p < q, the
    branch vector ``l = x[q] + shift * box - x[p]`` (nearest image) and
    ``gap = |l| - (r_p + r_q)`` (negative: overlap). A pair is kept when
    ``gap <= tol * (r_p + r_q) / 2``. The box must exceed 2 (max diameter + tolerance) on
    each axis so that a pair touches through one image only.
    """
    x = np.asarray(x, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    if len(r) == 0:
        return np.zeros((0, 2), np.int64), np.zeros((0, 2), np.int64), np.zeros(0)
    xw = np.mod(x, box)
    extra = max(tol, 0.0) * r.max() + 1e-12 * r.max()
    pi, pj = neighbour_pairs(xw, r, box, extra)
    l = xw[pj] - xw[pi]
    img = -np.rint(l / box)
    l = l + img * box
    rs = r[pi] + r[pj]
    gap = np.linalg.norm(l, axis=1) - rs
    keep = gap <= tol * rs / 2
    # express the shift for the caller's (unwrapped) coordinates
    shift = img + np.rint((xw[pj] - x[pj]) / box) - np.rint((xw[pi] - x[pi]) / box)
    return (np.column_stack([pi[keep], pj[keep]]).astype(np.int64),
            shift[keep].astype(np.int64), gap[keep])


def _packing_from_xyr(source, x, r, box, tol, attrs):
    contacts, shift, gap = detect_contacts(x, r, box, tol)
    packing = Packing(np.asarray(box, float), x, r, contacts, shift,
                      extra={"gap": gap}, attrs=attrs, source=str(source))
    return packing.validate()


# ---------------------------------------------------------------------------------------------
# LAMMPS dump custom
# ---------------------------------------------------------------------------------------------

_ALIASES = {"id": ("id",), "x": ("x", "xu", "xs"), "y": ("y", "yu", "ys"),
            "radius": ("radius", "diameter")}


def read_lammps_dump(path, tol=DEFAULT_TOL, frame=-1) -> Packing:
    """Read one frame (default: the last) of a LAMMPS ``dump custom`` file.

    Needs the columns ``id``, ``x``/``xu``/``xs``, ``y``/``yu``/``ys`` and ``radius`` (or
    ``diameter``), in any order; the periodic box comes from ``ITEM: BOX BOUNDS`` (the x and
    y lines; the box must be periodic, ``pp``, in x and y when the flags are given).
    Particles are sorted by id.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file", "an existing LAMMPS dump file")
    lines = path.read_text().splitlines()
    frames = [i for i, s in enumerate(lines) if s.startswith("ITEM: TIMESTEP")]
    if not frames:
        raise InputError(path, "line 1", "a LAMMPS dump starting with 'ITEM: TIMESTEP'")
    try:
        start = frames[frame]
    except IndexError:
        raise InputError(path, "frame", f"a frame index within the {len(frames)} frames, "
                         f"got {frame}") from None
    end = next((f for f in frames if f > start), len(lines))
    block = lines[start:end]

    def find(prefix):
        for k, s in enumerate(block):
            if s.startswith(prefix):
                return k
        raise InputError(path, f"line {start + 1}+", f"an '{prefix}' section in the frame")

    k = find("ITEM: NUMBER OF ATOMS")
    try:
        n = int(block[k + 1].split()[0])
    except (IndexError, ValueError):
        raise InputError(path, f"line {start + k + 2}",
                         "an integer atom count after 'ITEM: NUMBER OF ATOMS'") from None
    k = find("ITEM: BOX BOUNDS")
    flags = block[k].split()[3:]
    if flags and any(f in ("xy", "xz", "yz") for f in flags):
        raise InputError(path, f"line {start + k + 1}", "an orthogonal box (no tilt factors)")
    if len(flags) >= 2 and (flags[0] != "pp" or flags[1] != "pp"):
        raise InputError(path, f"line {start + k + 1}",
                         f"periodic x and y boundaries ('pp pp'), got {' '.join(flags[:2])}")
    lo = np.zeros(2)
    hi = np.zeros(2)
    for a in range(2):
        try:
            vals = [float(v) for v in block[k + 1 + a].split()[:2]]
            lo[a], hi[a] = vals
        except (IndexError, ValueError):
            raise InputError(path, f"line {start + k + 2 + a}",
                             "two numbers 'lo hi' of the box bounds") from None
    box = hi - lo
    if np.any(box <= 0):
        raise InputError(path, f"line {start + k + 2}", f"box bounds with hi > lo, got {lo}, {hi}")
    k = find("ITEM: ATOMS")
    cols = block[k].split()[2:]
    idx = {}
    for key, names in _ALIASES.items():
        found = [c for c in names if c in cols]
        if not found:
            raise InputError(path, f"line {start + k + 1}",
                             f"a column {' or '.join(names)} in 'ITEM: ATOMS' (has {cols})")
        idx[key] = (found[0], cols.index(found[0]))
    rows = block[k + 1:k + 1 + n]
    if len(rows) < n:
        raise InputError(path, f"line {start + k + 2 + len(rows)}",
                         f"{n} atom lines as announced, found {len(rows)}")
    data = np.empty((n, 4))
    order = [idx["id"][1], idx["x"][1], idx["y"][1], idx["radius"][1]]
    for i, row in enumerate(rows):
        parts = row.split()
        if len(parts) < len(cols):
            raise InputError(path, f"line {start + k + 2 + i}",
                             f"{len(cols)} columns ({' '.join(cols)}), got {len(parts)}")
        try:
            data[i] = [float(parts[c]) for c in order]
        except ValueError:
            raise InputError(path, f"line {start + k + 2 + i}",
                             f"numbers in columns {cols}, got '{row.strip()}'") from None
    ids = data[:, 0]
    if len(np.unique(ids)) != n:
        raise InputError(path, "id", "unique atom ids")
    data = data[np.argsort(ids)]
    x = data[:, 1:3].copy()
    if idx["x"][0] == "xs":
        x[:, 0] *= box[0]
    else:
        x[:, 0] -= lo[0]
    if idx["y"][0] == "ys":
        x[:, 1] *= box[1]
    else:
        x[:, 1] -= lo[1]
    r = data[:, 3] * (0.5 if idx["radius"][0] == "diameter" else 1.0)
    if np.any(r <= 0):
        i = int(np.argmax(r <= 0))
        raise InputError(path, idx["radius"][0], f"positive values, atom id {int(data[i, 0])} "
                         f"has {data[i, 3]}")
    attrs = {"source_format": "lammps dump custom", "contact_tol": tol,
             "lammps_timestep": block[1].strip() if len(block) > 1 else ""}
    if np.any(box < 4 * r.max()):
        raise InputError(path, "ITEM: BOX BOUNDS", f"box lengths of at least two largest "
                         f"diameters ({4 * r.max():.6g}), got {box.tolist()}")
    return _packing_from_xyr(path, x, r, box, tol, attrs)


# ---------------------------------------------------------------------------------------------
# Plain text / CSV
# ---------------------------------------------------------------------------------------------


def read_xyr(path, box=None, tol=DEFAULT_TOL) -> Packing:
    """Read ``x y r`` per line (whitespace or comma separated; ``#`` comments; an optional
    header line of column names ``x,y,r`` in any order). The box is ``box=(Lx, Ly)`` or a
    ``# box Lx Ly`` comment line; positions are taken modulo the box.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file", "an existing text file of 'x y r' lines")
    cols = None
    rows = []
    file_box = None
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            parts = s[1:].replace(",", " ").split()
            if parts and parts[0].lower() == "box":
                try:
                    file_box = (float(parts[1]), float(parts[2]))
                except (IndexError, ValueError):
                    raise InputError(path, f"line {lineno}", "'# box Lx Ly' with two numbers") from None
            continue
        parts = s.replace(",", " ").split()
        if cols is None and not rows and not _is_number(parts[0]):
            names = [p.lower() for p in parts]
            missing = [c for c in ("x", "y", "r") if c not in names]
            if missing:
                raise InputError(path, f"line {lineno}",
                                 f"a header naming columns x, y, r (missing {missing})")
            cols = [names.index(c) for c in ("x", "y", "r")]
            continue
        use = cols or [0, 1, 2]
        if len(parts) <= max(use):
            raise InputError(path, f"line {lineno}", f"at least {max(use) + 1} columns "
                             f"(x y r), got {len(parts)}: '{s}'")
        try:
            rows.append([float(parts[c]) for c in use])
        except ValueError:
            raise InputError(path, f"line {lineno}", f"numbers x y r, got '{s}'") from None
    if not rows:
        raise InputError(path, "file", "at least one 'x y r' line")
    if box is None:
        box = file_box
    if box is None:
        raise InputError(path, "box", "the periodic box (Lx, Ly): pass box=... or add a "
                         "'# box Lx Ly' line")
    box = np.asarray(box, dtype=float).reshape(-1)
    if box.shape != (2,) or np.any(box <= 0):
        raise InputError(path, "box", f"two positive lengths, got {box.tolist()}")
    data = np.asarray(rows)
    r = data[:, 2]
    if np.any(r <= 0):
        i = int(np.argmax(r <= 0))
        raise InputError(path, f"row {i + 1}", f"a radius > 0, got {r[i]}")
    if np.any(box < 2 * (2 * r.max())):
        raise InputError(path, "box", f"lengths of at least two largest diameters "
                         f"({4 * r.max():.6g}), got {box.tolist()}")
    return _packing_from_xyr(path, np.mod(data[:, :2], box), r, box, tol,
                             {"source_format": "x y r text", "contact_tol": tol})


def _is_number(s):
    try:
        float(s)
        return True
    except ValueError:
        return False


def read_any(path, **opts) -> Packing:
    """Read a packing by extension (see the module docstring); ``opts``: ``tol``, ``box``,
    ``frame`` where they apply."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext in (".h5", ".hdf5", ".npz"):
        return read_packing(path)
    if ext in (".dump", ".lammpstrj", ".lammps") or path.name.startswith("dump."):
        return read_lammps_dump(path, **{k: v for k, v in opts.items() if k in ("tol", "frame")})
    if ext in (".txt", ".dat", ".csv", ".xyr"):
        return read_xyr(path, **{k: v for k, v in opts.items() if k in ("tol", "box")})
    raise InputError(path, "file", "an extension among .h5 .hdf5 .npz (granfem), .dump "
                     ".lammpstrj .lammps (LAMMPS dump custom), .txt .dat .csv .xyr (x y r)")

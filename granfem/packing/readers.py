"""Read packings written by other codes: LAMMPS/LIGGGHTS ``dump custom`` files and plain
``x y r`` (disks) or ``x y z r`` (spheres; Yade's ``export.text``) text.

One code path serves both dimensions; the dimension is read from the file, never from a flag:

- a LAMMPS dump is 3D when its ``ITEM: ATOMS`` has a z column (``z``/``zu``/``zs``) whose
  values are not all equal (LAMMPS's ``dimension 2`` writes z = 0 for every atom, and
  LAMMPS always writes three ``BOX BOUNDS`` lines), 2D otherwise;
- a text file is 3D when its box has three lengths (``box=(Lx, Ly, Lz)`` or a
  ``# box Lx Ly Lz`` line) or its header names a z column (a line ``x y z r``, or Yade's
  ``#format x_y_z_r`` first line), 2D (``x y r``) otherwise.

Neither format carries contacts, so they are detected from the geometry
(:func:`detect_contacts`, any d): a pair (p, q) is a contact when its nearest-image gap
``|l| - (r_p + r_q)`` is at most ``tol * (r_p + r_q) / 2`` (``tol`` relative to the mean radius
of the pair; ``tol = 0`` keeps overlapping or exactly touching pairs only). Other codes write
positions with finite precision, so touching particles may show a tiny gap: a small positive
``tol`` (default 1e-6) keeps them. Yade's text export writes six significant digits (``%g``):
give it a ``tol`` above their rounding (e.g. 1e-4).

A LAMMPS ``dump local`` of contacts beside the per-atom dump gives the contacts as LAMMPS saw
them instead (``read_lammps_dump(path, contacts=local_path)``, :func:`read_lammps_local`),
with a report of how they differ from the detected ones (:func:`compare_contacts`).

``read_any(path, **opts)`` dispatches on the extension: ``.h5``/``.hdf5``/``.npz`` (granfem's
own format), ``.dump``/``.lammpstrj``/``.lammps`` (LAMMPS), ``.txt``/``.dat``/``.csv``/``.xyr``
(plain text, which needs ``box=(Lx, Ly[, Lz])`` unless the file has a ``# box ...`` line).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from granfem.errors import InputError
from granfem.packing.io import (
    DIMENSIONS,
    PLANE,
    SPACE,
    Packing,
    read_packing,
    tangential_force_shape,
)

DEFAULT_TOL = 1e-6
AXES = "xyz"[:SPACE]  # the coordinate axes' names, in order (the first d of them are used)


def detect_contacts(x, r, box, tol=DEFAULT_TOL):
    """Contacts of disks or spheres (x (N, d), r) in the periodic ``box`` (d,) from their
    overlap.

    Returns ``(contacts (M, 2) int64, shift (M, d) int64, gap (M,))`` with p < q, the
    branch vector ``l = x[q] + shift * box - x[p]`` (nearest image) and
    ``gap = |l| - (r_p + r_q)`` (negative: overlap). A pair is kept when
    ``gap <= tol * (r_p + r_q) / 2``. The box must exceed 2 (max diameter + tolerance) on
    each axis so that a pair touches through one image only.
    """
    from granfem.packing.neighbours import periodic_pairs  # only for these formats

    x = np.asarray(x, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    if len(r) == 0:
        return np.zeros((0, 2), np.int64), np.zeros((0, len(box)), np.int64), np.zeros(0)
    xw = np.mod(x, box)
    extra = max(tol, 0.0) * r.max() + 1e-12 * r.max()
    pi, pj, _ = periodic_pairs(xw, r, box, extra)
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
_Z_ALIASES = ("z", "zu", "zs")  # optional: a 3D dump's third coordinate


def _text_lines(path: Path, what: str) -> list[str]:
    """The lines of a text dump; a binary file (LAMMPS ``dump ... binary`` or anything not
    UTF-8) is an InputError, not a traceback."""
    if not path.is_file():
        raise InputError(path, "file", f"an existing {what}")
    data = path.read_bytes()
    if b"\0" in data[:4096]:
        raise InputError(path, "file", f"a text {what} (this one is binary: write it with "
                         "'dump custom' / 'dump local' without the binary option)")
    try:  # a UTF-8 byte-order mark (some editors write one) is not part of the text
        return data.decode("utf-8-sig").splitlines()
    except UnicodeDecodeError as exc:
        raise InputError(path, "file", f"a text {what} (not UTF-8 at byte {exc.start})") from None


def _dump_frame(path: Path, frame: int, count_item: str, rows_item: str, what: str):
    """One frame of a LAMMPS text dump: (first row's line, block, lo (3,), hi (3,), column
    names, rows, (the BOX BOUNDS line, its boundary flags)); ``count_item`` 'NUMBER OF
    ATOMS' or 'NUMBER OF ENTRIES', ``rows_item`` 'ATOMS' or 'ENTRIES'. The x and y bounds
    must be there; the z bounds are NaN where their line is missing or malformed (only a 3D
    dump needs them: :func:`read_lammps_dump`)."""
    lines = _text_lines(path, what)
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

    k = find(f"ITEM: {count_item}")
    try:
        n = int(block[k + 1].split()[0])
    except (IndexError, ValueError):
        raise InputError(path, f"line {start + k + 2}",
                         f"an integer count after 'ITEM: {count_item}'") from None
    if n <= 0 and count_item == "NUMBER OF ATOMS":
        raise InputError(path, f"line {start + k + 2}", f"a positive atom count, got {n}")
    if n < 0:
        raise InputError(path, f"line {start + k + 2}", f"a count >= 0, got {n}")
    k = find("ITEM: BOX BOUNDS")
    flags = block[k].split()[3:]
    if flags and any(f in ("xy", "xz", "yz") for f in flags):
        raise InputError(path, f"line {start + k + 1}", "an orthogonal box (no tilt factors)")
    if len(flags) >= 2 and (flags[0] != "pp" or flags[1] != "pp"):
        raise InputError(path, f"line {start + k + 1}",
                         f"periodic x and y boundaries ('pp pp'), got {' '.join(flags[:2])}")
    lo = np.full(len(AXES), np.nan)
    hi = np.full(len(AXES), np.nan)
    for a in range(len(AXES)):
        try:
            lo[a], hi[a] = [float(v) for v in block[k + 1 + a].split()[:2]]
        except (IndexError, ValueError):
            if a >= PLANE:  # z: needed by a 3D dump only, which checks it
                continue
            raise InputError(path, f"line {start + k + 2 + a}",
                             "two numbers 'lo hi' of the box bounds") from None
    bounds_line = start + k + 1
    if np.any(hi[:PLANE] - lo[:PLANE] <= 0):
        raise InputError(path, f"line {start + k + 2}", f"box bounds with hi > lo, got {lo}, {hi}")
    k = find(f"ITEM: {rows_item}")
    cols = block[k].split()[2:]
    rows = block[k + 1:k + 1 + n]
    if len(rows) < n:
        raise InputError(path, f"line {start + k + 2 + len(rows)}",
                         f"{n} lines as announced, found {len(rows)}")
    after = [i for i, s in enumerate(block[k + 1 + n:]) if s.strip()]
    if after:  # more rows than announced: reading n of them would drop the others silently
        more = len(after)
        raise InputError(path, f"line {start + k + 2 + n + after[0]}",
                         f"{n} rows as 'ITEM: {count_item}' announces, found {n + more} "
                         f"({more} more)")
    return start + k + 2, block, lo, hi, cols, rows, (bounds_line, flags)


def _table(path, first_line, cols, rows, use):
    """The columns ``use`` (indices) of ``rows`` as floats, with the line of any bad row."""
    data = np.empty((len(rows), len(use)))
    for i, row in enumerate(rows):
        parts = row.split()
        if len(parts) < len(cols):
            raise InputError(path, f"line {first_line + i}",
                             f"{len(cols)} columns ({' '.join(cols)}), got {len(parts)}")
        try:
            data[i] = [float(parts[c]) for c in use]
        except ValueError:
            raise InputError(path, f"line {first_line + i}",
                             f"numbers in columns {cols}, got '{row.strip()}'") from None
    return data


def read_lammps_dump(path, tol=DEFAULT_TOL, frame=-1, contacts=None, contact_columns=None
                     ) -> Packing:
    """Read one frame (default: the last) of a LAMMPS (or LIGGGHTS) ``dump custom`` file.

    Needs the columns ``id``, ``x``/``xu``/``xs``, ``y``/``yu``/``ys``, for spheres
    ``z``/``zu``/``zs``, and ``radius`` (or ``diameter``), in any order (others, such as
    ``type``, ``vx`` or LIGGGHTS's ``omegax``, are ignored). The dump is 3D when it has a z
    column whose values are not all equal (LAMMPS's ``dimension 2`` writes z = 0), else 2D
    (the module docstring). The periodic box comes from ``ITEM: BOX BOUNDS`` (its first d
    lines; the box must be periodic, ``pp``, on those d axes when the flags are given).
    Particles are sorted by id. Contacts are detected from the overlap, or, with
    ``contacts`` (a ``dump local`` file of the same timestep), taken as LAMMPS saw them
    (:func:`read_lammps_local`).
    """
    path = Path(path)
    first, block, lo, hi, cols, rows, (bounds_line, flags) = _dump_frame(
        path, frame, "NUMBER OF ATOMS", "ATOMS", "LAMMPS dump file")
    idx = {}
    for key, names in _ALIASES.items():
        found = [c for c in names if c in cols]
        if not found:
            raise InputError(path, f"line {first - 1}",
                             f"a column {' or '.join(names)} in 'ITEM: ATOMS' (has {cols})")
        idx[key] = (found[0], cols.index(found[0]))
    z_found = [c for c in _Z_ALIASES if c in cols]
    use = [idx["id"][1], idx["x"][1], idx["y"][1], idx["radius"][1]]
    if z_found:
        use.append(cols.index(z_found[0]))
    data = _table(path, first, cols, rows, use)
    d = PLANE
    if z_found and np.ptp(data[:, -1]) > 0:  # spheres: a third coordinate that varies
        d = SPACE
        idx["z"] = (z_found[0], use[-1])
    ids = data[:, 0]
    _check_ids(path, "id", ids)
    if len(np.unique(ids)) != len(ids):
        raise InputError(path, "id", "unique atom ids")
    data = data[np.argsort(ids)]
    if d == SPACE:  # the z axis: periodic, with bounds (x and y: checked by _dump_frame)
        if len(flags) >= d and flags[d - 1] != "pp":
            raise InputError(path, f"line {bounds_line}", f"periodic x, y and z boundaries "
                             f"('pp pp pp') for a 3D dump, got {' '.join(flags[:d])}")
        if not np.isfinite(lo[d - 1]) or hi[d - 1] - lo[d - 1] <= 0:
            raise InputError(path, f"line {bounds_line + d}", "two numbers 'zlo zhi' with "
                             "zhi > zlo (the z bounds of a 3D dump: its z column varies)")
    lo, hi = lo[:d], hi[:d]
    box = hi - lo
    coords = np.column_stack([data[:, 1], data[:, 2]] + ([data[:, 4]] if d == SPACE else []))
    x = coords.copy()
    for a, key in enumerate(AXES[:d]):
        if idx[key][0].endswith("s"):
            x[:, a] *= box[a]
        else:
            x[:, a] -= lo[a]
    r = data[:, 3] * (0.5 if idx["radius"][0] == "diameter" else 1.0)
    if np.any(r <= 0):
        i = int(np.argmax(r <= 0))
        raise InputError(path, idx["radius"][0], f"positive values, atom id {int(data[i, 0])} "
                         f"has {data[i, 3]}")
    timestep = block[1].strip() if len(block) > 1 else ""
    attrs = {"source_format": "lammps dump custom", "contact_tol": tol,
             "lammps_timestep": timestep}
    if np.any(box < 4 * r.max()):
        raise InputError(path, "ITEM: BOX BOUNDS", f"box lengths of at least two largest "
                         f"diameters ({4 * r.max():.6g}), got {box.tolist()}")
    if contacts is None:
        return _packing_from_xyr(path, x, r, box, tol, attrs)
    return read_lammps_local(contacts, x, r, box, data[:, 0].astype(np.int64), attrs,
                             timestep=timestep, tol=tol, columns=contact_columns)


def _check_ids(path, field, ids):
    """Atom ids are integers (a float id such as 3.5 would be truncated into another atom's)."""
    ids = np.asarray(ids, dtype=float)
    bad = np.flatnonzero(~np.isfinite(ids.ravel()) | (ids.ravel() != np.round(ids.ravel()))
                         | (np.abs(ids.ravel()) >= 2.0**53))
    if bad.size:
        raise InputError(path, field, f"integer atom ids, got {ids.ravel()[bad[0]]!r} "
                         f"({bad.size} such values)")


def _local_columns(path, header_line, cols, columns, d):
    """Indices of the atom ids (and of the force's d components fx, fy[, fz], when named) in
    a ``dump local`` header."""
    names = [c for c in cols if c != "index"]
    columns = dict(columns or {})
    force_keys = tuple(f"f{axis}" for axis in AXES[:d])
    unknown = set(columns) - {"id1", "id2", *force_keys}
    if unknown:
        raise InputError(path, "contact_columns", f"keys among id1, id2, "
                         f"{', '.join(force_keys)} (a {d}D dump), got {sorted(unknown)}")
    if "id1" not in columns and len(names) >= 2:
        columns.setdefault("id1", names[0])
        columns.setdefault("id2", names[1])
    given = [k in columns for k in force_keys]
    if any(given) and not all(given):
        which = ("both fx and fy, or neither" if d == PLANE else
                 f"all of {', '.join(force_keys)} (the force of a {d}D dump), or none")
        raise InputError(path, "contact_columns", which)
    out = {}
    for key, names in columns.items():
        names = [names] if isinstance(names, str) else list(names)
        if not names or (key in ("id1", "id2") and len(names) != 1):
            raise InputError(path, "contact_columns", f"{key}: one column name"
                             + (" or a list of them (summed)" if key[0] == "f" else ""))
        for name in names:
            if name not in cols:
                raise InputError(path, f"line {header_line}", f"a column {name!r} ({key}) in "
                                 f"'ITEM: ENTRIES' (has {cols})")
        out[key] = [cols.index(name) for name in names]
    if "id1" not in out or "id2" not in out:
        raise InputError(path, f"line {header_line}", "two atom id columns in 'ITEM: ENTRIES'")
    return out


def read_lammps_local(path, x, r, box, ids, attrs=None, timestep=None, tol=DEFAULT_TOL,
                      columns=None, frame=-1) -> Packing:
    """Contacts from a LAMMPS ``dump local`` (e.g. ``compute property/local patom1 patom2
    cutoff radius`` beside ``compute pair/local fx fy fz``), for the atoms (x (N, d), r, ids)
    of the per-atom dump of the same timestep (:func:`read_lammps_dump` with ``contacts=``).

    ``columns``: ``{"id1": ..., "id2": ..., "fx": ..., "fy": ..., "fz": ...}`` header names
    (``fz`` in 3D only; default: the first two columns after ``index`` are the ids, no force);
    a force component may be a list of columns, summed: LAMMPS's granular pair styles put the
    normal force in ``pair/local fx fy [fz]`` and the tangential one in ``p1 p2 [p3]``, so
    ``{"fx": ["c_pf[1]", "c_pf[3]"], "fy": ["c_pf[2]", "c_pf[4]"]}`` for ``pair/local fx fy
    p1 p2`` in 2D. LIGGGHTS's ``compute pair/gran/local id force`` writes id1 id2, a periodic
    flag, then fx fy fz: its ids are the first two columns and ``{"fx": "c_cpgl[4]", "fy":
    "c_cpgl[5]", "fz": "c_cpgl[6]"}`` names the force. Every listed pair is a contact as
    LAMMPS saw it, except that with a force only the pairs that carry one are kept
    (``pair/local`` also lists neighbours within the largest radius sum that do not touch).
    The force is the one on atom id1 by atom id2; it is stored as ``fn`` (repulsive
    positive) and ``ft`` (granfem.packing.io: in 2D the component along t = (-n_2, n_1), in 3D
    the vector f + fn n). ``attrs['contact_comparison']`` says how these contacts differ
    from the ones detected from the overlap within ``tol``.
    """
    path = Path(path)
    first, block, _, _, cols, rows, _ = _dump_frame(path, frame, "NUMBER OF ENTRIES",
                                                    "ENTRIES", "LAMMPS dump local file")
    dim = x.shape[1]
    use = _local_columns(path, first - 1, cols, columns, dim)
    local_step = block[1].strip() if len(block) > 1 else ""
    if timestep is not None and local_step != timestep:
        raise InputError(path, "ITEM: TIMESTEP", f"the per-atom dump's timestep {timestep}, "
                         f"got {local_step}")
    force_keys = [f"f{axis}" for axis in AXES[:dim]] if "fx" in use else []
    order = use["id1"] + use["id2"] + [c for key in force_keys for c in use[key]]
    data = _table(path, first, cols, rows, order)
    if force_keys:  # each force component is the sum of its columns
        parts, at = [data[:, :2]], 2
        for key in force_keys:
            parts.append(data[:, at:at + len(use[key])].sum(axis=1))
            at += len(use[key])
        data = np.column_stack(parts)
    _check_ids(path, "id1, id2", data[:, :2])
    pair_ids = data[:, :2].astype(np.int64)
    pos = np.searchsorted(ids, pair_ids)
    pos[pos >= len(ids)] = 0
    missing = ids[pos] != pair_ids
    if missing.any():
        i = int(np.flatnonzero(missing.any(axis=1))[0])
        raise InputError(path, f"line {first + i}", f"atom ids of the per-atom dump, got "
                         f"{pair_ids[i].tolist()} ({int(missing.any(axis=1).sum())} such rows)")
    force = data[:, 2:2 + dim] if force_keys else None
    if force is not None:  # pair/local lists the neighbours: the contacts carry a force
        loaded = np.any(force != 0, axis=1)
        pos, force = pos[loaded], force[loaded]
    p, q = pos[:, 0], pos[:, 1]
    between = x[q] - x[p]
    shift = -np.rint(between / box).astype(np.int64)
    l = between + shift * box
    extra = {}
    if force is not None:
        n = l / np.linalg.norm(l, axis=1)[:, None]
        fn = -np.einsum("ca,ca->c", force, n)
        extra = {"fn": fn, "ft": _tangential(force, fn, n)}
    attrs = dict(attrs or {}, source_format="lammps dump custom + dump local",
                 contacts_file=str(path))
    attrs["contact_comparison"] = compare_contacts(np.column_stack([p, q]), x, r, box, tol)
    packing = Packing(np.asarray(box, float), x, r, np.column_stack([p, q]), shift,
                      extra=extra, attrs=attrs, source=str(path))
    return packing.validate()


def _tangential(force, fn, n):
    """The tangential part of the force on p by q as granfem stores it
    (granfem.packing.io.tangential_force_shape): in the plane its component along
    t = (-n_2, n_1), in 3D the vector f - (f . n) n = f + fn n."""
    if len(tangential_force_shape(len(fn), n.shape[1])) == 1:
        return force[:, 1] * n[:, 0] - force[:, 0] * n[:, 1]
    return force + fn[:, None] * n


def compare_contacts(contacts, x, r, box, tol=DEFAULT_TOL) -> dict:
    """How a given contact list differs from the one detected from the overlap within
    ``tol`` (:func:`detect_contacts`): counts in both, in one only, and the extreme gaps of
    the pairs found in one list only (gap = |l| - (r_p + r_q), negative: overlap)."""
    geo, _, _ = detect_contacts(x, r, box, tol)
    n = len(r)

    def keys(c):
        c = np.sort(np.asarray(c, dtype=np.int64).reshape(-1, 2), axis=1)
        return c[:, 0] * n + c[:, 1]

    given, found = keys(contacts), keys(geo)
    only_given = np.setdiff1d(given, found)
    only_found = np.setdiff1d(found, given)

    def gaps(k):
        if not len(k):
            return []
        p, q = k // n, k % n
        d = x[q] - x[p]
        d -= box * np.rint(d / box)
        g = np.linalg.norm(d, axis=1) - r[p] - r[q]
        return [float(g.min()), float(g.max())]

    return {"given": int(len(given)), "detected": int(len(found)),
            "common": int(len(np.intersect1d(given, found))),
            "only_given": int(len(only_given)), "only_detected": int(len(only_found)),
            "gap_range_only_given": gaps(only_given), "gap_range_only_detected": gaps(only_found),
            "tol": float(tol)}


# ---------------------------------------------------------------------------------------------
# Plain text / CSV
# ---------------------------------------------------------------------------------------------


def read_xyr(path, box=None, tol=DEFAULT_TOL) -> Packing:
    """Read ``x y r`` (disks) or ``x y z r`` (spheres) per line: whitespace, tab or comma
    separated; ``#`` comments; an optional header line of column names (``x,y,r`` or
    ``x y z r`` in any order, other names ignored) or Yade's first line ``#format x_y_z_r``
    (``export.text``; also ``x_y_z_r_matId``, ``id_x_y_z_r_matId``: the names between the
    underscores). The box is ``box=(Lx, Ly[, Lz])`` or a ``# box Lx Ly [Lz]`` comment line
    (Yade's text export has none: give it); positions are taken modulo the box.

    The dimension d is the box's length count, or 3 where the header names a z column;
    without a header the first d + 1 columns are the centre and the radius (a 2D file may
    carry more columns, ignored as before).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file", "an existing text file of 'x y r' or 'x y z r' lines")
    names = None  # the header's column names, lower case
    rows = []
    file_box = None
    try:
        text = path.read_bytes().decode("utf-8-sig")  # a byte-order mark is not text
    except UnicodeDecodeError as exc:
        raise InputError(path, "file", f"a UTF-8 text file of 'x y r' lines (not UTF-8 at "
                         f"byte {exc.start})") from None
    body = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            parts = s[1:].replace(",", " ").split()
            if parts and parts[0].lower() == "box":
                try:
                    file_box = tuple(float(v) for v in parts[1:])
                except ValueError:
                    file_box = ()
                if len(file_box) not in DIMENSIONS:
                    raise InputError(path, f"line {lineno}", "'# box Lx Ly' or '# box Lx Ly "
                                     "Lz' with two or three numbers")
            elif parts and parts[0].lower() == "format" and len(parts) == 2 and names is None \
                    and not body:  # Yade: '#format x_y_z_r'
                names = (lineno, [n.lower() for n in parts[1].split("_")])
            continue
        parts = s.replace(",", " ").split()
        if names is None and not body and not _is_number(parts[0]):
            names = (lineno, [p.lower() for p in parts])
            continue
        body.append((lineno, s, parts))
    if not body:
        raise InputError(path, "file", "at least one 'x y r' or 'x y z r' line")
    if box is None:
        box = file_box
    header_d = None
    if names is not None:
        header_d = SPACE if AXES[SPACE - 1] in names[1] else PLANE
    if box is None:
        want = {PLANE: "(Lx, Ly)", SPACE: "(Lx, Ly, Lz)"}.get(header_d,
                                                              "(Lx, Ly) or (Lx, Ly, Lz)")
        raise InputError(path, "box", f"the periodic box {want}: pass box=... (the scene's "
                         f"packing.box) or add a '# box ...' line")
    box = np.asarray(box, dtype=float).reshape(-1)
    if len(box) not in DIMENSIONS or np.any(box <= 0):
        raise InputError(path, "box", f"two or three positive lengths, got {box.tolist()}")
    d = len(box)
    if header_d is not None and header_d != d:
        raise InputError(path, "box", f"{header_d} lengths for the columns of line "
                         f"{names[0]} ({' '.join(names[1])}), got {box.tolist()}")
    wanted = list(AXES[:d]) + ["r"]
    columns_text = " ".join(wanted)
    if names is not None:
        missing = [c for c in wanted if c not in names[1]]
        if missing:
            raise InputError(path, f"line {names[0]}",
                             f"a header naming columns {', '.join(wanted)} (missing {missing})")
        use = [names[1].index(c) for c in wanted]
    else:
        use = list(range(d + 1))
    for lineno, s, parts in body:
        if len(parts) <= max(use):
            raise InputError(path, f"line {lineno}", f"at least {max(use) + 1} columns "
                             f"({columns_text}), got {len(parts)}: '{s}'")
        try:
            rows.append([float(parts[c]) for c in use])
        except ValueError:
            raise InputError(path, f"line {lineno}", f"numbers {columns_text}, got "
                             f"'{s}'") from None
    data = np.asarray(rows)
    r = data[:, d]
    if np.any(r <= 0):
        i = int(np.argmax(r <= 0))
        raise InputError(path, f"row {i + 1}", f"a radius > 0, got {r[i]}")
    if np.any(box < 2 * (2 * r.max())):
        raise InputError(path, "box", f"lengths of at least two largest diameters "
                         f"({4 * r.max():.6g}), got {box.tolist()}")
    return _packing_from_xyr(path, np.mod(data[:, :d], box), r, box, tol,
                             {"source_format": f"{columns_text} text", "contact_tol": tol})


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
        keys = ("tol", "frame", "contacts", "contact_columns")
        return read_lammps_dump(path, **{k: v for k, v in opts.items() if k in keys})
    if ext in (".txt", ".dat", ".csv", ".xyr"):
        return read_xyr(path, **{k: v for k, v in opts.items() if k in ("tol", "box")})
    raise InputError(path, "file", "an extension among .h5 .hdf5 .npz (granfem), .dump "
                     ".lammpstrj .lammps (LAMMPS dump custom), .txt .dat .csv .xyr (x y r)")

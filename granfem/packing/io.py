"""The packing file: a periodic assembly of disks (d = 2) or spheres (d = 3) and its
contacts, in HDF5 or NPZ.

The dimension is the number of columns of the centres, ``d = x.shape[1]``
(:attr:`Packing.dim`); every other array follows it. Arrays (all required unless marked
optional):

=========  ==========  ==========  =====================================================
name       d = 2       d = 3       meaning
=========  ==========  ==========  =====================================================
box        (2,)        (3,)        edge lengths (Lx, Ly[, Lz]) of the periodic box, > 0
x          (N, 2)      (N, 3)      particle centres (any origin; wrapped into the box)
r          (N,)        (N,)        radii, > 0, diameters below every box length
contacts   (M, 2)      (M, 2)      int pairs (p, q), 0 <= p, q < N, p != q, each once
shift      (M, 2)      (M, 3)      int periodic image of q, so that the branch vector is
                                   l = x[q] + shift * box - x[p]
fn         (M,)        (M,)        optional: normal force on p by q, repulsive positive
ft         (M,)        (M, 3)      optional: tangential part of the force on p by q: in
                                   2D its component along t = (-n_2, n_1), in 3D the
                                   Cartesian vector (perpendicular to n = l / |l|)
...                                any other optional array is kept as it is
=========  ==========  ==========  =====================================================

A file of one dimension is read as it is: a 2D file holds exactly the arrays above and
gives the same numbers as before 3D was added. Shapes that disagree (x (N, 3) beside a box
(2,), a shift (M, 2) in 3D, ft (M,) in 3D) are an InputError naming the file and the field.

HDF5 keeps the arrays as root datasets and the metadata (generation parameters,
statistics) as root attributes; a dict or list attribute is stored as a JSON string
whose name ends in ``.json``. NPZ keeps only arrays (a ``attrs_json`` 0-d string
array carries the metadata when present). Files are written atomically.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from granfem.dimension import PLANE, SPACE, SUPPORTED, dimension
from granfem.errors import InputError

REQUIRED = ("box", "x", "r", "contacts", "shift")
MAX_BRANCH_OVER_RADII = 1.5  # |l| <= 1.5 (r_p + r_q): longer is not a contact
FT_NORMAL_TOL = 1e-6  # 3D ft: |ft . n| <= this x (|fn| + |ft|), else ft is not tangential
DIMENSIONS = SUPPORTED  # the dimensions the format holds (granfem.dimension): disks, spheres


def _dimension_text(shape) -> str:
    return (f"shape (N, d) with d in {DIMENSIONS} ({dimension(PLANE).particles} or "
            f"{dimension(SPACE).particles}), "
            f"got {tuple(shape)}")


def tangential_force_shape(m: int, d: int) -> tuple:
    """The shape of ``ft`` for M contacts in d dimensions (granfem.dimension)."""
    return dimension(d).tangential_force_shape(m)


@dataclass
class Packing:
    """A periodic packing of disks or spheres (d = x.shape[1]) with its (unfiltered)
    contact list."""

    box: np.ndarray
    x: np.ndarray
    r: np.ndarray
    contacts: np.ndarray
    shift: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict = field(default_factory=dict)
    source: str = "<memory>"

    @property
    def n_particles(self) -> int:
        return len(self.r)

    @property
    def n_contacts(self) -> int:
        return len(self.contacts)

    @property
    def dim(self) -> int:
        """The dimension d: the columns of the centres x (N, d)."""
        return int(np.shape(self.x)[1])

    def branch(self) -> np.ndarray:
        """Branch vectors l = x[q] + shift * box - x[p], shape (M, d)."""
        p, q = self.contacts.T
        return self.x[q] + self.shift * self.box - self.x[p]

    def validate(self) -> Packing:
        """Check shapes, values and the contact list; raise InputError naming the field."""
        src = self.source
        x = _float_array(src, "x", self.x, (None, None), shape_text="(N, d)")
        d = x.shape[1]
        if d not in DIMENSIONS:
            raise InputError(src, "x", _dimension_text(x.shape))
        box = _float_array(src, "box", self.box, (d,), shape_text="(d,) with d = x.shape[1]")
        n = len(x)
        r = _float_array(src, "r", self.r, (n,), shape_text="(N,) with N = len(x)")
        contacts = _int_array(src, "contacts", self.contacts, (None, 2))
        m = len(contacts)
        shift = _int_array(src, "shift", self.shift, (m,),
                           shape_text="(M, d) with M = len(contacts), d = x.shape[1]",
                           ncols=d)
        if np.any(box <= 0):
            raise InputError(src, "box", f"every length > 0, got {box.tolist()}")
        if n == 0:
            raise InputError(src, "x", "at least one particle, got an empty array")
        for name, arr in (("box", box), ("x", x), ("r", r)):
            if np.max(np.abs(arr)) > LENGTH_LIMIT:
                raise InputError(src, name, f"lengths within {LENGTH_LIMIT:g} (their squares "
                                 f"and products must stay finite), got up to "
                                 f"{np.max(np.abs(arr)):.3g}")
        bad = np.flatnonzero(r <= 0)
        if bad.size:
            raise InputError(src, "r", f"radii > 0, got r[{bad[0]}] = {r[bad[0]]}")
        _check_geometry(src, x, r, box)
        if m:
            bad = np.flatnonzero(np.any((contacts < 0) | (contacts >= n), axis=1))
            if bad.size:
                raise InputError(src, "contacts", f"indices in [0, {n}), but contacts "
                                 f"{_few(bad)} are not, e.g. contacts[{bad[0]}] = "
                                 f"{contacts[bad[0]].tolist()}")
            bad = np.flatnonzero(contacts[:, 0] == contacts[:, 1])
            if bad.size:
                raise InputError(src, "contacts", f"no self-contacts, but contacts {_few(bad)} "
                                 f"are, e.g. contacts[{bad[0]}] = {contacts[bad[0]].tolist()}")
            _check_duplicates(src, contacts, shift)
        self.box, self.x, self.r, self.contacts, self.shift = box, x, r, contacts, shift
        for name, value in self.extra.items():
            arr = np.asarray(value)
            if arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
                raise InputError(src, name, "finite values")
            want = tangential_force_shape(m, d) if name == "ft" else (m,)
            if name in ("fn", "ft") and arr.shape != want:
                text = "(M,)" if len(want) == 1 else "(M, d) with d = x.shape[1]"
                raise InputError(src, name, f"shape {text} = {want}, got {arr.shape}")
            self.extra[name] = arr
        if m:
            length = np.linalg.norm(self.branch(), axis=1)
            reach = self.r[contacts[:, 0]] + self.r[contacts[:, 1]]
            bad = np.flatnonzero(length <= 1e-12 * reach)
            if bad.size:
                raise InputError(src, "contacts", f"branch vectors of non-zero length, contact "
                                 f"{bad[0]} {contacts[bad[0]].tolist()} has |l| = {length[bad[0]]}")
            bad = np.flatnonzero(length > MAX_BRANCH_OVER_RADII * reach)
            if bad.size:
                i = bad[0]
                raise InputError(src, "shift", f"branch vectors no longer than "
                                 f"{MAX_BRANCH_OVER_RADII} (r_p + r_q): contact {i} "
                                 f"{contacts[i].tolist()} with shift {shift[i].tolist()} has "
                                 f"|l| = {length[i]:.6g} > {MAX_BRANCH_OVER_RADII * reach[i]:.6g}")
            ft = self.extra.get("ft")
            if ft is not None and ft.ndim > 1:  # a vector per contact (3D)
                _check_tangential(src, ft, self.extra.get("fn"), self.branch() / length[:, None])
        return self


def _check_tangential(src, ft, fn, normal):
    """A vector ft lies in the tangent plane: |ft . n| within FT_NORMAL_TOL of the force."""
    along = np.abs(np.einsum("mi,mi->m", ft, normal))
    scale = np.linalg.norm(ft, axis=1) + (np.abs(fn) if fn is not None else 0.0)
    bad = np.flatnonzero(along > FT_NORMAL_TOL * scale)
    if bad.size:
        i = bad[0]
        raise InputError(src, "ft", f"tangential forces perpendicular to the normal n = l / |l| "
                         f"(|ft . n| <= {FT_NORMAL_TOL:g} (|fn| + |ft|)), but contacts "
                         f"{_few(bad)} are not, e.g. contact {i} has ft . n = "
                         f"{float(np.dot(ft[i], normal[i])):.6g}")


def _float_array(src, name, value, shape, shape_text=None):
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf":
        raise InputError(src, name, f"a numeric array, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    _check_shape(src, name, arr, shape, shape_text)
    if not np.all(np.isfinite(arr)):
        raise InputError(src, name, "finite values (no NaN or inf)")
    return arr


def _int_array(src, name, value, shape, shape_text=None, ncols=None):
    arr = np.asarray(value)
    if ncols is not None:
        shape = (shape[0], ncols)
    if arr.size == 0 and arr.ndim == 1:
        arr = arr.reshape(0, shape[1])
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise InputError(src, name, "integer values")
    elif arr.dtype.kind not in "iu":
        raise InputError(src, name, f"an integer array, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    _check_shape(src, name, arr, shape, shape_text)
    return arr


def _check_shape(src, name, arr, shape, shape_text):
    ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
    if not ok:
        want = shape_text or "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise InputError(src, name, f"shape {want}, got {arr.shape}")


def _check_duplicates(src, contacts, shift):
    """(p, q, s) and (q, p, -s) are the same contact: each may appear once."""
    p, q = contacts.T
    swap = p > q
    key = np.column_stack([np.where(swap, q, p), np.where(swap, p, q),
                           np.where(swap[:, None], -shift, shift)])
    packed = _pack_rows(key)
    if packed is not None:  # one int64 per contact: a 1D sort instead of unique rows
        order = np.argsort(packed, kind="stable")
        repeated = np.flatnonzero(packed[order][1:] == packed[order][:-1])
        if not repeated.size:
            return
    _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        dup_key = key[first[np.argmax(counts > 1)]]
        where = np.flatnonzero(np.all(key == dup_key, axis=1))
        raise InputError(src, "contacts", f"each contact once, but contacts "
                         f"{_few(where)} are all the pair {dup_key[:2].tolist()} with image "
                         f"{dup_key[2:].tolist()} ({int(np.sum(counts > 1))} pairs repeated)")


def _pack_rows(key: np.ndarray):
    """Rows of non-negative-offset integers packed into one int64 each, or None if they
    do not fit."""
    low = key.min(axis=0) if len(key) else np.zeros(key.shape[1], dtype=np.int64)
    span = (key.max(axis=0) - low + 1) if len(key) else np.ones(key.shape[1], dtype=np.int64)
    if float(np.prod(span.astype(float))) >= 2.0**62:
        return None
    packed = np.zeros(len(key), dtype=np.int64)
    for column in range(key.shape[1]):
        packed = packed * int(span[column]) + (key[:, column] - low[column])
    return packed


def _few(indices, shown=5) -> str:
    """The first few of many indices and their count, for an error message."""
    indices = np.asarray(indices).ravel()
    head = ", ".join(str(int(i)) for i in indices[:shown])
    return f"[{head}]" if len(indices) <= shown else f"[{head}, ...] ({len(indices)} in all)"


def _check_geometry(src, x, r, box):
    """No particle wider than the periodic box; no two particles with the same centre."""
    name = dimension(x.shape[1]).particle if x.shape[1] in DIMENSIONS else "particle"
    wide = np.flatnonzero(2 * r > box.min())
    if wide.size:
        raise InputError(src, "r", f"{name}s narrower than the box ({box.tolist()}), but "
                         f"{name}s {_few(wide)} have diameters up to {2 * r[wide].max():.6g}")
    from scipy.spatial import cKDTree

    tol = 1e-9 * float(np.mean(r))
    pairs = cKDTree(np.mod(x, box), boxsize=box).query_pairs(tol, output_type="ndarray")
    if len(pairs):
        raise InputError(src, "x", f"distinct {name} centres, but {len(pairs)} pairs coincide "
                         f"within {tol:.3g}, e.g. {name}s {pairs[0].tolist()} at "
                         f"{x[pairs[0, 0]].tolist()}")


@dataclass(frozen=True)
class Header:
    """What a packing file holds, read from its header without reading its arrays: each
    array's shape and dtype (HDF5 dataset headers, NPZ member headers)."""

    path: Path
    arrays: dict  # name -> (shape tuple, numpy dtype)

    @property
    def n_particles(self) -> int:
        return int(self.arrays["x"][0][0])

    @property
    def dim(self) -> int:
        """The dimension d: the columns of x (as :attr:`Packing.dim`)."""
        shape = self.arrays["x"][0]
        return int(shape[1]) if len(shape) > 1 else 0

    @property
    def n_contacts(self) -> int:
        return int(self.arrays["contacts"][0][0])

    def to_read(self) -> list[str]:
        """The arrays a read takes: the required and named optional ones, and any other
        optional array no larger than :data:`EXTRA_VALUES_PER_ROW` values per particle
        and contact (an array beyond that is left unread: a small file may announce a
        huge, never written dataset)."""
        limit = EXTRA_VALUES_PER_ROW * (self.n_particles + self.n_contacts + 1)
        return [name for name, (shape, _) in self.arrays.items()
                if name in REQUIRED + OPTIONAL or math.prod(shape) <= limit]

    def unread(self) -> dict:
        """Optional arrays left unread (name -> shape)."""
        keep = set(self.to_read())
        return {name: list(shape) for name, (shape, _) in self.arrays.items()
                if name not in keep}

    def nbytes(self) -> int:
        """Bytes of the arrays a read takes, as float64/int64 (what validation makes)."""
        return sum(8 * math.prod(self.arrays[name][0]) for name in self.to_read())

    def check(self) -> Header:
        """Required arrays present, shapes consistent (checked before reading any)."""
        src = self.path
        missing = [name for name in REQUIRED if name not in self.arrays]
        if missing:
            raise InputError(src, missing[0], f"a required array (file has "
                             f"{sorted(self.arrays)})")
        shape = {name: self.arrays[name][0] for name in REQUIRED + OPTIONAL
                 if name in self.arrays}
        n, d = shape["x"] if len(shape["x"]) == 2 else (None, None)  # d: the dimension
        if d is not None and d not in DIMENSIONS:
            raise InputError(src, "x", _dimension_text(shape["x"]))
        m = shape["contacts"][0] if len(shape["contacts"]) == 2 else (
            0 if shape["contacts"] == (0,) else None)  # an empty (0,) array: no contacts
        expected = {"box": ((d,), f"(d,) with d = x.shape[1] = {d}"), "x": ((n, d), "(N, d)"),
                    "r": ((n,), f"(N,) with N = len(x) = {n}"),
                    "contacts": ((m, 2), "(M, 2)"),
                    "shift": ((m, d), f"(M, d) with M = len(contacts) = {m}, d = {d}"),
                    "fn": ((m,), f"(M,) = ({m},)"),
                    "ft": _ft_expected(m, d),
                    "filter_keep": ((m,), f"(M,) = ({m},)")}
        for name in ("box", "x", "r", "contacts", "shift") + OPTIONAL:
            if name not in shape:
                continue
            want, text = expected[name]
            if len(shape[name]) != len(want) or any(w is not None and w != g
                                                     for w, g in zip(want, shape[name])):
                if name in ("contacts", "shift") and shape[name] == (0,) and m == 0:
                    continue  # an empty (0,) array: no contacts
                raise InputError(src, name, f"shape {text}, got {tuple(shape[name])}")
        return self


def _ft_expected(m, d):
    """The header's expected shape of ft and its text: (M,) in 2D, (M, d) in 3D."""
    if d is None:  # x is malformed: its own check names it
        return (m,), f"(M,) = ({m},)"
    want = tangential_force_shape(m, d)
    if len(want) == 1:
        return want, f"(M,) = ({m},)"
    return want, f"(M, d) = ({m}, {d}) with d = x.shape[1]"


OPTIONAL = ("fn", "ft", "filter_keep")  # optional arrays with a meaning: read when present
EXTRA_VALUES_PER_ROW = 16  # other optional arrays: read up to this many values per row
LENGTH_LIMIT = 1e100  # |x|, r, box: squares and products of lengths must stay finite


def read_header(path) -> Header:
    """The :class:`Header` of a ``.h5``/``.npz`` packing: shapes and dtypes, no data read."""
    path = Path(path)
    _check_regular(path, "an existing HDF5 (.h5) or NPZ (.npz) packing file")
    try:
        with open(path, "rb") as f:
            magic = f.read(8)
    except OSError as exc:
        raise InputError(path, "file", f"a readable packing file ({exc.strerror})") from None
    if magic == b"\x89HDF\r\n\x1a\n":
        return Header(path, _hdf5_shapes(path)).check()
    if magic[:4] == b"PK\x03\x04":
        return Header(path, _npz_shapes(path)).check()
    raise InputError(path, "file", "an HDF5 or NPZ file (its first bytes are neither)")


def _check_regular(path: Path, what: str):
    """A regular file (a device such as /dev/zero would be read forever, a folder not)."""
    if not path.exists():
        raise InputError(path, "file", what)
    if not path.is_file():
        raise InputError(path, "file", f"{what}; this is not a regular file (a folder, a "
                         f"device or a pipe)")


def _hdf5_shapes(path: Path) -> dict:
    import h5py

    try:
        with h5py.File(path, "r") as h5:
            return {name: (tuple(int(s) for s in item.shape), item.dtype)
                    for name, item in h5.items() if isinstance(item, h5py.Dataset)
                    and item.shape is not None}
    except (OSError, KeyError, RuntimeError, ValueError) as exc:
        raise InputError(path, "file", f"a readable HDF5 file (corrupt or truncated? "
                         f"{_first_line(exc)})") from None


def _npz_shapes(path: Path) -> dict:
    """Shapes from each member's .npy header (only its first bytes are inflated)."""
    out = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with zf.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    read = (np.lib.format.read_array_header_1_0 if version == (1, 0) else
                            np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read(f)
                out[info.filename[:-len(".npy")]] = (tuple(int(s) for s in shape), dtype)
    except (ValueError, zipfile.BadZipFile, OSError, EOFError) as exc:
        raise InputError(path, "file", f"a readable NPZ archive ({_first_line(exc)})") from None
    return out


def _first_line(exc) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def read_packing(path) -> Packing:
    """Read and validate a packing from ``.h5``/``.hdf5`` or ``.npz``: its header first
    (shapes checked, the memory it needs against the machine's, granfem.memory), then
    the arrays the format names (:meth:`Header.to_read`)."""
    from granfem import memory

    header = read_header(path)
    memory.check_packing_read(header)
    path = header.path
    arrays, attrs = _read_arrays(path, header.to_read())
    unread = header.unread()
    if unread:
        attrs["unread_arrays"] = unread
    extra = {k: v for k, v in arrays.items() if k not in REQUIRED}
    packing = Packing(*(arrays[k] for k in REQUIRED), extra=extra, attrs=attrs, source=str(path))
    return packing.validate()


def _read_arrays(path: Path, names):
    with open(path, "rb") as f:
        magic = f.read(8)
    if magic == b"\x89HDF\r\n\x1a\n":
        return _read_hdf5(path, names)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files if name in names}
            attrs_json = npz["attrs_json"] if "attrs_json" in npz.files else None
    except (ValueError, zipfile.BadZipFile, OSError, EOFError) as exc:
        raise InputError(path, "file", f"a readable NPZ archive ({exc})") from None
    arrays.pop("attrs_json", None)
    attrs = {}
    if attrs_json is not None:
        attrs = _json_attr(path, "attrs_json", attrs_json)
        if not isinstance(attrs, dict):
            raise InputError(path, "attrs_json", f"a JSON object of metadata, got a "
                             f"{type(attrs).__name__}")
    return arrays, attrs


def _read_hdf5(path: Path, names):
    import h5py

    arrays, attrs = {}, {}
    try:
        with h5py.File(path, "r") as h5:
            for name in names:
                arrays[name] = h5[name][()]
            for name, value in h5.attrs.items():
                if name.endswith(".json"):
                    attrs[name[: -len(".json")]] = _json_attr(path, name, json_safe(value))
                else:
                    attrs[name] = json_safe(value)
    except InputError:
        raise
    except (OSError, KeyError, RuntimeError, ValueError, TypeError) as exc:
        raise InputError(path, "file", f"a readable HDF5 file (corrupt or truncated? "
                         f"{_first_line(exc)})") from None
    return arrays, attrs


def json_safe(value):
    """An attribute as JSON can hold it: numpy scalars and arrays as numbers and lists,
    bytes decoded, an empty attribute (``h5py.Empty``) as None, a complex number as
    [real, imag], anything else as its text. Metadata never stops a run."""
    if isinstance(value, (bytes, bytearray, np.bytes_)):
        return bytes(value).decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray):
        return [json_safe(v) for v in value.tolist()] if value.ndim else json_safe(value[()])
    if isinstance(value, np.generic):
        return json_safe(value.item())
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, complex):
        return [value.real, value.imag]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if type(value).__module__.startswith("h5py") and type(value).__name__ == "Empty":
        return None
    return str(value)


def _json_attr(path, name, value):
    try:
        return json.loads(str(value))
    except (json.JSONDecodeError, RecursionError) as exc:
        raise InputError(path, name, f"a JSON string ({type(exc).__name__}: "
                         f"{str(exc)[:200]})") from None


def write_packing(path, packing: Packing) -> Path:
    """Write ``packing`` as HDF5, atomically (a temporary file renamed into place)."""
    import h5py

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    os.chmod(tmp, 0o644)  # mkstemp makes 0600; results and packings are for sharing
    try:
        with h5py.File(tmp, "w") as h5:
            for name in REQUIRED:
                h5.create_dataset(name, data=np.asarray(getattr(packing, name)))
            for name, value in packing.extra.items():
                h5.create_dataset(name, data=np.asarray(value))
            for name, value in packing.attrs.items():
                if isinstance(value, (dict, list, tuple)):
                    h5.attrs[name + ".json"] = json.dumps(value)
                else:
                    h5.attrs[name] = value
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path

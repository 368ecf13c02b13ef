"""The output folder of a scene: locked, made, checked, cleaned and claimed before any work.

Run on rank 0 only (through ``granfem.errors.agreed``, so that every rank learns of a
failure). A folder holds the results of one scene (its fingerprint, in results.json):

- one run at a time: rank 0 holds an exclusive lock (``flock``) on ``.granfem.lock`` for
  the run's life (:func:`lock`, :func:`release`); a second run into the folder is refused
  with the holder's process id, before it reads or deletes anything;
- the run's own files are listed in a manifest (``.granfem-manifest.json``, written
  atomically): every field file, *pending* from just before it is written (:func:`claim`)
  and then owned by its stiffness ratio once the ratio's records are written
  (:func:`commit`), and every temporary of an atomic write while it exists
  (:func:`temporary_made`, :func:`temporary_gone`). Clean-up deletes only what the manifest
  lists (temporaries, pending fields, the fields of a ratio that did not finish) and the
  manifest's own temporaries: a user's file is never deleted or moved, whatever its name;
- a finished record names its field files (``fields``, their stem: :func:`field_stem`);
  listed fields that no finished record names are deleted (a resumed run makes them again);
- another scene's results are refused, or with ``fresh`` moved aside into
  ``previous-<UTC time>/`` (nothing computed is lost), as are records that the scene no
  longer asks for;
- a results.json that cannot be read is refused (never silently overwritten).
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import socket
import tempfile
import time
from pathlib import Path

from granfem.errors import InputError
from granfem.output.results import check_records

RESULT_FILES = ("results.json", "results.csv", "scene.resolved.toml")
LOCK_FILE = ".granfem.lock"
MANIFEST_FILE = ".granfem-manifest.json"
OWN_FILES = RESULT_FILES + (LOCK_FILE, MANIFEST_FILE)  # never a viewer's or a user's to write
FIELD_PARTS = ("particles", "contacts")  # granfem.output.xdmf writes <stem>_<part>.xdmf/.h5
_FIELD_FILE = re.compile(r"^(?P<stem>.+_kt(?P<ratio>[^_]+))_(?:" + "|".join(FIELD_PARTS)
                         + r")\.(?:xdmf|h5)$")
_MANIFEST_TEMPORARY = re.compile(r"^\." + re.escape(MANIFEST_FILE) + r"\.[a-z0-9_]{8}\.tmp$")
_HELD: dict[str, int] = {}  # folder (real path) -> descriptor of its lock file, this process


def ratio_label(ratio: float) -> str:
    """How a stiffness ratio appears in file names and the log: ``%g`` where that gives the
    value back exactly (``0.5``, ``1``, ``0.0001``), else the shortest string that does
    (``0.5000001``): two ratios never share a label, and ``float(label) == ratio``."""
    short = f"{ratio:g}"
    return short if float(short) == ratio else repr(float(ratio))


def field_stem(ratio: float, method: str, parts=()) -> str:
    """The stem of a row's field files: ``global_kt0.5``, ``subassembly_m2_local_kt0.5``
    (the method, its variant's parts, the ratio); the records keep it as ``fields``."""
    return "_".join([method, *parts]) + f"_kt{ratio_label(ratio)}"


def field_file(name: str) -> dict | None:
    """A field file's stem and ratio label (None if ``name`` is no field file)."""
    match = _FIELD_FILE.fullmatch(name)
    return None if match is None else {"stem": match["stem"], "ratio": match["ratio"]}


def prepare(out_dir: Path, fingerprints, wanted, fresh: bool) -> list[dict]:
    """Make ``out_dir`` ready for a scene; returns the finished records to resume from.
    Takes the folder's lock first (:func:`lock`): nothing is read or deleted before.

    ``fingerprints``: the scene's (granfem.study.fingerprint, and its earlier form);
    ``wanted(record)``: whether the scene asks for this record (the others are copied
    aside)."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(out_dir, "output.dir", f"a folder that can be made and written "
                         f"({exc.strerror or exc})") from None
    lock(out_dir)
    try:
        fd, probe = tempfile.mkstemp(dir=out_dir, prefix=".probe-", suffix=".tmp")
        os.close(fd)
        os.remove(probe)
        return _prepare_locked(out_dir, set(fingerprints), wanted, fresh)
    except OSError as exc:
        release(out_dir)
        raise InputError(out_dir, "output.dir", f"a folder that can be made and written "
                         f"({exc.strerror or exc})") from None
    except BaseException:
        release(out_dir)
        raise


def _prepare_locked(out_dir: Path, fingerprints: set, wanted, fresh: bool) -> list[dict]:
    manifest = read_manifest(out_dir)
    previous = read_previous(out_dir)
    same = previous is None or previous.get("metadata", {}).get("scene_fingerprint") in \
        fingerprints
    if not same and not fresh:  # refused: nothing changed
        raise InputError(out_dir, "output.dir", "a folder for this scene, but it holds "
                         "another scene's results (a different packing or settings); "
                         "choose another [output] dir, or run with --fresh to move them "
                         "aside into previous-<time>/")
    _remove_temporaries(out_dir, manifest)
    for name in manifest["pending"]:  # fields of a write or ratio that never finished
        _unlink(out_dir / name)
    manifest["pending"] = []
    records = []
    if previous is not None:
        if same and not fresh:
            records = previous.get("records", [])
        dropped = [r for r in records if not wanted(r)]
        if not same:
            move_aside(out_dir, "another scene's results", manifest=manifest)
        elif dropped:
            move_aside(out_dir, "records this scene no longer asks for", copy=True,
                       manifest=manifest)
        records = [r for r in records if wanted(r)]
    keep = finished_fields(records)
    for name, ratio in list(manifest["files"].items()):
        found = field_file(name)
        if ratio is not None and (found is None or not keep(found)):
            _unlink(out_dir / name)  # fields of a row that did not finish (or fresh start)
            del manifest["files"][name]
    write_manifest(out_dir, manifest)
    return records


def finished_fields(records):
    """Whether a field file (:func:`field_file`) belongs to a finished record: its stem is
    a record's ``fields``; records written before they named their files (no ``fields``
    key in any) keep every field file of their ratios."""
    if any("fields" in r for r in records):
        stems = {r["fields"] for r in records if r.get("fields")}
        return lambda found: found["stem"] in stems
    labels = {f"{r['kt_over_kn']:g}" for r in records}
    return lambda found: found["ratio"] in labels


def read_previous(out_dir: Path) -> dict | None:
    """The folder's results.json, None if there is none; unreadable is an InputError."""
    path = Path(out_dir) / "results.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, "file", f"the results of an earlier run as JSON ({exc}); move "
                         f"it away (or run with --fresh to move it aside)") from None
    if not isinstance(data, dict) or not isinstance(data.get("records", []), list):
        raise InputError(path, "records", "a results.json written by granfem")
    check_records(path, data.get("records", []))  # each record's key fields and types
    if not isinstance(data.get("metadata", {}), dict):
        raise InputError(path, "metadata", "a table (a results.json written by granfem)")
    return data


def move_aside(out_dir: Path, why: str, copy: bool = False,
               manifest: dict | None = None) -> Path:
    """Move (or copy) the folder's results and the fields the manifest lists into
    previous-<UTC time>/ (``manifest`` is updated: moved files are no longer the folder's)."""
    manifest = read_manifest(out_dir) if manifest is None else manifest
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    target = Path(tempfile.mkdtemp(dir=out_dir, prefix=f"previous-{stamp}-"))
    for path in sorted(out_dir.iterdir()):
        if path.name in RESULT_FILES or path.name in manifest["files"]:
            if path.is_file() and not path.is_symlink():
                (shutil.copy2 if copy else shutil.move)(str(path), str(target / path.name))
                if not copy:
                    manifest["files"].pop(path.name, None)
    print(f"granfem: {why} {'copied' if copy else 'moved'} to {target}", flush=True)
    return target


# -- one run at a time ------------------------------------------------------------------------
def lock(out_dir: Path) -> None:
    """Take the folder's exclusive lock for this process (held until :func:`release` or the
    process ends); a folder locked by another run is an InputError naming its holder."""
    out_dir = Path(out_dir)
    key = os.path.realpath(out_dir)
    if key in _HELD:
        return
    path = out_dir / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise InputError(path, "output.dir", f"a folder whose lock file can be made "
                         f"({exc.strerror or exc})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "unknown"
        os.close(fd)
        if isinstance(exc, BlockingIOError):
            raise InputError(out_dir, "output.dir", f"a folder no other run is using: "
                             f"another granfem run holds it (pid {holder}, lock {path}); "
                             f"wait for it to end or choose another [output] dir") from None
        raise InputError(path, "output.dir", f"a folder that can be locked "
                         f"({exc.strerror or exc})") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()} on {socket.gethostname()}\n".encode(), 0)
    _HELD[key] = fd


def release(out_dir: Path) -> None:
    """Release the folder's lock if this process holds it (the lock file stays)."""
    fd = _HELD.pop(os.path.realpath(out_dir), None)
    if fd is not None:
        os.close(fd)  # closing the descriptor releases the flock


# -- the run's own files ---------------------------------------------------------------------
def read_manifest(out_dir: Path) -> dict:
    """The folder's manifest: ``files`` (name -> its stiffness ratio, None for a file of the
    whole run) and ``pending`` (names claimed by a write that has not been committed)."""
    path = Path(out_dir) / MANIFEST_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {"files": {}, "pending": [], "temporaries": []}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, "file", f"granfem's list of the files of its runs here, as "
                         f"JSON ({exc}); move it away (files not listed are never "
                         f"deleted)") from None
    files, pending = data.get("files"), data.get("pending")
    temporaries = data.get("temporaries", [])
    if not (isinstance(files, dict) and isinstance(pending, list)
            and isinstance(temporaries, list)
            and all(_plain_name(n) for n in [*files, *pending, *temporaries])
            and all(r is None or isinstance(r, (int, float)) for r in files.values())):
        raise InputError(path, "files", "a manifest written by granfem (plain file names)")
    return {"files": files, "pending": pending, "temporaries": temporaries}


def write_manifest(out_dir: Path, manifest: dict) -> None:
    from granfem.output.results import atomic_write

    atomic_write(Path(out_dir) / MANIFEST_FILE, json.dumps(manifest, indent=1))


def claim(out_dir: Path, names) -> None:
    """List ``names`` (files of ``out_dir`` about to be written) as the run's, pending until
    :func:`commit`: a run that stops before then leaves them to be deleted by the next. A
    name that is a file no run of this folder wrote (a user's) is an InputError: it is
    never overwritten."""
    manifest = read_manifest(out_dir)
    for name in names:
        path = Path(out_dir) / name
        if (path.exists() or path.is_symlink()) and name not in manifest["files"] \
                and name not in manifest["pending"]:
            raise InputError(path, "output.xdmf", "a file name free for this run's fields, "
                             "but a file that no granfem run here wrote has it; move it "
                             "away or choose another [output] dir")
    new = [n for n in names if n not in manifest["pending"]]
    if new:
        manifest["pending"] += new
        write_manifest(out_dir, manifest)


def commit(out_dir: Path, ratio: float) -> None:
    """The pending files belong to stiffness ratio ``ratio``, whose records come next."""
    manifest = read_manifest(out_dir)
    for name in manifest["pending"]:
        manifest["files"][name] = ratio
    manifest["pending"] = []
    write_manifest(out_dir, manifest)


def _plain_name(name) -> bool:
    return isinstance(name, str) and name not in ("", ".", "..") and "/" not in name \
        and "\0" not in name


def _unlink(path: Path) -> None:
    if path.is_symlink() or path.is_file():
        path.unlink()


def temporary_made(path) -> None:
    """List ``path``, a temporary file or folder an atomic write has just made, in its
    folder's manifest, if this process holds that folder's lock (a run's output folder):
    a run killed before :func:`temporary_gone` leaves it to the next run's clean-up. The
    manifest's own temporaries are not listed (their name is granfem's)."""
    path = Path(path)
    if os.path.realpath(path.parent) not in _HELD or _MANIFEST_TEMPORARY.match(path.name):
        return
    manifest = read_manifest(path.parent)
    manifest["temporaries"].append(path.name)
    write_manifest(path.parent, manifest)


def temporary_gone(path) -> None:
    """The temporary ``path`` is renamed into place or removed: no longer listed."""
    path = Path(path)
    if os.path.realpath(path.parent) not in _HELD or _MANIFEST_TEMPORARY.match(path.name):
        return
    manifest = read_manifest(path.parent)
    if path.name in manifest["temporaries"]:
        manifest["temporaries"].remove(path.name)
        write_manifest(path.parent, manifest)


def _remove_temporaries(out_dir: Path, manifest: dict) -> None:
    """The temporaries the manifest lists, and the manifest's own."""
    for name in manifest["temporaries"]:
        path = out_dir / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            _unlink(path)
    manifest["temporaries"] = []
    for path in out_dir.iterdir():
        if _MANIFEST_TEMPORARY.match(path.name) and path.is_file() and not path.is_symlink():
            path.unlink()

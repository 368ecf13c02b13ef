"""The output folder of a scene: locked, made, checked, cleaned and claimed before any work.

Run on rank 0 only (through ``granfem.errors.agreed``, so that every rank learns of a
failure). A folder holds the results of one scene (its fingerprint, in results.json):

- one run at a time: rank 0 holds an exclusive lock (``flock``) on ``.granfem.lock`` for
  the run's life (:func:`lock`, :func:`release`); a second run into the folder is refused
  with the holder's process id, before it reads or deletes anything;
- the run's own files are listed in a manifest (``.granfem-manifest.json``, written
  atomically): the result files, and every field file, *pending* from just before it is
  written (:func:`claim`) and then owned by its stiffness ratio once the ratio's records are
  written (:func:`commit`). Clean-up deletes only what the manifest lists: temporaries of
  an interrupted write of a listed file (``.NAME.*.tmp``, ``.xdmf-*`` folders holding only
  listed files), pending fields and the fields of a ratio that did not finish. A user's
  file is never deleted or moved, whatever its name;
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

RESULT_FILES = ("results.json", "results.csv", "scene.resolved.toml")
LOCK_FILE = ".granfem.lock"
MANIFEST_FILE = ".granfem-manifest.json"
OWN_FILES = RESULT_FILES + (LOCK_FILE, MANIFEST_FILE)  # never a viewer's or a user's to write
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}\.tmp$")  # atomic_write's mkstemp
_XDMF_TEMPORARY = re.compile(r"^\.xdmf-[a-z0-9_]{8}$")                # xdmf's mkdtemp
_HELD: dict[str, int] = {}  # folder (real path) -> descriptor of its lock file, this process


def ratio_label(ratio: float) -> str:
    """How a stiffness ratio appears in file names (``global_kt0.5_particles.xdmf``)."""
    return f"{ratio:g}"


def prepare(out_dir: Path, fingerprint: str, ratios, fresh: bool) -> list[dict]:
    """Make ``out_dir`` ready for a scene; returns the finished records to resume from.
    Takes the folder's lock first (:func:`lock`): nothing is read or deleted before."""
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
        return _prepare_locked(out_dir, fingerprint, ratios, fresh)
    except OSError as exc:
        release(out_dir)
        raise InputError(out_dir, "output.dir", f"a folder that can be made and written "
                         f"({exc.strerror or exc})") from None
    except BaseException:
        release(out_dir)
        raise


def _prepare_locked(out_dir: Path, fingerprint: str, ratios, fresh: bool) -> list[dict]:
    manifest = read_manifest(out_dir)
    _remove_temporaries(out_dir, manifest)
    for name in manifest["pending"]:  # fields of a write or ratio that never finished
        _unlink(out_dir / name)
    manifest["pending"] = []
    previous = read_previous(out_dir)
    records = []
    if previous is not None:
        same = previous.get("metadata", {}).get("scene_fingerprint") == fingerprint
        if not same and not fresh:
            raise InputError(out_dir, "output.dir", "a folder for this scene, but it holds "
                             "another scene's results (a different packing or settings); "
                             "choose another [output] dir, or run with --fresh to move them "
                             "aside into previous-<time>/")
        if same and not fresh:
            records = previous.get("records", [])
        wanted = {ratio_label(r) for r in ratios}
        dropped = [r for r in records if ratio_label(r["kt_over_kn"]) not in wanted]
        if not same:
            move_aside(out_dir, "another scene's results", manifest=manifest)
        elif dropped:
            move_aside(out_dir, "records of ratios this scene no longer lists", copy=True,
                       manifest=manifest)
        records = [r for r in records if ratio_label(r["kt_over_kn"]) in wanted]
    done = {ratio_label(r["kt_over_kn"]) for r in records}
    for name, ratio in list(manifest["files"].items()):
        if ratio is not None and ratio_label(ratio) not in done:
            _unlink(out_dir / name)  # fields of a ratio that did not finish (or fresh start)
            del manifest["files"][name]
    write_manifest(out_dir, manifest)
    return records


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
        return {"files": {}, "pending": []}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, "file", f"granfem's list of the files of its runs here, as "
                         f"JSON ({exc}); move it away (files not listed are never "
                         f"deleted)") from None
    files, pending = data.get("files"), data.get("pending")
    if not (isinstance(files, dict) and isinstance(pending, list)
            and all(_plain_name(n) for n in [*files, *pending])
            and all(r is None or isinstance(r, (int, float)) for r in files.values())):
        raise InputError(path, "files", "a manifest written by granfem (plain file names)")
    return {"files": files, "pending": pending}


def write_manifest(out_dir: Path, manifest: dict) -> None:
    from granfem.output.results import atomic_write

    atomic_write(Path(out_dir) / MANIFEST_FILE, json.dumps(manifest, indent=1))


def claim(out_dir: Path, names) -> None:
    """List ``names`` (files of ``out_dir`` about to be written) as the run's, pending until
    :func:`commit`: a run that stops before then leaves them to be deleted by the next."""
    manifest = read_manifest(out_dir)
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


def _remove_temporaries(out_dir: Path, manifest: dict) -> None:
    """Temporaries of an interrupted write of the run's own files only."""
    ours = set(manifest["files"]) | set(manifest["pending"]) | set(RESULT_FILES) \
        | {MANIFEST_FILE}
    for path in out_dir.iterdir():
        match = _TEMPORARY.match(path.name)
        if match and match["name"] in ours and path.is_file() and not path.is_symlink():
            path.unlink()
        elif _XDMF_TEMPORARY.match(path.name) and path.is_dir() and not path.is_symlink():
            inside = list(path.iterdir())
            if all(p.name in ours and p.is_file() and not p.is_symlink() for p in inside):
                shutil.rmtree(path)

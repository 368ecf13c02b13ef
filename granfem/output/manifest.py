"""The run's own files in an output folder: one run at a time, and a list of what it wrote.

- one run at a time: rank 0 holds an exclusive lock (``flock``) on ``.granfem.lock`` for
  the run's life (:func:`lock`, :func:`release`); a second run into the folder is refused
  with the holder's process id, before it reads or deletes anything;
- the run's own files are listed in a manifest (``.granfem-manifest.json``, written
  atomically): every field file, *pending* from just before it is written (:func:`claim`)
  and then owned by its stiffness ratio once the ratio's records are written
  (:func:`commit`), and every temporary of an atomic write (:func:`atomic_write`) while it
  exists (:func:`temporary_made`, :func:`temporary_gone`). granfem.output.folder's clean-up
  deletes only what the manifest lists: a user's file is never deleted or moved.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import socket
import tempfile
from pathlib import Path

from granfem.errors import InputError

LOCK_FILE = ".granfem.lock"
MANIFEST_FILE = ".granfem-manifest.json"
MANIFEST_TEMPORARY = re.compile(r"^\." + re.escape(MANIFEST_FILE) + r"\.[a-z0-9_]{8}\.tmp$")
_HELD: dict[str, int] = {}  # folder (real path) -> descriptor of its lock file, this process


def atomic_write(path, text: str) -> None:
    """Write ``text`` to ``path`` so that a crash leaves either the old or the new file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.chmod(tmp, 0o644)  # mkstemp makes 0600; results and packings are for sharing
    try:
        temporary_made(tmp)  # in a run's output folder: listed as the run's (manifest)
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    finally:
        temporary_gone(tmp)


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


def unlink_file(path: Path) -> None:
    if path.is_symlink() or path.is_file():
        path.unlink()


def temporary_made(path) -> None:
    """List ``path``, a temporary file or folder an atomic write has just made, in its
    folder's manifest, if this process holds that folder's lock (a run's output folder):
    a run killed before :func:`temporary_gone` leaves it to the next run's clean-up. The
    manifest's own temporaries are not listed (their name is granfem's)."""
    path = Path(path)
    if os.path.realpath(path.parent) not in _HELD or MANIFEST_TEMPORARY.match(path.name):
        return
    manifest = read_manifest(path.parent)
    manifest["temporaries"].append(path.name)
    write_manifest(path.parent, manifest)


def temporary_gone(path) -> None:
    """The temporary ``path`` is renamed into place or removed: no longer listed."""
    path = Path(path)
    if os.path.realpath(path.parent) not in _HELD or MANIFEST_TEMPORARY.match(path.name):
        return
    manifest = read_manifest(path.parent)
    if path.name in manifest["temporaries"]:
        manifest["temporaries"].remove(path.name)
        write_manifest(path.parent, manifest)



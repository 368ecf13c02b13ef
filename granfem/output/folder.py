"""The output folder of a scene: locked, made, checked, cleaned and claimed before any work.

Run on rank 0 only (through ``granfem.errors.agreed``, so that every rank learns of a
failure). A folder holds the results of one scene (its fingerprint, in results.json):

- one run at a time: :func:`prepare` takes the folder's lock (granfem.output.manifest)
  before it reads or deletes anything;
- clean-up deletes only what the run's manifest (granfem.output.manifest) lists
  (temporaries, pending fields, the fields of a ratio that did not finish) and the
  manifest's own temporaries: a user's file is never deleted or moved, whatever its name;
- a finished record names its field files (``fields``, their stem: :func:`field_stem`);
  listed fields that no finished record names are deleted (a resumed run makes them again);
- another scene's results are refused, or with ``fresh`` moved aside into
  ``previous-<UTC time>/`` (nothing computed is lost), as are records that the scene no
  longer asks for;
- a results.json that cannot be read is refused (never silently overwritten).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

from granfem.errors import InputError
from granfem.output.manifest import (
    LOCK_FILE,
    MANIFEST_FILE,
    MANIFEST_TEMPORARY,
    lock,
    read_manifest,
    release,
    unlink_file,
    write_manifest,
)
from granfem.output.results import check_records

RESULT_FILES = ("results.json", "results.csv", "scene.resolved.toml")
OWN_FILES = RESULT_FILES + (LOCK_FILE, MANIFEST_FILE)  # never a viewer's or a user's to write
FIELD_PARTS = ("particles", "contacts")  # granfem.output.xdmf writes <stem>_<part>.xdmf/.h5
_FIELD_FILE = re.compile(r"^(?P<stem>.+_kt(?P<ratio>[^_]+))_(?:" + "|".join(FIELD_PARTS)
                         + r")\.(?:xdmf|h5)$")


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
        unlink_file(out_dir / name)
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
            unlink_file(out_dir / name)  # fields of a row that did not finish (or fresh start)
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


def _remove_temporaries(out_dir: Path, manifest: dict) -> None:
    """The temporaries the manifest lists, and the manifest's own."""
    for name in manifest["temporaries"]:
        path = out_dir / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            unlink_file(path)
    manifest["temporaries"] = []
    for path in out_dir.iterdir():
        if MANIFEST_TEMPORARY.match(path.name) and path.is_file() and not path.is_symlink():
            path.unlink()

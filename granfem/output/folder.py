"""The output folder of a scene: made, checked, cleaned and claimed before any work.

Run on rank 0 only (through ``granfem.errors.agreed``, so that every rank learns of a
failure). A folder holds the results of one scene (its fingerprint, in results.json):

- temporaries of an interrupted write (``.xdmf-*`` folders, ``.*.tmp`` files) are removed;
- XDMF fields of a row that did not finish are removed (its record was never written, so
  a resumed run makes them again); the records name their field files (``fields``);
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

RESULT_FILES = ("results.json", "results.csv", "scene.resolved.toml")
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

    ``fingerprints``: the scene's (granfem.study.fingerprint, and its earlier form);
    ``wanted(record)``: whether the scene asks for this record (the others are copied
    aside)."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=out_dir, prefix=".probe-", suffix=".tmp")
        os.close(fd)
        os.remove(probe)
    except OSError as exc:
        raise InputError(out_dir, "output.dir", f"a folder that can be made and written "
                         f"({exc.strerror or exc})") from None
    _remove_temporaries(out_dir)
    previous = read_previous(out_dir)
    records = []
    if previous is not None:
        same = previous.get("metadata", {}).get("scene_fingerprint") in set(fingerprints)
        if not same and not fresh:
            raise InputError(out_dir, "output.dir", "a folder for this scene, but it holds "
                             "another scene's results (a different packing or settings); "
                             "choose another [output] dir, or run with --fresh to move them "
                             "aside into previous-<time>/")
        if same and not fresh:
            records = previous.get("records", [])
        dropped = [r for r in records if not wanted(r)]
        if not same:
            move_aside(out_dir, "another scene's results")
        elif dropped:
            move_aside(out_dir, "records this scene no longer asks for", copy=True)
        records = [r for r in records if wanted(r)]
    keep = finished_fields(records)
    for path in out_dir.iterdir():
        found = field_file(path.name)
        if found and not keep(found) and path.is_file():
            path.unlink()  # fields of a row that did not finish (or of a fresh start)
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
    return data


def move_aside(out_dir: Path, why: str, copy: bool = False) -> Path:
    """Move (or copy) the folder's results and fields into previous-<UTC time>/."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    target = Path(tempfile.mkdtemp(dir=out_dir, prefix=f"previous-{stamp}-"))
    for path in sorted(out_dir.iterdir()):
        if path.is_file() and (path.name in RESULT_FILES or field_file(path.name)):
            (shutil.copy2 if copy else shutil.move)(str(path), str(target / path.name))
    print(f"granfem: {why} {'copied' if copy else 'moved'} to {target}", flush=True)
    return target


def _remove_temporaries(out_dir: Path) -> None:
    for path in out_dir.iterdir():
        if path.name.startswith(".xdmf-") and path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        elif path.name.startswith(".") and path.name.endswith(".tmp") and path.is_file():
            path.unlink()

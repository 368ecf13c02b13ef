"""The output folder of a scene: made, checked, cleaned and claimed before any work.

Run on rank 0 only (through ``granfem.errors.agreed``, so that every rank learns of a
failure). A folder holds the results of one scene (its fingerprint, in results.json):

- temporaries of an interrupted write (``.xdmf-*`` folders, ``.*.tmp`` files) are removed;
- XDMF fields of a stiffness ratio that did not finish are removed (its records were never
  written, so a resumed run makes them again);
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
from granfem.output.results import check_records

RESULT_FILES = ("results.json", "results.csv", "scene.resolved.toml")
_FIELD_FILE = re.compile(r"_kt(?P<ratio>[^_]+)_(particles|contacts)\.(xdmf|h5)$")


def ratio_label(ratio: float) -> str:
    """How a stiffness ratio appears in file names (``global_kt0.5_particles.xdmf``)."""
    return f"{ratio:g}"


def prepare(out_dir: Path, fingerprint: str, ratios, fresh: bool) -> list[dict]:
    """Make ``out_dir`` ready for a scene; returns the finished records to resume from."""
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
            move_aside(out_dir, "another scene's results")
        elif dropped:
            move_aside(out_dir, "records of ratios this scene no longer lists", copy=True)
        records = [r for r in records if ratio_label(r["kt_over_kn"]) in wanted]
    done = {ratio_label(r["kt_over_kn"]) for r in records}
    for path in out_dir.iterdir():
        match = _FIELD_FILE.search(path.name)
        if match and match["ratio"] not in done and path.is_file():
            path.unlink()  # fields of a ratio that did not finish (or of a fresh start)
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
    check_records(path, data.get("records", []))  # each record's key fields and types
    if not isinstance(data.get("metadata", {}), dict):
        raise InputError(path, "metadata", "a table (a results.json written by granfem)")
    return data


def move_aside(out_dir: Path, why: str, copy: bool = False) -> Path:
    """Move (or copy) the folder's results and fields into previous-<UTC time>/."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    target = Path(tempfile.mkdtemp(dir=out_dir, prefix=f"previous-{stamp}-"))
    for path in sorted(out_dir.iterdir()):
        if path.is_file() and (path.name in RESULT_FILES or _FIELD_FILE.search(path.name)):
            (shutil.copy2 if copy else shutil.move)(str(path), str(target / path.name))
    print(f"granfem: {why} {'copied' if copy else 'moved'} to {target}", flush=True)
    return target


def _remove_temporaries(out_dir: Path) -> None:
    for path in out_dir.iterdir():
        if path.name.startswith(".xdmf-") and path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        elif path.name.startswith(".") and path.name.endswith(".tmp") and path.is_file():
            path.unlink()

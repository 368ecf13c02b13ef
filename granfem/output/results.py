"""results.csv and results.json, written atomically (temporary file + rename).

One record per row of a method at a stiffness ratio, identified by its key columns
(kt_over_kn, method and the methods' axes: order, predictor, stiffness). The CSV holds the
columns the methods report (granfem.methods.registry.columns; empty where a quantity was
not computed); the JSON holds the same records with every extra field (stiffness tensor,
residuals, diagnostics) and the run's metadata.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from granfem.output.manifest import atomic_write


def _plain(value):
    """JSON-able copy: numpy arrays and scalars become lists and floats."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, float) and not np.isfinite(value):
        return None if np.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def _fallback(value):
    """What ``json.dumps`` cannot write, as text: metadata (a packing's attributes, a
    library's version object) must never cost the results (bytes are decoded, anything else
    is its ``str``)."""
    if isinstance(value, (bytes, bytearray, np.bytes_)):
        return bytes(value).decode("utf-8", errors="replace")
    if isinstance(value, (set, frozenset)):
        return sorted(_plain(list(value)), key=str)
    return str(value)


def to_json(data) -> str:
    """``data`` as JSON text: numpy values as plain numbers, non-finite floats as None or
    "inf", anything else JSON cannot hold as text (:func:`_fallback`)."""
    return json.dumps(_plain(data), indent=1, default=_fallback)


def check_records(path, records) -> list[dict]:
    """The records of an earlier results.json, refused (an InputError naming the record and
    its field) unless each is a table whose key fields have their types: a tampered or
    foreign file must not stop a run with a traceback, nor resume from nonsense."""
    from granfem.errors import InputError

    if not isinstance(records, list):
        raise InputError(path, "records", "a list of records (a results.json written by "
                         "granfem)")
    for i, rec in enumerate(records):
        where = f"records[{i}]"
        if not isinstance(rec, dict):
            raise InputError(path, where, f"a table (a record), got {type(rec).__name__}")
        ratio = rec.get("kt_over_kn")
        if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or \
                not np.isfinite(ratio) or ratio < 0:
            raise InputError(path, f"{where}.kt_over_kn", f"a finite ratio >= 0, got "
                             f"{str(ratio)[:80]!r}")
        if not isinstance(rec.get("method"), str):
            raise InputError(path, f"{where}.method", f"a method name, got "
                             f"{str(rec.get('method'))[:80]!r}")
        order = rec.get("order")
        if order is not None and (isinstance(order, bool) or not isinstance(order, int)):
            raise InputError(path, f"{where}.order", f"an integer or null, got "
                             f"{str(order)[:80]!r}")
        for name in ("predictor", "stiffness"):
            if rec.get(name) is not None and not isinstance(rec[name], str):
                raise InputError(path, f"{where}.{name}", f"a name or null, got "
                                 f"{str(rec[name])[:80]!r}")
        flags = rec.get("flags")
        if flags is not None and not (isinstance(flags, list)
                                      and all(isinstance(f, str) for f in flags)):
            raise InputError(path, f"{where}.flags", "a list of strings")
    return records


def record_key(record: dict, key_columns) -> tuple:
    """A record's identity: its values of ``key_columns`` ("" where it has none); the
    ratio is kept as the exact float (two ratios are one only if equal)."""
    return tuple("" if record.get(k) is None else record.get(k) for k in key_columns)


def to_csv(records: list[dict], columns) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for rec in records:
        row = {k: ("" if rec.get(k) is None else rec[k]) for k in columns}
        row["flags"] = "; ".join(rec.get("flags") or [])
        writer.writerow(row)
    return buf.getvalue()


def write_results(out_dir, records: list[dict], metadata: dict, columns) -> None:
    """Write results.json first and results.csv (``columns``) second, each atomically."""
    out_dir = Path(out_dir)
    atomic_write(out_dir / "results.json", to_json({"metadata": metadata, "records": records}))
    write_csv(out_dir, records, columns)


def write_csv(out_dir, records: list[dict], columns) -> None:
    """results.csv alone (also to rebuild it from results.json's records)."""
    atomic_write(Path(out_dir) / "results.csv", to_csv(records, columns))

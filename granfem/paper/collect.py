"""The records of the paper's runs (each scene's ``results.json``), by method and kt/kn.

A record is one row of a study (granfem.study) of a registered method
(granfem.methods.registry): ``global`` (exact), ``mean_field`` (Eq. 21),
``mean_field_exact`` (the affine field over the actual contacts) or ``subassembly`` (with
``order`` m, ``predictor`` stress/energy and ``stiffness`` local/average). K and G are in
units of kn. The selectors below are checked against the registry (a method or an axis
that does not exist is an error at import, not an empty figure).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from granfem.methods import registry
from granfem.paper.scenes import PaperScene

EXACT = registry.row("global", predictor="stress")
EQ21 = registry.row("mean_field")
AFFINE = registry.row("mean_field_exact", predictor="stress")


def subassembly(order: int, predictor: str = "stress", stiffness: str = "local") -> dict:
    return registry.row("subassembly", order=order, predictor=predictor, stiffness=stiffness)


@dataclass
class Run:
    """One scene's finished records and run metadata."""

    scene: PaperScene
    records: list[dict]
    metadata: dict = field(default_factory=dict)

    @property
    def packing(self) -> str:
        return self.scene.packing

    def select(self, **what) -> list[dict]:
        """Records whose fields equal ``what`` (a missing field counts as None)."""
        return [r for r in self.records if all(r.get(k) == v for k, v in what.items())]

    def value(self, quantity: str, kt: float, **what) -> float | None:
        """``quantity`` (K, G, ...) of the one record at ``kt`` matching ``what``."""
        rows = [r for r in self.select(**what) if np.isclose(r["kt_over_kn"], kt, rtol=1e-12,
                                                            atol=0.0)]
        if not rows:
            return None
        value = rows[0].get(quantity)
        return None if value is None else float(value)

    def ratios(self, **what) -> np.ndarray:
        """The kt/kn values with a record matching ``what``, ascending."""
        return np.array(sorted({float(r["kt_over_kn"]) for r in self.select(**what)}))

    def curve(self, quantity: str, **what) -> tuple[np.ndarray, np.ndarray]:
        """(kt/kn, quantity) over every ratio with a record matching ``what``."""
        kt = self.ratios(**what)
        values = np.array([self.value(quantity, k, **what) for k in kt], dtype=float)
        return kt, values

    def orders(self, **what) -> list[int]:
        return sorted({int(r["order"]) for r in self.select(**registry.row("subassembly"),
                                                             **what)})


def read_run(scene: PaperScene, out_dir: Path) -> Run | None:
    """The run of ``scene`` in ``out_dir`` (None if it has no results yet)."""
    path = Path(out_dir) / "results.json"
    if not path.exists():
        return None
    data = json.loads(path.read_text())
    return Run(scene=scene, records=data.get("records", []), metadata=data.get("metadata", {}))


def by_study(runs: list[Run]) -> dict[str, list[Run]]:
    out: dict[str, list[Run]] = {}
    for run in runs:
        out.setdefault(run.scene.study, []).append(run)
    return out


def matching(runs: list[Run], packing: str) -> Run | None:
    """The run of ``packing`` among ``runs`` (None if there is none)."""
    hits = [r for r in runs if r.packing == packing]
    return hits[0] if hits else None

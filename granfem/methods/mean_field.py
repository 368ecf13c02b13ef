"""``mean_field``: the uniform-strain prediction of Eq. 21, from the contact density and
<l^2> alone (no system at all)."""

from __future__ import annotations

from dataclasses import replace

from granfem.methods.registry import Method, register


def compute(study, rows):
    m = study.reference.scaled(study.kn)
    m = replace(m, K=m.K if "K" in study.loadings else None,
                G=m.G if "G" in study.loadings else None)
    yield [study.record("mean_field", row, m) for row in rows]


METHOD = register(Method(
    name="mean_field", doc="the uniform-strain prediction (Eq. 21)", compute=compute))

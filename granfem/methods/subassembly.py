"""``subassembly``: the predictions of Section 3, every requested order m, stiffness variant
and predictor (granfem.solvers.subassembly). One prediction per (order, stiffness) gives
the rows of every predictor asked for; the energy-based ones are upper bounds of the exact
moduli (Eq. 9). The deviations from the exact field are reported where the scene computes
it (``compare_exact``, or the global method).
"""

from __future__ import annotations

import numpy as np

from granfem.errors import InputError
from granfem.keys import Key
from granfem.methods.registry import PREDICTORS, Axis, Bound, Method, predicted, register
from granfem.solvers.subassembly import DEFAULT_RCOND, SINGULAR, STIFFNESS

OUTLIER_FACTOR = 10.0  # a prediction this many times the uniform-strain value is flagged


def prediction_flags(m, reference) -> list[str]:
    """What is suspicious about a sub-assembly prediction (in units of kn, as m): stress-
    based values are no bound and may be negative (the method's own failure on loose
    networks at small or large kt/kn). Bound violations are flagged by the runner
    (granfem.methods.ratio.bound_flags)."""
    flags = []
    for name in ("K", "G"):
        value, ref = getattr(m, name), getattr(reference, name)
        if value is None:
            continue
        if not np.isfinite(value):
            flags.append(f"{name} not finite")
        elif value < 0:
            flags.append(f"negative {name}")
        elif ref > 0 and value > OUTLIER_FACTOR * ref:
            flags.append(f"{name} above {OUTLIER_FACTOR:g}x the uniform-strain value")
    if m.nu is not None and np.isfinite(m.nu):
        low, high = m.dim.poisson_range
        if not low <= m.nu <= high:
            flags.append(f"nu = {m.nu:.3g} outside [{low:g}, {high:g}]")
    return flags


def compute(study, rows):
    """One prediction per (order, stiffness) that has a row asked for; one batch each."""
    from granfem.solvers.subassembly import predict

    an, kn = study.analysis, study.kn
    reference = study.reference.scaled(kn)
    groups: dict[tuple, list[str]] = {}
    for row in rows:
        groups.setdefault((row["order"], row["stiffness"]), []).append(row["predictor"])
    for (order, stiffness), predictors in groups.items():
        prediction = predict(study.system, order, stiffness=stiffness,
                             singular=an["singular"], rcond=an["pinv_rcond"],
                             loadings=study.loadings, exact=study.exact_fields,
                             diagnostics=an["diagnostics"])
        timing = prediction.diagnostics["timing"]
        for phase, key in (("index_sets", "index_sets_s"), ("extraction", "extraction_s"),
                           ("patch_solves", "solve_s"), ("report", "report_s")):
            study.phases.add(phase, timing[key])
        response = study.evaluate(prediction.fields)
        variant = {"order": order, "stiffness": stiffness}
        stem = study.write_fields("subassembly", variant, prediction.fields,
                                  prediction.point_data)
        tensor = None if response.tensor is None else response.tensor / kn
        batch = []
        for predictor in predictors:
            m = predicted(response, predictor).scaled(kn)
            batch.append(study.record(
                "subassembly", {**variant, "predictor": predictor}, m,
                flags=prediction_flags(m, reference), anisotropy=response.anisotropy,
                tensor=tensor, diagnostics=prediction.diagnostics, fields=stem))
        yield batch


def check(src, an):
    """The values of the sub-assembly's keys (the lists only where it is requested)."""
    if "subassembly" in an["methods"]:
        for name in ("orders", "predictors", "stiffness"):
            if not an[name]:
                raise InputError(src, f"analysis.{name}", "a non-empty list")
        if min(an["orders"]) < 1:
            raise InputError(src, "analysis.orders", f"orders >= 1, got {an['orders']}")
    if not 0 < an["pinv_rcond"] < 1:
        raise InputError(src, "analysis.pinv_rcond", f"in (0, 1), got {an['pinv_rcond']}")


def modelled(scene) -> dict:
    from granfem.methods.ratio import computes_exact

    sub = "subassembly" in scene["analysis"]["methods"]
    return {
        "subassembly_diagnostics": ("condition numbers and worst mode" if sub and
                                    scene["analysis"]["diagnostics"] else
                                    "skipped: diagnostics = false" if sub else
                                    "no sub-assembly"),
        "deviation_statistics": ("computed" if sub and computes_exact(scene) else
                                 "skipped: needs the exact field (compare_exact)" if sub
                                 else "no sub-assembly"),
    }


METHOD = register(Method(
    name="subassembly", doc="the sub-assembly predictions (Section 3)",
    compute=compute, check=check, modelled=modelled,
    keys={
        "orders": Key("list[int]", [1, 2, 3, 4], "sub-assembly orders m (each >= 1)"),
        "predictors": Key("list[str]", list(PREDICTORS), "sub-assembly predictors: "
                          "stress (Eq. 2/19) and/or energy (Eqs. 5, 9)", choices=PREDICTORS),
        "stiffness": Key("list[str]", ["local"], "sub-assembly left-hand side: local (Eq. 16) "
                         "and/or average (Eqs. 22-24)", choices=STIFFNESS),
        "singular": Key("str", SINGULAR[0], "near-singular sub-assemblies: 'filter' (plain "
                        "solve on the filtered network) or 'pinv' (Moore-Penrose, Section "
                        "5.4)", choices=SINGULAR),
        "pinv_rcond": Key("float", DEFAULT_RCOND, "pseudo-inverse cut-off relative to the "
                          "largest singular value of each sub-assembly matrix"),
    },
    axes=(Axis("order", key="orders", show="m={}", file="m{}"),
          Axis("predictor", key="predictors", show=None, file=None),
          Axis("stiffness", key="stiffness")),
    needs=("system", "kernels"), uses=("exact",),
    columns=("anisotropy",),
    bounds={"energy": Bound("upper", "Eq. 9")},
))

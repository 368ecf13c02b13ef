"""``refined``: the sub-assembly prediction of order m refined to the exact answer (issue 23,
docs/refined.md).

The order-m patches of Section 3 make an overlapping Schwarz preconditioner of the global
system (granfem.solvers.schwarz); started from the order-m prediction, a Krylov method on
the pinned global matrix (the global solve's) converges to the exact field:

- ``symmetric``: additive Schwarz (every inner DOF of every patch), conjugate gradients.
  Every iterate is a kinematically admissible field, so its energy-based moduli are upper
  bounds (Eq. 9) and CG lowers them monotonically towards the exact ones; the CG
  coefficients give an estimate of each iterate's energy error (Hestenes-Stiefel with a
  delay d, Strakos-Tichy), reported as the ``estimate_K``, ``estimate_G`` columns;
- ``restricted``: the sub-assembly operator itself (only each patch's centre kept), FGMRES:
  its iterate 0 is the sub-assembly prediction of that order. Its energy-based moduli are
  bounds too (any field is admissible), but not monotone, and it has no estimate.

A row per (order, variant, predictor) reports the first iterate that meets
``refined_rtol`` (relative residual) or ``refined_target`` (estimated relative error of the
energy-based moduli, symmetric only), once the d iterations its estimate needs are done;
every iterate's moduli, energy, estimate, residual and time are in results.json
(``iterates``). A row that stops at ``refined_max_iterations`` is flagged, with its last
bound and estimate.
"""

from __future__ import annotations

import time

import numpy as np

from granfem.errors import InputError
from granfem.keys import Key
from granfem.methods.registry import PREDICTORS, Axis, Bound, Method, predicted, register

VARIANTS = ("symmetric", "restricted")
DEFAULT_DELAY = 10  # d of the estimate (granfem.solvers.schwarz): measured in docs/refined.md


def relative_estimates(run, delay: int, mean_field_energy: float) -> list[dict]:
    """Per iterate of one loading: the estimated relative error of its energy-based modulus,
    eta_k / (2A Pi_k - eta_k), and of its stress-based one, by Cauchy-Schwarz
    |b.(x - x_k)| <= ||x||_K ||x - x_k||_K with ||x||_K^2 = 2A (Pi(0) - Pi):
    sqrt((2A Pi(0) - 2A Pi) eta_k) / 2A Pi, 2A Pi estimated as 2A Pi_k - eta_k (``rest``;
    ``bound`` the numerator, for :func:`combined_estimate`). ``terms``: how many of the d
    steps the estimate had (fewer near the end: a weaker estimate)."""
    out = []
    for k, it in enumerate(run.iterates):
        eta, terms = run.estimate(k, delay)
        rest = it.energy - eta
        bound = float(np.sqrt(max(mean_field_energy - rest, 0.0) * eta))
        energy = eta / rest if rest > 0 else float("inf")
        stress = bound / rest if rest > 0 else float("inf")
        out.append({"energy": float(energy), "stress": float(stress), "terms": terms,
                    "eta": eta, "rest": float(rest), "bound": bound})
    return out


def loading_modulus(dim, name: str, energy: float | None = None, sigma=None):
    """The modulus one loading measures (Eq. 9 from its energy density, Eq. 19 from its
    stress): K for ``K``, G's share for a shear loading of the dimension (in 3D G is their
    mean: granfem.dimension.Dimension.shear_modulus), None for any other (2D's simple
    shear of the tensor)."""
    if name == "K":
        return dim.bulk_from_energy(energy) if sigma is None else dim.bulk_from_stress(sigma)
    if name in dim.shear_loadings:
        return (dim.shear_from_energy(energy, name) if sigma is None else
                dim.shear_from_stress(sigma, name))
    return None


def combined_estimate(dim, modulus: str, estimates: dict, predictor: str) -> float | None:
    """The estimated relative error of K or G from its loadings' reported iterates
    (``estimates``: loading -> :func:`relative_estimates` entry): for G, the mean over the
    shear loadings (3D), the errors weighted as the modulus weighs each loading's energy."""
    names = ("K",) if modulus == "K" else dim.shear_loadings
    if not all(n in estimates and estimates[n] is not None for n in names):
        return None
    weight = {n: loading_modulus(dim, n, energy=1.0) for n in names}
    rest = sum(weight[n] * estimates[n]["rest"] for n in names)
    top = sum(weight[n] * estimates[n]["eta" if predictor == "energy" else "bound"]
              for n in names)
    return float(top / rest) if rest > 0 else float("inf")


def iterate_records(system, name, run, estimates, kn) -> list[dict]:
    """results.json's ``iterates`` of one loading: the modulus it measures
    (:func:`loading_modulus`) by energy (a bound) and, with ``refined_history``, by stress."""
    dim = system.network.dim
    area = system.network.area
    rows = []
    for it, est in zip(run.iterates, estimates):
        energy_based = loading_modulus(dim, name, energy=it.energy / (2 * area))
        row = {"iteration": it.iteration, "residual": it.residual, "time_s": it.time_s,
               "energy_density": it.energy / (2 * area) / kn,
               "energy_based": None if energy_based is None else energy_based / kn}
        stress_based = it.response.get("stress_based")
        if stress_based is not None:
            row["stress_based"] = stress_based / kn
        if est is not None:
            row["estimate_energy"], row["estimate_stress"] = est["energy"], est["stress"]
            row["estimate_terms"] = est["terms"]
        rows.append(row)
    return rows


def last_bound(history, name) -> str:
    """The last iterate's energy-based modulus (a bound, Eq. 9) for a flag's text."""
    value = history[-1]["energy_based"]
    return "" if value is None else f", energy-based {name}/kn {value:.6g} (a bound)"


def compute(study, rows):
    """One operator per (order, variant), every loading iterated; one batch each."""
    from granfem.moduli import evaluate
    from granfem.solvers import schwarz
    from granfem.solvers.global_solve import remove_mean_translation

    an, kn, system = study.analysis, study.kn, study.system
    dim = system.network.dim
    matrix, pinned = system.pinned_matrix(study.pinned)
    groups: dict[tuple, list[str]] = {}
    for row in rows:
        groups.setdefault((row["order"], row["schwarz"]), []).append(row["predictor"])
    try:
        for (order, variant), predictors in groups.items():
            t0 = time.perf_counter()
            with study.phases("patch_solves"):
                operator = schwarz.SchwarzOperator(system, order, variant, matrix, pinned,
                                                   singular=an["singular"],
                                                   rcond=an["pinv_rcond"])
            setup_s = time.perf_counter() - t0
            fields, runs, history, estimates = {}, {}, {}, {}
            delay = an["refined_delay"]
            for name in study.loadings:
                alpha = dim.loadings[name]
                mean_field = 2 * system.network.area * study.evaluate(
                    {name: None}).energy[name]

                def monitor(k, x, name=name):
                    sigma = evaluate(system, {name: np.array(x)}).sigma[name]
                    return {"stress_based": loading_modulus(dim, name, sigma=sigma)}

                t1 = time.perf_counter()
                load, x0 = schwarz.pinned_start(system, operator, pinned, alpha)
                keywords = dict(rtol=an["refined_rtol"],
                                max_iterations=an["refined_max_iterations"],
                                monitor=monitor if an["refined_history"] else None,
                                start_s=setup_s + time.perf_counter() - t1)
                if variant == "symmetric":
                    run = schwarz.conjugate_gradients(
                        matrix, operator, load, x0, mean_field, delay=delay,
                        target=an["refined_target"], **keywords)
                else:
                    run = schwarz.gmres(matrix, operator, load, x0, mean_field, **keywords)
                load.destroy()
                elapsed = time.perf_counter() - t1
                solving = run.iterates[-1].time_s - setup_s  # the monitor's time apart
                study.phases.add("solves", solving)
                study.phases.add("moduli", max(0.0, elapsed - solving))
                est = (relative_estimates(run, delay, mean_field) if variant == "symmetric"
                       else [None] * len(run.iterates))
                runs[name], estimates[name] = run, est
                history[name] = iterate_records(system, name, run, est, kn)
                fields[name] = run.field.copy()
                remove_mean_translation(fields[name], system.layout, dim.translation)
            response = study.evaluate(fields)
            stem = study.write_fields("refined", {"order": order, "schwarz": variant}, fields)
            flags = [f"loading {name} not converged ({run.reason}) after "
                     f"{len(run.iterates) - 1} iterations: last relative residual "
                     f"{run.iterates[-1].residual:.3g}{last_bound(history[name], name)}; "
                     f"iterate {run.reported} reported" for name, run in runs.items()
                     if not run.converged]
            info = {name: {"reported": run.reported, "reason": run.reason,
                           "iterations": len(run.iterates) - 1,
                           "applications": operator.applications}
                    for name, run in runs.items()}
            diagnostics = {"patches": operator.counts, "stored_doubles": operator.stored_doubles,
                           "timing": {**operator.timing, "setup_s": setup_s}, "runs": info}
            operator.destroy()
            tensor = None if response.tensor is None else response.tensor / kn
            batch = []
            for predictor in predictors:
                m = predicted(response, predictor).scaled(kn)
                reported = {n: estimates[n][r.reported] for n, r in runs.items()}
                extra = {f"estimate_{modulus}": combined_estimate(dim, modulus, reported,
                                                                  predictor)
                         for modulus in ("K", "G")}
                batch.append(study.record(
                    "refined", {"order": order, "schwarz": variant, "predictor": predictor},
                    m, krylov_iterations=max(len(r.iterates) - 1 for r in runs.values()),
                    reported_iteration=max(r.reported for r in runs.values()),
                    relative_residual=max(r.iterates[r.reported].residual
                                          for r in runs.values()),
                    **extra, flags=list(flags), iterates=history, tensor=tensor,
                    anisotropy=response.anisotropy, diagnostics=diagnostics, fields=stem))
            yield batch
    finally:
        matrix.destroy()


def check(src, an):
    """The values of the refined method's keys (the lists only where it is requested)."""
    if "refined" not in an["methods"]:
        return
    for name in ("refined_orders", "refined_variants"):
        if not an[name]:
            raise InputError(src, f"analysis.{name}", "a non-empty list")
    if min(an["refined_orders"]) < 1:
        raise InputError(src, "analysis.refined_orders",
                         f"orders >= 1, got {an['refined_orders']}")
    if not 0 < an["refined_rtol"] < 1:
        raise InputError(src, "analysis.refined_rtol", f"in (0, 1), got {an['refined_rtol']}")
    if not 0 <= an["refined_target"] < 1:
        raise InputError(src, "analysis.refined_target",
                         f"in [0, 1), got {an['refined_target']}")
    if an["refined_max_iterations"] < 0:
        raise InputError(src, "analysis.refined_max_iterations",
                         f">= 0, got {an['refined_max_iterations']}")
    if an["refined_delay"] < 1:
        raise InputError(src, "analysis.refined_delay", f">= 1, got {an['refined_delay']}")


METHOD = register(Method(
    name="refined", doc="the order-m sub-assembly prediction iterated to the exact answer "
    "(Schwarz-preconditioned CG or FGMRES on the global system)",
    compute=compute, check=check,
    keys={
        "refined_orders": Key("list[int]", [2], "refined: orders m of the patches (each >= 1)"),
        "refined_variants": Key("list[str]", ["symmetric"], "refined: 'symmetric' (additive "
                                "Schwarz, CG: monotone energy bounds and an error estimate) "
                                "and/or 'restricted' (the sub-assembly operator, FGMRES; "
                                "iterate 0 is the prediction)", choices=VARIANTS),
        "refined_rtol": Key("float", 1e-10, "refined: stop at this relative residual "
                            "||b - K x|| / ||b|| of the pinned global system"),
        "refined_target": Key("float", 0.0, "refined, symmetric: also stop where the estimated "
                              "relative error of the energy-based moduli is below this (0: "
                              "not asked)"),
        "refined_max_iterations": Key("int", 1000, "refined: at most this many iterations "
                                      "(a row that stops here is flagged)"),
        "refined_delay": Key("int", DEFAULT_DELAY, "refined, symmetric: the delay d of the "
                             "CG error estimate (iterations beyond an iterate it looks at)"),
        "refined_history": Key("bool", True, "refined: the stress-based moduli of every "
                               "iterate too (one moduli evaluation per iteration)"),
    },
    axes=(Axis("order", key="refined_orders", show="m={}", file="m{}"),
          Axis("schwarz", key="refined_variants"),
          Axis("predictor", values=PREDICTORS, show=None, file=None)),
    needs=("system", "matrix", "kernels"), uses=("exact",),
    columns=("krylov_iterations", "reported_iteration", "relative_residual", "estimate_K",
             "estimate_G", "anisotropy"),
    bounds={"energy": Bound("upper", "Eq. 9")},
))

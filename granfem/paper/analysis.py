"""The numbers the paper states, computed from our runs (granfem.paper.collect.Run).

Deviations are relative to the exact value (the global solve, the paper's "DEM"), in per
cent: 100 |M - M_exact| / M_exact, averaged over the kt/kn of a moduli scene (Section 5.2's
"average relative deviation"; the paper does not list its ratios, docs/paper.md).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from granfem.paper.collect import AFFINE, EQ21, EXACT, Run, subassembly

SLOPE_RANGE = (1e-6, 1e-3)   # Fig. 9's small-kt range for the slope of log K against log kt
SMALL_KT = 1e-4              # G/K at kt/kn <= this is the 'constant' small-kt value (Fig. 10)
# Fig. 4: a patch is numerically singular where lambda_min / lambda_max is within ten
# round-offs of zero (the kernel counts lambda_min <= 0 as singular; both are)
SINGULAR_CONDITION = 1.0 / (10.0 * np.finfo(float).eps)


def relative_deviation(run: Run, quantity: str, what: dict, kt_min: float = 0.0) -> np.ndarray:
    """100 |M - M_exact| / M_exact at every kt/kn >= kt_min where both exist."""
    out = []
    for kt in run.ratios(**EXACT):
        exact, value = run.value(quantity, kt, **EXACT), run.value(quantity, kt, **what)
        if kt >= kt_min and exact and value is not None:
            out.append(100.0 * abs(value - exact) / exact)
    return np.array(out)


def deviation_table(run: Run, orders=(2, 3, 4), kt_min: float = 0.0) -> dict:
    """Section 5.2's average relative deviations (stress-based, local) per quantity and m,
    with the uniform strain's (Eq. 21 and the affine field) beside them."""
    table = {}
    for quantity in ("K", "G"):
        row = {}
        for m in orders:
            deviations = relative_deviation(run, quantity, subassembly(m), kt_min)
            if len(deviations):
                row[m] = float(np.mean(deviations))
        row["eq21"] = float(np.mean(relative_deviation(run, quantity, EQ21, kt_min)))
        row["affine"] = float(np.mean(relative_deviation(run, quantity, AFFINE, kt_min)))
        row["max_over_kt"] = {m: float(np.max(relative_deviation(run, quantity,
                                                                 subassembly(m), kt_min)))
                              for m in orders}
        table[quantity] = row
    table["ratios"] = [float(k) for k in run.ratios(**EXACT) if k >= kt_min]
    return table


def energy_bound_violations(run: Run) -> list[dict]:
    """Energy-based predictions below the exact value (the bound of Eq. 9 broken): should be
    none; tolerance 1e-9 relative."""
    bad = []
    for rec in run.select(method="subassembly", predictor="energy"):
        for quantity in ("K", "G"):
            exact = run.value(quantity, rec["kt_over_kn"], **EXACT)
            value = rec.get(quantity)
            if exact is not None and value is not None and value < exact * (1 - 1e-9):
                bad.append({"kt_over_kn": rec["kt_over_kn"], "order": rec["order"],
                            "stiffness": rec["stiffness"], "quantity": quantity,
                            "value": value, "exact": exact})
    return bad


def small_kt_slope(run: Run, quantity: str = "K", kt_range=SLOPE_RANGE) -> float | None:
    """Least-squares slope of log M against log kt/kn over ``kt_range`` (Fig. 9: 1 below the
    isostatic Γ = 4)."""
    kt, values = run.curve(quantity, **EXACT)
    keep = (kt >= kt_range[0] * (1 - 1e-12)) & (kt <= kt_range[1] * (1 + 1e-12)) & (values > 0)
    if keep.sum() < 2:
        return None
    return float(np.polyfit(np.log(kt[keep]), np.log(values[keep]), 1)[0])


def stiffness_ratios(run: Run, quantity: str = "K") -> dict:
    """M(kt/kn = 1) over M at kt = 0 (central forces: the limit kt -> 0 where the network is
    rigid without tangential springs) and over M at the smallest kt > 0 of the run."""
    kt, values = run.curve(quantity, **EXACT)
    one = run.value(quantity, 1.0, **EXACT)
    out = {"at_1": one}
    zero = run.value(quantity, 0.0, **EXACT)
    out["at_0"] = zero
    out["ratio_to_0"] = one / zero if one and zero else None
    positive = kt[kt > 0]
    if len(positive):
        low = float(positive.min())
        value = run.value(quantity, low, **EXACT)
        out.update({"smallest_kt": low, "at_smallest_kt": value,
                    "ratio_to_smallest_kt": one / value if one and value else None})
    return out


def shear_over_bulk(run: Run) -> dict:
    """G/K of the exact moduli against kt/kn (Fig. 10) and its spread at kt/kn <= SMALL_KT
    (the paper: constant for small kt/kn)."""
    kt, k = run.curve("K", **EXACT)
    _, g = run.curve("G", **EXACT)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(k > 0, g / k, np.nan)
    small = (kt > 0) & (kt <= SMALL_KT) & np.isfinite(ratio)
    spread = (float(np.ptp(ratio[small]) / np.mean(ratio[small])) if small.sum() > 1
              else None)
    return {"kt": kt.tolist(), "G_over_K": ratio.tolist(),
            "small_kt_mean": float(np.mean(ratio[small])) if small.any() else None,
            "small_kt_relative_spread": spread}


def orders_curve(run: Run, quantity: str, predictor: str, stiffness: str = "local",
                 kt: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """(m, M) for m = 0 (the affine field over the actual contacts: the uniform strain of
    the contacts themselves) and every sub-assembly order of the run (Figs. 6, 8)."""
    m = [0] + run.orders(stiffness=stiffness)
    values = [run.value(quantity, kt, method="mean_field_exact", predictor=predictor)]
    values += [run.value(quantity, kt, **subassembly(o, predictor, stiffness)) for o in m[1:]]
    return np.array(m), np.array([np.nan if v is None else v for v in values])


def fig6_checks(run: Run, kt: float = 0.5, paper_orders: int = 4) -> dict:
    """Section 5.1 on Fig. 6: the energy-based G above the exact value at every m (Eq. 9, a
    theorem), the stress-based one above it too for m <= ``paper_orders`` (the paper's
    case; it is no bound), and the stress-based one the closer of the two, order by order."""
    exact = run.value("G", kt, **EXACT)
    m, stress = orders_curve(run, "G", "stress", kt=kt)
    _, energy = orders_curve(run, "G", "energy", kt=kt)
    low = (m >= 1) & (m <= paper_orders)
    return {"exact": exact, "orders": m.tolist(), "stress": stress.tolist(),
            "energy": energy.tolist(),
            "energy_above_exact": bool(np.all(energy[1:] > exact)),
            "stress_above_exact_to_m4": bool(np.all(stress[low] > exact)),
            "stress_below_exact_at": [int(o) for o, v in zip(m[1:], stress[1:]) if v < exact],
            "stress_closer": bool(np.all(np.abs(stress[1:] - exact)
                                         <= np.abs(energy[1:] - exact)))}


def pinv_against_filter(pinv: Run, filtered: Run, orders=(1, 2, 3, 4)) -> list[dict]:
    """Section 5.4: the sub-assembly moduli with the pseudo-inverse on the unfiltered network
    against the plain solves on the filtered one, per kt/kn, m and predictor (per cent)."""
    rows = []
    for kt in pinv.ratios(method="subassembly"):
        for m in orders:
            for predictor in ("stress", "energy"):
                row = {"kt_over_kn": float(kt), "order": m, "predictor": predictor}
                for quantity in ("K", "G"):
                    a = pinv.value(quantity, kt, **subassembly(m, predictor))
                    b = filtered.value(quantity, kt, **subassembly(m, predictor))
                    row[f"{quantity}_pinv"], row[f"{quantity}_filter"] = a, b
                    row[f"{quantity}_difference_percent"] = (100.0 * (a - b) / b
                                                             if a is not None and b else None)
                    # each against its own network's exact value: what the method gets wrong
                    ea, eb = pinv.value(quantity, kt, **EXACT), filtered.value(quantity, kt,
                                                                               **EXACT)
                    row[f"{quantity}_error_pinv_percent"] = (100.0 * (a / ea - 1)
                                                             if a is not None and ea else None)
                    row[f"{quantity}_error_filter_percent"] = (100.0 * (b / eb - 1)
                                                               if b is not None and eb else None)
                if row["K_pinv"] is not None and row["K_filter"] is not None:
                    rows.append(row)
    for kt in pinv.ratios(**EXACT):  # the exact moduli of the two networks
        row = {"kt_over_kn": float(kt), "order": "exact", "predictor": "stress"}
        for label, run in (("pinv", pinv), ("filter", filtered)):
            rec = [r for r in run.select(**EXACT) if r["kt_over_kn"] == kt]
            # a mechanism? the exact (generic) count and MUMPS's null pivots, per network
            row[f"floppy_modes_exact_{label}"] = rec[0].get("floppy_modes_exact") if rec else None
            row[f"null_pivots_{label}"] = rec[0].get("floppy_modes") if rec else None
        for quantity in ("K", "G"):
            a, b = pinv.value(quantity, kt, **EXACT), filtered.value(quantity, kt, **EXACT)
            row[f"{quantity}_pinv"], row[f"{quantity}_filter"] = a, b
            row[f"{quantity}_difference_percent"] = (100.0 * (a - b) / b
                                                     if a is not None and b else None)
        if row["K_filter"] is not None:
            rows.append(row)
    return rows


def signed_deviation(run: Run, quantity: str, what: dict) -> tuple[np.ndarray, np.ndarray]:
    """(kt/kn, 100 (M - M_exact) / M_exact) where both exist: Fig. 7's deviation panels
    (negative: the prediction below the exact value, which the stress-based one may be)."""
    kt_out, out = [], []
    for kt in run.ratios(**EXACT):
        exact, value = run.value(quantity, kt, **EXACT), run.value(quantity, kt, **what)
        if exact and value is not None:
            kt_out.append(float(kt))
            out.append(100.0 * (value - exact) / exact)
    return np.array(kt_out), np.array(out)


def below_exact(run: Run, orders=(1, 2, 3, 4), predictor: str = "stress") -> list[dict]:
    """Every sub-assembly prediction of the run below the exact value (Section 5.2: the
    stress-based one 'may drop below the true DEM-value'), with its deviation in per cent."""
    rows = []
    for m in orders:
        for quantity in ("K", "G"):
            kt, dev = signed_deviation(run, quantity, subassembly(m, predictor))
            rows += [{"kt_over_kn": float(k), "order": m, "quantity": quantity,
                      "deviation_percent": float(d)} for k, d in zip(kt, dev) if d < 0]
    return sorted(rows, key=lambda r: (r["quantity"], r["order"], r["kt_over_kn"]))


def conditioning(run: Run, kt: float) -> dict:
    """Fig. 4: per order m, the condition numbers lambda_max / lambda_min of the run's patch
    matrices (Eq. 16's left-hand side; the records' ``diagnostics.condition``, written with
    ``analysis.diagnostics``): quantiles, the log10 histogram, the singular count (lambda_min
    <= 0 in double precision) and the worst patch. Empty without diagnostics."""
    out = {}
    for rec in run.select(method="subassembly", predictor="stress", stiffness="local"):
        cond = (rec.get("diagnostics") or {}).get("condition")
        if cond is None or not np.isclose(rec["kt_over_kn"], kt, rtol=1e-12, atol=0.0):
            continue
        out[int(rec["order"])] = {"quantiles": cond["quantiles"],
                                  "count_above_1e8": cond["count_above_1e8"],
                                  "count_singular": cond["count_singular"],
                                  "histogram": cond["log10_histogram"],
                                  "patches": sum(cond["log10_histogram"]["counts"])
                                  + cond["count_singular"],
                                  "worst": rec["diagnostics"].get("worst")}
    return dict(sorted(out.items()))


def worst_patch(run: Run, order: int, kt: float) -> dict | None:
    """The worst patch of ``order`` at ``kt`` (``diagnostics.worst``: its centre node) rebuilt
    from the scene's network: its inner and outer particles, unwrapped around the centre,
    and the eigenvector of the smallest eigenvalue of its matrix (K restricted to the inner
    DOFs, Eq. 16), cf. the paper's Fig. 4; ``condition`` recomputed (it must equal the
    record's), the mode's rotation share (R-bar^2 w^2 of |v|^2) and the share of its energy
    v^T K v in the normal springs."""
    worst = conditioning(run, kt).get(order, {}).get("worst")
    if worst is None:
        return None
    return {**_rebuilt_patch(run.scene, order, kt, int(worst["node"])),
            "recorded_condition": float(worst["condition"])}


@lru_cache(maxsize=8)
def _rebuilt_patch(paper_scene, order: int, kt: float, centre: int) -> dict:
    """worst_patch's geometry and mode (cached: Fig. 4 and the summary both ask)."""
    from mpi4py import MPI

    from granfem.model.neighbourhood import hop_sets
    from granfem.paper.packings import network as network_of
    from granfem.solvers.assembly import Assembly, ContactLaw

    scene = paper_scene.load()
    nw = network_of(str(paper_scene.packing_file), bool(scene["packing"]["filter"]))
    law = ContactLaw(kn=scene["contact"]["kn"], kt=kt * scene["contact"]["kn"],
                     lever_arm=scene["contact"]["lever_arm"])
    system = Assembly(nw, law, MPI.COMM_SELF)  # K's rows, no PETSc
    d = system.layout.d
    u, w = system.dim.translation, system.dim.rotation
    indptr, indices = nw.node_graph
    inner = np.sort(hop_sets(indptr, indices, [centre], order).members(0))
    rows, _ = system.rows_and_loads(inner, [])
    dofs = (inner[:, None] * d + np.arange(d)).ravel()
    a = rows[:, dofs].toarray()
    lam, vec = np.linalg.eigh(0.5 * (a + a.T))
    mode = vec[:, 0].reshape(-1, d)
    # the patch's contacts (inner to inner or outer) and its outer ring
    tail, head = nw.contacts.T
    inside = np.zeros(nw.n_nodes, dtype=bool)
    inside[inner] = True
    touching = np.flatnonzero(inside[tail] | inside[head])
    nodes = np.unique(nw.contacts[touching])
    # positions unwrapped from the centre along the contacts' branch vectors (periodic box)
    pos = {centre: nw.position[centre]}
    frontier = [centre]
    while frontier:
        nxt = []
        for c in touching[np.isin(tail[touching], frontier) | np.isin(head[touching], frontier)]:
            p, q = nw.contacts[c]
            if p in pos and q not in pos:
                pos[q] = pos[p] + nw.branch[c]
                nxt.append(q)
            elif q in pos and p not in pos:
                pos[p] = pos[q] - nw.branch[c]
                nxt.append(p)
        frontier = nxt
    # the mode's energy in the normal and tangential springs of the patch's contacts
    field = np.zeros((nw.n_nodes, d))
    field[inner] = mode
    b = system.kinematics(touching)  # (c, springs, 2d)
    rel = np.einsum("csk,ck->cs", b, np.concatenate([field[tail[touching]],
                                                     field[head[touching]]], axis=1))
    energy = system.springs[None, :] * rel**2
    rbar = nw.mean_radius
    rot = float(np.sum((rbar * mode[:, w]) ** 2))
    return {"order": order, "kt_over_kn": kt, "centre": centre, "N": len(inner),
            "inner": inner, "nodes": nodes, "contacts": nw.contacts[touching],
            "position": {int(k): v for k, v in pos.items()}, "radius": nw.radius,
            "displacement": mode[:, u], "rotation": mode[:, w],
            "lambda_min": float(lam[0]), "lambda_max": float(lam[-1]),
            "condition": float(lam[-1] / lam[0]) if lam[0] > 0 else float("inf"),
            "singular": not lam[0] * SINGULAR_CONDITION > lam[-1],
            "rotation_share": rot / float(np.sum(mode[:, u] ** 2) + rot),
            # of a (numerically) null mode the energy is round-off: no share then
            "normal_energy_share": float(energy[:, 0].sum() / energy.sum())
            if energy.sum() > 0 and lam[0] * SINGULAR_CONDITION > lam[-1] else None}

"""What a sub-assembly prediction says about itself (plain numpy + mpi4py; no PETSc).

Every function is collective over ``system.comm`` and returns JSON-serialisable values,
identical on every rank:

- :func:`counts` (always; cheap): ``N_avg`` (Fig. 5) and ``N`` / ``N_outer`` min/mean/max
  over all particles, ``union_nodes_per_rank``, and ``patches``: how many were solved by
  Cholesky, by the pseudo-inverse (``pinv``), fell back to it (``fallback_pinv``: not
  positive definite under ``"filter"``), were ``floating`` (no outer particle), and the
  number of eigenvalues discarded;
- :func:`fluctuation_shares` (always): rms |u*|, R-bar rms |w*|, the translation and
  rotation shares of rms^2(u*) + R-bar^2 rms^2(w*), and the mean translation;
- :func:`deviations` (with the exact field): relative rms, mean and max over the particles
  of |u* - <u*> - u| (the mean translation <u*> removed: it is immaterial) and of |w* - w|,
  and the point fields ``deviation_u_<L>``, ``deviation_w_<L>``;
- :func:`conditioning` (``diagnostics``; one eigenvalue pass over every patch): quantiles, a
  log10 histogram and the count above 1e8 of lambda_max/lambda_min of the held patches
  (floating ones are singular by construction and left out), ``worst`` the worst patch
  (centre node, N, lambdas), and the point fields ``condition`` and ``worst_mode`` (the
  eigenvector of the smallest eigenvalue of the worst patch on its inner nodes, cf. Fig. 4
  right).
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

from granfem.solvers.patches import PatchMode, PatchStatus, patch_matrix, solve_patches
from granfem.solvers.threads import blas_threads

ILL_CONDITIONED = 1e8


def stats(comm, values: np.ndarray) -> dict:
    """min / mean / max over all ranks of a per-node quantity."""
    values = np.asarray(values, dtype=float)
    n = comm.allreduce(len(values), op=MPI.SUM)
    total = comm.allreduce(float(values.sum()), op=MPI.SUM)
    lo = comm.allreduce(float(values.min()) if len(values) else np.inf, op=MPI.MIN)
    hi = comm.allreduce(float(values.max()) if len(values) else -np.inf, op=MPI.MAX)
    return {"min": lo, "mean": total / max(n, 1), "max": hi}


def _gathered_quantiles(comm, values: np.ndarray, qs) -> list:
    allv = np.concatenate(comm.allgather(np.asarray(values, dtype=float)))
    finite = allv[np.isfinite(allv)]
    if len(finite) == 0:
        return [float("nan")] * len(qs)
    return [float(x) for x in np.quantile(finite, qs)]


def counts(system, order, sets, status, discarded, loadings, stiffness, singular, rcond):
    """Patch sizes and how the patches were solved; returns (diagnostics, point data)."""
    comm = system.comm
    n_inner = sets.hops.n_inner

    def total(mask) -> int:
        return comm.allreduce(int(np.sum(mask)), op=MPI.SUM)

    diag = {"order": order, "stiffness": stiffness, "singular": singular, "rcond": float(rcond),
            "dofs_per_node": system.layout.d, "loadings": list(loadings),
            "ranks": comm.Get_size(), "N_avg": stats(comm, n_inner)["mean"],
            "N": stats(comm, n_inner), "N_outer": stats(comm, sets.hops.n_outer),
            "union_nodes_per_rank": comm.allgather(int(len(sets.union))),
            "patches": {"cholesky": total(status == PatchStatus.CHOLESKY),
                        "pinv": total(status == PatchStatus.PINV),
                        "fallback_pinv": total(status == PatchStatus.FALLBACK),
                        "floating": total(status == PatchStatus.FLOATING),
                        "discarded_modes": comm.allreduce(int(discarded.sum()), op=MPI.SUM)}}
    return diag, {"N_inner": n_inner.astype(float)}


def fluctuation_shares(system, out: np.ndarray, loadings) -> dict:
    """Translation and rotation shares of the fluctuation, per loading."""
    comm, lay = system.comm, system.layout
    u, w = system.dim.translation, system.dim.rotation
    rbar = system.network.mean_radius
    n = max(lay.n_nodes, 1)
    share = {}
    for k, name in enumerate(loadings):
        u2 = comm.allreduce(float(np.sum(out[:, k, u] ** 2)), op=MPI.SUM) / n
        w2 = comm.allreduce(float(np.sum(out[:, k, w] ** 2)), op=MPI.SUM) / n
        mean_u = comm.allreduce(out[:, k, u].sum(axis=0), op=MPI.SUM) / n
        tot = u2 + rbar**2 * w2
        share[name] = {"rms_u": float(np.sqrt(u2)), "rms_w_times_Rbar": float(rbar * np.sqrt(w2)),
                       "translation_share": float(u2 / tot) if tot > 0 else float("nan"),
                       "rotation_share": float(rbar**2 * w2 / tot) if tot > 0 else float("nan"),
                       "mean_u": [float(x) for x in mean_u]}
    return share


def deviations(system, out, loadings, exact: dict, share: dict, point_data: dict) -> dict:
    """Deviation of the predicted fluctuations from the exact ones, per loading."""
    comm, d = system.comm, system.layout.d
    u, w = system.dim.translation, system.dim.rotation
    rotations = d > system.dim.translations
    dev = {}
    for k, name in enumerate(loadings):
        if name not in exact:
            continue
        ref = np.asarray(exact[name]).reshape(-1, d)
        du = out[:, k, u] - np.array(share[name]["mean_u"]) - ref[:, u]
        eu = np.hypot.reduce(np.abs(du), axis=1)  # |du|
        point_data[f"deviation_u_{name}"] = eu
        sums = [np.sum(eu**2), np.sum(ref[:, u] ** 2)]
        if rotations:
            ew = np.hypot.reduce(np.abs(out[:, k, w] - ref[:, w]), axis=1)
            point_data[f"deviation_w_{name}"] = ew
            sums += [np.sum(ew**2), np.sum(ref[:, w] ** 2)]
        sums = comm.allreduce(np.array(sums, dtype=float), op=MPI.SUM)
        entry = {"relative_rms_u": float(np.sqrt(sums[0] / sums[1])) if sums[1] > 0 else 0.0,
                 "max_u": stats(comm, eu)["max"], "mean_u": stats(comm, eu)["mean"]}
        if rotations:
            entry.update({"relative_rms_w": float(np.sqrt(sums[2] / sums[3]))
                          if sums[3] > 0 else 0.0,
                          "max_w": stats(comm, ew)["max"], "mean_w": stats(comm, ew)["mean"]})
        dev[name] = entry
    return dev


def conditioning(system, sets, part, mode, lam_max, lam_min, diag: dict, point_data: dict):
    """Condition numbers of every held patch and the worst one's smallest eigenmode."""
    comm, lay, d = system.comm, system.layout, system.layout.d
    hs = sets.hops
    n_patch = len(hs.sources)
    if mode != PatchMode.PINV:  # the pseudo-inverse pass already has the eigenvalues
        unused = np.zeros((n_patch, part.rhs.shape[0], d))
        with blas_threads(1):
            solve_patches(hs.ptr, sets.local_nodes, hs.hops, hs.n_outer, d, *part.csr, part.rhs,
                          int(PatchMode.EIGENVALUES), 1.0, unused,
                          np.zeros(n_patch, dtype=np.int64), np.zeros(n_patch, dtype=np.int64),
                          lam_max, lam_min, 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(lam_min > 0.0, lam_max / lam_min, np.inf)
    floating = hs.n_outer == 0
    held = cond[~floating]
    point_data["condition"] = cond
    quant = _gathered_quantiles(comm, held, [0.0, 0.5, 0.9, 0.99, 1.0])
    edges = np.arange(0, 21)
    hist = np.histogram(np.log10(np.clip(held[np.isfinite(held)], 1.0, 1e20)), bins=edges)[0]
    diag["condition"] = {
        "quantiles": dict(zip(["min", "median", "p90", "p99", "max"], quant)),
        "count_above_1e8": comm.allreduce(int(np.sum(held > ILL_CONDITIONED)), op=MPI.SUM),
        "count_singular": comm.allreduce(int(np.sum(~np.isfinite(held))), op=MPI.SUM),
        "log10_histogram": {"edges": edges.tolist(),
                            "counts": [int(c) for c in comm.allreduce(hist, op=MPI.SUM)]},
        "floating_patches_excluded": comm.allreduce(int(floating.sum()), op=MPI.SUM)}
    # the worst held patch: its smallest eigenmode, as a point field
    key = np.where(np.isfinite(held), held, 1e300)
    local_best = (float(key.max()) if len(key) else -1.0, comm.Get_rank())
    worst_value, worst_rank = comm.allreduce(local_best, op=MPI.MAXLOC)
    payload = None
    if comm.Get_rank() == worst_rank and worst_value >= 0.0:
        i = int(np.flatnonzero(~floating)[np.argmax(key)])
        a = patch_matrix(hs.ptr, sets.local_nodes, d, *part.csr, len(sets.union), i)
        w, v = np.linalg.eigh(a)
        members = hs.members(i)
        payload = {"node": int(hs.sources[i]), "N": int(len(members)),
                   "condition": float(cond[i]), "lambda_min": float(w[0]),
                   "lambda_max": float(w[-1]), "members": members,
                   "mode": v[:, 0].reshape(-1, d)[::-1]}  # reverse BFS order
    payload = comm.bcast(payload, root=worst_rank) if worst_value >= 0.0 else None
    mode_field = np.zeros((n_patch, d))
    if payload is not None:
        mine = lay.owns(payload["members"])
        mode_field[payload["members"][mine] - lay.node_start] = payload["mode"][mine]
        diag["worst"] = {k: payload[k] for k in ("node", "N", "condition", "lambda_min",
                                                 "lambda_max")}
    point_data["worst_mode"] = mode_field

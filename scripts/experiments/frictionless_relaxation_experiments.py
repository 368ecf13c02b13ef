#!/usr/bin/env python
"""Experiments (not tests): two routes to a faster frictionless relaxation than FIRE, both
rejected; docs/packings.md ("Faster frictionless generation") reports the results.

    export NUMBA_NUM_THREADS=1
    .venv/bin/python scripts/experiments/frictionless_relaxation_experiments.py newton-check
    .venv/bin/python scripts/experiments/frictionless_relaxation_experiments.py newton --n 8000 \
        --start 1e-4
    .venv/bin/python scripts/experiments/frictionless_relaxation_experiments.py box-fire --n 8000

``newton-check``: the Hessian of the normal springs against finite differences, and Newton's
convergence from the shipped 2,000-disk G408 packing perturbed by 1e-6.
``newton``: the G408 protocol, with every relaxation of the pressure search run by FIRE down
to the residual ``--start`` and then by Newton's method (the rattlers of the k-core, k = 3,
held fixed in the Newton step and pushed out of their overlaps; a line search on |F|^2); a
failed Newton falls back to FIRE.
``box-fire``: the G408 compression, then one FIRE relaxation under a pressure servo on each
axis (the box as a degree of freedom) until Section 4's residual is 1e-6 within 2 % of the
target pressure.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.linalg as spla  # noqa: E402

from granfem.dimension import dimension  # noqa: E402
from granfem.generator import search  # noqa: E402
from granfem.generator.dem import DEM  # noqa: E402
from granfem.generator.gas import initial_gas  # noqa: E402
from granfem.generator.params import resolve_params  # noqa: E402
from granfem.generator.protocol import make_dem  # noqa: E402
from granfem.generator.stages import compress, to_packing  # noqa: E402
from granfem.model.prestress import frame_matrix  # noqa: E402
from granfem.packing.io import read_packing  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def contacts_now(dem):
    """(p, q, l, |l|, overlap) of the current contacts (:meth:`DEM.contacts`)."""
    contacts, shift, fn, _ = dem.contacts()
    p, q = contacts[:, 0], contacts[:, 1]
    l = dem.x[q] + shift * dem.box - dem.x[p]
    return p, q, l, np.linalg.norm(l, axis=1), fn / dem.kn


def backbone(n, p, q, k=3):
    """The k-core of the contact graph: the disks that are not rattlers (k = 3 in 2D)."""
    keep = np.ones(n, bool)
    while True:
        on = keep[p] & keep[q]
        count = np.bincount(p[on], minlength=n) + np.bincount(q[on], minlength=n)
        drop = keep & (count < k)
        if not drop.any():
            return keep
        keep &= ~drop


def hessian(dem, keep, shift=1e-10):
    """d2E/dx2 of E = sum kn delta^2 / 2 over the disks ``keep`` (the others fixed): per contact
    K = kn n n^T + [n t] S_g [n t]^T on (x_p, x_q) as [[K, -K], [-K, K]], with S_g the
    model's geometric stiffness (:func:`granfem.model.prestress.frame_matrix`, ft = 0:
    -fn / |l| t t^T)."""
    p, q, l, _, delta = contacts_now(dem)
    n, t, d = dimension(2).contact_frames(l)
    frame = np.stack([n, t], axis=2)  # columns n, t
    s_g = frame_matrix(dem.kn * delta, np.zeros_like(delta), d)
    K = (dem.kn * n[:, :, None] * n[:, None, :]
         + np.einsum("mij,mjk,mlk->mil", frame, s_g, frame))
    idx = -np.ones(len(dem.r), int)
    idx[keep] = np.arange(keep.sum())
    m = int(keep.sum())
    a = np.arange(2)
    rows, cols, vals = [], [], []
    for u, v, sign in ((p, p, 1.0), (q, q, 1.0), (p, q, -1.0), (q, p, -1.0)):
        both = keep[u] & keep[v]
        cnt = int(both.sum())
        rows.append(np.broadcast_to(2 * idx[u[both]][:, None, None] + a[None, :, None],
                                    (cnt, 2, 2)).ravel())
        cols.append(np.broadcast_to(2 * idx[v[both]][:, None, None] + a[None, None, :],
                                    (cnt, 2, 2)).ravel())
        vals.append((sign * K[both]).ravel())
    H = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(2 * m, 2 * m)).tocsc()
    return H + shift * sp.identity(2 * m, format="csc")


def newton(dem, tol, max_iter=30, verbose=True):
    """Newton's method on the energy at fixed box; True when Section 4's residual <= tol."""
    dem.v[:] = 0.0
    dem.update_forces()
    n = len(dem.r)
    cap = 0.2 * dem.skin
    for it in range(max_iter):
        res = max(dem.residual())
        f2 = float(np.sum(dem.F ** 2))
        if verbose:
            print(f"  newton {it}: residual {res:.2e} |F|^2 {f2:.3e}", flush=True)
        if res <= tol:
            return True
        p, q, *_ = contacts_now(dem)
        keep = backbone(n, p, q)
        dx = np.zeros((n, 2))
        dx[keep] = spla.splu(hessian(dem, keep)).solve(dem.F[keep].ravel()).reshape(-1, 2)
        count = np.bincount(p, minlength=n) + np.bincount(q, minlength=n)
        rattlers = ~keep  # pushed out of their overlaps, F / (kn x their contacts)
        dx[rattlers] = dem.F[rattlers] / (dem.kn * np.maximum(count[rattlers], 1))[:, None]
        step = float(np.sqrt(np.max(np.sum(dx ** 2, axis=1))))
        alpha = min(1.0, cap / step) if step > 0 else 1.0
        x0 = dem.x.copy()
        for _ in range(12):
            dem.x[:] = np.mod(x0 + alpha * dx, dem.box)
            dem._rebuild()
            dem.update_forces()
            if float(np.sum(dem.F ** 2)) < (1 - 1e-4 * alpha) * f2:
                break
            alpha *= 0.5
        else:
            if verbose:
                print(f"  newton {it}: no descent along the step ({step:.2e}) down to alpha "
                      f"{alpha:.1e}", flush=True)
            dem.x[:] = x0
            dem._rebuild()
            dem.update_forces()
            return False
        if verbose:
            print(f"     step {step:.2e}, alpha {alpha:.3g}, backbone {keep.sum()}", flush=True)
    return max(dem.residual()) <= tol


def newton_check():
    pk = read_packing(ROOT / "inputs/packing_G408_N2000.h5")
    dem = DEM(pk.x, pk.r, pk.box, kn=1.0, kt=0.0, mu=0.0, skin=0.25)
    dem.update_forces()
    rng = np.random.default_rng(0)
    keep = np.ones(len(dem.r), bool)
    H = hessian(dem, keep, shift=0.0)
    F0, x0 = dem.F.copy(), dem.x.copy()
    u = rng.standard_normal(dem.x.shape)
    for eps in (1e-7, 1e-8):
        dem.x[:] = x0 + eps * u
        dem.update_forces()
        pred = -(H @ u.ravel()) * eps
        err = np.linalg.norm((dem.F - F0).ravel() - pred) / np.linalg.norm(pred)
        print(f"finite differences, eps {eps:g}: relative error {err:.1e}")
    dem.x[:] = x0 + 1e-6 * u
    dem._rebuild()
    print("Newton from the file perturbed by 1e-6:", newton(dem, 1e-10, max_iter=8))


def newton_protocol(n, start):
    p = resolve_params({"preset": "G408", "n": n, "seed": 1})
    dem = make_dem(p, *initial_gas(p))
    t0 = time.perf_counter()
    compress(dem, p, lambda *a, **k: None)
    fire_relax = search.relax

    def relax(dem, p, progress, label="", tol=None, from_above=False):
        tol = p["tol"] if tol is None else tol
        s0 = dem.steps
        fire_relax(dem, p, progress, label, tol=max(tol, start), from_above=from_above)
        if dem.stop_reason != "converged" or tol >= start:
            return dem.steps - s0
        ok = newton(dem, tol)
        print(f"relax{label}: FIRE {dem.steps - s0} steps to {start:g}, Newton "
              f"{'converged' if ok else 'failed'}", flush=True)
        dem.stop_reason = "converged" if ok else "steps"
        if not ok:
            fire_relax(dem, p, progress, label, tol=tol, from_above=from_above)
        return dem.steps - s0

    search.relax = relax
    ok = search.PressureSearch(dem, p, lambda *a, **k: None).run()
    a = to_packing(dem, p).attrs
    print(f"done: static {ok}, {dem.steps} steps, {time.perf_counter() - t0:.1f} s, Gamma "
          f"{a['stat_coordination']:.3f}, eta {a['stat_packing_fraction']:.4f}")


def box_fire(n, gain=1e-3, edot_max=1e-3):
    p = resolve_params({"preset": "G408", "n": n, "seed": 1})
    dem = make_dem(p, *initial_gas(p))
    t0 = time.perf_counter()
    compress(dem, p, lambda *a, **k: None)
    dem.set_masses(uniform=True)
    dem.at_rest()
    s0 = dem.steps
    for _ in range(200):
        _, ok = dem.run(5000, damping="fire", servo="pressure", p_target=p["pressure"],
                        servo_gain=gain, edot_max=edot_max,
                        fire_dt_max=p["fire_dt_max"] * dem.dt0, check_every=50,
                        stop_ratio=p["tol"], stop_p_tol=0.02)
        print(f"  {dem.steps - s0} steps: eta {dem.packing_fraction():.5f} P "
              f"{dem.pressure:.4e} residual {max(dem.residual()):.2e}", flush=True)
        if ok:
            break
    a = to_packing(dem, p).attrs
    print(f"done: static {ok}, relaxation {dem.steps - s0} steps, {time.perf_counter() - t0:.1f}"
          f" s, Gamma {a['stat_coordination']:.3f}, eta {a['stat_packing_fraction']:.4f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("experiment", choices=["newton-check", "newton", "box-fire"])
    ap.add_argument("--n", type=int, default=8000)
    ap.add_argument("--start", type=float, default=1e-4)
    a = ap.parse_args(argv)
    if a.experiment == "newton-check":
        newton_check()
    elif a.experiment == "newton":
        newton_protocol(a.n, a.start)
    else:
        box_fire(a.n)
    return 0


if __name__ == "__main__":
    sys.exit(main())

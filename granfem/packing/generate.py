"""Generate the paper's packings (Section 4) with granfem's own DEM (:mod:`granfem.packing.dem`).

Protocol (both kinds), in units of the mean diameter (1), kn (1) and density (1):

1. *Gas*: N disks with lognormal radii (std/mean ``cv``) placed by random sequential addition
   in a square periodic box at packing fraction ``eta0`` (a dilute gas), at rest.
2. *Fast compression*: both axes shrink at the rate ``edot`` (local damping ``alpha``) until
   the dynamic pressure reaches the target ``pressure``; friction ``mu`` (with kt = kt_ratio kn)
   acts throughout for the frictional protocol, kt = 0 for the frictionless one. A large mu
   and a fast compression freeze a loose network (Gamma ~ 3.5); frictionless disks go on to
   Gamma ~ 4 and above, set by the pressure.
3. *Static equilibrium at the target pressure*: relaxation at fixed box (FIRE with uniform
   masses) until max |resultant force| / mean normal force <= ``tol`` (and the same for the
   moments divided by the radius); if the relaxed pressure misses the target by more than
   ``p_tol``, the box is rescaled affinely and relaxed again: while unjammed, compressions in
   growing steps; frictional, then bracketing and regula falsi on the packing fraction,
   always compressing from the densest relaxed state below the target (friction makes the
   state path-dependent); frictionless, once a state is jammed, steps along its jammed
   branch P(eta) from that state (the slope: the affine bound, then secants), rather than
   interpolating towards an unjammed state and landing near the jamming point, where FIRE
   is slowest. The first jammed state itself is kept away from the jamming point: if its
   relaxation is still going after ``jam_check_steps`` with the pressure below
   ``jam_overshoot`` x target, the box is compressed by ``jam_bump`` more, so that the target
   is approached from above (a decompressed static state relaxes fast at the target; one
   relaxed just above jamming took 264,600 FIRE steps at 50,000 disks). Stopping is decided
   on the unbalanced force, never on the pressure alone, so the state is static.

Contacts are never deleted: the file holds every geometric contact (overlap > 0) of the final
state with its forces ``fn`` (> 0, repulsive) and ``ft`` (tangential component of the force
on p along t = (-n_2, n_1)), and ``filter_keep`` (M,) bool, the Section 4 filter's mask
(informative: the model applies the filter itself). Statistics (after rattler removal and the Section 4 filtering of
:func:`granfem.packing.filtering.filter_contacts`) are stored as attributes.

Command line: ``python -m granfem.packing.generate --preset G353 --n 2000 -o out.h5``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from numba import njit

from granfem.packing.dem import DEM
from granfem.packing.filtering import filter_contacts
from granfem.packing.io import Packing, read_packing, write_packing

# Presets: the paper's three assemblies (pressures calibrated on 2,000-disk runs, see README).
PRESETS = {
    "G353": {"protocol": "frictional", "pressure": 3e-4, "mu": 0.2, "kt_ratio": 0.5,
             "edot": 1e-3},
    "G408": {"protocol": "frictionless", "pressure": 3e-4, "mu": 0.0, "kt_ratio": 0.0,
             "edot": 2e-4},
    "G429": {"protocol": "frictionless", "pressure": 3.6e-3, "mu": 0.0, "kt_ratio": 0.0,
             "edot": 2e-4},
}

DEFAULTS = {
    "n": 2000, "psd": "lognormal", "cv": 0.25, "mean_diameter": 1.0, "seed": 1, "protocol": "frictionless",
    "pressure": 1e-4, "mu": 0.0, "kt_ratio": 0.0, "kn": 1.0, "edot": 1e-3, "eta0": 0.4,
    "alpha": 0.7, "tol": 1e-6, "p_tol": 0.05, "dt_frac": 0.15, "fire_dt_max": 3.0,
    "max_relax_steps": 400000, "max_iterations": 40, "coarse_tol": 1e-3,
    "jam_check_steps": 10000, "jam_overshoot": 3.0, "jam_bump": 0.01,
}


def resolve_params(params: dict | None = None) -> dict:
    """Defaults, then the preset named by ``params['preset']`` (if any), then ``params``."""
    params = dict(params or {})
    out = dict(DEFAULTS)
    preset = params.get("preset")
    if preset is not None:
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; known: {sorted(PRESETS)}")
        out.update(PRESETS[preset])
    unknown = set(params) - set(DEFAULTS) - {"preset"}
    if unknown:
        raise ValueError(f"unknown generation parameters {sorted(unknown)}; known: "
                         f"{sorted(DEFAULTS)} and 'preset'")
    out.update(params)
    if out["protocol"] not in ("frictionless", "frictional"):
        raise ValueError(f"protocol must be 'frictionless' or 'frictional', got {out['protocol']!r}")
    if out["psd"] not in PSDS:
        raise ValueError(f"psd must be one of {PSDS}, got {out['psd']!r}")
    if not 0 <= float(out["cv"]) < 0.5:
        raise ValueError(f"cv (std/mean of the diameters) must be in [0, 0.5), got {out['cv']}")
    if out["protocol"] == "frictionless":
        out["mu"], out["kt_ratio"] = 0.0, 0.0
    out["n"] = int(out["n"])
    out["seed"] = int(out["seed"])
    return out


# ---------------------------------------------------------------------------------------------
# Initial gas
# ---------------------------------------------------------------------------------------------


PSDS = ("lognormal", "uniform")


def radii(n, psd="lognormal", mean_diameter=1.0, cv=0.25, seed=0):
    """N radii: ``psd`` 'lognormal' or 'uniform' diameters with mean ``mean_diameter`` and
    std/mean ``cv`` (cv = 0: all equal)."""
    if psd == "uniform":
        half = math.sqrt(3.0) * cv * mean_diameter
        rng = np.random.default_rng(seed)
        return 0.5 * rng.uniform(mean_diameter - half, mean_diameter + half, n)
    return lognormal_radii(n, mean_diameter, cv, seed)


def lognormal_radii(n, mean_diameter=1.0, cv=0.25, seed=0):
    """N radii from a lognormal law with std/mean = cv and mean diameter ``mean_diameter``."""
    s = math.sqrt(math.log1p(cv * cv))
    rng = np.random.default_rng(seed)
    return rng.lognormal(math.log(0.5 * mean_diameter) - 0.5 * s * s, s, n)


@njit(cache=True)
def _rsa(r, L, seed):
    """Random sequential addition of disks (in the given order) in a periodic square L x L."""
    np.random.seed(seed)
    n = len(r)
    x = np.zeros((n, 2))
    cs = 2.0 * r.max()
    nc = max(1, int(L / cs))
    cs = L / nc
    head = -np.ones(nc * nc, np.int64)
    nxt = -np.ones(n, np.int64)
    for i in range(n):
        px = 0.0
        py = 0.0
        cx = 0
        cy = 0
        placed = False
        for _ in range(1000000):
            px = np.random.random() * L
            py = np.random.random() * L
            cx = int(px / cs) % nc
            cy = int(py / cs) % nc
            ok = True
            for ox in range(-1, 2):
                for oy in range(-1, 2):
                    j = head[(cx + ox) % nc + nc * ((cy + oy) % nc)]
                    while j >= 0 and ok:
                        dx = x[j, 0] - px
                        dy = x[j, 1] - py
                        dx -= L * np.rint(dx / L)
                        dy -= L * np.rint(dy / L)
                        if dx * dx + dy * dy < (r[i] + r[j]) ** 2:
                            ok = False
                        j = nxt[j]
            if ok:
                placed = True
                break
        if not placed:
            return x, i
        x[i, 0] = px
        x[i, 1] = py
        c = cx + nc * cy
        nxt[i] = head[c]
        head[c] = i
    return x, n


def initial_gas(p: dict):
    """(x, r, box) of the dilute gas: RSA at packing fraction eta0 (larger disks placed first),
    disks then numbered along rows of the box."""
    r = radii(p["n"], p["psd"], p["mean_diameter"], p["cv"], p["seed"])
    order = np.argsort(-r, kind="stable")
    L = math.sqrt(np.pi * np.sum(r ** 2) / p["eta0"])
    x_sorted, placed = _rsa(np.ascontiguousarray(r[order]), L, p["seed"])
    if placed < len(r):
        raise RuntimeError(f"random sequential addition placed only {placed} of {len(r)} disks "
                           f"at eta0 = {p['eta0']}; use a smaller eta0")
    # number the disks along rows of cells (2 mean diameters high, boustrophedon) so that
    # neighbours are close in memory: the force loop then runs from cache
    h = 2.0 * p["mean_diameter"]
    row = np.floor(x_sorted[:, 1] / h).astype(np.int64)
    col = np.where(row % 2 == 0, x_sorted[:, 0], L - x_sorted[:, 0])
    spatial = np.lexsort((col, row))
    return x_sorted[spatial].copy(), np.ascontiguousarray(r[order][spatial]), np.array([L, L])


# ---------------------------------------------------------------------------------------------
# Progress and checkpoints
# ---------------------------------------------------------------------------------------------


class Progress:
    """One status line at intervals (a rewritten line on a terminal)."""

    def __init__(self, enabled=True, every=5.0, stream=None):
        self.enabled = enabled
        self.every = every
        self.stream = stream or sys.stderr
        self.t0 = time.time()
        self.last = -np.inf
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def __call__(self, text, force=False):
        if not self.enabled:
            return
        now = time.time()
        if force or now - self.last >= self.every:
            self.last = now
            line = f"[generate {now - self.t0:7.1f}s] {text}"
            if self.tty:
                self.stream.write("\r" + line[:150].ljust(150))
                if force:
                    self.stream.write("\n")
            else:
                self.stream.write(line + "\n")
            self.stream.flush()


STATE_FIELDS = ("x", "v", "w", "box", "pi", "pj", "ut")


def _snapshot(dem: DEM) -> dict:
    return {k: getattr(dem, k).copy() for k in STATE_FIELDS}


def _restore(dem: DEM, snap: dict):
    for k in STATE_FIELDS:
        setattr(dem, k, snap[k].copy())
    dem._rebuild()  # the saved list may be older than the saved positions: rebuild it
    dem.update_forces()


def _save_checkpoint(path: Path, params: dict, stage: str, dem: DEM, extra: dict):
    """Atomic checkpoint (npz): the DEM state, the driver's saved states and its stage."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"dem_{k}": v for k, v in _snapshot(dem).items()}
    meta = {"params": params, "stage": stage, "steps": dem.steps, "info": {}}
    for name, item in extra.items():
        if isinstance(item, dict) and "snap" in item:
            for k, v in item["snap"].items():
                arrays[f"{name}_{k}"] = v
            meta["info"][name] = {k: v for k, v in item.items() if k != "snap"}
        else:
            meta["info"][name] = item
    arrays["meta_json"] = np.array(json.dumps(meta))
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp.npz")
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _load_checkpoint(path: Path):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("meta_json")))
    snaps = {}
    for key, v in arrays.items():
        name, field = key.split("_", 1)
        snaps.setdefault(name, {})[field] = v
    return meta, snaps


# ---------------------------------------------------------------------------------------------
# The protocol
# ---------------------------------------------------------------------------------------------


def _make_dem(p, x, r, box):
    kn = p["kn"]
    return DEM(x, r, box, kn=kn, kt=p["kt_ratio"] * kn, mu=p["mu"], dt_frac=p["dt_frac"],
               skin=0.25 * p["mean_diameter"])


def _compress(dem: DEM, p, progress):
    """Fast compression from the gas until the dynamic pressure reaches the target."""
    dem.set_masses(uniform=False)
    target = p["pressure"]
    while True:
        dem.run(500, damping="local", alpha=p["alpha"], servo="rate",
                edot=[-p["edot"], -p["edot"]])
        progress(f"compress: steps {dem.steps} eta {dem.packing_fraction():.4f} "
                 f"P {dem.pressure:.3e}/{target:.1e}")
        if dem.pressure >= target:
            break
        if dem.packing_fraction() > 0.95:
            raise RuntimeError("compression reached eta 0.95 without the target pressure")


def _at_rest(dem: DEM):
    """Stop every particle and reset FIRE (its next run starts from dt0 and alpha0)."""
    dem.v[:] = 0.0
    dem.w[:] = 0.0
    dem.fire = None


def _relax(dem: DEM, p, progress, label="", tol=None, from_above=False):
    """Relax at fixed box to static equilibrium (FIRE, uniform masses); returns steps used.

    ``from_above`` (frictionless, no jammed state found yet): if after ``jam_check_steps``
    the state is jammed but its pressure is still below ``jam_overshoot`` x target, it has
    landed just above the jamming point, where FIRE is slowest (critical slowing down: one
    such relaxation took 264,600 steps at 50,000 disks); the box is then compressed by
    ``jam_bump`` in packing fraction and the relaxation goes on there, far above jamming,
    so that the target is approached from above, along the jammed branch.
    """
    tol = p["tol"] if tol is None else tol
    dem.set_masses(uniform=True)
    _at_rest(dem)
    s0 = dem.steps
    budget = p["max_relax_steps"]
    checked = not from_above
    while dem.steps - s0 < budget:
        _, ok = dem.run(min(5000, budget - (dem.steps - s0)), damping="fire",
                        fire_dt_max=p["fire_dt_max"] * dem.dt0, check_every=50,
                        stop_ratio=tol, stop_p_min=1e-3 * p["pressure"])
        res = dem.residual()
        progress(f"relax{label}: steps {dem.steps - s0} eta {dem.packing_fraction():.5f} "
                 f"P {dem.pressure:.3e} residual {res[0]:.1e}")
        if ok or dem.stop_reason == "unjammed":
            break
        if not checked and dem.steps - s0 >= p["jam_check_steps"]:
            checked = True
            if dem.pressure < p["jam_overshoot"] * p["pressure"]:
                progress(f"relax{label}: P {dem.pressure:.3e} after {dem.steps - s0} steps: "
                         f"near jamming, compress by {p['jam_bump']:.1%}", force=True)
                _scale_to(dem, dem.packing_fraction() * (1.0 + p["jam_bump"]))
                _at_rest(dem)
    return dem.steps - s0


def affine_pressure_slope(dem: DEM) -> float:
    """dP/deta of the current frictionless state under the affine rescaling x -> lambda x,
    at fixed contacts: (sum_c kn |l_c|^2 / (2A) + P) / (2 eta), from P = sum_c fn |l_c| / (2A)
    with fn = kn (r_p + r_q - |l_c|), A ~ lambda^2 and eta ~ lambda^-2. The relaxed response
    (particles free to move non-affinely) is softer, so this is an upper bound on the slope
    of the static P(eta) near the state."""
    contacts, shift, _, _ = dem.contacts()
    l = dem.x[contacts[:, 1]] + shift * dem.box - dem.x[contacts[:, 0]]
    area = dem.box[0] * dem.box[1]
    return (dem.kn * float(np.sum(l * l)) / (2.0 * area) + dem.pressure) / (2.0 * dem.packing_fraction())


def _jammed(entry: dict, target: float) -> bool:
    """A relaxation of the search history ended static with at least a tenth of the target
    pressure: the state is on the jammed branch (below that, P is the residual of an
    unjammed state)."""
    return entry["static"] and entry["pressure"] >= 0.1 * target


def _jammed_branch_estimate(dem: DEM, target: float, history: list, lo, hi) -> float:
    """Frictionless, from a static jammed state (the last entry of ``history``): the packing
    fraction with the target pressure on its jammed branch, P ~ P_now + slope (eta - eta_now).

    The slope is the affine bound (:func:`affine_pressure_slope`) for the first jammed state,
    so that this first step does not overshoot to first order and the next state is jammed
    too; after that, the secant to the previous static jammed state, kept within [1/4, 1] of
    the bound. The search thus approaches the target along the jammed branch instead of
    interpolating between an unjammed and a jammed state, which can land at the jamming
    point, where FIRE is slowest. An estimate outside the bracket (lo, hi), if there is one,
    is replaced by the bracket's midpoint.
    """
    now = history[-1]
    eta, P = now["eta"], now["pressure"]
    bound = affine_pressure_slope(dem)
    slope = bound
    for h in reversed(history[:-1]):
        if _jammed(h, target) and h["eta"] != eta:
            secant = (P - h["pressure"]) / (eta - h["eta"])
            if secant > 0.0:
                slope = min(max(secant, 0.25 * bound), bound)
            break
    eta_new = eta - (P - target) / slope
    if lo is not None and hi is not None and not lo["eta"] < eta_new < hi["eta"]:
        eta_new = 0.5 * (lo["eta"] + hi["eta"])
    return eta_new


def _scale_to(dem: DEM, eta: float):
    s = math.sqrt(dem.packing_fraction() / eta)
    dem.box *= s
    dem.x *= s
    dem._rebuild()
    dem.update_forces()


def generate(params: dict | None = None, *, progress=True, checkpoint=None) -> Packing:
    """Generate a packing; ``params`` as in :data:`DEFAULTS` (or ``{'preset': 'G353', ...}``).

    ``checkpoint``: a path for periodic atomic checkpoints; when the file exists and was
    written for the same parameters, the run resumes from it. It is removed at the end.
    """
    p = resolve_params(params)
    prog = progress if callable(progress) else Progress(enabled=bool(progress))
    t0 = time.time()
    target, ptol = p["pressure"], p["p_tol"]
    lo = hi = None
    history = []
    stage = "start"
    dem = None
    if checkpoint is not None and Path(checkpoint).exists():
        meta, snaps = _load_checkpoint(Path(checkpoint))
        if meta["params"] == p:
            x, r, box = initial_gas(p)
            dem = _make_dem(p, x, r, box)
            _restore(dem, snaps["dem"])
            dem.steps = meta["steps"]
            stage = meta["stage"]
            info = meta["info"]
            history = info.get("history", [])
            if "lo" in snaps:
                lo = dict(info["lo"], snap=snaps["lo"])
            if "hi" in snaps:
                hi = dict(info["hi"], snap=snaps["hi"])
            t0 -= info.get("elapsed", 0.0)
            prog(f"resumed from {checkpoint} at stage {stage}, step {dem.steps}", force=True)

    def ckpt(stage_name):
        if checkpoint is not None:
            extra = {"history": history, "elapsed": time.time() - t0}
            if lo is not None:
                extra["lo"] = lo
            if hi is not None:
                extra["hi"] = hi
            _save_checkpoint(Path(checkpoint), p, stage_name, dem, extra)

    if dem is None:
        x, r, box = initial_gas(p)
        dem = _make_dem(p, x, r, box)
    if stage == "start":
        _compress(dem, p, prog)
        stage = "relax"
        ckpt(stage)
    converged = False
    # the search for the target pressure relaxes to a coarse tolerance; the state found is
    # then relaxed to the final one (and the search goes on if its pressure has moved away)
    coarse = max(p["tol"], p["coarse_tol"])
    fine = False
    for it in range(len(history), p["max_iterations"]):
        tol_now = p["tol"] if fine else coarse
        jammed_yet = any(_jammed(h, target) for h in history)
        nsteps = _relax(dem, p, prog, label=f" {it}", tol=tol_now,
                        from_above=p["protocol"] == "frictionless" and not jammed_yet)
        eta, P = dem.packing_fraction(), max(dem.pressure, 0.0)
        ok_static = dem.stop_reason == "converged"
        history.append({"eta": eta, "pressure": P, "steps": nsteps, "static": ok_static,
                        "tol": tol_now})
        entry = {"eta": eta, "pressure": P, "snap": _snapshot(dem)}
        if ok_static and abs(P / target - 1.0) <= ptol:
            if tol_now <= p["tol"]:
                converged = True
                break
            fine = True  # relax this state further, in place
            continue
        fine = False
        if P < target:
            if lo is None or eta >= lo["eta"]:
                lo = entry
        elif hi is None or eta <= hi["eta"]:
            hi = entry
        if lo is not None and hi is not None and hi["eta"] - lo["eta"] < 1e-7 * hi["eta"]:
            # friction makes P(eta) jump here: accept the static state nearest the target
            best = min((e for e in (lo, hi) if e["pressure"] > 0),
                       key=lambda e: abs(math.log(e["pressure"] / target)))
            _restore(dem, best["snap"])
            _relax(dem, p, prog, label=" (bracket collapsed)")
            converged = dem.stop_reason == "converged"
            break
        if p["protocol"] == "frictionless" and _jammed(history[-1], target):
            # jammed: step along the jammed branch, from this state
            eta_new = _jammed_branch_estimate(dem, target, history, lo, hi)
        elif lo is not None and hi is not None:
            pl = lo["pressure"]
            f = (target - pl) / (hi["pressure"] - pl)
            f = min(max(f, 0.1), 0.9)
            eta_new = lo["eta"] + f * (hi["eta"] - lo["eta"])
            # frictional: always approach from below (a compression); frictionless: the
            # energy minimum from the jammed side, which relaxes much faster than near jamming
            _restore(dem, (lo if p["protocol"] == "frictional" else hi)["snap"])
        elif lo is not None:  # still below: compress (faster while unjammed)
            unjammed = 0
            for h in reversed(history):
                if h["pressure"] > 1e-3 * target:
                    break
                unjammed += 1
            step = min(2e-3 * 2.0 ** max(unjammed - 1, 0), 2e-2) if unjammed else 2e-3
            eta_new = lo["eta"] * (1.0 + step)
            _restore(dem, lo["snap"])
        else:  # above: decompress from the least compressed state
            eta_new = hi["eta"] * (1.0 - 1e-3 * min(4.0, P / target - 1.0))
            _restore(dem, hi["snap"])
        _scale_to(dem, eta_new)
        ckpt("relax")
    if not converged:
        raise RuntimeError(f"no static state within {p['p_tol']:.0%} of P = {target} after "
                           f"{len(history)} relaxations: {history[-3:]}")
    elapsed = time.time() - t0
    packing = to_packing(dem, p, elapsed=elapsed, history=history)
    prog(f"done in {elapsed:.1f}s, {dem.steps} steps: N {p['n']} Gamma "
         f"{packing.attrs['stat_gamma']:.3f} eta {packing.attrs['stat_eta']:.4f} P "
         f"{packing.attrs['stat_pressure']:.3e} residual {packing.attrs['stat_residual']:.1e}",
         force=True)
    if checkpoint is not None and Path(checkpoint).exists():
        os.remove(checkpoint)
    return packing


def to_packing(dem: DEM, p: dict, elapsed=0.0, history=()) -> Packing:
    contacts, shift, fn, ft = dem.contacts()
    res_f, res_t, mean_fn = dem.residual()
    attrs = {"generator": "granfem.packing.generate", "params": p,
             "relaxations": list(history), "steps": int(dem.steps),
             "time_s": float(elapsed), "force_convention":
                 "fn > 0 repulsive normal force; ft = f.t with f the force on p by q, "
                 "t = (-n_2, n_1), n = l/|l|, l = x[q] + shift*box - x[p]; moment on p = r_p ft"}
    packing = Packing(dem.box.copy(), dem.x.copy(), dem.r.copy(), contacts, shift,
                      extra={"fn": fn, "ft": ft}, attrs=attrs, source="<generate>")
    packing.validate()
    packing.extra["filter_keep"] = filter_contacts(len(dem.r), contacts).keep
    stats = packing_statistics(packing)
    stats["residual"] = float(max(res_f, res_t))
    stats["residual_force"] = float(res_f)
    stats["residual_moment"] = float(res_t)
    for k, v in stats.items():
        attrs[f"stat_{k}"] = v
    return packing


# ---------------------------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------------------------


def contact_forces(packing: Packing):
    """Per-particle resultant forces and moments from the file's fn, ft (None if absent)."""
    if "fn" not in packing.extra or "ft" not in packing.extra:
        return None
    l = packing.branch()
    d = np.linalg.norm(l, axis=1)
    n = l / d[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    fn, ft = packing.extra["fn"], packing.extra["ft"]
    f = -fn[:, None] * n + ft[:, None] * t  # on p by q
    p, q = packing.contacts.T
    N = packing.n_particles
    F = np.zeros((N, 2))
    np.add.at(F, p, f)
    np.add.at(F, q, -f)
    T = np.zeros(N)
    np.add.at(T, p, packing.r[p] * ft)
    np.add.at(T, q, packing.r[q] * ft)
    area = packing.box[0] * packing.box[1]
    sigma = np.einsum("ca,cb->ab", f, l) / area
    return F, T, sigma


def packing_statistics(packing: Packing) -> dict:
    """N, Gamma (after rattlers and filtering), eta, rattlers, filtering, pressure, fabric, ..."""
    N = packing.n_particles
    fr = filter_contacts(N, packing.contacts)
    m_all = packing.n_contacts
    m_kept = int(fr.keep.sum())
    n_active = int(fr.active.sum())
    deg = np.bincount(packing.contacts.ravel(), minlength=N)
    nonratt = deg > 0
    l = packing.branch()
    n = l / np.linalg.norm(l, axis=1)[:, None]
    nk = n[fr.keep]
    fabric = np.einsum("ca,cb->ab", nk, nk) / max(len(nk), 1)
    ev = np.linalg.eigvalsh(fabric)
    stats = {
        "N": int(N),
        "gamma": float(2 * m_kept / n_active) if n_active else 0.0,
        "gamma_raw_nonrattlers": float(2 * m_all / max(int(nonratt.sum()), 1)),
        "gamma_raw_all": float(2 * m_all / N),
        "eta": float(np.pi * np.sum(packing.r ** 2) / (packing.box[0] * packing.box[1])),
        "rattler_fraction_raw": float(1.0 - nonratt.mean()),
        "rattler_fraction": float(1.0 - n_active / N),
        "contacts": int(m_all),
        "contacts_kept": m_kept,
        "filter_removed_percent": float(100.0 * (m_all - m_kept) / max(m_all, 1)),
        "filter_removed_by_criterion": {k: int(v) for k, v in fr.removed_contacts.items()},
        "filter_rattlers_by_criterion": {k: int(v) for k, v in fr.removed_particles.items()},
        "fabric_anisotropy": float(2.0 * (ev[1] - ev[0])),
        "box": [float(b) for b in packing.box],
        "box_over_mean_diameter": float(packing.box.mean() / (2 * packing.r.mean())),
    }
    forces = contact_forces(packing)
    if forces is not None:
        F, T, sigma = forces
        fn = packing.extra["fn"]
        mean_fn = float(fn.mean()) if len(fn) else 0.0
        stats["pressure"] = float(-(sigma[0, 0] + sigma[1, 1]) / 2)
        stats["stress"] = sigma.tolist()
        stats["stress_deviator_over_p"] = float(
            math.hypot((sigma[0, 0] - sigma[1, 1]) / 2, sigma[0, 1]) / max(stats["pressure"], 1e-300))
        stats["residual_file"] = float(np.linalg.norm(F, axis=1).max() / mean_fn) if mean_fn else 0.0
        ft = packing.extra["ft"]
        stats["sliding_fraction"] = float(np.mean(np.abs(ft) >= (1 - 1e-9) * packing.attrs.get(
            "params", {}).get("mu", np.inf) * fn)) if len(fn) and packing.attrs.get(
            "params", {}).get("mu", 0) > 0 else 0.0
    return stats


def contact_distribution(packing: Packing, bins_deg=1.0, filtered=True):
    """E(theta) on [0, 2 pi) with ``bins_deg`` bins; each contact counted at theta and theta+pi."""
    l = packing.branch()
    if filtered:
        l = l[filter_contacts(packing.n_particles, packing.contacts).keep]
    th = np.mod(np.arctan2(l[:, 1], l[:, 0]), 2 * np.pi)
    th = np.concatenate([th, np.mod(th + np.pi, 2 * np.pi)])
    nb = int(round(360 / bins_deg))
    hist, edges = np.histogram(th, bins=nb, range=(0, 2 * np.pi))
    width = 2 * np.pi / nb
    return 0.5 * (edges[1:] + edges[:-1]), hist / (len(th) * width)


def plot_contact_distribution(packing: Packing, path, title=None):
    """Polar plot of E(theta) (1 degree bins, blue) against 1/(2 pi) (red), as in Fig. 3."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    th, E = contact_distribution(packing)
    fig = plt.figure(figsize=(4.5, 4.5))
    ax = fig.add_subplot(projection="polar")
    ax.plot(np.append(th, th[0]), np.append(E, E[0]), "b-", lw=0.8, label="E(θ), 1° bins")
    ax.plot(np.linspace(0, 2 * np.pi, 361), np.full(361, 1 / (2 * np.pi)), "r-", lw=1.0,
            label="1/(2π)")
    ax.set_rmax(max(0.3, 1.1 * E.max()))
    g = packing.attrs.get("stat_gamma")
    ax.set_title(title or (f"Γ = {g:.2f}" if g is not None else "E(θ)"))
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
# Cache (scene-requested generation)
# ---------------------------------------------------------------------------------------------


def params_key(params: dict) -> str:
    """A short hash of the fully resolved parameters."""
    p = resolve_params(params)
    text = json.dumps(p, sort_keys=True, default=float)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def generate_cached(params: dict, cache_dir, progress=True) -> Path:
    """Path of the packing for ``params`` in ``cache_dir``, generating it on first request.

    The file name carries a hash of the resolved parameters; a checkpoint beside it lets an
    interrupted generation resume.
    """
    p = resolve_params(params)
    cache_dir = Path(cache_dir)
    key = params_key(p)
    path = cache_dir / f"packing_{p['protocol']}_N{p['n']}_{key}.h5"
    if path.exists():
        return path
    packing = generate(p, progress=progress, checkpoint=cache_dir / f".{path.stem}.ckpt.npz")
    write_packing(path, packing)
    return path


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m granfem.packing.generate",
                                 description="Generate a periodic 2D packing with granfem's DEM.")
    ap.add_argument("--preset", choices=sorted(PRESETS))
    ap.add_argument("--n", type=int)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--pressure", type=float)
    ap.add_argument("--mu", type=float)
    ap.add_argument("--edot", type=float)
    ap.add_argument("--tol", type=float)
    ap.add_argument("--protocol", choices=["frictionless", "frictional"])
    ap.add_argument("--plot", help="write the E(theta) polar plot here (PNG)")
    ap.add_argument("--checkpoint", help="checkpoint file (resumes when present)")
    ap.add_argument("-o", "--output", required=True)
    a = ap.parse_args(argv)
    params = {k: v for k, v in vars(a).items()
              if v is not None and k not in ("plot", "checkpoint", "output")}
    ckpt = a.checkpoint or str(Path(a.output).with_suffix(".ckpt.npz"))
    try:
        packing = generate(params, checkpoint=ckpt)
    except KeyboardInterrupt:
        print(f"\ninterrupted; the checkpoint {ckpt} (if any) resumes the run", file=sys.stderr)
        return 130
    write_packing(a.output, packing)
    stats = {k[5:]: v for k, v in packing.attrs.items() if k.startswith("stat_")}
    print(json.dumps(stats, indent=1))
    if a.plot:
        plot_contact_distribution(read_packing(a.output), a.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())

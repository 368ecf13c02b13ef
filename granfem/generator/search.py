"""The search for a static state at the target pressure: relaxations at fixed box and affine
rescalings of the box between them, one class with a method per branch.

Each iteration relaxes the current state at fixed box (FIRE with uniform masses, a coarse
tolerance while searching, the final one once a state is within ``p_tol`` of the target) and
then picks the next packing fraction:

* within ``p_tol`` and static: done, or relaxed further in place to the final tolerance
  (:meth:`PressureSearch.refine`);
* frictionless and jammed: a step along the jammed branch P(eta) from this state
  (:meth:`along_jammed_branch`: the affine slope bound, then secants), rather than
  interpolating towards an unjammed state and landing near the jamming point, where FIRE is
  slowest;
* a bracket (a state below and one above the target): regula falsi on the packing fraction
  (:meth:`interpolate`), frictional from the densest state below (friction makes the state
  path-dependent, so it always compresses), frictionless from the one above; a bracket
  narrower than 1e-7 in eta (friction makes P jump there) ends the search at the static
  state nearest the target (:meth:`accept_collapsed_bracket`);
* only below: compressions in growing steps while unjammed (:meth:`compress_below`);
* only above: a decompression from the least compressed state (:meth:`decompress_above`).

The first jammed frictionless state is kept away from the jamming point: if its relaxation is
still going after ``jam_check_steps`` with the pressure below ``jam_overshoot`` x target, the
box is compressed by ``jam_bump`` more (:func:`relax`), so that the target is approached from
above (a decompressed static state relaxes fast at the target; one relaxed just above jamming
took 264,600 FIRE steps at 50,000 disks). Stopping is decided on the unbalanced force, never
on the pressure alone, so the state is static.
"""

from __future__ import annotations

import math

import numpy as np

from granfem.generator.checkpoint import restore, snapshot
from granfem.generator.dem import DEM


def scale_to(dem: DEM, eta: float):
    """Rescale the box and the positions affinely to the packing fraction ``eta``."""
    s = math.sqrt(dem.packing_fraction() / eta)
    dem.box *= s
    dem.x *= s
    dem._rebuild()
    dem.update_forces()


def affine_pressure_slope(dem: DEM) -> float:
    """dP/deta of the current frictionless state under the affine rescaling x -> lambda x,
    at fixed contacts: (sum_c kn |l_c|^2 / (2A) + P) / (2 eta), from P = sum_c fn |l_c| / (2A)
    with fn = kn (r_p + r_q - |l_c|), A ~ lambda^2 and eta ~ lambda^-2. The relaxed response
    (particles free to move non-affinely) is softer, so this is an upper bound on the slope
    of the static P(eta) near the state."""
    contacts, shift, _, _ = dem.contacts()
    l = dem.x[contacts[:, 1]] + shift * dem.box - dem.x[contacts[:, 0]]
    area = dem.box[0] * dem.box[1]
    return ((dem.kn * float(np.sum(l * l)) / (2.0 * area) + dem.pressure)
            / (2.0 * dem.packing_fraction()))


def relax(dem: DEM, p, progress, label="", tol=None, from_above=False):
    """Relax at fixed box to static equilibrium (FIRE, uniform masses); returns steps used.

    ``from_above`` (frictionless, no jammed state found yet): if after ``jam_check_steps``
    the state is jammed but its pressure is still below ``jam_overshoot`` x target, it has
    landed just above the jamming point, where FIRE is slowest (critical slowing down); the
    box is then compressed by ``jam_bump`` in packing fraction and the relaxation goes on
    there, far above jamming, so that the target is approached from above.
    """
    tol = p["tol"] if tol is None else tol
    dem.set_masses(uniform=True)
    dem.at_rest()
    s0 = dem.steps
    budget = p["max_relax_steps"]
    checked = not from_above
    while dem.steps - s0 < budget:
        _, ok = dem.run(min(5000, budget - (dem.steps - s0)), damping="fire",
                        fire_dt_max=p["fire_dt_max"] * dem.dt0, check_every=50,
                        stop_ratio=tol, stop_p_min=1e-3 * p["pressure"])
        res = dem.residual()
        progress(f"relax{label}: steps {dem.steps - s0} eta {dem.packing_fraction():.5f} "
                 f"P {dem.pressure:.3e} residual {max(res):.1e}")
        if ok or dem.stop_reason == "unjammed":
            break
        if not checked and dem.steps - s0 >= p["jam_check_steps"]:
            checked = True
            if dem.pressure < p["jam_overshoot"] * p["pressure"]:
                progress(f"relax{label}: P {dem.pressure:.3e} after {dem.steps - s0} steps: "
                         f"near jamming, compress by {p['jam_bump']:.1%}", force=True)
                scale_to(dem, dem.packing_fraction() * (1.0 + p["jam_bump"]))
                dem.at_rest()
    return dem.steps - s0


def is_jammed(entry: dict, target: float) -> bool:
    """A relaxation of the search history ended static with at least a tenth of the target
    pressure: the state is on the jammed branch (below that, P is the residual of an
    unjammed state)."""
    return entry["static"] and entry["pressure"] >= 0.1 * target


class PressureSearch:
    """The search's state: the DEM, the history of relaxations and the closest states below
    (``lo``) and above (``hi``) the target, each ``{"eta", "pressure", "snap"}``.

    :meth:`run` iterates until a static state within ``p_tol`` of the target is relaxed to
    ``tol`` (returns True) or ``max_iterations`` relaxations are spent (False); ``checkpoint``
    is called after each rescaling (a resumable point)."""

    def __init__(self, dem: DEM, p: dict, progress, history=None, lo=None, hi=None):
        self.dem, self.p, self.progress = dem, p, progress
        self.target = p["pressure"]
        self.history = list(history or [])
        self.lo, self.hi = lo, hi
        self.fine = False  # the last state is within p_tol: relax it to the final tolerance

    @property
    def frictionless(self) -> bool:
        return self.p["protocol"] == "frictionless"

    def run(self, checkpoint=lambda search: None) -> bool:
        coarse = max(self.p["tol"], self.p["coarse_tol"])
        for it in range(len(self.history), self.p["max_iterations"]):
            tol_now = self.p["tol"] if self.fine else coarse
            entry = self.relax_once(it, tol_now)
            if entry["static"] and abs(entry["pressure"] / self.target - 1.0) <= self.p["p_tol"]:
                if tol_now <= self.p["tol"]:
                    return True
                self.refine()
                continue
            self.fine = False
            self.classify(entry)
            if self.collapsed():
                return self.accept_collapsed_bracket()
            if self.frictionless and is_jammed(self.history[-1], self.target):
                eta_new = self.along_jammed_branch()
            elif self.lo is not None and self.hi is not None:
                eta_new = self.interpolate()
            elif self.lo is not None:
                eta_new = self.compress_below()
            else:
                eta_new = self.decompress_above()
            scale_to(self.dem, eta_new)
            checkpoint(self)
        return False

    def relax_once(self, it: int, tol: float) -> dict:
        """One relaxation at fixed box; its entry in the history, with a snapshot."""
        dem = self.dem
        jammed_yet = any(is_jammed(h, self.target) for h in self.history)
        nsteps = relax(dem, self.p, self.progress, label=f" {it}", tol=tol,
                       from_above=self.frictionless and not jammed_yet)
        eta, P = dem.packing_fraction(), max(dem.pressure, 0.0)
        static = dem.stop_reason == "converged"
        self.history.append({"eta": eta, "pressure": P, "steps": nsteps, "static": static,
                             "tol": tol})
        return {"eta": eta, "pressure": P, "static": static, "snap": snapshot(dem)}

    def refine(self):
        """Within p_tol at the coarse tolerance: relax this state further, in place."""
        self.fine = True

    def classify(self, entry: dict):
        """Keep the densest state below the target and the least dense one above it."""
        entry = {k: entry[k] for k in ("eta", "pressure", "snap")}
        if entry["pressure"] < self.target:
            if self.lo is None or entry["eta"] >= self.lo["eta"]:
                self.lo = entry
        elif self.hi is None or entry["eta"] <= self.hi["eta"]:
            self.hi = entry

    def collapsed(self) -> bool:
        lo, hi = self.lo, self.hi
        return lo is not None and hi is not None and hi["eta"] - lo["eta"] < 1e-7 * hi["eta"]

    def accept_collapsed_bracket(self) -> bool:
        """Friction makes P(eta) jump here: take the static state nearest the target and relax
        it to the final tolerance."""
        best = min((e for e in (self.lo, self.hi) if e["pressure"] > 0),
                   key=lambda e: abs(math.log(e["pressure"] / self.target)))
        restore(self.dem, best["snap"])
        relax(self.dem, self.p, self.progress, label=" (bracket collapsed)")
        return self.dem.stop_reason == "converged"

    def along_jammed_branch(self) -> float:
        """Frictionless, from a static jammed state (the last of the history): the packing
        fraction with the target pressure on its jammed branch, P ~ P_now + slope (eta - eta_now).

        The slope is the affine bound (:func:`affine_pressure_slope`) for the first jammed
        state, so that this first step does not overshoot to first order and the next state
        is jammed too; after that, the secant to the previous static jammed state, kept within
        [1/4, 1] of the bound. An estimate outside the bracket (lo, hi), if there is one, is
        replaced by the bracket's midpoint."""
        now = self.history[-1]
        eta, P = now["eta"], now["pressure"]
        bound = affine_pressure_slope(self.dem)
        slope = bound
        for h in reversed(self.history[:-1]):
            if is_jammed(h, self.target) and h["eta"] != eta:
                secant = (P - h["pressure"]) / (eta - h["eta"])
                if secant > 0.0:
                    slope = min(max(secant, 0.25 * bound), bound)
                break
        eta_new = eta - (P - self.target) / slope
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None and not lo["eta"] < eta_new < hi["eta"]:
            eta_new = 0.5 * (lo["eta"] + hi["eta"])
        return eta_new

    def interpolate(self) -> float:
        """Regula falsi in the bracket (the fraction clipped to [0.1, 0.9]); frictional:
        from the state below (always a compression), frictionless: from the state above
        (the energy minimum from the jammed side relaxes much faster than near jamming)."""
        lo, hi = self.lo, self.hi
        f = (self.target - lo["pressure"]) / (hi["pressure"] - lo["pressure"])
        f = min(max(f, 0.1), 0.9)
        restore(self.dem, (hi if self.frictionless else lo)["snap"])
        return lo["eta"] + f * (hi["eta"] - lo["eta"])

    def compress_below(self) -> float:
        """Only states below the target: compress the densest one, by 0.2 %, doubled for each
        unjammed relaxation in a row (up to 2 %)."""
        unjammed = 0
        for h in reversed(self.history):
            if h["pressure"] > 1e-3 * self.target:
                break
            unjammed += 1
        step = min(2e-3 * 2.0 ** max(unjammed - 1, 0), 2e-2) if unjammed else 2e-3
        restore(self.dem, self.lo["snap"])
        return self.lo["eta"] * (1.0 + step)

    def decompress_above(self) -> float:
        """Only states above the target: decompress the least compressed one by 0.1 % per
        unit of relative excess pressure (at most 0.4 %)."""
        P = self.history[-1]["pressure"]
        restore(self.dem, self.hi["snap"])
        return self.hi["eta"] * (1.0 - 1e-3 * min(4.0, P / self.target - 1.0))

    # -- checkpoints -----------------------------------------------------------------------
    def checkpoint_extra(self) -> dict:
        extra = {"history": self.history}
        if self.lo is not None:
            extra["lo"] = self.lo
        if self.hi is not None:
            extra["hi"] = self.hi
        return extra

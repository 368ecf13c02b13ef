#!/usr/bin/env python
"""Experiment (not a test): a quenched-dynamics relaxation for the LAMMPS engine's frictional
states, against its viscous damping (``granfem.generator.lammps.RELAX_DAMPING``).

    .venv/bin/python scripts/experiments/lammps_quench_experiment.py --n 500 --dt 1 --baseline \
        --max-relax-steps 20000 --trace --out scripts/results/lammps_quench_N500.jsonl

LAMMPS 29 Sep 2021 has no FIRE for spins and tangential springs (its minimizers move the
positions only). The quench is the part of FIRE that LAMMPS can do by itself: undamped
``nve/sphere`` dynamics, stopped by ``fix halt`` as soon as the power
sum_i (F_i . v_i + T_i w_i) (tested every ``--every`` steps) is negative, then every velocity
and spin is set to zero and the run goes on; Section 4's residual is checked as in the
engine. No mixing of the velocities towards the forces and no adaptive step (those need
every step's velocities in Python). One G353 generation per time step (``--dt``, in units of
dt0), one rank, and with ``--baseline`` one with the engine's viscous relaxation; one JSON line per
run (static or not, steps, the relaxations' steps, wall time, Γ, η, residual); ``--trace``
prints every relaxation call.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import granfem.generator.lammps as engine
from granfem.generator.protocol import generate


class QuenchedLammpsDEM(engine.LammpsDEM):
    """The engine with its frictional relaxation replaced by the quench of the docstring."""

    dt_factor = 1.0  # None: the engine's own (viscous) relaxation
    every = 10
    trace = False

    def run(self, nsteps, *, damping="local", **kw):
        t, s0 = time.perf_counter(), self.steps
        done, converged = self._run(nsteps, damping=damping, **kw)
        if self.trace and damping == "fire":
            print(f"relaxation call: {self.steps - s0} of {nsteps} steps, "
                  f"{time.perf_counter() - t:.2f} s, {self.stop_reason}, residual "
                  f"{max(self.residual()):.2e}, P {self.pressure:.3e}", flush=True)
        return done, converged

    def _run(self, nsteps, *, damping="local", check_every=0, stop_ratio=0.0,
             stop_p_min=-np.inf, **kw):
        if self.dt_factor is None or damping != "fire" or self.kt == 0.0:
            return super().run(nsteps, damping=damping, check_every=check_every,
                               stop_ratio=stop_ratio, stop_p_min=stop_p_min, **kw)
        cmd = self.lmp.command
        cmd("compute qprop all property/atom omegaz tqz")
        cmd("variable qpw atom fx*vx+fy*vy+c_qprop[1]*c_qprop[2]")
        cmd("compute qpws all reduce sum v_qpw")
        cmd("variable qP equal c_qpws")
        cmd(f"fix qhalt all halt {self.every} v_qP < 0.0 error continue")
        cmd(f"timestep {self.dt_factor * self.dt0!r}")
        chunk = max(check_every, engine.CHECK_STEPS)
        done, since_check, converged = 0, 0, False
        self.stop_reason = "steps"
        try:
            while done < nsteps:
                k = min(chunk - since_check, nsteps - done)
                before = self.lmp.extract_global("ntimestep")
                cmd(f"run {k} pre yes post no")
                used = int(self.lmp.extract_global("ntimestep") - before)
                done += used
                self.steps += used
                since_check += used
                if used < k:  # halted: the power is negative, start again from rest
                    cmd("velocity all set 0.0 0.0 0.0")
                    cmd("set group all omega 0.0 0.0 0.0")
                if since_check >= chunk:
                    since_check = 0
                    if max(self.residual()) <= stop_ratio:
                        self.stop_reason, converged = "converged", True
                        break
                    if self.pressure < stop_p_min:
                        self.stop_reason = "unjammed"
                        break
        finally:
            cmd("unfix qhalt")
            cmd("uncompute qpws")
            cmd("uncompute qprop")
            cmd(f"timestep {self.dt0!r}")
        return done, converged


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--dt", type=float, nargs="+", default=[1.0, 2.0, 3.0])
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--baseline", action="store_true", help="also the viscous relaxation")
    ap.add_argument("--max-relax-steps", type=int, default=400000)
    ap.add_argument("--trace", action="store_true", help="print every relaxation call")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    original = engine.LammpsDEM
    for dt in ([None] if a.baseline else []) + a.dt:
        name = "viscous" if dt is None else "quench"
        print(f"# {name}, dt {dt or 1.0} dt0", flush=True)
        engine.LammpsDEM = type(name, (QuenchedLammpsDEM,),
                                {"dt_factor": dt, "every": a.every, "trace": a.trace})
        t = time.perf_counter()
        row = {"relaxation": name, "dt_over_dt0": dt or 1.0, "every": a.every, "n": a.n,
               "seed": a.seed, "max_relax_steps": a.max_relax_steps}
        try:
            packing = generate({"preset": "G353", "n": a.n, "seed": a.seed, "engine": "lammps",
                                "max_relax_steps": a.max_relax_steps}, progress=False)
        except RuntimeError as exc:  # no static state within the search's relaxations
            row.update(static=False, wall_s=time.perf_counter() - t, error=str(exc)[:300])
        else:
            at = packing.attrs
            row.update(static=True, wall_s=time.perf_counter() - t, steps=at["steps"],
                       relaxation_steps=[h["steps"] for h in at["relaxations"]],
                       coordination=at["stat_coordination"],
                       packing_fraction=at["stat_packing_fraction"],
                       residual=at["stat_residual"])
        finally:
            engine.LammpsDEM = original
        with open(a.out, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()

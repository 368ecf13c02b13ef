"""The DEM engine (granfem.generator.dem): conservation, the linear contact law, Coulomb, servo."""

import math

import numpy as np
import pytest

from granfem.generator.dem import DEM
from granfem.generator.gas import initial_gas
from granfem.generator.params import resolve_params
from granfem.packing.neighbours import neighbour_pairs

pytestmark = pytest.mark.serial  # no collective code: runs in the one-rank pass


def gas(n=200, eta0=0.6, seed=3):
    p = resolve_params({"n": n, "eta0": eta0, "seed": seed})
    return initial_gas(p)


def test_neighbour_pairs_match_brute_force():
    x, r, box = gas(300, 0.5)
    pi, pj = neighbour_pairs(x, r, box, 0.2)
    got = set(zip(pi.tolist(), pj.tolist()))
    want = set()
    for i in range(len(r)):
        d = x - x[i]
        d -= box * np.rint(d / box)
        close = np.flatnonzero(np.linalg.norm(d, axis=1) < r + r[i] + 0.2)
        want |= {(i, j) for j in close if j > i}
    assert got == want


@pytest.mark.parametrize("threads", [1, 2])
def test_momentum_conserved_without_damping(threads):
    x, r, box = gas()
    rng = np.random.default_rng(0)
    v = rng.normal(size=(len(r), 2)) * 0.05
    w = rng.normal(size=len(r)) * 0.05
    dem = DEM(x, r, box, kt=0.5, mu=0.3, v=v, w=w, threads=threads)
    p0 = (dem.m[:, None] * dem.v).sum(axis=0)
    dem.run(3000, damping="none", servo="rate", edot=[-1e-4, -1e-4])
    p1 = (dem.m[:, None] * dem.v).sum(axis=0)
    scale = np.sum(dem.m[:, None] * np.abs(dem.v))
    assert dem.n_contacts_now() > 5  # collisions are happening
    assert np.abs(p1 - p0).max() <= 1e-13 * scale


@pytest.mark.parametrize("threads", [1, 2])
def test_two_disk_collision_linear_law(threads):
    """Head-on elastic collision: duration pi sqrt(m*/kn), max overlap v sqrt(m*/kn), with
    the serial and the threaded step (granfem.generator.dem_parallel)."""
    r = np.array([0.5, 0.5])
    box = np.array([20.0, 20.0])
    v0 = 1e-2
    x = np.array([[5.0, 5.0], [6.0 + 2 * v0, 5.0]])
    dem = DEM(x, r, box, kn=1.0, kt=0.0, mu=0.0, dt_frac=0.002,
              v=np.array([[v0, 0.0], [-v0, 0.0]]), threads=threads)
    meff = dem.m[0] / 2
    overlaps, t_contact = [], 0.0
    for _ in range(4000):
        dem.run(1, damping="none")
        d = np.linalg.norm(dem.x[1] - dem.x[0])
        overlaps.append(1.0 - d)
        if d < 1.0:
            t_contact += dem.dt
    omega = math.sqrt(1.0 / meff)
    assert abs(max(overlaps) - 2 * v0 / omega) <= 1e-3 * 2 * v0 / omega
    assert abs(t_contact - math.pi / omega) <= 2 * dem.dt
    assert np.allclose(dem.v, [[-v0, 0.0], [v0, 0.0]], rtol=1e-3)


@pytest.mark.parametrize("threads", [1, 2])
def test_coulomb_limit_always_holds(threads):
    x, r, box = gas(300, 0.55)
    mu = 0.3
    rng = np.random.default_rng(1)
    dem = DEM(x, r, box, kt=0.5, mu=mu, v=rng.normal(size=(len(r), 2)) * 0.02,
              w=rng.normal(size=len(r)) * 0.05, threads=threads)
    worst, sliding = 0.0, 0
    for _ in range(60):
        dem.run(100, damping="local", alpha=0.2, servo="rate", edot=[-5e-4, -3e-4])
        c = dem.fn > 0
        worst = max(worst, np.max(np.abs(dem.ft[c]) - mu * dem.fn[c], initial=-1))
        sliding += int(np.sum(np.isclose(np.abs(dem.ft[c]), mu * dem.fn[c], rtol=1e-12)))
    assert worst <= 1e-15
    assert sliding > 0  # the limit was reached, so the test means something


def test_pressure_servo_reaches_target():
    x, r, box = gas(300, 0.7)
    target = 1e-3
    dem = DEM(x, r, box, kt=0.5, mu=0.5)
    dem.run(200000, damping="local", alpha=0.7, servo="pressure", p_target=target,
            servo_gain=2e-3, edot_max=2e-3, check_every=100, stop_ratio=5e-2, stop_p_tol=0.01)
    assert abs(-dem.stress[0, 0] / target - 1) <= 0.01
    assert abs(-dem.stress[1, 1] / target - 1) <= 0.01
    assert dem.residual()[0] <= 5e-2


def test_threaded_step_is_the_serial_physics():
    """Threads change only the order of the force sums: after 4,000 steps of compression and
    FIRE on 1,000 disks the two runs agree to round-off amplified by the dynamics, and the
    threaded run is deterministic."""
    x, r, box = gas(1000, 0.7, seed=3)
    runs = []
    for threads in (1, 2, 2):
        dem = DEM(x, r, box, kt=0.5, mu=0.3, threads=threads)
        dem.run(2000, damping="local", alpha=0.7, servo="rate", edot=[-1e-3, -1e-3])
        dem.run(2000, damping="fire", fire_dt_max=3 * dem.dt0, check_every=50, stop_ratio=0)
        runs.append((dem.x.copy(), dem.pressure))
    assert np.array_equal(runs[1][0], runs[2][0])
    assert np.abs(runs[1][0] - runs[0][0]).max() <= 1e-4
    assert abs(runs[1][1] / runs[0][1] - 1) <= 1e-5

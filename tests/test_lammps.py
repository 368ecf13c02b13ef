"""The LAMMPS engine of the generator (Debian's python3-lammps, gran/hooke/history): the
same protocol makes a static packing with the paper's statistics, its contacts as LAMMPS saw
them agree with the overlaps, and it runs on the suite's communicator (1 or 2 ranks)."""

import numpy as np
import pytest

pytest.importorskip("lammps")

from granfem.generator.generate import generate, packing_statistics  # noqa: E402
from granfem.packing.io import read_packing, write_packing  # noqa: E402


@pytest.mark.parametrize("preset, coordination", [("G429", 4.29), ("G353", 3.53)])
def test_lammps_engine_small_packing(preset, coordination, comm, shared_tmp):
    packing = generate({"preset": preset, "n": 300, "seed": 3, "engine": "lammps"},
                       progress=False, comm=comm)
    a = packing.attrs
    assert a["generator"] == "granfem.generator.lammps" and a["lammps_ranks"] == comm.size
    assert a["stat_residual"] <= 1e-6  # Section 4, from the forces LAMMPS wrote
    assert abs(a["stat_pressure"] / a["params"]["pressure"] - 1) <= a["params"]["p_tol"]
    assert abs(a["stat_coordination"] - coordination) <= 0.15  # 300 disks: a wide band
    fn, ft, mu = packing.extra["fn"], packing.extra["ft"], a["params"]["mu"]
    assert np.all(fn > 0) and np.all(np.abs(ft) <= (mu * (1 + 1e-9) + 1e-12) * fn)
    # LAMMPS's contact list (dump local, cutoff radius) is the overlap's, pair for pair
    cmp = a["contact_comparison"]
    assert cmp["only_given"] == 0 and cmp["only_detected"] == 0
    # the file round-trips and its statistics are the stored ones
    path = shared_tmp / f"lammps_{preset}.h5"
    if comm.rank == 0:
        write_packing(path, packing)
    comm.Barrier()
    stats = packing_statistics(read_packing(path))
    assert stats["coordination"] == pytest.approx(a["stat_coordination"], abs=1e-12)
    assert stats["residual"] == pytest.approx(a["stat_residual"], rel=1e-9)

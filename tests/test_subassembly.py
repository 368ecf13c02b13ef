"""The sub-assembly method (Section 3): exact answers, a bound, hand-made cases,
suspicious predictions flagged, MPI.

Runs under plain pytest and under ``mpiexec -n 2 python -m pytest``."""

import json
import types
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from granfem import scene as scenes
from granfem.dimension import dimension
from granfem.model.neighbourhood import adjacency, hop_sets
from granfem.model.network import Network, build_network
from granfem.moduli import evaluate
from granfem.packing.lattice import perturbed_lattice, triangular_lattice
from granfem.solvers.assembly import ContactLaw
from granfem.solvers.global_solve import solve_global
from granfem.solvers.petsc import GlobalSystem
from granfem.solvers.subassembly import predict
from granfem.study import run

ROOT = Path(__file__).resolve().parents[1]
EPS = 100 * np.finfo(float).eps

LOADINGS = dimension(2).loadings  # the paper's (Eq. 18)


def moduli_of(system, prediction):
    response = evaluate(system, prediction.fields)
    return response.stress_based, response.energy_based


def gathered(field, comm):
    """The whole of a distributed Vec on every rank."""
    return np.concatenate(comm.allgather(np.asarray(field)))


# -- neighbourhoods (Fig. 2) -------------------------------------------------------------
def test_hop_sets_hand_made():
    """A hand-drawn graph: a path 0-1-2-3, a branch 1-4-5, a triangle 2-3-6 and a second
    contact 2-3 (another periodic image), which must not count twice."""
    contacts = np.array([[0, 1], [1, 2], [2, 3], [1, 4], [4, 5], [2, 6], [3, 6], [3, 2]])
    indptr, indices = adjacency(7, contacts)
    assert list(indices[indptr[2]:indptr[3]]) == [1, 3, 6]
    expected = {  # (source, order) -> (inner set, number of outer nodes)
        (0, 1): ({0}, 1), (0, 2): ({0, 1}, 2), (0, 3): ({0, 1, 2, 4}, 3),
        (0, 4): ({0, 1, 2, 4, 3, 6, 5}, 0),
        (2, 1): ({2}, 3), (2, 2): ({2, 1, 3, 6}, 2), (2, 3): ({0, 1, 2, 3, 4, 6}, 1),
        (5, 3): ({5, 4, 1}, 2), (6, 2): ({6, 2, 3}, 1)}
    for (p, m), (inner, outer) in expected.items():
        hs = hop_sets(indptr, indices, [p], m)
        members = hs.members(0)
        assert members[0] == p and set(members) == inner and len(members) == len(inner)
        assert hs.n_outer[0] == outer
        assert np.all(np.diff(hs.hops) >= 0) and hs.hops.max() <= m - 1
    with pytest.raises(ValueError):
        hop_sets(indptr, indices, [0], 0)


def test_hop_sets_wrap_around_a_small_box():
    """Triangular lattice: N(p; m) = 1 + 3 m (m - 1) while the rings fit in the box. In a
    4 x 4 periodic box the rings wrap onto themselves (the 12 images of ring 2 are 8
    distinct particles): hop sets agree with an independent all-pairs shortest path."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import shortest_path

    big = build_network(triangular_lattice(12, 12))
    ip, ix = adjacency(big.n_nodes, big.contacts)
    for m in (1, 2, 3, 4):
        hs = hop_sets(ip, ix, np.arange(big.n_nodes), m)
        assert np.all(hs.n_inner == 1 + 3 * m * (m - 1)) and np.all(hs.n_outer == 6 * m)
    small = build_network(triangular_lattice(4, 4))
    ip, ix = adjacency(small.n_nodes, small.contacts)
    graph = csr_matrix((np.ones(2 * small.n_contacts),
                        (small.contacts.ravel(), small.contacts[:, ::-1].ravel())),
                       shape=(16, 16))
    dist = shortest_path(graph, unweighted=True)
    assert np.all(hop_sets(ip, ix, np.arange(16), 3).n_inner == 15)
    for m in (1, 2, 3, 4):
        hs = hop_sets(ip, ix, np.arange(16), m)
        for p in range(16):
            assert set(hs.members(p)) == set(np.flatnonzero(dist[p] < m))
            assert hs.n_outer[p] == np.sum(dist[p] == m)


# -- exact answers -----------------------------------------------------------------------
@pytest.mark.parametrize("kt", [0.0, 0.5])
def test_triangular_lattice_exact_at_every_order(kt):
    """Every particle of the lattice is a centre of symmetry: the mean field is the exact
    field, every sub-assembly gives zero fluctuation, all predictions are exact."""
    system = GlobalSystem(build_network(triangular_lattice(6, 8)), ContactLaw(1.0, kt))
    k, g = np.sqrt(3) / 2, np.sqrt(3) / 4 * (1 + kt)
    for order in (1, 2, 3, 4):
        for stiffness in ("local", "average"):
            prediction = predict(system, order, stiffness=stiffness, diagnostics=False)
            for m in moduli_of(system, prediction):
                np.testing.assert_allclose([m.K, m.G], [k, g], rtol=1e3 * EPS)
    system.destroy()


@pytest.mark.parametrize("kt", [0.0, 0.3])
def test_order_covering_everything_is_the_global_solution(kt):
    """A small periodic network and an order reaching every particle: each sub-assembly
    is the whole (singular) system; its pseudo-inverse solution has zero mean translation,
    which is the global solution."""
    network = build_network(perturbed_lattice(4, 6, seed=2))
    system = GlobalSystem(network, ContactLaw(1.0, kt))
    exact = solve_global(system, loadings=("K", "G")).fields
    ref = evaluate(system, exact)
    for singular in ("pinv", "filter"):
        prediction = predict(system, 30, singular=singular, exact=exact)
        assert prediction.diagnostics["patches"]["floating"] == network.n_nodes
        for name in ("K", "G"):
            got, want = gathered(prediction.fields[name], system.comm), gathered(exact[name],
                                                                               system.comm)
            np.testing.assert_allclose(got, want, atol=1e-9 * np.abs(want).max())
        stress, energy = moduli_of(system, prediction)
        for m in (stress, energy):
            np.testing.assert_allclose([m.K, m.G], [ref.stress_based.K, ref.stress_based.G],
                                       rtol=1e-9)
    system.destroy()


@pytest.mark.parametrize("kt", [1e-4, 1e-2, 0.5, 1.0])
def test_energy_prediction_is_an_upper_bound(kt):
    """Eq. 9: the energy of any field is >= the minimum, so energy-based >= exact (not
    necessarily monotonic in m: the fields of different orders are not nested)."""
    system = GlobalSystem(build_network(perturbed_lattice(10, 10, seed=4, keep_fraction=0.7)),
                          ContactLaw(1.0, kt))
    ref = evaluate(system, solve_global(system, loadings=("K", "G")).fields).energy_based
    for order in (1, 2, 3, 4):
        for stiffness in ("local", "average"):
            energy = moduli_of(system, predict(system, order, stiffness=stiffness,
                                               diagnostics=False))[1]
            assert energy.K >= ref.K * (1 - 1e-12) and energy.G >= ref.G * (1 - 1e-12)
    system.destroy()


def test_order_one_against_a_hand_solved_3x3_system():
    """m = 1: only p moves, its neighbours keep the mean field. Minimise the energy of
    p's contacts over (u1, u2, w) with Eqs. 3-4 written out here, from p's side."""
    kn, kt = 1.0, 0.4
    packing = perturbed_lattice(4, 4, seed=7, keep_fraction=0.8)
    network = build_network(packing)
    system = GlobalSystem(network, ContactLaw(kn, kt))
    prediction = predict(system, 1, diagnostics=False)
    for name in ("K", "G"):
        alpha = LOADINGS[name]
        spin = 0.5 * (alpha[1, 0] - alpha[0, 1])
        field = gathered(prediction.fields[name], system.comm).reshape(-1, 3)
        for p in range(network.n_nodes):
            a, rhs = np.zeros((3, 3)), np.zeros(3)
            for c, (tail, head) in enumerate(network.contacts):
                if p not in (tail, head):
                    continue
                other = head if p == tail else tail
                l = network.branch[c] if p == tail else -network.branch[c]
                n = l / np.linalg.norm(l)
                t = np.array([-n[1], n[0]])
                s = kn * np.outer(n, n) + kt * np.outer(t, t)
                rp, rq = network.radius[p], network.radius[other]
                # Delta = U^q - U^p - (R^p w^p + R^q w^q) t; fluctuations of q are zero
                jac = np.column_stack([-np.eye(2), -rp * t])  # d Delta / d (u^p, w^p)
                delta_affine = alpha @ l - spin * (rp + rq) * t
                a += jac.T @ s @ jac
                rhs -= jac.T @ s @ delta_affine
            np.testing.assert_allclose(field[p], np.linalg.solve(a, rhs),
                                       atol=1e-12 * np.abs(rhs).max() / np.abs(a).max())
    system.destroy()


def test_unfiltered_pinv_close_to_filtered():
    """Section 5.4 on a disordered network where the Section 4 filter removes 1.4 % of the
    contacts (25 of 1819) and 21 of 900 particles. Measured here (kt/kn = 0.5): exact
    moduli differ by 0.04 %; the stress-based sub-assembly moduli (unfiltered + pinv vs
    filtered) by at most 0.7 % (K) and 1.4 % (G) for m = 1..3. The paper's < 0.1 % (on
    DEM packings) is not reached on this non-mechanical test network; the energy-based
    values differ more (up to 16 %): floppy dangling particles solved in different patches
    leave inconsistent contact energies."""
    packing = perturbed_lattice(30, 30, seed=3, keep_fraction=0.68)
    law = ContactLaw(1.0, 0.5)
    filtered = GlobalSystem(build_network(packing, filtering=True), law)
    unfiltered = GlobalSystem(build_network(packing, filtering=False), law)
    assert unfiltered.network.n_contacts - filtered.network.n_contacts == 25
    for order in (1, 2, 3):
        a = moduli_of(filtered, predict(filtered, order, diagnostics=False))[0]
        pred = predict(unfiltered, order, singular="pinv", diagnostics=False)
        assert pred.diagnostics["patches"]["discarded_modes"] > 0  # there are null modes
        b = moduli_of(unfiltered, pred)[0]
        assert abs(b.K / a.K - 1) < 0.01 and abs(b.G / a.G - 1) < 0.02
    filtered.destroy()
    unfiltered.destroy()


# -- no silent wrong answers ------------------------------------------------------------
def test_suspicious_subassembly_predictions_are_flagged(shared_tmp):
    """The shipped perturbed lattice at kt/kn = 1e8, m = 4: the stress-based G is huge and
    negative (the method's own failure at large kt/kn); it must be flagged and warned of."""
    text = f"""
[packing]
file = "{ROOT / 'inputs' / 'perturbed_lattice_N400.h5'}"
[contact]
kt_over_kn = [1e8]
[analysis]
methods = ["subassembly"]
orders = [4]
predictors = ["stress"]
[output]
dir = "out"
xdmf = false
"""
    path = shared_tmp / "scene.toml"
    if MPI.COMM_WORLD.Get_rank() == 0:
        path.write_text(text)
    MPI.COMM_WORLD.Barrier()
    records = run(scenes.load(path), fresh=True)
    sub = [r for r in records if r["method"] == "subassembly"][0]
    assert sub["G"] < 0 and "negative G" in sub["flags"]
    assert any("outside [-1, 1]" in f for f in sub["flags"])
    meta = json.loads((shared_tmp / "out" / "results.json").read_text())["metadata"]
    assert any("negative G" in w for w in meta["warnings"])
    glob = [r for r in records if r["method"] == "global"]
    assert all(r["G"] > 0 for r in glob)


# -- MPI ---------------------------------------------------------------------------------
@pytest.mark.parametrize("stiffness,singular", [("local", "filter"), ("average", "pinv")])
def test_one_rank_and_all_ranks_agree(stiffness, singular):
    """COMM_WORLD (2 ranks under mpiexec) against COMM_SELF in the same process."""
    network = build_network(perturbed_lattice(12, 10, seed=5, keep_fraction=0.72))
    law = ContactLaw(1.0, 0.2)
    results = []
    for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
        system = GlobalSystem(network, law, comm)
        prediction = predict(system, 3, stiffness=stiffness, singular=singular, diagnostics=True)
        fields = {k: gathered(v, comm) for k, v in prediction.fields.items()}
        results.append((moduli_of(system, prediction), fields, prediction.diagnostics))
        system.destroy()
    (mw, fw, dw), (ms, fs, ds) = results
    for a, b in zip(mw, ms):
        np.testing.assert_allclose([a.K, a.G], [b.K, b.G], rtol=1e-10)
    for name in fw:
        np.testing.assert_allclose(fw[name], fs[name], rtol=0, atol=1e-10 * np.abs(fs[name]).max())
    assert dw["N_avg"] == ds["N_avg"]
    assert dw["condition"]["count_above_1e8"] == ds["condition"]["count_above_1e8"]
    np.testing.assert_allclose(dw["condition"]["quantiles"]["max"],
                               ds["condition"]["quantiles"]["max"], rtol=1e-8)


def one_node_network():
    """One particle touching its own images across a unit box (built by hand: a packing
    file may not hold self-contacts). On 2 ranks, rank 0 owns no node."""
    branch = np.array([[1.0, 0.0], [0.5, np.sqrt(3) / 2]])
    normal, tangent, length = dimension(2).contact_frames(branch)
    return Network(packing=types.SimpleNamespace(box=np.array([1.0, np.sqrt(3) / 2])),
                   filtering=None, particle=np.array([0]), contacts=np.array([[0, 0], [0, 0]]),
                   contact_id=np.arange(2), branch=branch, normal=normal, tangent=tangent,
                   length=length, radius=np.array([0.5]), position=np.zeros((1, 2)))


@pytest.mark.parametrize("kt", [0.0, 0.5])
def test_rank_without_particles(kt):
    network = one_node_network()
    system = GlobalSystem(network, ContactLaw(1.0, kt))
    prediction = predict(system, 2, exact={})
    assert prediction.point_data["N_inner"].shape == (system.layout.node_end
                                                      - system.layout.node_start,)
    stress, energy = moduli_of(system, prediction)
    assert np.isfinite([stress.K, stress.G, energy.K, energy.G]).all()
    assert prediction.diagnostics["N_avg"] == 1.0
    system.destroy()


def test_diagnostics_are_json_and_point_data_sized():
    import json

    network = build_network(perturbed_lattice(8, 8, seed=1, keep_fraction=0.75))
    system = GlobalSystem(network, ContactLaw(1.0, 0.1))
    exact = solve_global(system, loadings=("K", "G")).fields
    prediction = predict(system, 2, exact=exact, diagnostics=True)
    json.dumps(prediction.diagnostics)
    n_owned = system.layout.node_end - system.layout.node_start
    for name, value in prediction.point_data.items():
        assert value.shape[0] == n_owned, name
    assert {"N_inner", "condition", "worst_mode", "deviation_u_K", "deviation_w_G"} <= set(
        prediction.point_data)
    worst = system.comm.allreduce(float(np.abs(prediction.point_data["worst_mode"]).sum()))
    assert worst > 0
    share = prediction.diagnostics["fluctuation"]["G"]
    assert 0 <= share["translation_share"] <= 1
    with pytest.raises(ValueError):
        predict(system, 1, stiffness="mean")
    system.destroy()


def test_ring_elimination_equals_dense_cholesky():
    """The block (ring by ring) elimination and the dense Cholesky give the same field."""
    network = build_network(perturbed_lattice(12, 12, seed=6, keep_fraction=0.75))
    for kt in (0.0, 0.5):
        system = GlobalSystem(network, ContactLaw(1.0, kt))
        for order in (1, 3, 5):
            dense = predict(system, order, kernel="dense", diagnostics=False)
            rings = predict(system, order, kernel="rings", ring_min=0, diagnostics=False)
            for name in dense.fields:
                a = gathered(dense.fields[name], system.comm)
                b = gathered(rings.fields[name], system.comm)
                np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * np.abs(a).max())
        system.destroy()


def test_lapack_cholesky_binding_against_numpy():
    from granfem.solvers.patches import cholesky_in_place

    rng = np.random.default_rng(3)
    m = rng.standard_normal((7, 7))
    a = m @ m.T + 7 * np.eye(7)
    u = a.copy()
    assert cholesky_in_place(u) == 0
    np.testing.assert_allclose(np.triu(u), np.linalg.cholesky(a).T, rtol=1e-12, atol=1e-12)
    singular = np.ones((3, 3))
    assert cholesky_in_place(singular) > 0  # not positive definite: LAPACK's info


def test_native_kernels_build_from_source(tmp_path):
    """The C kernels compile with the machine's gcc and LAPACK, and the built library
    factorises like numpy (a fresh build, not the installed one)."""
    import ctypes

    from granfem import native

    lib = ctypes.CDLL(str(native.build(tmp_path / "kernels.so")))
    lib.cholesky_upper.restype = ctypes.c_int
    lib.cholesky_upper.argtypes = [native.F64, native.INT]
    a = np.array([[4.0, 2.0], [2.0, 3.0]])
    u = a.copy()
    assert lib.cholesky_upper(u, 2) == 0
    np.testing.assert_allclose(np.triu(u), np.linalg.cholesky(a).T, rtol=1e-14)

"""The exact floppy-mode count (granfem.model.rigidity) against hand counts and against the
dense null space of the global matrix (eigenvalues below 1e-10 of the largest, with a gap to
the next checked), for bars (k_t = 0) and for pinned bodies (k_t > 0, contact-point lever
arms; the paper's radius arms stiffen some pin modes by the overlap and are bounded).
MUMPS's null pivots on the shipped loose packing are bounded by the same count."""

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from mpi4py import MPI

from granfem.model import rigidity
from granfem.model.network import build_network
from granfem.packing.io import Packing, read_packing
from granfem.packing.lattice import perturbed_cubic_lattice, perturbed_lattice
from granfem.solvers.assembly import ContactLaw
from granfem.solvers.global_solve import solve_global
from granfem.solvers.petsc import GlobalSystem

pytestmark = pytest.mark.serial  # no collective code: runs in the one-rank pass

ROOT = Path(__file__).resolve().parents[1]
NULL = 1e-12  # eigenvalue / largest row sum counted as zero (the zeros here are ~1e-16)
GAP = 1e-9    # ... and nothing between NULL and GAP (the count is not a threshold's guess)


def dense_spectrum(system, network, kt) -> np.ndarray:
    """Eigenvalues of the global matrix over its largest row sum (rotations scaled by the
    radius: same units)."""
    ai, aj, av = system.matrix.getValuesCSR()
    a = sp.csr_matrix((av, aj, ai)).toarray()
    if kt > 0:
        dim = network.dim
        scale = np.ones((network.n_nodes, dim.dofs_per_node(True)))
        scale[:, dim.rotation] = network.radius[:, None]
        a = a * scale.ravel()[:, None] * scale.ravel()[None, :]
    return np.linalg.eigvalsh(a) / np.abs(a).sum(axis=1).max()


def null_modes(eig, d=2) -> int:
    """dim ker K - d of a spectrum from ``dense_spectrum``, with the gap checked."""
    null = int(np.sum(eig < NULL))
    assert np.sum(eig < GAP) == null, "no clean gap in the spectrum"
    return null - d


def dense_floppy_modes(network, kt, lever_arm="contact_point") -> int:
    """dim ker K - d of the global matrix."""
    system = GlobalSystem(network, ContactLaw(1.0, kt, lever_arm), MPI.COMM_SELF)
    eig = dense_spectrum(system, network, kt)
    system.destroy()
    return null_modes(eig, network.dim.translations)


def chain_packing(n: int) -> Packing:
    """n disks in a zigzag chain that closes round the periodic box in x (a winding cycle).
    Zigzag and unequal radii: a straight chain (collinear bars) or equal disks (collinear
    pins, at the midpoints of a zigzag) are special positions that lose one rank."""
    x = np.column_stack([np.arange(n) * 0.9 + 0.5, 0.5 + 0.4 * (np.arange(n) % 2)])
    contacts = np.column_stack([np.arange(n), (np.arange(n) + 1) % n])
    shift = np.zeros((n, 2), dtype=np.int64)
    shift[-1, 0] = 1
    r = 0.45 + 0.1 * np.random.default_rng(1).random(n)
    return Packing(box=np.array([0.9 * n, 10.0]), x=x, r=r, contacts=contacts,
                   shift=shift).validate()


@pytest.mark.parametrize("ends, k, rank", [
    ([[0, 1], [1, 2], [2, 0]], 2, 3),                        # a triangle of bars: rigid
    ([[0, 1], [1, 2], [2, 3], [3, 0], [0, 2], [1, 3]], 2, 5),  # K4 of bars: one redundant
    ([[0, 1], [1, 2], [2, 3], [3, 0]], 2, 4),                # a square of bars: 1 mechanism
    ([[0, 1], [0, 1], [1, 2], [1, 2], [2, 0], [2, 0]], 3, 6),  # three pinned bodies: rigid
    ([[0, 1], [0, 1], [0, 1], [0, 1]], 3, 3),                # one pair, pinned twice: 3 of 4
])
def test_hand_counts_without_winding(ends, k, rank):
    ends = np.array(ends)
    assert rigidity.pebble_game(4, ends, np.zeros_like(ends), k).sum() == rank


def test_a_winding_cycle_cannot_rotate():
    """Four bars round the torus: unbalanced, all independent (a balanced 4-cycle also has
    rank 4; the difference shows in the doubled-over pair: two bars p-q through different
    images are independent, through the same image dependent)."""
    same = rigidity.pebble_game(2, np.array([[0, 1], [0, 1]]), np.zeros((2, 2)), 2)
    images = rigidity.pebble_game(2, np.array([[0, 1], [0, 1]]), np.array([[0, 0], [1, 0]]), 2)
    assert same.sum() == 1 and images.sum() == 2


def test_chain_round_the_box_against_the_dense_null_space():
    network = build_network(chain_packing(8), filtering=False)
    assert rigidity.count(network, rotations=False).floppy_modes == 8 * 2 - 2 - 8
    assert dense_floppy_modes(network, 0.0) == 6
    assert rigidity.count(network, rotations=True).floppy_modes == dense_floppy_modes(network, 0.5)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("keep", [0.45, 0.6, 0.7, 0.8])
def test_diluted_lattices_against_the_dense_null_space(seed, keep):
    """Random networks from mechanisms to overconstrained, winding round the box."""
    network = build_network(perturbed_lattice(8, 8, seed=seed, keep_fraction=keep),
                            filtering=False)
    bars = rigidity.count(network, rotations=False)
    pins = rigidity.count(network, rotations=True)
    assert bars.floppy_modes == dense_floppy_modes(network, 0.0)
    assert pins.floppy_modes == dense_floppy_modes(network, 0.5)
    assert bars.floppy_modes >= bars.maxwell_floppy_modes
    assert pins.floppy_modes >= pins.maxwell_floppy_modes
    # the radius lever arms (overlaps of up to 0.2 R here) stiffen some pin modes, never soften
    system = GlobalSystem(network, ContactLaw(1.0, 0.5, "radius"), MPI.COMM_SELF)
    ai, aj, av = system.matrix.getValuesCSR()
    eig = np.linalg.eigvalsh(sp.csr_matrix((av, aj, ai)).toarray())
    system.destroy()
    assert np.sum(eig < NULL * eig.max()) - 2 <= pins.floppy_modes


def test_shipped_loose_packing_at_kt_zero():
    """G353 (2,000 disks, Gamma 3.53 < 4) at k_t = 0, from one dense spectrum of K: a clean
    gap; its null space, less the two translations, is the exact count and Maxwell's (no
    states of self-stress; 418 floppy modes on the first shipped file, 423 on the
    regenerated one); MUMPS's null pivots fall short of it. Rigid with rotations."""
    network = build_network(read_packing(ROOT / "inputs" / "packing_G353_N2000.h5"))
    system = GlobalSystem(network, ContactLaw(1.0, 0.0), MPI.COMM_SELF)
    eig = dense_spectrum(system, network, 0.0)
    null = int(np.sum(eig < 1e-10 * eig.max()))
    assert np.sum(eig < 1e-6 * eig.max()) == null  # a clean gap: the count is not a guess
    assert network.maxwell_floppy_modes(system.law.rotations) == null - 2
    bars = rigidity.count(network, rotations=False)
    assert bars.floppy_modes == null_modes(eig)
    assert bars.floppy_modes == bars.maxwell_floppy_modes > 400 and bars.self_stresses == 0
    solution = solve_global(system, loadings=("K",))
    assert 0 < solution.floppy_modes <= null - 2
    system.destroy()
    pins = rigidity.count(network, rotations=True)
    assert pins.floppy_modes == 0
    assert pins.self_stresses == 2 * network.n_contacts - (3 * network.n_nodes - 2)


@pytest.mark.parametrize("name, bars, pins", [("G408", 2, 2), ("G429", 0, 0)])
def test_shipped_dense_packings_unfiltered(name, bars, pins):
    """Without the Section 4 filter the frictionless packings keep one-contact particles;
    each is a mechanism of the bars (and, pivoting on its contact, of the bodies)."""
    network = build_network(read_packing(ROOT / "inputs" / f"packing_{name}_N2000.h5"),
                            filtering=False)
    assert rigidity.count(network, rotations=False).floppy_modes == bars
    assert rigidity.count(network, rotations=True).floppy_modes == pins
    filtered = build_network(read_packing(ROOT / "inputs" / f"packing_{name}_N2000.h5"))
    assert rigidity.count(filtered, rotations=False).floppy_modes == 0


# -- the numerical rank (any d): granfem.model.rigidity.rank_count ---------------------------
@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize("keep", [0.45, 0.6, 0.8])
def test_rank_count_equals_the_pebble_game_in_2d(seed, keep):
    """Two exact counts by independent means, integers against singular values: the rank of
    the kinematic matrix with contact-point arms (pins) and the periodic pebble game."""
    network = build_network(perturbed_lattice(8, 8, seed=seed, keep_fraction=keep),
                            filtering=False)
    for rotations in (False, True):
        game, rank = rigidity.count(network, rotations), rigidity.rank_count(network, rotations)
        assert rank.floppy_modes == game.floppy_modes and rank.rank == game.rank
        assert rank.largest_zero < 1e-13 and rank.smallest_nonzero > 1e-7


@pytest.mark.parametrize("keep, filtering", [(0.4, False), (0.4, True), (0.5, False),
                                             (0.6, False)])
def test_3d_counts_against_the_dense_null_space_and_mumps(keep, filtering):
    """Diluted perturbed FCC networks (108 spheres): the rank count equals the null space of
    the assembled global matrix (PETSc's, dense; an independent path through the element),
    for k_t = 0 and, with both lever arms, k_t > 0; Maxwell's count is a lower bound and so
    are MUMPS's null pivots (a threshold's estimate)."""
    network = build_network(perturbed_cubic_lattice("face-centred cubic", 3, seed=1,
                                                    keep_fraction=keep), filtering=filtering)
    for kt, lever_arm in ((0.0, "radius"), (0.5, "contact_point"), (0.5, "radius")):
        count = rigidity.rank_count(network, kt > 0, lever_arm=lever_arm)
        system = GlobalSystem(network, ContactLaw(1.0, kt, lever_arm), MPI.COMM_SELF)
        eig = dense_spectrum(system, network, kt)
        # K squares the singular values: a near-mechanism at sigma ~ 2e-5 of B (one network
        # here) sits at 3e-10 in K, so the gap is certified in B's singular values
        assert count.largest_zero < 1e-13 and count.smallest_nonzero > 1e-7
        assert np.sum(eig < NULL) - network.dim.translations == count.floppy_modes
        assert network.maxwell_floppy_modes(kt > 0) <= count.floppy_modes
        assert solve_global(system, loadings=("K",)).floppy_modes <= count.floppy_modes
        system.destroy()
    assert rigidity.floppy_modes_exact(network, False) == rigidity.rank_count(
        network, False).floppy_modes


def test_3d_count_stops_at_its_limit(monkeypatch):
    """No pebble game in 3D (ValueError); the dense rank refuses a matrix beyond its limit
    (ValueError naming it), and the study's column is then None (not counted)."""
    network = build_network(perturbed_cubic_lattice("simple cubic", 3, seed=0))
    gains = rigidity.periodic_gains(network)
    with pytest.raises(ValueError, match="no pebble game"):
        rigidity.pebble_game(network.n_nodes, network.contacts, gains, 3)
    with pytest.raises(ValueError, match="RANK_DOFS_LIMIT"):
        rigidity.rank_count(network, False, limit=50)
    assert rigidity.floppy_modes_exact(network, True) == 0
    monkeypatch.setattr(rigidity, "RANK_DOFS_LIMIT", 50)
    monkeypatch.setattr(rigidity, "_COUNTS", {})
    assert rigidity.floppy_modes_exact(network, True) is None

"""The filtering rule in d dimensions (granfem.packing.filtering; derived in
docs/filtering_3d.md) against the exact floppy-mode count by the numerical rank of the
kinematic matrix (granfem.model.rigidity.numerical_count, rank_count).

- hand-built configurations (a particle held by 0..d contacts, special positions, the line a
  two-contact sphere turns about with k_t > 0, a pair, a chain, Fig. 4 right) whose counts are
  derived by hand in the docs, asserted exactly, with both lever arms, and the filter's
  removals on them (their held neighbours are part of a rigid core, a complete graph);
- an FCC crystal with one more sphere in an octahedral hole, periodic, end to end (packing,
  filter, network, count, MUMPS's null pivots);
- diluted perturbed FCC and simple cubic networks: every cluster the filter removes is a real
  mechanism (k_t = 0; and with k_t > 0 where criterion 1 alone removed it), and the count
  after filtering obeys F_raw <= F_filtered + the removed clusters' own modes;
- 2D unchanged: every shipped 2D packing filters to its stored mask and counts.
"""

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from mpi4py import MPI

from granfem.dimension import dimension, of_packing
from granfem.model import rigidity
from granfem.model.element import LEVER_ARMS, lever_arms
from granfem.model.network import build_network, network_of
from granfem.packing.filtering import CRITERIA, filter_contacts, removed_clusters
from granfem.packing.io import Packing, read_packing
from granfem.packing.lattice import fcc_lattice, perturbed_cubic_lattice
from granfem.solvers.assembly import ContactLaw
from granfem.solvers.global_solve import solve_global
from granfem.solvers.petsc import GlobalSystem

pytestmark = pytest.mark.serial  # no collective code: runs in the one-rank pass

ROOT = Path(__file__).resolve().parents[1]
GAP = (1e-13, 1e-7)  # zeros below, non-zeros above (round-off leaves zeros near 1e-16)

# floppy modes (k_t = 0, k_t > 0) of one particle held by k contacts in general position to
# fixed neighbours (docs/filtering_3d.md): d - k translations; with rotations the rigid
# motions that fix k points, rotations about their span: (d - k + 1)(d - k) / 2
HELD = {(2, 0): (2, 3), (2, 1): (1, 1), (2, 2): (0, 0),
        (3, 0): (3, 6), (3, 1): (2, 3), (3, 2): (1, 1), (3, 3): (0, 0)}


class Configuration:
    """Free particles and held neighbours in open space (no periodic image): centres, radii
    and contacts; the held ones form a rigid core, which for the filter is a complete graph
    (every core particle then keeps more than d + 1 contacts)."""

    def __init__(self, d: int, seed: int = 0):
        self.d, self.rng = d, np.random.default_rng(seed)
        self.x, self.r, self.free, self.contacts = [], [], [], []

    def add(self, centre, free: bool, radius: float = 0.5) -> int:
        self.x.append(np.asarray(centre, dtype=float))
        self.r.append(radius)
        self.free.append(free)
        return len(self.x) - 1

    def touch(self, p: int, q: int):
        self.contacts.append((p, q))

    def hold(self, p: int, direction=None) -> int:
        """A held neighbour of p along ``direction`` (random if None), overlapping it."""
        if direction is None:
            direction = self.rng.normal(size=self.d)
        direction = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
        q = self.add(self.x[p] + 0.95 * direction, free=False)
        self.touch(p, q)
        return q

    def count(self, rotations: bool, lever_arm: str = "radius") -> rigidity.RankCount:
        """Floppy modes of the free particles, the held ones fixed (numerical rank)."""
        dim, b = self.kinematics(rotations, lever_arm)
        return rigidity.numerical_count(len(self.x), self.contacts, b, dim,
                                        held=~np.array(self.free))

    def kinematics(self, rotations: bool, lever_arm: str):
        """The element's rows (granfem.dimension) of every contact."""
        dim, x, r = dimension(self.d), np.array(self.x), np.array(self.r)
        p, q = np.array(self.contacts, dtype=np.int64).reshape(-1, 2).T
        normal, tangent, length = dim.contact_frames(x[q] - x[p])
        arms = lever_arms(r[p], r[q], length, lever_arm)
        return dim, dim.kinematic_matrix(normal, tangent, arms, rotations)

    def filter(self):
        """The filter on the contacts and the core's complete graph, padded with particles
        of the core's (graph only) to d + 3, so that each core particle has more than d + 1
        contacts and no criterion touches it. The configuration's contacts come first."""
        n = len(self.x)
        core = np.flatnonzero(~np.array(self.free)).tolist()
        core += list(range(n, n + max(0, self.d + 3 - len(core))))
        inner = [(a, b) for i, a in enumerate(core) for b in core[i + 1:]]
        contacts = np.array(self.contacts + inner)
        result = filter_contacts(max(core) + 1, contacts, dimension(self.d))
        assert result.keep[len(self.contacts):].all()  # the core is never touched
        return result


def star(d: int, k: int, directions=None, seed: int = 0) -> Configuration:
    """One free particle with k held neighbours (generic directions unless given); with
    k = 0 a held particle it does not touch (a rattler beside a fixed network)."""
    conf = Configuration(d, seed)
    p = conf.add(np.zeros(d), free=True)
    if not k:
        conf.add(np.full(d, 3.0), free=False)
    for i in range(k):
        conf.hold(p, None if directions is None else directions[i])
    return conf


def removed(result) -> dict:
    return {c: n for c, n in result.removed_contacts.items() if n}


@pytest.mark.parametrize("lever_arm", LEVER_ARMS)
@pytest.mark.parametrize("d, k", sorted(HELD))
def test_a_particle_held_by_k_contacts(d, k, lever_arm):
    """A particle with k < d contacts is a mechanism with and without k_t, whatever the
    rest does; with d contacts it is held: the filter's criterion 1 removes exactly k < d."""
    conf = star(d, k, seed=10 * d + k)
    for rotations, expected in zip((False, True), HELD[d, k]):
        count = conf.count(rotations, lever_arm)
        assert count.floppy_modes == expected, (rotations, count)
        assert count.largest_zero < GAP[0] and (not count.rank or count.smallest_nonzero > GAP[1])
    if k:
        result = conf.filter()
        assert removed(result) == ({CRITERIA[0]: k} if k < d else {})
        assert result.removed_by[0] == (0 if k < d else -1)  # criterion 1, or kept


@pytest.mark.parametrize("d, directions, expected", [
    (3, [[1, 0, 0], [-1, 0, 0]], (2, 1)),            # opposite: both normals on one line
    (3, [[1, 0, 0], [-0.5, 0.8, 0], [-0.5, -0.8, 0]], (1, 0)),  # coplanar: a frictionless
    (3, [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], (1, 0)),  # sphere in equilibrium
    (2, [[1, 0], [-1, 0]], (1, 0)),                  # collinear: a frictionless disk
])
def test_special_positions_the_topological_rule_keeps(d, directions, expected):
    """Normals that do not span R^d leave translations free with k_t = 0 (d normals in a
    hyperplane: one); contact points on a sphere are never collinear, so k_t > 0 holds d of
    them. The filter sees only the graph: it keeps these (counted, not removed)."""
    conf = star(d, len(directions), directions)
    for lever_arm in LEVER_ARMS:
        assert (conf.count(False, lever_arm).floppy_modes,
                conf.count(True, lever_arm).floppy_modes) == expected
    assert removed(conf.filter()) == ({CRITERIA[0]: 2} if len(directions) < d else {})


@pytest.mark.parametrize("lever_arm", LEVER_ARMS)
def test_two_contact_sphere_turns_about_the_line_through_its_contact_points(lever_arm):
    """k_t > 0, a sphere with two contacts (neighbours fixed): 6 DOFs, 6 constraints, yet one
    floppy mode: contact i fixes the sphere's material point c_i = X + a_i n_i, and a rigid
    body with two fixed points turns about the line through them. The null vector is that
    rotation: w along c_2 - c_1, u = w x (X - c_1)."""
    conf = star(3, 2, seed=7)
    conf.r[1] = 0.6  # unequal lever arms: the contact points are not symmetric
    count = conf.count(True, lever_arm)
    assert count.floppy_modes == 1 and count.rank == 5 and count.self_stresses == 1
    dim, b = conf.kinematics(True, lever_arm)
    width = dim.dofs_per_node(True)
    matrix = rigidity.compatibility_matrix(3, np.array(conf.contacts), b).toarray()[:, :width]
    null = np.linalg.svd(matrix)[2][-1]
    x = np.array(conf.x)
    normal = (x[1:] - x[0]) / np.linalg.norm(x[1:] - x[0], axis=1)[:, None]
    arms = lever_arms(np.full(2, conf.r[0]), np.array(conf.r[1:]),
                      np.linalg.norm(x[1:] - x[0], axis=1), lever_arm)[:, 0]
    points = x[0] + arms[:, None] * normal
    axis = (points[1] - points[0]) / np.linalg.norm(points[1] - points[0])
    expected = np.concatenate([np.cross(axis, x[0] - points[0]), axis])
    expected /= np.linalg.norm(expected)
    assert abs(abs(null @ expected) - 1.0) < 1e-12
    assert np.abs(matrix @ expected).max() < 1e-14


def pair(d: int) -> Configuration:
    """Two free particles in contact, each with d - 1 held neighbours: d contacts each."""
    conf = Configuration(d, seed=3)
    a = conf.add(np.zeros(d), free=True)
    b = conf.add(0.95 * np.eye(d)[0], free=True)
    conf.touch(a, b)
    for p in (a, b):
        for _ in range(d - 1):
            conf.hold(p)
    return conf


def chain(d: int, k: int) -> Configuration:
    """k free particles in a zigzag chain between two held ends: two contacts each."""
    conf = Configuration(d, seed=4)
    up = np.eye(d)[1] * 0.3 + (np.eye(d)[2] * 0.2 if d > 2 else 0)
    ends = [conf.add(-0.95 * np.eye(d)[0], free=False)]
    for i in range(k):
        ends.append(conf.add(0.9 * i * np.eye(d)[0] + (i % 2) * up, free=True))
        conf.touch(ends[-2], ends[-1])
    conf.touch(ends[-1], conf.add(0.9 * k * np.eye(d)[0] + (k % 2) * up, free=False))
    return conf


def fig4_right(d: int) -> Configuration:
    """Fig. 4 right in d dimensions: a free particle r with d + 1 contacts, d - 1 of them
    held, two to free particles g1, g2 that have d - 1 held neighbours each (d contacts)."""
    conf = Configuration(d, seed=5)
    r = conf.add(np.zeros(d), free=True)
    for _ in range(d - 1):
        conf.hold(r)
    for sign in (1, -1):
        g = conf.add(sign * 0.95 * np.eye(d)[0], free=True)
        conf.touch(r, g)
        for _ in range(d - 1):
            conf.hold(g)
    return conf


# (configuration, d) -> (floppy modes k_t = 0, k_t > 0; hand counts of docs/filtering_3d.md),
# and the filter's removals (contacts per criterion)
CLUSTERS = {
    ("pair", 2): ((1, 0), {CRITERIA[1]: 3}),            # 4 - 3; the 3-hinged arch
    ("pair", 3): ((1, 0), {CRITERIA[1]: 5}),            # 6 - 5; 12 - 15 generic
    ("chain", 2): ((2, 1), {CRITERIA[1]: 4}),           # 2k - (k + 1); 3k - 2 (k + 1)
    ("chain", 3): ((5, 6), {CRITERIA[0]: 4}),           # 3k - (k + 1); 3k - 3 (pins)
    ("fig4_right", 2): ((1, 0), {CRITERIA[0]: 2, CRITERIA[2]: 3}),  # 6 - 5; 9 - 10
    ("fig4_right", 3): ((1, 0), {CRITERIA[0]: 4, CRITERIA[2]: 4}),  # 9 - 8; 18 - 24
}


@pytest.mark.parametrize("lever_arm", LEVER_ARMS)
@pytest.mark.parametrize("name, d", sorted(CLUSTERS))
def test_clusters_the_criteria_remove(name, d, lever_arm):
    """Criteria 2 and 3 remove clusters with one floppy mode more than their contacts hold
    with k_t = 0 (a mechanism whatever the rest does) that k_t > 0 holds (near-singular, the
    paper's Fig. 4); a chain of two-contact particles is criterion 2's in 2D and criterion
    1's in 3D. Every free particle becomes a rattler."""
    conf = {"pair": pair, "chain": lambda d: chain(d, 3), "fig4_right": fig4_right}[name](d)
    counts, removals = CLUSTERS[name, d]
    assert (conf.count(False, lever_arm).floppy_modes,
            conf.count(True, lever_arm).floppy_modes) == counts
    result = conf.filter()
    assert removed(result) == removals
    free = np.array(conf.free)
    assert not result.active[:len(free)][free].any() and result.active[:len(free)][~free].all()


def octahedral_sphere(directions) -> Packing:
    """A 2 x 2 x 2 FCC crystal (32 spheres, 12 contacts each: rigid) and one more sphere in
    the octahedral hole at the cell centre, touching the neighbours along ``directions``
    (of +-x, +-y, +-z, at half a cell)."""
    base = fcc_lattice(2, 2, 2)
    cell = base.box[0] / 2
    hole = np.full(3, 0.5 * cell)
    x = np.vstack([base.x, hole])
    contacts, shift = [], []
    for direction in directions:
        target = hole + 0.5 * cell * np.asarray(direction, dtype=float)
        image = np.floor(target / base.box + 1e-9).astype(int)
        j = int(np.argmin(np.linalg.norm(base.x - (target - image * base.box), axis=1)))
        contacts.append((len(base.x), j))
        shift.append(image)
    return Packing(box=base.box, x=x, r=np.append(base.r, 0.22),
                   contacts=np.vstack([base.contacts, contacts]),
                   shift=np.vstack([base.shift, shift])).validate()


@pytest.mark.parametrize("directions, expected", [
    ([[1, 0, 0]], (2, 3)),
    ([[1, 0, 0], [0, 1, 0]], (1, 1)),
    ([[1, 0, 0], [0, 1, 0], [0, 0, 1]], (0, 0)),
    ([[1, 0, 0], [-1, 0, 0], [0, 1, 0]], (1, 0)),  # coplanar normals: kept, counted
])
def test_periodic_crystal_with_a_sphere_in_a_hole(directions, expected):
    """End to end: the packing's network (unfiltered) has exactly the extra sphere's floppy
    modes (rank_count and the floppy_modes_exact column, which in 3D is the rank count;
    MUMPS's null pivots at most that; Maxwell's count a lower bound); filtered, the sphere
    with fewer than 3 contacts is a rattler and the crystal is rigid."""
    packing = octahedral_sphere(directions)
    raw = build_network(packing, filtering=False)
    filtered = build_network(packing)
    for rotations, floppy in zip((False, True), expected):
        count = rigidity.rank_count(raw, rotations)
        assert count.floppy_modes == floppy == rigidity.floppy_modes_exact(raw, rotations)
        assert count.maxwell_floppy_modes <= floppy
        assert rigidity.rank_count(raw, rotations, lever_arm="radius").floppy_modes == floppy
        system = GlobalSystem(raw, ContactLaw(1.0, 0.5 if rotations else 0.0), MPI.COMM_SELF)
        pivots = solve_global(system, loadings=("K",)).floppy_modes
        system.destroy()
        assert pivots <= floppy
        after = rigidity.rank_count(filtered, rotations).floppy_modes
        assert after == (floppy if len(directions) == 3 else 0)
    assert filtered.n_nodes == raw.n_nodes - (len(directions) < 3)
    assert filtered.filtering.removed_contacts[CRITERIA[0]] == (len(directions) < 3) * len(
        directions)


def two_colouring(n_nodes, contacts):
    """s_p = +-1 with s_p = -s_q on every contact, or None if the graph has an odd cycle."""
    sign = np.zeros(n_nodes, dtype=int)
    neighbours = [[] for _ in range(n_nodes)]
    for p, q in contacts:
        neighbours[p].append(q)
        neighbours[q].append(p)
    for start in range(n_nodes):
        if sign[start]:
            continue
        sign[start], queue = 1, [start]
        while queue:
            p = queue.pop()
            for q in neighbours[p]:
                if not sign[q]:
                    sign[q] = -sign[p]
                    queue.append(q)
                elif sign[q] == sign[p]:
                    return None
    return sign


@pytest.mark.parametrize("cells, bipartite", [(4, True), (3, False)])
def test_gear_modes_of_a_bipartite_network(cells, bipartite):
    """With k_t > 0, a network whose contact graph has no odd cycle turns as a train of
    gears: u = 0, w^p = s_p omega / R_p (s = +-1 alternating), so a^p w^p + a^q w^q = 0 at
    every contact with either lever arm: d (d - 1) / 2 floppy modes (omega in R^3) that no
    local rule sees (docs/filtering_3d.md). A perturbed simple cubic network of 4 cells a
    side is bipartite, one of 3 cells is not (its periodic lines are odd cycles): 3 and 0."""
    network = build_network(perturbed_cubic_lattice("simple cubic", cells, seed=0))
    sign = two_colouring(network.n_nodes, network.contacts)
    assert (sign is not None) == bipartite
    dim = network.dim
    for lever_arm in LEVER_ARMS:
        count = rigidity.rank_count(network, True, lever_arm=lever_arm)
        assert count.floppy_modes == (dim.n_rotations if bipartite else 0)
        assert count.floppy_modes == rigidity.rank_count(network, True).floppy_modes
    if bipartite:
        b = dim.kinematic_matrix(network.normal, network.tangent, network.arms("radius"), True)
        matrix = rigidity.compatibility_matrix(network.n_nodes, network.contacts, b)
        for omega in np.eye(dim.d):
            w = np.zeros((network.n_nodes, dim.dofs_per_node(True)))
            w[:, dim.rotation] = sign[:, None] * omega / network.radius[:, None]
            assert np.abs(matrix @ w.ravel()).max() < 1e-14
    assert filter_contacts(network.n_nodes, network.contacts, dim).keep.all()


def cluster_counts(packing, result, raw):
    """For each removed cluster: the criteria that removed its particles, its contacts and
    its floppy modes with the rest of the unfiltered network held (k_t = 0, k_t > 0)."""
    node_of = np.full(packing.n_particles, -1)
    node_of[raw.particle] = np.arange(raw.n_nodes)
    out = []
    for cluster in removed_clusters(packing.n_particles, packing.contacts, result):
        held = np.ones(raw.n_nodes, dtype=bool)
        held[node_of[cluster]] = False
        touching = np.isin(packing.contacts, cluster).any(axis=1).sum()
        out.append((set(result.removed_by[cluster].tolist()), len(cluster), int(touching),
                    *(rigidity.rank_count(raw, r, held=held).floppy_modes for r in (0, 1))))
    return out


NETWORKS = [("face-centred cubic", keep, seed) for keep in (0.35, 0.42, 0.5) for seed in (0, 1)]
NETWORKS += [("simple cubic", 0.9, seed) for seed in (0, 1)]


@pytest.mark.parametrize("kind, keep, seed", NETWORKS)
def test_removed_clusters_are_mechanisms_on_diluted_lattices(kind, keep, seed):
    """Random 3D contact networks from floppy to rigid (perturbed FCC, 3 cells a side, 108
    spheres; simple cubic, 4 a side): every cluster the filter removes has at least one
    floppy mode of its own with k_t = 0 (with the rest held: a real mechanism of the
    unfiltered network), and also with k_t > 0 where criterion 1 alone removed it; a single
    particle has exactly the hand count of its contacts. The whole network's count before
    and after filtering: F_raw <= F_filtered + the clusters' own modes (equal unless a
    removed cluster braced the rest), and Maxwell's count a lower bound."""
    n = 3 if kind.startswith("face") else 4
    packing = perturbed_cubic_lattice(kind, n, seed=seed, keep_fraction=keep)
    dim = of_packing(packing)
    result = filter_contacts(packing.n_particles, packing.contacts, dim)
    raw = build_network(packing, filtering=False)
    clusters = cluster_counts(packing, result, raw)
    for criteria, size, touching, kt0, kt1 in clusters:
        assert kt0 >= 1, (criteria, size)
        if criteria == {0}:
            assert kt1 >= 1, (criteria, size)
        if size == 1:
            assert (kt0, kt1) == HELD[dim.d, touching]
    counts = [rigidity.rank_count(raw, r) for r in (False, True)]
    filtered = network_of(packing, result) if result.active.any() else None
    for rotations, count in enumerate(counts):
        assert count.largest_zero < GAP[0] and count.smallest_nonzero > GAP[1]
        assert count.floppy_modes >= count.maxwell_floppy_modes
        after = rigidity.rank_count(filtered, rotations).floppy_modes if filtered else 0
        assert count.floppy_modes <= after + sum(c[3 + rotations] for c in clusters)
    assert sum(result.removed_particles.values()) == np.sum(result.removed_by >= 0)


SHIPPED_2D = sorted(p.name for p in (ROOT / "inputs").glob("packing_G*.h5"))  # the disks


@pytest.mark.parametrize("name", SHIPPED_2D)
def test_shipped_2d_packings_filter_as_stored(name):
    """The dimension-aware rule is the paper's in 2D: every shipped packing keeps the mask
    and the per-criterion counts the generator stored when it was made."""
    packing = read_packing(ROOT / "inputs" / name)
    result = filter_contacts(packing.n_particles, packing.contacts, of_packing(packing))
    with h5py.File(ROOT / "inputs" / name) as f:
        np.testing.assert_array_equal(result.keep, f["filter_keep"][()])
        assert result.removed_contacts == json.loads(
            f.attrs["stat_filter_removed_by_criterion.json"])
        assert result.removed_particles == json.loads(
            f.attrs["stat_filter_rattlers_by_criterion.json"])


def test_g408_filter_result_unchanged():
    """The whole FilterResult of inputs/packing_G408_N2000.h5 as the 2D code gave it before
    the rule took the dimension (recorded from commit e8b0eef)."""
    packing = read_packing(ROOT / "inputs" / "packing_G408_N2000.h5")
    result = filter_contacts(packing.n_particles, packing.contacts, of_packing(packing))
    assert hashlib.sha1(result.keep.tobytes()).hexdigest()[:16] == "8fa11867310a7004"
    assert result.summary() == {
        "rattlers_in_file": 108, "contacts_kept": 3854, "particles_kept": 1890,
        "removed_contacts": {CRITERIA[0]: 2, CRITERIA[1]: 0, CRITERIA[2]: 0},
        "removed_particles": {CRITERIA[0]: 2, CRITERIA[1]: 0, CRITERIA[2]: 0}}

"""Generation protocols, statistics of the shipped packings, the Section 4 filtering on
hand-made networks, checkpoints and the parameter cache."""

from pathlib import Path

import numpy as np
import pytest

from granfem.dimension import dimension
from granfem.generator.generate import (
    contact_distribution,
    generate,
    generate_cached,
    packing_statistics,
    params_key,
    stored_contact_forces,
)
from granfem.generator.protocol import generator_versions
from granfem.model.equilibrium import residual
from granfem.packing.filtering import filter_contacts
from granfem.packing.io import read_packing

pytestmark = pytest.mark.serial  # no collective code: runs in the one-rank pass

INPUTS = Path(__file__).resolve().parents[1] / "inputs"
DISKS = dimension(2)  # the paper's (2D) criteria on hand-built contact graphs
PAPER = {"G353": 3.53, "G408": 4.08, "G408f": 4.08, "G429": 4.29}


def core(k=5):
    """A complete graph on k particles: every particle has k - 1 >= 4 contacts."""
    return [(i, j) for i in range(k) for j in range(i + 1, k)]


def test_filter_chain_of_two_contact_particles():
    # core 0..4, chain 0 - 5 - 6 - 1 (Fig. 4 left): 5 and 6 have two contacts each
    contacts = np.array(core() + [(0, 5), (5, 6), (6, 1)])
    fr = filter_contacts(7, contacts, DISKS)
    assert fr.keep.tolist() == [True] * 10 + [False] * 3
    assert fr.removed_contacts == {"min_two_contacts": 0, "no_two_contact_chains": 3,
                                   "three_contact_stability": 0}
    assert fr.active.tolist() == [True] * 5 + [False] * 2


def test_filter_fig4_right():
    # red particle 5 with three contacts: to core particle 0 and to green 6, 7, each of which
    # has one more contact with the core -> 5 loses its contacts, then 6 and 7 have one each
    contacts = np.array(core() + [(5, 0), (5, 6), (5, 7), (6, 1), (7, 2)])
    fr = filter_contacts(8, contacts, DISKS)
    assert fr.keep.tolist() == [True] * 10 + [False] * 5
    assert fr.removed_contacts["three_contact_stability"] == 3
    assert fr.removed_contacts["min_two_contacts"] == 2
    assert fr.removed_contacts["no_two_contact_chains"] == 0
    assert fr.active.sum() == 5


def test_filter_three_contact_particle_with_one_two_contact_neighbour_is_kept():
    # as above but green 7 has two core contacts (three in all): only one two-contact neighbour
    contacts = np.array(core() + [(5, 0), (5, 6), (5, 7), (6, 1), (7, 2), (7, 3)])
    fr = filter_contacts(8, contacts, DISKS)
    assert fr.keep.all()


def test_filter_dangling_branch_cascades():
    # 0..4 core, branch 0 - 5 - 6: 6 has one contact; once removed 5 has one
    contacts = np.array(core() + [(0, 5), (5, 6)])
    fr = filter_contacts(7, contacts, DISKS)
    assert fr.removed_contacts["min_two_contacts"] == 2
    assert fr.keep.sum() == 10
    assert fr.rattlers == 0 and fr.active.sum() == 5


def check_shipped(path, n):
    packing = read_packing(path)
    name = path.name.split("_")[1]
    stats = packing_statistics(packing)
    assert stats["N"] == n
    assert abs(stats["coordination"] - PAPER[name]) <= 0.03
    stored = packing.attrs.get("stat_coordination", packing.attrs.get("stat_gamma"))
    assert abs(stored - stats["coordination"]) <= 1e-12
    # static equilibrium, checked independently from the stored forces: Section 4's measure
    F, T, sigma = stored_contact_forces(packing)
    mean_fn = packing.extra["fn"].mean()
    assert np.linalg.norm(F, axis=1).max() <= 1e-6 * mean_fn
    assert np.abs(T).max() <= 1e-6 * mean_fn * packing.r.mean()
    assert max(residual(F, T, packing.extra["fn"], packing.r.mean())) <= 1e-6
    assert np.all(packing.extra["fn"] > 0)
    mu = packing.attrs["params"]["mu"]
    assert np.all(np.abs(packing.extra["ft"]) <= mu * packing.extra["fn"] * (1 + 1e-12))
    # the stored contacts are the geometric ones: every pair overlaps
    p, q = packing.contacts.T
    assert np.all(np.linalg.norm(packing.branch(), axis=1) < packing.r[p] + packing.r[q])
    # isotropic stress and fabric
    assert stats["stress_deviator_over_p"] <= 0.05
    assert stats["fabric_anisotropy"] <= 0.1
    theta, E = contact_distribution(packing)
    assert len(E) == 360 and abs(E.sum() * (2 * np.pi / 360) - 1) < 1e-12
    if "filter_keep" in packing.extra:
        keep = filter_contacts(packing.n_particles, packing.contacts,
                               dimension(packing.dim)).keep
        assert np.array_equal(packing.extra["filter_keep"], keep)


@pytest.mark.parametrize("name", sorted(PAPER))
def test_shipped_small_packing_statistics(name):
    check_shipped(INPUTS / f"packing_{name}_N2000.h5", 2000)


def same_compiler(packing) -> bool:
    """The file was made by this numba and LLVM (older files, without the record, by numba
    0.68.1, the only version exercised before it was recorded)."""
    made = packing.attrs.get("generator_versions", {"numba": "0.68.1"})
    now = generator_versions()
    return all(made.get(k, now[k]) == now[k] for k in ("numba", "llvmlite"))


@pytest.mark.parametrize("name", sorted(PAPER))
def test_shipped_small_packing_is_what_the_generator_makes(name):
    """Regenerating a shipped 2,000-disk packing from its stored parameters gives it again:
    bit for bit with the numba/LLVM that made it (a change to the DEM or the protocols that
    alters what a preset makes cannot pass unnoticed), otherwise the same statistics within
    the seed scatter (another compiler may round the force sums differently, and the
    trajectories are chaotic)."""
    shipped = read_packing(INPUTS / f"packing_{name}_N2000.h5")
    again = generate(shipped.attrs["params"], progress=False)
    if same_compiler(shipped):
        assert again.attrs["steps"] == shipped.attrs["steps"]
        assert np.array_equal(again.x, shipped.x) and np.array_equal(again.box, shipped.box)
        assert np.array_equal(again.contacts, shipped.contacts)
        assert np.array_equal(again.extra["fn"], shipped.extra["fn"])
        assert np.array_equal(again.extra["ft"], shipped.extra["ft"])
    else:
        a, b = again.attrs, packing_statistics(shipped)
        assert abs(a["stat_coordination"] - b["coordination"]) <= 0.05
        assert abs(a["stat_packing_fraction"] - b["packing_fraction"]) <= 0.005
        assert abs(a["stat_pressure"] / b["pressure"] - 1) <= 0.05


@pytest.mark.paper
@pytest.mark.parametrize("name", sorted(PAPER))
def test_shipped_paper_scale_packing_statistics(name):
    path = INPUTS / f"packing_{name}_N50000.h5"
    if not path.exists():
        pytest.skip(f"{path.name} not shipped")
    check_shipped(path, 50000)


def test_small_generation_statistics(tmp_path):
    packing = generate({"preset": "G408", "n": 400, "seed": 7}, progress=False)
    a = packing.attrs
    assert a["stat_N"] == 400
    assert 3.95 <= a["stat_coordination"] <= 4.25  # 400 disks: wider than the 2,000-disk +-0.03
    assert a["stat_residual"] <= 1e-6
    assert abs(a["stat_pressure"] / 3e-4 - 1) <= 0.05
    assert 0.80 <= a["stat_packing_fraction"] <= 0.87


def test_frictional_generation_is_static_and_loose():
    packing = generate({"preset": "G353", "n": 400, "seed": 2}, progress=False)
    a = packing.attrs
    assert a["stat_residual"] <= 1e-6
    assert 3.3 <= a["stat_coordination"] <= 3.8
    assert a["stat_packing_fraction"] < 0.83
    assert a["stat_sliding_fraction"] < 0.1
    # reproducible: same seed, same packing
    again = generate({"preset": "G353", "n": 400, "seed": 2}, progress=False)
    assert np.array_equal(again.x, packing.x) and np.array_equal(again.contacts, packing.contacts)


def test_checkpoint_resume(tmp_path):
    ckpt = tmp_path / "run.ckpt.npz"
    seen = []

    def interrupt(text, force=False):
        seen.append(text)
        if text.startswith("relax 2"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        generate({"preset": "G429", "n": 300, "seed": 3}, progress=interrupt, checkpoint=ckpt)
    assert ckpt.exists()
    resumed = []
    packing = generate({"preset": "G429", "n": 300, "seed": 3},
                       progress=lambda t, force=False: resumed.append(t), checkpoint=ckpt)
    assert resumed[0].startswith("resumed")
    assert not ckpt.exists()
    assert packing.attrs["stat_residual"] <= 1e-6


def test_generate_cached(tmp_path):
    params = {"preset": "G429", "n": 200, "seed": 5}
    path = generate_cached(params, tmp_path, progress=False)
    assert path.exists() and params_key(params) in path.name
    mtime = path.stat().st_mtime_ns
    assert generate_cached(params, tmp_path, progress=False) == path
    assert path.stat().st_mtime_ns == mtime
    assert params_key(dict(params, seed=6)) != params_key(params)


def test_psd_moments():
    from granfem.generator.generate import radii

    for psd in ("lognormal", "uniform"):
        d = 2 * radii(20000, psd, 1.0, 0.25, seed=0)
        assert abs(d.mean() - 1) < 0.01 and abs(d.std() / d.mean() - 0.25) < 0.01


@pytest.mark.parametrize("params, key", [
    ({"N": 10}, "N"),
    ({"psd": "bimodal"}, "psd"),
    ({"n": 2}, "n"), ({"n": 0}, "n"), ({"n": 10.5}, "n"), ({"n": "100"}, "n"),
    ({"seed": -1}, "seed"),
    ({"pressure": -1e-4}, "pressure"), ({"pressure": 0}, "pressure"),
    ({"pressure": float("nan")}, "pressure"), ({"pressure": float("inf")}, "pressure"),
    ({"protocol": "frictional", "mu": -1}, "mu"),
    ({"preset": "G353", "mu": -1}, "mu"),
    ({"preset": "G408", "mu": -1}, "mu"),
    ({"preset": "G408", "mu": 0.5}, "mu"),  # no longer silently reset to 0
    ({"protocol": "frictional", "kt_ratio": -0.5}, "kt_ratio"),
    ({"edot": 0}, "edot"), ({"eta0": 0.95}, "eta0"), ({"tol": 0}, "tol"),
    ({"alpha": True}, "alpha"), ({"engine": "yade"}, "engine"), ({"preset": "G999"}, "preset"),
    ({"stages": {"mu": 0}}, "stages"),
    ({"stages": [{"mu": 0.0, "edot": 1e-3}]}, "stages[0]"),
    ({"stages": [{"mu": 0.0, "edot": 1e-3, "eta": 0.7, "pressure": 1e-3}]}, "stages[0]"),
    ({"protocol": "frictional", "stages": [{"mu": -1.0, "edot": 1e-3, "eta": 0.7}]},
     "stages[0].mu"),
    ({"stages": [{"mu": 0.5, "edot": 1e-3, "eta": 0.7}]}, "stages[0].mu"),
    ({"stages": [{"mu": 0.0, "edot": 1e-3, "eta": 1.2}]}, "stages[0].eta"),
    ({"stages": [{"mu": 0.0, "edot": 1e-3, "eta": 0.7, "speed": 1}]}, "stages[0].speed"),
])
def test_bad_generation_parameters_name_their_key(params, key):
    """Issue 13: every bad value is refused before a DEM step, with a one-line message that
    starts with the key (``mu = -1`` ran 300 s with G353 and was reset to 0 with G408)."""
    from granfem.generator.params import GenerationParamError, resolve_params

    with pytest.raises(GenerationParamError) as err:
        resolve_params(params)
    assert err.value.key == key and str(err.value).startswith(f"{key}: ")
    assert "\n" not in str(err.value)


def test_bad_generation_parameter_in_a_scene_is_an_input_error(tmp_path):
    from granfem import scene as scenes
    from granfem.errors import InputError

    path = tmp_path / "s.toml"
    path.write_text('[packing.generate]\npreset = "G353"\nmu = -1\n')
    with pytest.raises(InputError, match="mu: a number in"):
        scenes.load(path)


def test_generate_cli_refuses_bad_values(tmp_path, capsys):
    from granfem.generator.generate import main

    assert main(["--preset", "G353", "--mu", "-1", "-o", str(tmp_path / "p.h5")]) == 2
    err = capsys.readouterr().err
    assert "mu:" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "p.h5").exists()


def test_frictionless_protocol_is_frictionless_and_cache_key_has_the_protocol_version(
        monkeypatch):
    import granfem.generator.cache as cache
    from granfem.generator.params import resolve_params

    p = resolve_params({"preset": "G408"})
    assert p["mu"] == 0.0 and p["kt_ratio"] == 0.0
    key = params_key({"preset": "G408"})
    monkeypatch.setattr(cache, "PROTOCOL_VERSION", cache.PROTOCOL_VERSION + 1)
    assert params_key({"preset": "G408"}) != key


def test_affine_pressure_slope_is_the_fixed_contact_derivative_and_bounds_the_relaxed_one():
    """dP/deta of an affine rescaling at fixed contacts, against finite differences, and
    above the slope of the relaxed (static) P(eta): the jammed-branch step of the frictionless
    search relies on this bound not to overshoot into the unjammed region."""
    from granfem.generator.generate import affine_pressure_slope, make_dem, relax, scale_to

    packing = read_packing(INPUTS / "packing_G408_N2000.h5")
    p = packing.attrs["params"]
    dem = make_dem(p, packing.x, packing.r, packing.box)
    eta0, P0 = dem.packing_fraction(), dem.pressure
    slope = affine_pressure_slope(dem)
    # compression keeps every contact (decompression opens the ones with ~zero overlap)
    contacts = dem.n_contacts_now()
    h = 1e-9 * eta0
    scale_to(dem, eta0 + h)
    assert dem.n_contacts_now() == contacts
    assert abs((dem.pressure - P0) / h / slope - 1) < 1e-5
    # relaxed: compress by 0.1 % and relax to the generator's tolerance at fixed box
    scale_to(dem, eta0 * 1.001)
    relax(dem, p, progress=lambda *a, **k: None)
    assert dem.stop_reason == "converged"
    relaxed = (dem.pressure - P0) / (dem.packing_fraction() - eta0)
    assert 0.3 * slope < relaxed < slope


def test_first_jammed_relaxation_near_jamming_is_moved_above_it():
    """Frictionless search, no jammed state yet: a relaxation still going after
    ``jam_check_steps`` at a pressure below ``jam_overshoot`` x target has landed just above
    the jamming point, and the box is compressed by ``jam_bump`` (once); without
    ``from_above`` (or above that pressure) the box is left alone."""
    from granfem.generator.generate import make_dem, relax, resolve_params, scale_to

    packing = read_packing(INPUTS / "packing_G408_N2000.h5")
    p = resolve_params(dict(packing.attrs["params"], tol=1e-12, max_relax_steps=10000,
                            jam_check_steps=1))
    quiet = lambda *a, **k: None  # noqa: E731
    for from_above, overshoot, bumped in ((True, 3.0, True), (False, 3.0, False),
                                          (True, 0.5, False)):
        dem = make_dem(p, packing.x, packing.r, packing.box)
        scale_to(dem, dem.packing_fraction() * 1.001)
        eta = dem.packing_fraction()
        relax(dem, dict(p, jam_overshoot=overshoot), quiet, from_above=from_above)
        assert dem.stop_reason == "steps"  # tol 1e-12: the budget ends every relaxation
        expected = eta * (1 + p["jam_bump"]) if bumped else eta
        assert dem.packing_fraction() == pytest.approx(expected, rel=1e-12)
        if bumped:
            assert dem.pressure > 3.0 * p["pressure"]  # far above jamming now

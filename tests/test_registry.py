"""Methods as a registry: a method is one module (one Method, one register call) and its
test; the scene schema, --help, dispatch, timing, record columns and resume follow."""

import json
import time

import pytest
from helpers import write_scene

from granfem import scene as scenes
from granfem.cli import parser
from granfem.errors import InputError
from granfem.keys import Key
from granfem.methods import registry
from granfem.methods.registry import Axis, Bound, Method
from granfem.moduli import Moduli
from granfem.study import run

SLEEP_S = 0.05  # each probe batch's own work, which its rows' time must include
FACTOR = 1.5  # the probe reports 1.5x the exact moduli: above a lower bound it claims


def probe_module(computed: list):
    """What a new method's module holds: its compute and its one registration."""
    def compute(study, rows):
        exact = study.exact_moduli
        for row in rows:
            time.sleep(SLEEP_S)
            computed.append(row["variant"])
            scale = study.analysis["probe_scale"]
            m = Moduli(K=scale * exact.K, G=scale * exact.G)
            yield [study.record("probe", row, m, probe_value=study.network.n_contacts)]

    return Method(
        name="probe", doc="a throw-away method of the registry's test", compute=compute,
        keys={"probe_scale": Key("float", FACTOR, "probe: the factor on the exact moduli"),
              "probe_variants": Key("list[str]", ["a"], "probe: the variants to report",
                                    choices=("a", "b"))},
        axes=(Axis("variant", key="probe_variants", show="variant={}"),
              Axis("predictor", values=("stress",), show=None, file=None)),
        needs=("system",), uses=("exact",), columns=("probe_value",),
        bounds={"stress": Bound("lower", "the probe's claim")})


@pytest.fixture
def probe():
    computed = []
    registry.register(probe_module(computed))
    try:
        yield computed
    finally:
        registry.unregister("probe")


SCENE = """
[packing]
file = "packing.h5"
[contact]
kt_over_kn = [0.5]
[analysis]
methods = ["probe", "mean_field"]
compare_exact = true
probe_variants = {variants}
[output]
dir = "out"
"""


def test_a_new_method_is_one_registration(shared_tmp, probe):
    # the schema and --help
    analysis = scenes.schema()["analysis"]
    assert "probe" in analysis["methods"].choices
    assert analysis["probe_variants"].choices == ("a", "b")
    assert "probe_variants" in scenes.describe() and "throw-away" in scenes.describe()
    assert "probe: the variants to report" in parser().format_help()
    with pytest.raises(InputError) as info:
        scenes.resolve({"packing": {"file": "p.h5"},
                        "analysis": {"methods": ["probe"], "probe_variants": ["c"]}})
    assert info.value.field == "analysis.probe_variants[0]"
    # dispatch, timing, columns and the bound it declares
    path = write_scene(shared_tmp, SCENE.format(variants='["a"]'))
    records = run(scenes.load(path), fresh=True)
    rows = [r for r in records if r["method"] == "probe"]
    assert probe == ["a"] and len(rows) == 1 and rows[0]["variant"] == "a"
    assert rows[0]["error_K"] == pytest.approx(FACTOR - 1, rel=1e-12)
    assert rows[0]["wall_s"] >= SLEEP_S
    assert rows[0]["flags"] == ["stress-based K above the exact value (violates the probe's "
                                "claim)", "stress-based G above the exact value (violates the "
                                "probe's claim)"]
    meta = json.loads((shared_tmp / "out" / "results.json").read_text())["metadata"]
    assert rows[0]["probe_value"] == meta["packing"]["contacts"]
    header = (shared_tmp / "out" / "results.csv").read_text().splitlines()[0].split(",")
    assert header == list(registry.columns())
    assert header[:3] == ["kt_over_kn", "method", "order"] and "variant" in header
    assert "probe_value" in header and header[-1] == "flags"
    # resume: a new variant computes that variant only, the finished one is reused
    path = write_scene(shared_tmp, SCENE.format(variants='["a", "b"]'))
    again = run(scenes.load(path))
    assert probe == ["a", "b"]
    reused = [r for r in again if r["method"] == "probe" and r["variant"] == "a"]
    assert reused[0]["wall_s"] == rows[0]["wall_s"]
    meta = json.loads((shared_tmp / "out" / "results.json").read_text())["metadata"]
    assert any("probe variant=b" in w for w in meta["warnings"])


def test_unregistered_is_gone(probe):
    registry.unregister("probe")
    try:
        assert "probe" not in scenes.schema()["analysis"]["methods"].choices
        assert "probe_scale" not in scenes.schema()["analysis"]
        assert "variant" not in registry.columns()
    finally:
        registry.register(probe_module([]))  # the fixture unregisters it


def test_clashing_registrations_are_refused(probe):
    with pytest.raises(ValueError, match="registered already"):
        registry.register(probe_module([]))
    other = probe_module([])
    clash = Method(name="probe2", doc="", compute=other.compute,
                   keys={"probe_scale": Key("int", 1, "another meaning")})
    with pytest.raises(ValueError, match="probe's"):
        registry.register(clash)
    with pytest.raises(ValueError, match="unknown needs"):
        registry.register(Method(name="probe3", doc="", compute=other.compute,
                                 needs=("patches",)))


def test_the_builtin_methods_and_their_columns():
    """The four methods of the paper and the refined one, the CSV columns they make, and
    selectors checked against their axes."""
    assert registry.names() == ("global", "mean_field", "mean_field_exact", "subassembly",
                                "refined")
    assert registry.columns() == (
        "kt_over_kn", "method", "order", "schwarz", "predictor", "stiffness", "K", "G", "nu",
        "Y", "error_K", "error_G", "wall_s", "residual_force", "residual_moment",
        "floppy_modes", "maxwell_floppy_modes", "floppy_modes_exact", "krylov_iterations",
        "reported_iteration", "relative_residual", "estimate_K", "estimate_G", "anisotropy",
        "flags")
    assert registry.exact_method().name == "global"
    assert registry.row_keys() == {"orders", "predictors", "stiffness", "refined_orders",
                                   "refined_variants"}
    assert registry.lookup("subassembly").bounds["energy"].side == "upper"
    with pytest.raises(KeyError):
        registry.row("global", order=2)


def test_allowed_values_are_those_of_the_code_that_uses_them():
    from granfem.dimension import QUANTITIES
    from granfem.model.element import LEVER_ARMS
    from granfem.solvers.subassembly import SINGULAR, STIFFNESS

    full = scenes.schema()
    assert full["contact"]["lever_arm"].choices is LEVER_ARMS
    assert full["analysis"]["quantities"].choices is QUANTITIES
    assert full["analysis"]["stiffness"].choices is STIFFNESS
    assert full["analysis"]["singular"].choices is SINGULAR
    assert full["analysis"]["predictors"].choices is registry.PREDICTORS


def test_merged_keeps_every_declared_order():
    assert registry.merged([("p",), ("o", "p", "s")]) == ("o", "p", "s")
    assert registry.merged([("a",), ("x", "y", "a"), ("a", "z")]) == ("x", "y", "a", "z")

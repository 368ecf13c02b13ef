"""What negative pivots of the global matrix are said to mean: with contact.prestress an
unstable network; without it (a positive semi-definite matrix) round-off on a mechanism."""

import json

import numpy as np
from helpers import write_scene

from granfem import scene as scenes
from granfem.methods.exact import pivot_warning
from granfem.packing.lattice import perturbed_lattice
from granfem.study import run

SCENE = """
[packing]
file = "packing.h5"
filter = false
[contact]
kt_over_kn = [0.0]
[analysis]
methods = ["global"]
[output]
dir = "out"
"""


def floppy_lattice():
    """A 10 x 10 perturbed lattice without half its contacts (seed 2): at kt = 0 a
    mechanism with a few dozen floppy modes, whose pinned matrix MUMPS factors with
    negative pivots of round-off size."""
    pk = perturbed_lattice(10, 10, seed=2)
    keep = np.random.default_rng(2).random(len(pk.contacts)) > 0.5
    pk.contacts, pk.shift = pk.contacts[keep], pk.shift[keep]
    return pk


def test_negative_pivots_without_prestress_are_a_mechanism_not_an_instability(shared_tmp):
    records = run(scenes.load(write_scene(shared_tmp, SCENE, packing=floppy_lattice())),
                  fresh=True)
    assert records[0]["negative_pivots"] > 0 and records[0]["prestress"] is None
    warnings = json.loads((shared_tmp / "out" / "results.json").read_text())["metadata"][
        "warnings"]
    pivots = [w for w in warnings if "negative pivots" in w]
    assert len(pivots) == 1 and "unstable" not in pivots[0] and "instability" in pivots[0]
    assert "positive semi-definite" in pivots[0] and "mechanism" in pivots[0]
    assert pivots[0] == pivot_warning("0", records[0]["negative_pivots"], prestressed=False)


def test_negative_pivots_with_prestress_are_an_unstable_network():
    """(The run of an unstable prestressed network: tests/test_prestress.py.)"""
    words = pivot_warning("0.0001", 4, prestressed=True)
    assert words.startswith("kt/kn = 0.0001: the prestressed network is unstable: 4 negative")
    assert "saddle point" in words

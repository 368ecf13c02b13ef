"""Every number of a scene is checked: finite, in its range, each listed value once; a
tiling whose indices would pass 32 bits is refused. Each is an InputError naming the field."""

import pytest

from granfem import scene as scenes
from granfem.errors import InputError
from granfem.packing.lattice import perturbed_lattice

pytestmark = pytest.mark.serial  # scenes read, no collective code: the one-rank pass


def error_of(tmp_path, text) -> InputError:
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        scenes.load(path)
    return info.value


@pytest.mark.parametrize("text, field, words", [
    ("[contact]\nkt_over_kn = [nan]\n", "contact.kt_over_kn[0]", "finite"),
    ("[contact]\nkn = nan\n", "contact.kn", "finite"),
    ("[contact]\nkn = inf\n", "contact.kn", "finite"),
    ("[contact]\nkt_over_kn = [inf]\n", "contact.kt_over_kn[0]", "finite"),
    ("[contact]\nkn = 1e200\n", "contact.kn", "1e150"),
    ("[contact]\nkn = 1e100\nkt_over_kn = [1e100]\n", "contact.kt_over_kn", "at most"),
    ("[analysis]\nresidual_tol = nan\n", "analysis.residual_tol", "finite"),
    ("[analysis]\npinv_rcond = -inf\n", "analysis.pinv_rcond", "finite"),
    ("[packing]\ncontact_tol = -0.5\n", "packing.contact_tol", "[0, 1)"),
    ("[packing]\ntile = [4611686018427387904, 1]\n", "packing.tile", "[1, 1024]"),
    ("[contact]\nkt_over_kn = [0.5, 1.0, 0.5]\n", "contact.kt_over_kn", "each value once"),
    ("[analysis]\norders = [2, 2]\n", "analysis.orders", "each value once"),
    ("[analysis]\npin_particle = -3\n", "analysis.pin_particle", "-1"),
])
def test_scene_numbers_are_finite_in_range_and_unique(tmp_path, text, field, words):
    text = text.replace("[packing]\n", "")
    extra = text if "contact_tol" not in text and "tile" not in text else ""
    packing = "[packing]\nfile = 'p.h5'\n" + (text if not extra else "")
    err = error_of(tmp_path, packing + extra)
    assert err.field == field and words in err.expected, err


def test_tiling_beyond_32_bit_indices_is_refused():
    from granfem.packing.tiling import tile

    with pytest.raises(InputError) as info:
        tile(perturbed_lattice(4, 4), 2**20, 2**20)
    assert info.value.field == "packing.tile"

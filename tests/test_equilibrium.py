"""Section 4's residual measure (granfem.model.equilibrium), by hand."""

import numpy as np
import pytest

from granfem.model.equilibrium import residual, residual_parts, section4_residual

pytestmark = pytest.mark.serial  # no collective code: runs in the one-rank pass


def test_residual_by_hand():
    force = np.array([[3.0, 4.0], [0.0, -1.0]])  # |F| = 5, 1
    moment = np.array([0.5, -2.0])
    fn = np.array([2.0, -4.0, 0.0])  # the zero force is not a loaded contact: mean |fn| = 3
    assert residual_parts(force, moment, fn) == (5.0, 2.0, 6.0, 2)
    f, m = residual(force, moment, fn, mean_radius=0.5)
    assert f == 5.0 / 3.0
    assert m == 2.0 / (3.0 * 0.5)


def test_residual_without_rotations_or_forces():
    force = np.zeros((2, 2))
    assert residual(force, None, np.zeros(3), 1.0) == (0.0, 0.0)
    force[0, 0] = 1e-3
    assert residual(force, None, np.zeros(3), 1.0) == (np.inf, 0.0)
    assert section4_residual(1.0, 0.0, 0.0, 0, 1.0) == (np.inf, 0.0)

"""Sphere near a wall of a 40a channel: FCM mobilities against Brenner / Faxen.

References (particles.fcm.fcm_references): the single-wall series of docs/physics.md section 7 for
the near wall; the far wall by the superposition 1/m = 1/m_1 + 1/m_2 - 1 plus its exact
point-force correction (the multiple reflections that superposition leaves out, 3 % near
mid-channel); the periodic images of the 40a x 40a box at the same (point-force) order.
The errors against the bare superposition (no multiple reflections, no images: up to
3 % perpendicular and 4 % parallel at h = 10a) are tabulated in docs/fcm_core.md.
"""

import numpy as np
import pytest

from particles import Box, Mobility
from particles.fcm.fcm_references import channel_reference

HEIGHT = 40.0
LENGTH = 40.0
TOLERANCE = {3.0: 0.02, 5.0: 0.02, 10.0: 0.02, 2.0: 0.06}


@pytest.fixture(scope="module")
def wall_mobilities():
    box = Box(LENGTH, HEIGHT, LENGTH, walls=True)
    mob = Mobility(box, [1.0], grid_spacing=1 / 3, stresslets=True, tol=1e-4, planner="FFTW_ESTIMATE")
    out = {}
    for h in (1.2, 1.5, 2.0, 3.0, 5.0, 10.0):
        res = mob.solve([[LENGTH / 2, h, LENGTH / 2]], [[1.0, 1.0, 0.0]])
        out[h] = 6 * np.pi * res.velocities[0]
    return out


@pytest.mark.parametrize("h", [2.0, 3.0, 5.0, 10.0])
@pytest.mark.parametrize("direction", ["perpendicular", "parallel"])
def test_wall_mobility(wall_mobilities, h, direction):
    comp = {"parallel": 0, "perpendicular": 1}[direction]
    ref = channel_reference(h, HEIGHT, direction, LENGTH, LENGTH)
    m = wall_mobilities[h][comp]
    err = m / ref["periodic"] - 1
    assert abs(err) < TOLERANCE[h], (h, direction, m, ref)


def test_lubrication_range_is_measured(wall_mobilities):
    """h/a = 1.5 and 1.2: FCM without lubrication overestimates the mobility; the error is
    reported in docs/fcm_core.md. Here: it stays positive, ordered, and below the h = 2 value."""
    for comp, direction in ((0, "parallel"), (1, "perpendicular")):
        m12, m15, m2 = (wall_mobilities[h][comp] for h in (1.2, 1.5, 2.0))
        assert 0 < m12 < m15 < m2
        for h, m in ((1.2, m12), (1.5, m15)):
            ref = channel_reference(h, HEIGHT, direction, LENGTH, LENGTH)["periodic"]
            assert m > ref                   # missing lubrication: too mobile

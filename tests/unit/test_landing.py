"""Where to land after the goal (companion/core/landing.py): not on the object."""

from __future__ import annotations

import numpy as np
import pytest

from companion.core.grid import GridGeometry
from companion.core.landing import landing_spot

G = GridGeometry(100, 0.05, 0.0, 0.0)  # 5 m square centred on (0, 0)


def _maps() -> tuple[np.ndarray, np.ndarray]:
    obstacle = np.zeros((100, 100), dtype=bool)
    r, c = G.world_to_cell(np.array([-0.2, 0.2]), np.array([-0.2, 0.2]))
    obstacle[int(min(r)) : int(max(r)) + 1, int(min(c)) : int(max(c)) + 1] = (
        True  # a 0.4 m chair at the centre
    )
    explored = np.ones((100, 100), dtype=bool)
    return obstacle, explored


def test_over_the_object_it_lands_at_the_nearest_clear_explored_spot() -> None:
    """Over the chair: the spot returned is explored, off the chair by at least the clearance, and
    the nearest such one (about 0.2 + 0.32 m from the centre); clear of it already: land here (None)."""
    obstacle, explored = _maps()
    spot = landing_spot(obstacle, explored, G, (0.05, 0.0), 0.32, 2.0)
    assert spot is not None
    r, c = G.world_to_cell(*spot)
    rr, cc = np.nonzero(obstacle)
    d = np.hypot(rr - int(r), cc - int(c)).min() * G.cell_m
    assert d >= 0.32 - 1e-9
    assert np.hypot(*spot) < 0.2 + 0.32 + 0.2  # the nearest clear spot, not any
    assert landing_spot(obstacle, explored, G, (1.5, 1.5), 0.32, 2.0) is None


def test_no_known_clear_spot_means_land_in_place() -> None:
    """Nothing explored around, or all of it too close: None; bad radii are an error."""
    obstacle, _ = _maps()
    assert landing_spot(obstacle, np.zeros_like(obstacle), G, (0.0, 0.0), 0.32, 2.0) is None
    assert landing_spot(obstacle, np.ones_like(obstacle), G, (0.0, 0.0), 0.32, 0.1) is None
    with pytest.raises(ValueError):
        landing_spot(obstacle, obstacle, G, (0.0, 0.0), 0.0, 2.0)

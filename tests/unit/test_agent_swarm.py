"""SwarmView's peer tracks: a peer's heartbeat position moved on by the velocity it commanded."""

from __future__ import annotations

import numpy as np
import pytest

from companion.agent_swarm import SwarmView
from companion.config import MapConfig, SwarmConfig
from companion.core.grid import GridGeometry
from companion.core.semantic_map import SemanticMap
from companion.core.types import Pose
from companion.link.bus import InMemoryHub
from companion.link.codec import MapDeltaEncoder, PeerValueLayers

MAP = MapConfig(size_m=2.0)
W = MAP.width_cells
GEO = GridGeometry(W, MAP.cell_m, 0.0, 0.0)


def _view(hub: InMemoryHub, my_id: int) -> SwarmView:
    return SwarmView(
        my_id,
        hub.endpoint(my_id),
        MapDeltaEncoder(MAP.n_channels, W, 0.5, 1.0),
        PeerValueLayers(W, 0.5, 1.0),
    )


def test_peer_tracks_extrapolate_the_commanded_velocity_for_the_heartbeats_age() -> None:
    """Drone 1 at (1, 2) commanding (0.8, -0.4) m/s: drone 2, 0.5 s after receiving it, predicts
    (1.4, 1.8); the age counts at most max_age_s; a heartbeat without a velocity is a static peer."""
    hub = InMemoryHub(SwarmConfig(), 1, np.random.default_rng(0), 0.25, latency_ticks=1)
    one, two = _view(hub, 1), _view(hub, 2)
    fused = SemanticMap(MAP, GEO)
    one.heartbeat(Pose(1.0, 2.0, 2.0, 0.0), "room", None, (0.8, -0.4))
    hub.step()
    two.receive(fused, 10.0)
    assert two.peer_tracks(10.5, 1.0) == pytest.approx(np.array([[1.4, 1.8, 0.8, -0.4]]))
    assert two.peer_tracks(13.0, 1.0) == pytest.approx(np.array([[1.8, 1.6, 0.8, -0.4]]))
    assert one.peer_tracks(10.5, 1.0).shape == (0, 4)  # it heard nobody
    hub.step()
    hub.step()  # the next heartbeat is due 0.5 s later (2 Hz)
    one.heartbeat(Pose(3.0, 2.0, 2.0, 0.0), "room", None, None)
    hub.step()
    two.receive(fused, 10.75)
    assert two.peer_tracks(11.0, 1.0) == pytest.approx(np.array([[3.0, 2.0, 0.0, 0.0]]))

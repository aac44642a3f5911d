"""Typed configuration of the ground station (``configs/gcs.yaml``).

The map geometry, value-map prior and bus settings are the companions' own
(:class:`~companion.config.CompanionConfig`, loaded from ``companion_config``), so both sides
agree on cell indices and the geometry checksum; this model holds what only the monitor needs.
"""

from __future__ import annotations

from pydantic import Field

from companion.config import StrictModel

__all__ = ["GcsConfig"]


class GcsConfig(StrictModel):
    """What the swarm monitor listens to, what it serves and how often."""

    bind: str = Field(
        "127.0.0.1:8080", min_length=3, description="HOST:PORT of the web page (loopback by default)"
    )
    companion_config: str | None = Field(
        None, description="the companions' YAML (map, value map, swarm sections); None = their defaults"
    )
    map_origin_enu_m: tuple[float, float] | None = Field(
        None, description="map centre (ENU m) if the companion config leaves it to the scene"
    )
    drones: list[int] = Field(
        default_factory=lambda: [1, 2], min_length=1, description="drone ids to listen to"
    )
    drone_endpoints: dict[int, str] = Field(
        default_factory=dict, description="per-drone swarm PUB override; default from the swarm template"
    )
    command_endpoint: str | None = Field(
        None, description="ground-command PUB to bind; None = the companions' swarm.gcs_endpoint"
    )
    update_hz: float = Field(10.0, gt=0, le=60, description="state + tile frames to the browser per second")
    tile_px: int = Field(32, ge=8, le=256, description="side of a map tile sent to the browser, cells")
    heat_every_s: float = Field(
        1.0, gt=0, description="the value-map heat layer is re-rendered at most this often"
    )
    frontier_every_s: float = Field(
        1.0, gt=0, description="frontiers of the fused map recomputed at most this often"
    )
    frontier_min_cells: int = Field(8, ge=1, description="smallest frontier drawn, cells")
    trail_points: int = Field(600, ge=2, description="poses kept per drone trail")
    trail_step_m: float = Field(0.1, gt=0, description="a trail point is added after moving this far")
    events_max: int = Field(50, ge=1, description="detection / mission events kept for the page")
    link_lost_s: float = Field(3.0, gt=0, description="a drone silent this long is shown as link lost")
    confirm_ttl_s: float = Field(30.0, gt=0, description="a command token must be confirmed within this time")
    telemetry_endpoint: str | None = Field(
        None,
        description="pymavlink URL of the ground-station MAVLink port, e.g. udpin:127.0.0.1:14550; None = off",
    )
    telemetry_signing_key_file: str | None = Field(
        None, description="MAVLink 2 signing key: use only telemetry signed with it; None = unsigned"
    )

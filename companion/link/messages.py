"""Swarm bus message types (plain frozen dataclasses; the wire format is in ``codec``).

Positions are ENU metres in the mission frame, angles radians, times seconds. The four fields of
:class:`Message` are stamped by the bus on send; code that builds a message leaves them 0.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from companion.core.grid import GridGeometry

__all__ = [
    "GCS_COMMANDS",
    "Claim",
    "FullMap",
    "GcsCommand",
    "GoalFound",
    "Heartbeat",
    "LabelTable",
    "MapDelta",
    "MapRequest",
    "Message",
    "geometry_checksum",
]

GCS_COMMANDS = ("set_prompt", "start", "abort")


def geometry_checksum(geometry: GridGeometry, n_channels: int) -> int:
    """CRC32 (never 0) of the map geometry and channel count that a sender's map uses."""
    packed = struct.pack(
        "<IdddI",
        geometry.width_cells,
        geometry.cell_m,
        geometry.origin_x_m,
        geometry.origin_y_m,
        n_channels,
    )
    return zlib.crc32(packed) or 1


@dataclass(frozen=True, kw_only=True, slots=True)
class Message:
    """Fields every message carries; stamped by the bus on send (leave them 0 when building one)."""

    TYPE: ClassVar[int] = 0
    sender: int = 0
    seq: int = 0
    epoch: int = 0
    geom_crc: int = 0


@dataclass(frozen=True, kw_only=True, slots=True)
class Heartbeat(Message):
    """Pose (ENU m, rad), the horizontal velocity last commanded (ENU m/s; None from a sender that
    does not say), loop phase, flight mode, battery fraction and the current claim summary."""

    TYPE: ClassVar[int] = 1
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    vx_m_s: float | None = None
    vy_m_s: float | None = None
    phase: str = ""
    mode: str = ""
    battery_frac: float | None = None
    claim_frontier_id: int | None = None
    claim_x_m: float | None = None
    claim_y_m: float | None = None


@dataclass(frozen=True, kw_only=True, slots=True)
class Claim(Message):
    """A frontier claim: point (ENU m), score of eq. 10, valid for ``valid_for_s`` after receipt.

    ``released=True`` withdraws the sender's claim at once.
    """

    TYPE: ClassVar[int] = 2
    frontier_id: int
    x_m: float
    y_m: float
    score: float
    valid_for_s: float
    released: bool = False


@dataclass(frozen=True, kw_only=True, slots=True)
class GoalFound(Message):
    """A confirmed goal: position (ENU m), label (the prompt), confidence in [0, 1], and whether it
    was confirmed from the sender's keyframe memory (frames seen before this prompt) rather than live."""

    TYPE: ClassVar[int] = 3
    x_m: float
    y_m: float
    label: str
    confidence: float
    from_memory: bool = False


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class MapDelta(Message):
    """Changed map cells since the sender's previous snapshot, and its own value-map layers.

    ``map_index`` are strictly increasing flat indices into the (C, W, W) uint8 map, ``map_value``
    their new values; ``value_index`` flat indices into (W, W) with the quantised own-value layers
    ``mean_q`` / ``var_q`` (see :mod:`companion.link.cellcode`). ``snapshot`` counts the sender's
    snapshots; ``labels`` is the sender's label -> slot table (empty = not sent). Receivers fuse map
    channels by element-wise max (remapping semantic slots by label) and overwrite that peer's layers.
    """

    TYPE: ClassVar[int] = 4
    width_cells: int
    n_channels: int
    snapshot: int
    map_index: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    map_value: NDArray[np.uint8] = field(default_factory=lambda: np.zeros(0, np.uint8))
    value_index: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    mean_q: NDArray[np.uint8] = field(default_factory=lambda: np.zeros(0, np.uint8))
    var_q: NDArray[np.uint8] = field(default_factory=lambda: np.zeros(0, np.uint8))
    labels: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True, slots=True, eq=False)
class FullMap(MapDelta):
    """The sender's whole map (every non-zero cell, every non-prior value cell); on join or request.

    A receiver resets its copy of the sender's value layers to the prior before applying it.
    """

    TYPE: ClassVar[int] = 5


@dataclass(frozen=True, kw_only=True, slots=True)
class MapRequest(Message):
    """Ask drone ``target`` (-1 = everybody) for a :class:`FullMap`."""

    TYPE: ClassVar[int] = 6
    target: int = -1


@dataclass(frozen=True, kw_only=True, slots=True)
class GcsCommand(Message):
    """Ground-station command: ``set_prompt`` (with ``prompt``), ``start`` or ``abort``."""

    TYPE: ClassVar[int] = 7
    command: str
    prompt: str = ""


@dataclass(frozen=True, kw_only=True, slots=True)
class LabelTable(Message):
    """The sender's semantic label -> slot table (slot = channel - 2)."""

    TYPE: ClassVar[int] = 8
    labels: dict[str, int] = field(default_factory=dict)

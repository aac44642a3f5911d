"""The Agent's side of the swarm bus: what peers told us, and what we tell them.

Kept apart from :mod:`companion.agent` so the tick reads as the loop of DESIGN §4. Everything
here is bookkeeping over :class:`~companion.link.bus.Bus` messages; no sockets or clocks of its own.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.core.allocation import Assignment, PeerClaim, PeerState
from companion.core.semantic_map import SemanticMap
from companion.core.types import Pose
from companion.core.value_map import ValueMap
from companion.link.bus import GCS_ID, Bus
from companion.link.codec import (
    Claim,
    FullMap,
    GcsCommand,
    GoalFound,
    Heartbeat,
    LabelTable,
    MapDelta,
    MapDeltaEncoder,
    Message,
    PeerValueLayers,
)

__all__ = ["PeerGoal", "SwarmView"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class PeerGoal:
    """A goal a peer announced: world xy (m), label and confidence in [0, 1]."""

    sender: int
    x_m: float
    y_m: float
    label: str
    confidence: float


@dataclass(slots=True)
class SwarmView:
    """Peers' poses, claims, goals and map layers as this drone knows them.

    ``shared_map`` False (the ``no_shared_map`` ablation) keeps peers' map channels and value
    layers out of this drone's map. ``commands`` collects ground-station commands for the caller.
    """

    my_id: int
    bus: Bus | None
    encoder: MapDeltaEncoder
    peer_values: PeerValueLayers
    shared_map: bool = True
    peer_xy: dict[int, tuple[float, float]] = field(default_factory=dict)
    peer_mode: dict[int, str] = field(default_factory=dict)
    # peer -> (x, y, vx, vy, received at s): the last heartbeat's position (m) and commanded velocity
    # (m/s, 0 when not sent), for predicting where a peer is now (the safety filter's peers)
    peer_motion: dict[int, tuple[float, float, float, float, float]] = field(default_factory=dict)
    peer_labels: dict[int, dict[str, int]] = field(default_factory=dict)
    goals: list[PeerGoal] = field(default_factory=list)
    commands: list[GcsCommand] = field(default_factory=list)
    stats: Counter[str] = field(default_factory=Counter)

    def receive(self, fused: SemanticMap, time_s: float = 0.0) -> None:
        """Drain the bus at ``time_s`` (s, the mission clock): fuse peers' map deltas into ``fused`` (if
        shared), note poses, goals, commands."""
        if self.bus is None:
            return
        for msg in self.bus.receive():
            try:
                self._handle(msg, fused, time_s)
            except ValueError as err:  # a well-formed message that does not fit our map
                self.stats["rejected"] += 1
                log.warning("dropped %s from %d: %s", type(msg).__name__, msg.sender, err)
        for pid, info in self.bus.peers().items():
            if info.lost:
                self.peer_xy.pop(pid, None)
                self.peer_mode.pop(pid, None)
                self.peer_motion.pop(pid, None)

    def _handle(self, msg: Message, fused: SemanticMap, time_s: float) -> None:
        if isinstance(msg, Heartbeat):
            self.peer_xy[msg.sender] = (float(msg.x_m), float(msg.y_m))
            self.peer_mode[msg.sender] = str(msg.mode)
            vx = float(msg.vx_m_s) if msg.vx_m_s is not None else 0.0
            vy = float(msg.vy_m_s) if msg.vy_m_s is not None else 0.0
            self.peer_motion[msg.sender] = (float(msg.x_m), float(msg.y_m), vx, vy, float(time_s))
        elif isinstance(msg, LabelTable):
            self.peer_labels[msg.sender] = dict(msg.labels)
        elif isinstance(msg, MapDelta):  # FullMap included
            self.stats["map_messages"] += 1
            if not self.shared_map:
                return
            labels = self.peer_labels.get(msg.sender)
            if labels is None and fused.goal_label is not None:
                labels = {fused.goal_label: 0}  # until the peer's table arrives: fuse the goal slot only
            fused.fuse((msg.map_index, msg.map_value), labels)
            self.peer_values.apply(msg)
        elif isinstance(msg, GoalFound):
            self.goals.append(PeerGoal(msg.sender, msg.x_m, msg.y_m, msg.label, msg.confidence))
        elif isinstance(msg, GcsCommand) and msg.sender == GCS_ID:
            self.commands.append(msg)

    def peers(self, time_s: float) -> list[PeerState]:
        """Known live peers with their last position and active claim (for allocation)."""
        if self.bus is None:
            return []
        claims = self.bus.active_claims()
        out: list[PeerState] = []
        for pid, xy in sorted(self.peer_xy.items()):
            cl = claims.get(pid)
            claim = None
            if cl is not None and not cl.released:
                claim = PeerClaim((float(cl.x_m), float(cl.y_m)), float(cl.score), time_s)
            out.append(PeerState(pid, xy, claim, self.peer_mode.get(pid, "")))
        return out

    def peer_tracks(self, time_s: float, max_age_s: float) -> NDArray[np.float64]:
        """Live peers as rows (x, y, vx, vy): the last heartbeat's position moved on by its commanded
        velocity for the heartbeat's age (at most ``max_age_s``), world m and m/s; (0, 4) alone."""
        rows = []
        for x, y, vx, vy, t in self.peer_motion.values():
            age = min(max(0.0, time_s - t), max_age_s)
            rows.append((x + vx * age, y + vy * age, vx, vy))
        return np.asarray(rows, dtype=np.float64).reshape(-1, 4)

    def value_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Peers' own value-map layers (empty when the map is not shared)."""
        return self.peer_values.layers() if self.shared_map else []

    def send(self, msg: Message) -> None:
        """Publish, never raising into the loop (a failed send is counted)."""
        if self.bus is None:
            return
        try:
            self.bus.send(msg)
        except Exception as err:  # the bus adapters count their own failures; this is the last guard
            self.stats["send_failed"] += 1
            log.warning("swarm send of %s failed: %s", type(msg).__name__, err)

    def heartbeat(
        self,
        pose: Pose,
        phase: str,
        assignment: Assignment | None,
        velocity_xy_m_s: tuple[float, float] | None = None,
    ) -> None:
        """Send a heartbeat (pose, last commanded horizontal velocity m/s, phase, mode, current claim)
        when the bus says one is due."""
        if self.bus is None or not self.bus.heartbeat_due():
            return
        a = assignment
        tgt = a.target_xy if a is not None and a.mode == "explore" else None
        self.send(
            Heartbeat(
                x_m=pose.x_m,
                y_m=pose.y_m,
                z_m=pose.z_m,
                yaw_rad=pose.yaw_rad,
                vx_m_s=velocity_xy_m_s[0] if velocity_xy_m_s is not None else None,
                vy_m_s=velocity_xy_m_s[1] if velocity_xy_m_s is not None else None,
                phase=phase,
                mode=a.mode if a is not None else "idle",
                claim_frontier_id=a.frontier_id if a is not None else None,
                claim_x_m=tgt[0] if tgt else None,
                claim_y_m=tgt[1] if tgt else None,
            )
        )

    def sync(self, own: SemanticMap, value: ValueMap, delta_due: bool) -> int:
        """A full map if a peer asked for one, else a delta when ``delta_due``; returns delta cells sent."""
        if self.bus is None:
            return 0
        if self.bus.full_map_requested():
            self.publish_map(own, value, full=True)
            return 0
        return self.publish_map(own, value, full=False) if delta_due else 0

    def publish_map(self, own: SemanticMap, value: ValueMap, full: bool) -> int:
        """Send our own map's delta (or a full map) with our value layers; returns the cell count sent."""
        if self.bus is None:
            return 0
        self.send(LabelTable(labels=own.labels))
        if full:
            msg: MapDelta = self.encoder.full_map(own.data, value.mean, value.var)
            assert isinstance(msg, FullMap)
        else:
            msg = self.encoder.encode_delta(own.data, value.mean, value.var)
        self.send(msg)
        return int(msg.map_index.size)

    def claim(self, frontier_id: int, xy: tuple[float, float], score: float, valid_for_s: float) -> None:
        """Broadcast this drone's frontier claim."""
        self.send(
            Claim(
                frontier_id=int(frontier_id),
                x_m=xy[0],
                y_m=xy[1],
                score=float(score),
                valid_for_s=valid_for_s,
            )
        )

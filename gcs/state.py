"""The ground station's picture of the swarm, fused from bus messages (no sockets, no clock).

:class:`SwarmState` takes every message a drone publishes (:meth:`SwarmState.apply`) and keeps
the fused semantic map (element-wise max of the drones' map deltas, their semantic slots remapped
by label), each drone's own value-map layers (combined by precision weighting only for the heat
overlay), poses and trails, claims, goal-found events and a status line per drone. The caller
passes the time (seconds, any monotonic origin) with each call. Malformed or unfitting messages
are dropped and counted in ``stats``; nothing here raises on bad traffic.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import MapConfig, ValueMapConfig
from companion.core.grid import GridGeometry
from companion.core.semantic_map import SemanticMap
from companion.core.value_map import ValueMap
from companion.link.bus import GCS_ID
from companion.link.codec import (
    Claim,
    GcsCommand,
    GoalFound,
    Heartbeat,
    LabelTable,
    MapDelta,
    MapRequest,
    Message,
    PeerValueLayers,
)
from gcs.config import GcsConfig

__all__ = ["DroneStatus", "MissionState", "SwarmState"]

log = logging.getLogger(__name__)

# heartbeat modes a companion reports once it is down after an abort (or a STOP)
LANDED_MODES = ("landed",)


@dataclass
class DroneStatus:
    """What the ground station knows of one drone; positions ENU m, times in the caller's seconds."""

    drone_id: int
    x_m: float | None = None
    y_m: float | None = None
    z_m: float | None = None
    yaw_rad: float | None = None
    phase: str = ""
    mode: str = ""
    battery_frac: float | None = None
    last_heard_s: float | None = None
    claim: dict[str, float] | None = None
    claim_expiry_s: float | None = None
    messages: int = 0
    map_messages: int = 0
    trail: deque[tuple[float, float]] = field(default_factory=deque)
    ap_mode: str | None = None
    armed: bool | None = None
    ap_battery_frac: float | None = None
    ap_heard_s: float | None = None


@dataclass
class MissionState:
    """Mission as the operator sees it: ``state`` idle | searching | goal_found | aborting | landed."""

    state: str = "idle"
    prompt: str | None = None
    since_s: float = 0.0
    commands_sent: int = 0


class SwarmState:
    """Fused swarm state for the monitor; see the module docstring."""

    def __init__(
        self, cfg: GcsConfig, map_cfg: MapConfig, value_cfg: ValueMapConfig, geometry: GridGeometry
    ) -> None:
        self.cfg = cfg
        self.geometry = geometry
        self.map = SemanticMap(map_cfg, geometry)
        w = geometry.width_cells
        self.values = PeerValueLayers(w, value_cfg.mu0, value_cfg.var0)
        self._prior = ValueMap(value_cfg, w)  # holds no observations: combined() = the peers' fusion
        self.peer_labels: dict[int, dict[str, int]] = {}
        self.drones: dict[int, DroneStatus] = {i: DroneStatus(i) for i in cfg.drones}
        self.events: deque[dict[str, Any]] = deque(maxlen=cfg.events_max)
        self.events_version = 0
        self.mission = MissionState()
        self.map_version = 0
        self.value_version = 0
        self.stats: Counter[str] = Counter()
        self._bbox: list[int] | None = None
        self._bbox_version = -1

    # ------------------------------------------------------------------ input
    def apply(self, msg: Message, now_s: float) -> None:
        """Take one bus message from a drone (another ground station's traffic is ignored)."""
        if msg.sender == GCS_ID:
            self.stats["gcs_traffic"] += 1
            return
        if msg.sender < 0:
            self.stats["rejected"] += 1
            return
        drone = self.drones.get(msg.sender)
        if drone is None:
            drone = self.drones[msg.sender] = DroneStatus(msg.sender)
            log.info("drone %d heard (not in the configured list)", msg.sender)
        drone.last_heard_s = now_s
        drone.messages += 1
        self.stats[type(msg).__name__] += 1
        try:
            self._handle(msg, drone, now_s)
        except (ValueError, IndexError, TypeError) as err:  # a valid frame that does not fit our map
            self.stats["rejected"] += 1
            log.warning("dropped %s from %d: %s", type(msg).__name__, msg.sender, err)

    def _handle(self, msg: Message, drone: DroneStatus, now_s: float) -> None:
        if isinstance(msg, Heartbeat):
            self._heartbeat(msg, drone)
        elif isinstance(msg, LabelTable):
            self._labels(msg.sender, dict(msg.labels))
        elif isinstance(msg, MapDelta):  # FullMap included
            shape = (self.map.n_channels, self.map.width_cells)
            if (msg.n_channels, msg.width_cells) != shape:
                raise ValueError(f"map is {msg.n_channels}x{msg.width_cells}, ours {shape[0]}x{shape[1]}")
            labels = msg.labels or None
            if labels:
                self._labels(msg.sender, dict(labels))
            table = self.peer_labels.get(msg.sender)
            self.map.fuse((msg.map_index, msg.map_value), table)
            self.values.apply(msg)
            drone.map_messages += 1
            self.map_version += 1
            if msg.value_index.size:
                self.value_version += 1
        elif isinstance(msg, Claim):
            if msg.released:
                drone.claim, drone.claim_expiry_s = None, None
            else:
                drone.claim = {
                    "frontier_id": float(msg.frontier_id),
                    "x_m": msg.x_m,
                    "y_m": msg.y_m,
                    "score": msg.score,
                }
                drone.claim_expiry_s = now_s + float(msg.valid_for_s)
        elif isinstance(msg, GoalFound):
            self.add_event(
                now_s,
                "goal_found",
                drone=msg.sender,
                label=msg.label,
                x_m=round(msg.x_m, 3),
                y_m=round(msg.y_m, 3),
                confidence=round(float(msg.confidence), 3),
                from_memory=bool(msg.from_memory),
                px=self.to_px(msg.x_m, msg.y_m),
            )
            if self.mission.state == "searching":
                self._set_mission("goal_found", now_s)
        elif isinstance(msg, (MapRequest, GcsCommand)):
            pass  # drones asking each other for maps; commands only come from us

    def _heartbeat(self, msg: Heartbeat, drone: DroneStatus) -> None:
        vals = (msg.x_m, msg.y_m, msg.z_m, msg.yaw_rad)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError("heartbeat pose is not finite")
        drone.x_m, drone.y_m, drone.z_m, drone.yaw_rad = (float(v) for v in vals)
        drone.phase, drone.mode = msg.phase, msg.mode
        drone.battery_frac = msg.battery_frac
        if msg.claim_x_m is not None and msg.claim_y_m is not None and drone.claim is None:
            drone.claim = {
                "frontier_id": float(msg.claim_frontier_id or -1),
                "x_m": msg.claim_x_m,
                "y_m": msg.claim_y_m,
                "score": float("nan"),
            }
        last = drone.trail[-1] if drone.trail else None
        if last is None or math.dist(last, (drone.x_m, drone.y_m)) >= self.cfg.trail_step_m:
            drone.trail.append((drone.x_m, drone.y_m))
            while len(drone.trail) > self.cfg.trail_points:
                drone.trail.popleft()
        self._check_landed(drone.last_heard_s or 0.0)

    def _check_landed(self, now_s: float) -> None:
        """After an abort: landed once every heard drone says ``landed`` or its autopilot disarmed."""
        if self.mission.state != "aborting":
            return
        heard = [d for d in self.drones.values() if d.last_heard_s is not None or d.ap_heard_s is not None]
        if heard and all(d.mode in LANDED_MODES or d.armed is False for d in heard):
            self._set_mission("landed", now_s)

    def _labels(self, sender: int, labels: dict[str, int]) -> None:
        self.peer_labels[sender] = labels
        goal = next((lbl for lbl, slot in labels.items() if slot == 0), None)
        if goal is not None and goal != self.map.goal_label and self.mission.prompt in (None, goal):
            self.map.set_goal(goal)  # show the drones' current goal in the goal colour
            self.map_version += 1
            if self.mission.prompt is None:
                self.mission.prompt = goal
                if self.mission.state == "idle":
                    self.mission.state = "searching"

    def note_command(self, command: str, prompt: str, now_s: float) -> None:
        """Record a ground command we just sent (mission state, event list)."""
        self.mission.commands_sent += 1
        if command == "set_prompt" and prompt:
            self.mission.prompt = prompt
            self.map.set_goal(prompt)
            self.map_version += 1
            self._set_mission("searching", now_s)
        elif command == "start":
            self._set_mission("searching", now_s)
        elif command == "abort":
            self._set_mission("aborting", now_s)
        self.add_event(now_s, "command", command=command, prompt=prompt)

    def apply_telemetry(
        self, drone_id: int, now_s: float, mode: str | None, armed: bool | None, battery_frac: float | None
    ) -> None:
        """MAVLink telemetry of one vehicle (its system id = the drone id); None fields are unknown."""
        drone = self.drones.get(drone_id)
        if drone is None:
            drone = self.drones[drone_id] = DroneStatus(drone_id)
        drone.ap_heard_s = now_s
        if mode is not None:
            drone.ap_mode = mode
        if armed is not None:
            drone.armed = armed
        if battery_frac is not None:
            drone.ap_battery_frac = battery_frac
        self._check_landed(now_s)

    def add_event(self, now_s: float, kind: str, **fields: Any) -> None:
        """Append an event for the page's list."""
        self.events.append({"t_s": round(now_s, 2), "kind": kind, **fields})
        self.events_version += 1

    def _set_mission(self, state: str, now_s: float) -> None:
        if self.mission.state != state:
            self.mission.state = state
            self.mission.since_s = now_s

    # ------------------------------------------------------------------ output
    def heat(self) -> NDArray[np.float32]:
        """Combined value-map mean (W, W) of every drone's own layers, in [0, 1]."""
        layers = self.values.layers()
        if not layers:
            return self._prior.mean.copy()
        mean, _ = self._prior.combined(layers)
        return mean

    def to_px(self, x_m: float, y_m: float) -> tuple[float, float]:
        """Picture coordinates (x right, y down, pixels of the north-up map picture) of a world point."""
        row, col = self.geometry.world_to_cell_f(x_m, y_m)
        return round(float(col), 1), round(self.geometry.width_cells - float(row), 1)

    def summary(self, now_s: float, with_trails: bool = False) -> dict[str, Any]:
        """JSON-able state for the page: drones, mission, claims; full trails only when asked."""
        drones = []
        for i in sorted(self.drones):
            d = self.drones[i]
            age = None if d.last_heard_s is None else round(now_s - d.last_heard_s, 2)
            claim = None
            if d.claim is not None and (d.claim_expiry_s is None or now_s < d.claim_expiry_s):
                claim = {
                    **{k: _num(v) for k, v in d.claim.items()},
                    "px": self.to_px(d.claim["x_m"], d.claim["y_m"]),
                }
            out: dict[str, Any] = {
                "id": i,
                "pose": None
                if d.x_m is None
                else {
                    "x_m": round(d.x_m, 3),
                    "y_m": round(d.y_m or 0.0, 3),
                    "z_m": round(d.z_m or 0.0, 2),
                    "yaw_rad": round(d.yaw_rad or 0.0, 3),
                    "px": self.to_px(d.x_m, d.y_m or 0.0),
                },
                "mode": d.ap_mode if d.ap_mode is not None else None,
                "agent_mode": d.mode,
                "phase": d.phase,
                "armed": d.armed,
                "battery": d.ap_battery_frac if d.ap_battery_frac is not None else d.battery_frac,
                "link_age_s": age,
                "link_ok": age is not None and age <= self.cfg.link_lost_s,
                "claim": claim,
                "map_messages": d.map_messages,
            }
            if with_trails:
                out["trail_px"] = [self.to_px(x, y) for x, y in d.trail]
            drones.append(out)
        m = self.mission
        return {
            "type": "state",
            "t_s": round(now_s, 2),
            "mission": {
                "state": m.state,
                "prompt": m.prompt,
                "since_s": round(m.since_s, 2),
                "commands_sent": m.commands_sent,
            },
            "drones": drones,
            "bbox_px": self._explored_bbox_px(),
            "explored_m2": round(float(np.count_nonzero(self.map.data[1])) * self.geometry.cell_m**2, 1),
            "goal_cells": int(np.count_nonzero(self.map.data[2])),
            "events_version": self.events_version,
            "bad_messages": int(self.stats["rejected"]),
        }

    def _explored_bbox_px(self) -> list[int] | None:
        """[x0, y0, x1, y1] picture pixels around the explored cells (None while nothing is)."""
        if self._bbox_version != self.map_version:
            explored = self.map.data[1] > 0
            rows, cols = np.flatnonzero(explored.any(axis=1)), np.flatnonzero(explored.any(axis=0))
            w = self.geometry.width_cells
            self._bbox = (
                None
                if rows.size == 0
                else [int(cols[0]), int(w - 1 - rows[-1]), int(cols[-1]) + 1, int(w - rows[0])]
            )
            self._bbox_version = self.map_version
        return self._bbox


def _num(v: float) -> float | None:
    """JSON has no NaN: NaN -> None, else rounded."""
    return None if not math.isfinite(v) else round(float(v), 3)

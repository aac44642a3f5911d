"""The ground station's engine, independent of the web framework: bus in, frames out.

:class:`GcsRuntime` owns the swarm bus end of the ground station (id ``GCS_ID``), the
:class:`~gcs.state.SwarmState`, the tile layers of the rendered map and the confirm-before-send
mission commands. The web server calls :meth:`GcsRuntime.poll` and :meth:`GcsRuntime.render`
at ``update_hz`` and :meth:`GcsRuntime.frames_for` per browser connection; the benchmark drives
the same calls from a lockstep mission. Time comes from the injected clock (seconds).
"""

from __future__ import annotations

import json
import logging
import secrets
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from companion.config import CompanionConfig
from companion.core.frontiers import Frontier, extract_frontiers
from companion.core.grid import GridGeometry
from companion.core.render import AGENT_COLOURS, EXPLORED, UNEXPLORED, to_image
from companion.link.codec import GCS_COMMANDS, GcsCommand, Message
from gcs.config import GcsConfig
from gcs.state import SwarmState
from gcs.tiles import LAYERS, TileLayer, pack_tiles

__all__ = ["ClientView", "CommandError", "GcsRuntime", "TelemetrySource", "mission_geometry"]

log = logging.getLogger(__name__)


class CommandError(ValueError):
    """A mission command that cannot be accepted (unknown, no prompt, bad or expired token)."""


class BusLike(Protocol):
    """What the runtime needs of a swarm bus (:class:`~companion.link.swarm.SwarmBus` or a hub endpoint)."""

    def send(self, msg: Message) -> None: ...
    def receive(self) -> list[Message]: ...


class TelemetrySource(Protocol):
    """Optional MAVLink telemetry: ``poll()`` -> [(drone_id, mode, armed, battery_frac)]."""

    def poll(self) -> list[tuple[int, str | None, bool | None, float | None]]: ...


def mission_geometry(ccfg: CompanionConfig, origin_xy_m: tuple[float, float] | None) -> GridGeometry:
    """The mission's map grid: the companion config's origin, else ``origin_xy_m``, else (0, 0)."""
    origin = ccfg.map.origin_enu_m if ccfg.map.origin_enu_m is not None else origin_xy_m
    ox, oy = origin if origin is not None else (0.0, 0.0)
    return GridGeometry(ccfg.map.width_cells, ccfg.map.cell_m, float(ox), float(oy))


@dataclass
class ClientView:
    """One browser connection: which tile versions it holds, whether it wants the heat layer."""

    have: dict[str, NDArray[np.int64]]
    heat: bool = False
    events_version: int = -1
    frames: int = 0
    bytes_sent: int = 0
    hello_sent: bool = False


@dataclass
class _Pending:
    command: str
    prompt: str
    expires_s: float


@dataclass
class _RenderStamp:
    map_version: int = -1
    value_version: int = -1
    frontier_s: float = -1e9
    heat_s: float = -1e9
    frontier_version: int = -1


@dataclass
class GcsRuntime:
    """Bus -> fused state -> tiles + JSON for the page; mission commands with a confirmation token."""

    cfg: GcsConfig
    ccfg: CompanionConfig
    geometry: GridGeometry
    bus: BusLike
    clock: Callable[[], float]
    telemetry: TelemetrySource | None = None
    state: SwarmState = field(init=False)
    layers: dict[str, TileLayer] = field(init=False)
    stats: Counter[str] = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self.state = SwarmState(self.cfg, self.ccfg.map, self.ccfg.value_map, self.geometry)
        w = self.geometry.width_cells
        self.layers = {
            "map": TileLayer(w, self.cfg.tile_px, UNEXPLORED),
            "heat": TileLayer(w, self.cfg.tile_px, UNEXPLORED),
        }
        self._frontiers: list[Frontier] = []
        self._stamp = _RenderStamp()
        self._pending: dict[str, _Pending] = {}
        self.heat_wanted = False

    # ------------------------------------------------------------------ input
    def poll(self) -> int:
        """Drain the bus (and telemetry) into the state; returns the number of messages taken."""
        now = self.clock()
        try:
            msgs = self.bus.receive()
        except Exception as err:  # the bus counts its own drops; this guards the server loop
            self.stats["bus_errors"] += 1
            log.warning("swarm receive failed: %s", err)
            msgs = []
        for msg in msgs:
            self.state.apply(msg, now)
        if self.telemetry is not None:
            try:
                for drone_id, mode, armed, batt in self.telemetry.poll():
                    self.state.apply_telemetry(drone_id, now, mode, armed, batt)
            except Exception as err:
                self.stats["telemetry_errors"] += 1
                log.warning("telemetry poll failed: %s", err)
        self.stats["messages"] += len(msgs)
        return len(msgs)

    # ------------------------------------------------------------------ rendering
    def render(self) -> int:
        """Re-render the layers whose inputs changed; returns the number of tiles that changed."""
        now = self.clock()
        st, stamp = self.state, self._stamp
        changed = 0
        new_frontiers = False
        if st.map_version != stamp.frontier_version and now - stamp.frontier_s >= self.cfg.frontier_every_s:
            self._frontiers = extract_frontiers(
                st.map.explored(), st.map.obstacle(), self.cfg.frontier_min_cells
            )
            stamp.frontier_s, stamp.frontier_version = now, st.map_version
            new_frontiers = True
        if new_frontiers or st.map_version != stamp.map_version:
            changed += self.layers["map"].update(to_image(st.map, None, frontiers=self._frontiers))
            stamp.map_version = st.map_version
            self.stats["renders"] += 1
        heat_stale = (st.value_version, st.map_version) != (stamp.value_version, stamp.frontier_version)
        if self.heat_wanted and heat_stale and now - stamp.heat_s >= self.cfg.heat_every_s:
            changed += self.layers["heat"].update(to_image(st.map, st.heat(), frontiers=self._frontiers))
            stamp.heat_s, stamp.value_version = now, st.value_version
            self.stats["heat_renders"] += 1
        return changed

    def snapshot_rgb(self, heat: bool = False) -> NDArray[np.uint8]:
        """The current map picture (RGB, north up) of one layer."""
        return self.layers["heat" if heat else "map"].picture()

    # ------------------------------------------------------------------ output
    def new_client(self) -> ClientView:
        """State for a new browser connection (holds no tiles)."""
        return ClientView(have={k: v.fresh_versions() for k, v in self.layers.items()})

    def hello(self) -> dict[str, Any]:
        """First message of a connection: geometry, palette, full trails and events."""
        g = self.geometry
        return {
            "type": "hello",
            "width_px": g.width_cells,
            "tile_px": self.cfg.tile_px,
            "cell_m": g.cell_m,
            "origin_xy_m": [g.origin_x_m, g.origin_y_m],
            "update_hz": self.cfg.update_hz,
            "fill_rgb": list(UNEXPLORED),
            "explored_rgb": list(EXPLORED),
            "drone_rgb": [list(c) for c in AGENT_COLOURS],
            "layers": LAYERS,
            "commands": list(GCS_COMMANDS),
            "state": self.state.summary(self.clock(), with_trails=True),
            "events": list(self.state.events),
        }

    def frames_for(self, client: ClientView) -> list[bytes | str]:
        """This tick's messages for one connection: binary tile frames (changed only) + JSON state."""
        out: list[bytes | str] = []
        if not client.hello_sent:
            out.append(json.dumps(self.hello(), separators=(",", ":")))
            client.hello_sent = True
        names = ["map", "heat"] if client.heat else ["map"]
        for name in names:
            layer = self.layers[name]
            tiles = layer.pending(client.have[name])
            if tiles:
                out.append(pack_tiles(LAYERS[name], layer.tile_px, layer.width_px, tiles))
        summary = self.state.summary(self.clock())
        if client.events_version != self.state.events_version:
            summary["events"] = list(self.state.events)
            client.events_version = self.state.events_version
        out.append(json.dumps(summary, separators=(",", ":")))
        client.frames += 1
        client.bytes_sent += sum(len(m) if isinstance(m, bytes) else len(m.encode()) for m in out)
        return out

    def set_heat(self, client: ClientView, on: bool) -> None:
        """A connection toggles the heat overlay (the layer is rendered only while someone wants it)."""
        client.heat = bool(on)
        if on:
            self.heat_wanted = True

    # ------------------------------------------------------------------ commands
    def request_command(self, command: str, prompt: str = "") -> dict[str, Any]:
        """Step 1 of a mission command: validate, return a one-time token to confirm it with."""
        command = str(command).strip()
        prompt = str(prompt or "").strip()
        if command not in GCS_COMMANDS:
            raise CommandError(f"unknown command {command!r} (one of: {', '.join(GCS_COMMANDS)})")
        if command == "set_prompt" and not prompt:
            raise CommandError("set_prompt needs a non-empty prompt")
        if len(prompt) > 200:
            raise CommandError("prompt longer than 200 characters")
        now = self.clock()
        self._pending = {t: p for t, p in self._pending.items() if p.expires_s > now}
        token = secrets.token_urlsafe(12)
        self._pending[token] = _Pending(command, prompt, now + self.cfg.confirm_ttl_s)
        what = {
            "set_prompt": f"search for {prompt!r}",
            "start": "start the mission",
            "abort": "abort: every drone flies back to its start and lands",
        }[command]
        if command == "start" and prompt:
            what = f"start the mission searching for {prompt!r}"
        return {
            "token": token,
            "command": command,
            "prompt": prompt,
            "expires_in_s": self.cfg.confirm_ttl_s,
            "summary": f"Confirm: {what} ({len(self.state.drones)} drones)",
        }

    def confirm_command(self, token: str) -> dict[str, Any]:
        """Step 2: send the confirmed command on the ground-command PUB; the token is used up."""
        now = self.clock()
        pending = self._pending.pop(str(token), None)
        if pending is None or pending.expires_s <= now:
            raise CommandError("unknown or expired confirmation token")
        sent = []
        if pending.command == "start" and pending.prompt:
            sent.append(GcsCommand(command="set_prompt", prompt=pending.prompt))
        sent.append(GcsCommand(command=pending.command, prompt=pending.prompt))
        for msg in sent:
            self.bus.send(msg)
            self.state.note_command(msg.command, msg.prompt, now)
            self.stats["commands_sent"] += 1
        log.info("sent %s", ", ".join(f"{m.command} {m.prompt!r}" for m in sent))
        return {"ok": True, "sent": [{"command": m.command, "prompt": m.prompt} for m in sent]}

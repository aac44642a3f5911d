"""The swarm bus interface, the bookkeeping every bus shares, and the in-memory bus of the eval.

* :class:`Bus` is what the Agent sees: ``send(msg)`` and a non-blocking ``receive() -> list``,
  plus ``heartbeat_due()``, ``peers()``, ``active_claims()`` and ``full_map_requested()``.
* :class:`BusCore` turns messages into stamped wire bytes and incoming bytes back into messages,
  dropping (and counting in ``stats``) anything malformed, of another format version, of another
  map geometry, stale (``seq`` not above the last seen from that sender) or our own echo. It
  tracks peers (last seen, lost after ``peer_timeout_s`` of silence, their claims released) and
  asks each newly met peer for a full map until one arrives (the PUB/SUB slow joiner).
  Time comes only from the injected ``clock`` (seconds).
* :class:`InMemoryHub` connects N endpoints in one process for the lockstep evaluation:
  deliveries ``latency_ticks`` after the send and lost with ``loss_prob``, drawn from an injected
  ``numpy.random.Generator``: the same seed and the same sends give the same deliveries.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.config import SwarmConfig
from companion.link.codec import (
    Claim,
    CodecError,
    FullMap,
    GcsCommand,
    GeometryError,
    Heartbeat,
    MapRequest,
    Message,
    VersionError,
    decode,
    encode,
)

__all__ = ["GCS_ID", "Bus", "BusCore", "CoreQueries", "HubEndpoint", "InMemoryHub", "PeerInfo"]

log = logging.getLogger(__name__)

GCS_ID = 0
"""Sender id of the ground station; drones are 1..N."""


class Bus(Protocol):
    """What a drone's loop needs from a swarm bus; no method blocks or raises on bad traffic."""

    def send(self, msg: Message) -> None:
        """Publish a message to every peer (sender, seq, epoch and geometry are stamped here)."""

    def receive(self) -> list[Message]:
        """Every valid message that arrived since the last call (never blocks)."""

    def heartbeat_due(self) -> bool:
        """True when a Heartbeat should be sent now (``heartbeat_hz``)."""

    def peers(self) -> dict[int, PeerInfo]:
        """Peers met so far, by id."""

    def active_claims(self) -> dict[int, Claim]:
        """The current claim of each live peer (expired claims and lost peers' claims removed)."""

    def full_map_requested(self) -> bool:
        """True once after a peer asked for our full map (answer with a FullMap)."""


@dataclass
class PeerInfo:
    """What the bus knows about one peer; times are clock seconds."""

    peer_id: int
    first_seen_s: float
    last_seen_s: float
    lost: bool = False
    epoch: int = 0
    last_seq: int = 0
    messages: int = 0
    heartbeat: Heartbeat | None = None


class BusCore:
    """Stamping, validation, peer and claim bookkeeping shared by the real and in-memory buses.

    ``stats`` counts (all ints): ``sent``, ``bytes_sent``, ``received``, ``bytes_received``,
    ``malformed``, ``wrong_version``, ``wrong_geometry``, ``stale``, ``own``, ``peers_lost``,
    ``claims_released``, ``claims_expired``, ``map_requests_sent``, ``full_maps_received``
    (adapters add their own, e.g. ``send_dropped``, ``auth_refused``). With ``map_shape``
    = (n_channels, width_cells), map messages of another shape count as ``wrong_geometry``
    (the header checksum alone cannot vouch for the body's own size fields), found before the
    body is decompressed.
    """

    def __init__(
        self,
        my_id: int,
        cfg: SwarmConfig,
        geom_crc: int,
        clock: Callable[[], float],
        epoch: int = 0,
        map_shape: tuple[int, int] | None = None,
    ) -> None:
        self.my_id = int(my_id)
        self.map_shape = map_shape
        self.cfg = cfg
        self.geom_crc = int(geom_crc)
        self.epoch = int(epoch) & 0xFFFFFFFF
        self._clock = clock
        self._seq = 0
        self._last_heartbeat_s: float | None = None
        self._seen: dict[int, tuple[int, int]] = {}  # sender -> (epoch, last seq), gcs included
        self._peers: dict[int, PeerInfo] = {}
        self._claims: dict[int, tuple[Claim, float]] = {}  # peer -> (claim, expiry s)
        self._awaiting_full: dict[int, float] = {}  # peer -> next MapRequest time s
        self._full_requested = False
        self._last_full_answer_s: float | None = None
        self.stats: Counter[str] = Counter()

    # --- sending -------------------------------------------------------------------------
    def stamp(self, msg: Message) -> bytes:
        """Wire bytes of ``msg`` with our id, the next sequence number, epoch and geometry."""
        self._seq += 1
        stamped = dataclasses.replace(
            msg, sender=self.my_id, seq=self._seq, epoch=self.epoch, geom_crc=self.geom_crc
        )
        data = encode(stamped)
        if isinstance(msg, Heartbeat):
            self._last_heartbeat_s = self._clock()
        self.stats["sent"] += 1
        self.stats["bytes_sent"] += len(data)
        return data

    def heartbeat_due(self) -> bool:
        """True when no heartbeat went out for ``1 / heartbeat_hz`` seconds."""
        if self._last_heartbeat_s is None:
            return True
        return self._clock() - self._last_heartbeat_s >= 1.0 / self.cfg.heartbeat_hz

    def housekeeping(self) -> list[Message]:
        """Mark silent peers lost, expire claims; returns the MapRequests to publish now."""
        now = self._clock()
        for info in self._peers.values():
            if not info.lost and now - info.last_seen_s > self.cfg.peer_timeout_s:
                info.lost = True
                self.stats["peers_lost"] += 1
                self._awaiting_full.pop(info.peer_id, None)
                log.warning("peer %d lost (silent for %.1f s)", info.peer_id, now - info.last_seen_s)
                if self._claims.pop(info.peer_id, None) is not None:
                    self.stats["claims_released"] += 1
                    log.info("released the claim of lost peer %d", info.peer_id)
        for peer, (_, expiry) in list(self._claims.items()):
            if now >= expiry:
                del self._claims[peer]
                self.stats["claims_expired"] += 1
        out: list[Message] = []
        for peer, due in sorted(self._awaiting_full.items()):
            if now >= due:
                out.append(MapRequest(target=peer))
                self._awaiting_full[peer] = now + self.cfg.map_request_retry_s
                self.stats["map_requests_sent"] += 1
        return out

    # --- receiving -----------------------------------------------------------------------
    def accept(self, data: bytes) -> Message | None:
        """Decode and validate one frame; returns the message, or None (dropped and counted)."""
        self.stats["bytes_received"] += len(data)
        try:
            msg = decode(data, self.map_shape)
        except VersionError:
            self.stats["wrong_version"] += 1
            return None
        except GeometryError:
            self.stats["wrong_geometry"] += 1
            return None
        except CodecError as err:
            self.stats["malformed"] += 1
            log.debug("dropped a malformed frame: %s", err)
            return None
        if msg.geom_crc != self.geom_crc and not (isinstance(msg, GcsCommand) and msg.geom_crc == 0):
            self.stats["wrong_geometry"] += 1
            return None
        if msg.sender == self.my_id:
            self.stats["own"] += 1
            return None
        prev = self._seen.get(msg.sender)
        new_epoch = prev is None or prev[0] != msg.epoch
        if not new_epoch and prev is not None and msg.seq <= prev[1]:
            self.stats["stale"] += 1
            return None
        self._seen[msg.sender] = (msg.epoch, msg.seq)
        self.stats["received"] += 1
        if msg.sender == GCS_ID:  # the ground station is not a peer; it may ask for our map
            if isinstance(msg, MapRequest) and msg.target in (-1, self.my_id):
                self._full_requested = True
        elif not isinstance(msg, GcsCommand):
            self._note_peer(msg, new_epoch)
        return msg

    def _note_peer(self, msg: Message, new_epoch: bool) -> None:
        now = self._clock()
        info = self._peers.get(msg.sender)
        if info is None or new_epoch or info.lost:
            if info is not None and new_epoch:
                log.info("peer %d restarted (new epoch)", msg.sender)
            if info is None:
                info = PeerInfo(msg.sender, first_seen_s=now, last_seen_s=now)
                self._peers[msg.sender] = info
            info.lost = False
            self._awaiting_full[msg.sender] = now  # ask for its full map (slow joiner)
        info.last_seen_s = now
        info.epoch = msg.epoch
        info.last_seq = msg.seq
        info.messages += 1
        if isinstance(msg, Heartbeat):
            info.heartbeat = msg
        elif isinstance(msg, Claim):
            if msg.released:
                self._claims.pop(msg.sender, None)
            else:
                self._claims[msg.sender] = (msg, now + msg.valid_for_s)
        elif isinstance(msg, FullMap):
            self._awaiting_full.pop(msg.sender, None)
            self.stats["full_maps_received"] += 1
        elif isinstance(msg, MapRequest) and msg.target in (-1, self.my_id):
            self._full_requested = True

    # --- queries -------------------------------------------------------------------------
    def peers(self) -> dict[int, PeerInfo]:
        """Copies of the peer table, by id."""
        return {p: dataclasses.replace(i) for p, i in sorted(self._peers.items())}

    def active_claims(self) -> dict[int, Claim]:
        """Unexpired claims of peers that are not lost."""
        now = self._clock()
        return {
            p: c
            for p, (c, expiry) in sorted(self._claims.items())
            if now < expiry and not self._peers[p].lost
        }

    def full_map_requested(self) -> bool:
        """True once after a MapRequest for us (or everybody) arrived, then clears the flag.

        At most once per ``map_request_retry_s``: requests arriving sooner after the last answer
        stay pending until then (so a peer asking every tick cannot make us send a map every tick).
        """
        if not self._full_requested:
            return False
        now = self._clock()
        last = self._last_full_answer_s
        if last is not None and now - last < self.cfg.map_request_retry_s:
            return False
        self._full_requested = False
        self._last_full_answer_s = now
        return True


class CoreQueries:
    """The :class:`Bus` queries answered from a bus adapter's :class:`BusCore` (``self.core``)."""

    core: BusCore

    def heartbeat_due(self) -> bool:
        return self.core.heartbeat_due()

    def peers(self) -> dict[int, PeerInfo]:
        return self.core.peers()

    def active_claims(self) -> dict[int, Claim]:
        return self.core.active_claims()

    def full_map_requested(self) -> bool:
        return self.core.full_map_requested()


class HubEndpoint(CoreQueries):
    """One drone's (or the ground station's) end of an :class:`InMemoryHub`; a :class:`Bus`."""

    def __init__(self, hub: InMemoryHub, my_id: int) -> None:
        self._hub = hub
        self.my_id = my_id
        self.core = BusCore(
            my_id, hub.cfg, hub.geom_crc, lambda: hub.time_s, epoch=0, map_shape=hub.map_shape
        )
        self._inbox: list[tuple[int, int, bytes]] = []  # (deliver tick, order, frame)

    @property
    def stats(self) -> Counter[str]:
        """Counters of :class:`BusCore`."""
        return self.core.stats

    def send(self, msg: Message) -> None:
        """Stamp and hand to the hub (bad messages are logged and counted, not raised)."""
        try:
            data = self.core.stamp(msg)
        except CodecError as err:
            self.core.stats["send_failed"] += 1
            log.warning("not sent: %s", err)
            return
        self._hub._deliver(self.my_id, data)

    def inject(self, data: bytes) -> None:
        """Queue raw bytes for this endpoint's next receive (tests, fault injection)."""
        self._inbox.append((self._hub.tick, self._hub._next_order(), bytes(data)))

    def receive(self) -> list[Message]:
        """Messages due by the hub's current tick, in send order."""
        for req in self.core.housekeeping():
            self.send(req)
        due = [item for item in self._inbox if item[0] <= self._hub.tick]
        self._inbox = [item for item in self._inbox if item[0] > self._hub.tick]
        out: list[Message] = []
        for _, _, data in sorted(due):
            msg = self.core.accept(data)
            if msg is not None:
                out.append(msg)
        return out


class InMemoryHub:
    """N bus endpoints in one process with seeded latency (ticks) and loss; for lockstep runs.

    Call :meth:`step` once per tick; endpoints read time as ``tick * dt_s``. ``latency_ticks`` and
    ``loss_prob`` default to ``cfg.sim_latency_ticks`` / ``cfg.sim_loss_prob``. ``map_shape``
    (n_channels, width_cells), when given, drops map messages of another shape.
    """

    def __init__(
        self,
        cfg: SwarmConfig,
        geom_crc: int,
        rng: np.random.Generator,
        dt_s: float,
        latency_ticks: int | None = None,
        loss_prob: float | None = None,
        map_shape: tuple[int, int] | None = None,
    ) -> None:
        self.cfg = cfg
        self.map_shape = map_shape
        self.geom_crc = int(geom_crc)
        self.dt_s = float(dt_s)
        self.latency_ticks = cfg.sim_latency_ticks if latency_ticks is None else int(latency_ticks)
        self.loss_prob = cfg.sim_loss_prob if loss_prob is None else float(loss_prob)
        if self.latency_ticks < 1:
            raise ValueError(
                "latency_ticks must be >= 1 (a message arrives at the next tick at the earliest)"
            )
        if not 0.0 <= self.loss_prob < 1.0:
            raise ValueError("loss_prob must be in [0, 1)")
        self._rng = rng
        self._endpoints: dict[int, HubEndpoint] = {}
        self._order = 0
        self.tick = 0
        self.stats: Counter[str] = Counter()

    @property
    def time_s(self) -> float:
        """Hub time, s."""
        return self.tick * self.dt_s

    def endpoint(self, my_id: int) -> HubEndpoint:
        """The endpoint of drone ``my_id`` (``GCS_ID`` = ground station); created on first use."""
        if my_id not in self._endpoints:
            self._endpoints[my_id] = HubEndpoint(self, my_id)
        return self._endpoints[my_id]

    def step(self) -> None:
        """Advance one tick."""
        self.tick += 1

    def _next_order(self) -> int:
        self._order += 1
        return self._order

    def _deliver(self, sender: int, data: bytes) -> None:
        for rid in sorted(self._endpoints):
            if rid == sender:
                continue
            self.stats["deliveries"] += 1
            if self.loss_prob > 0.0 and self._rng.random() < self.loss_prob:
                self.stats["lost"] += 1
                continue
            self._endpoints[rid]._inbox.append((self.tick + self.latency_ticks, self._next_order(), data))

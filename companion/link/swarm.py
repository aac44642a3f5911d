"""The real swarm bus: ZMQ PUB/SUB between companions, no broker (DESIGN §7).

Each drone binds one PUB socket and connects one SUB socket to every peer's PUB and one to the
ground station's command PUB. ``receive()`` drains all of them with a zero-timeout poll; frames
are validated by :class:`~companion.link.bus.BusCore` (bad ones dropped and counted in
``stats``, never raised). A full send queue drops the message (``send_dropped``) rather than
block the loop. With ``curve_keys_dir`` set, every socket uses CURVE: the PUB is a CURVE server
whose ZAP handler admits only the public keys in that directory, and each SUB is a client that
checks its peer's public key (see :mod:`companion.link.curve`).
"""

from __future__ import annotations

import logging
import secrets
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path
from types import TracebackType

import zmq

from companion.config import SwarmConfig
from companion.link.bus import BusCore, CoreQueries
from companion.link.codec import MAX_FRAME_BYTES, CodecError, Message
from companion.link.curve import (
    CurveError,
    ZapHandler,
    load_keypair,
    load_public_key,
    make_curve_client,
    make_curve_server,
)

__all__ = ["BusError", "SwarmBus", "peer_endpoint"]

log = logging.getLogger(__name__)


class BusError(RuntimeError):
    """The bus could not be set up (bind failed, keys missing); ``str()`` is one line."""


def peer_endpoint(cfg: SwarmConfig, drone_id: int) -> str:
    """PUB endpoint of drone ``drone_id``: the template with port ``pub_base_port + id``."""
    return cfg.pub_endpoint_template.format(port=cfg.pub_base_port + drone_id, id=drone_id)


class SwarmBus(CoreQueries):
    """One drone's end of the ZMQ swarm bus; implements :class:`~companion.link.bus.Bus`.

    ``peer_endpoints`` maps peer id -> its PUB endpoint; ``gcs_endpoint`` (optional) is the
    ground-station command PUB. ``clock`` gives seconds (monotonic); ``epoch`` defaults to a
    random 32-bit number so a restarted drone starts a fresh sequence. ``curve_keys_dir``
    overrides ``cfg.curve_keys_dir``. ``map_shape`` = (n_channels, width_cells) drops map
    messages of another shape (pass it: the Agent's fuse would reject them anyway).
    """

    def __init__(
        self,
        my_id: int,
        pub_endpoint: str,
        peer_endpoints: Mapping[int, str],
        *,
        cfg: SwarmConfig,
        geom_crc: int,
        clock: Callable[[], float],
        gcs_endpoint: str | None = None,
        context: zmq.Context | None = None,
        epoch: int | None = None,
        curve_keys_dir: str | Path | None = None,
        map_shape: tuple[int, int] | None = None,
        pub_name: str = "the swarm PUB",
    ) -> None:
        self.my_id = int(my_id)
        self._pub_name = pub_name
        self.cfg = cfg
        self.core = BusCore(
            self.my_id,
            cfg,
            geom_crc,
            clock,
            epoch=secrets.randbits(32) if epoch is None else epoch,
            map_shape=map_shape,
        )
        self._own_context = context is None
        self._ctx = zmq.Context() if context is None else context
        self._zap: ZapHandler | None = None
        self._subs: dict[zmq.Socket, str] = {}
        self._poller = zmq.Poller()
        keys_dir = curve_keys_dir if curve_keys_dir is not None else cfg.curve_keys_dir
        try:
            self._setup(
                pub_endpoint, dict(peer_endpoints), gcs_endpoint, Path(keys_dir) if keys_dir else None
            )
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_config(
        cls, my_id: int, cfg: SwarmConfig, geom_crc: int, clock: Callable[[], float], **kwargs: object
    ) -> SwarmBus:
        """Endpoints from the config: our PUB, each of ``cfg.peers``' PUBs and the gcs PUB."""
        peers = {p: peer_endpoint(cfg, p) for p in cfg.peers if p != my_id}
        return cls(
            my_id,
            peer_endpoint(cfg, my_id),
            peers,
            cfg=cfg,
            geom_crc=geom_crc,
            clock=clock,
            gcs_endpoint=cfg.gcs_endpoint,
            **kwargs,  # type: ignore[arg-type]
        )

    def _setup(
        self, pub_endpoint: str, peers: dict[int, str], gcs_endpoint: str | None, keys_dir: Path | None
    ) -> None:
        mine: tuple[bytes, bytes] | None = None
        if keys_dir is not None:
            try:
                mine = load_keypair(keys_dir, self.my_id)
                self._zap = ZapHandler.from_dir(self._ctx, keys_dir, "swarm")
            except CurveError as err:
                raise BusError(str(err)) from None
            self._poller.register(self._zap.socket, zmq.POLLIN)
        self._pub = self._ctx.socket(zmq.PUB)
        self._pub.linger = 0
        self._pub.sndhwm = self.cfg.hwm_messages
        if mine is not None:
            make_curve_server(self._pub, mine)
        try:
            self._pub.bind(pub_endpoint)
        except zmq.ZMQError as err:
            raise BusError(f"cannot bind {self._pub_name} on {pub_endpoint}: {err}") from None
        targets: list[tuple[int | str, str]] = [(p, e) for p, e in sorted(peers.items())]
        if gcs_endpoint:
            targets.append(("gcs", gcs_endpoint))
        for node, endpoint in targets:
            server_key = None
            if keys_dir is not None:
                try:
                    server_key = load_public_key(keys_dir, node)
                except CurveError as err:
                    if node == "gcs":
                        log.warning("CURVE on but %s: not subscribing to the ground station", err)
                        continue
                    raise BusError(str(err)) from None
            self._connect(endpoint, mine, server_key)
        log.info("swarm bus %d: PUB %s, %d subscriptions", self.my_id, pub_endpoint, len(self._subs))

    def _connect(self, endpoint: str, mine: tuple[bytes, bytes] | None, server_key: bytes | None) -> None:
        sub = self._ctx.socket(zmq.SUB)
        sub.linger = 0
        sub.rcvhwm = self.cfg.hwm_messages
        sub.maxmsgsize = MAX_FRAME_BYTES  # a peer sending more is disconnected by ZMQ
        if mine is not None and server_key is not None:
            make_curve_client(sub, mine, server_key)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        try:
            sub.connect(endpoint)
        except zmq.ZMQError as err:
            sub.close(0)
            raise BusError(f"cannot connect to {endpoint}: {err}") from None
        self._subs[sub] = endpoint
        self._poller.register(sub, zmq.POLLIN)

    # --- Bus -----------------------------------------------------------------------------
    @property
    def stats(self) -> Counter[str]:
        """Counters of :class:`BusCore` plus ``send_dropped``, ``send_failed`` and ``auth_refused``."""
        if self._zap is not None:
            self.core.stats["auth_refused"] = self._zap.refused
            self.core.stats["auth_admitted"] = self._zap.admitted
        return self.core.stats

    def send(self, msg: Message) -> None:
        """Stamp and publish; a full queue or an unencodable message is counted, not raised."""
        try:
            data = self.core.stamp(msg)
        except CodecError as err:
            self.core.stats["send_failed"] += 1
            log.warning("not sent: %s", err)
            return
        try:
            self._pub.send(data, zmq.NOBLOCK)
        except zmq.Again:
            self.core.stats["send_dropped"] += 1
        except zmq.ZMQError as err:
            self.core.stats["send_failed"] += 1
            log.warning("swarm send failed: %s", err)

    def receive(self) -> list[Message]:
        """Drain every socket without blocking (at most ``max_receive_per_call`` frames)."""
        for req in self.core.housekeeping():
            self.send(req)
        out: list[Message] = []
        budget = self.cfg.max_receive_per_call
        while budget > 0:
            events = self._poller.poll(0)
            if not events:
                break
            for sock, _ in events:
                if self._zap is not None and sock is self._zap.socket:
                    self._zap.handle()
                    continue
                try:
                    data = sock.recv(zmq.NOBLOCK)
                except zmq.Again:
                    continue
                except zmq.ZMQError as err:
                    self.core.stats["recv_failed"] += 1
                    log.warning("swarm receive failed: %s", err)
                    continue
                budget -= 1
                msg = self.core.accept(data)
                if msg is not None:
                    out.append(msg)
        return out

    def pump_auth(self) -> int:
        """Answer pending CURVE handshakes now (``receive`` does this too); returns how many."""
        return self._zap.handle() if self._zap is not None else 0

    @property
    def subscriptions(self) -> list[str]:
        """Endpoints the SUB sockets connect to."""
        return sorted(self._subs.values())

    def close(self) -> None:
        """Close every socket (and the context if the bus created it)."""
        for sock in list(self._subs):
            sock.close(0)
        self._subs.clear()
        pub = getattr(self, "_pub", None)
        if pub is not None:
            pub.close(0)
        if self._zap is not None:
            self._zap.close()
        if self._own_context:
            self._ctx.term()

    def __enter__(self) -> SwarmBus:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

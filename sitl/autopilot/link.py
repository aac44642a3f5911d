"""MAVLink transports of the SITL: TCP server (ArduPilot), UDP API link (PX4), UDP GCS output, tlogs.

A :class:`VehicleLink` is one vehicle's MAVLink 2 endpoint set and its encoder (system id = vehicle
id, component 1). Everything it sends goes to every connected client and into the vehicle's
``.tlog``; incoming bytes are parsed per peer with ``robust_parsing`` so garbage, truncated frames
and bad CRCs are dropped (and counted) without losing the stream. With a MAVLink 2 signing key
installed (:mod:`sitl.autopilot.signing`) everything sent is signed and every received message, wherever
it was recovered from, must pass :meth:`VehicleSigning.check`; the others are dropped, counted
per reason (``signing_unsigned``, ``signing_bad_signature``, ``signing_replay``,
``signing_old_timestamp``) and logged once per peer. Sockets are non-blocking and
registered on the caller's :class:`selectors.BaseSelector`; :meth:`VehicleLink.on_readable` is
called when one is readable and returns the parsed messages.

tlog format (pymavlink's, read by ``mavlogdump.py``): for every message, an 8-byte big-endian
microsecond Unix timestamp followed by the raw MAVLink frame, both directions.
"""

from __future__ import annotations

import logging
import selectors
import socket
import struct
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.link.signing import Verdict
from sitl.autopilot.signing import VehicleSigning

__all__ = ["Peer", "TcpServer", "TlogWriter", "UdpEndpoint", "VehicleLink", "new_parser"]

logger = logging.getLogger(__name__)
_MAX_UDP_PEERS = 8
_MAX_TCP_CLIENTS = 8
_RECV_BYTES = 65536


def new_parser() -> mavlink.MAVLink:
    """A pymavlink parser that skips bad bytes instead of raising."""
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p


class TlogWriter:
    """Appends timestamped raw frames to a ``.tlog`` file."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._f = path.open("ab")

    def write(self, frame: bytes) -> None:
        """One frame with the current wall-clock time."""
        self._f.write(struct.pack(">Q", int(time.time() * 1e6)) + frame)

    def flush(self) -> None:
        """Flush to disk."""
        self._f.flush()

    def close(self) -> None:
        """Flush and close."""
        self._f.close()


class Peer:
    """Parser state of one remote end, a TCP client or a UDP address (``label``: its address, for the log)."""

    def __init__(self, label: str = "?") -> None:
        self.label = label
        self.parser = new_parser()
        self.last_rx_s = time.monotonic()
        self.signing_warned = False

    def take_stale(
        self, now_s: float, stale_s: float, counters: dict[str, int]
    ) -> list[mavlink.MAVLink_message]:
        """A partial frame pending for ``stale_s``: drop it and recover the frames it swallowed."""
        p = self.parser
        if p.buf_len() == 0 or now_s - self.last_rx_s < stale_s:
            return []
        pending = bytes(p.buf[p.buf_index :])
        self.parser = new_parser()
        counters["bad_frames"] += 1
        return _rescan(pending, counters, 3)


def _rescan(data: bytes, counters: dict[str, int], depth: int) -> list[mavlink.MAVLink_message]:
    """Messages hidden inside a rejected frame (a corrupted length byte swallows the frames behind it)."""
    if depth <= 0 or len(data) < 2:
        return []
    out: list[mavlink.MAVLink_message] = []
    try:
        msgs = new_parser().parse_buffer(data[1:]) or []
    except Exception:
        return []
    for m in msgs:
        if m.get_type() == "BAD_DATA":
            if m.reason != "Bad prefix":
                out.extend(_rescan(bytes(m.data), counters, depth - 1))
        else:
            out.append(m)
    return out


def _parse(peer: Peer, data: bytes, counters: dict[str, int]) -> list[mavlink.MAVLink_message]:
    peer.last_rx_s = time.monotonic()
    try:
        msgs = peer.parser.parse_buffer(data) or []
    except Exception as err:  # pymavlink raises assorted errors on hostile input
        counters["bad_frames"] += 1
        logger.debug("parse error: %s", err)
        peer.parser = new_parser()
        return []
    good = []
    for m in msgs:
        if m.get_type() == "BAD_DATA":
            counters["bad_frames"] += 1
            if m.reason != "Bad prefix":
                good.extend(_rescan(bytes(m.data), counters, 3))
        else:
            good.append(m)
    return good


class TcpServer:
    """Listening TCP socket; every accepted client is a peer (ArduPilot SITL's serial0 style)."""

    def __init__(self, host: str, port: int, selector: selectors.BaseSelector | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(4)
        self.sock.setblocking(False)
        self.clients: dict[socket.socket, Peer] = {}
        self.address = f"tcp:{host}:{port}"
        self.trusted = False  # accepts unsigned frames while signing is on (ArduPilot's channel 0)
        self.selector = selector  # where the clients are registered (a dropped one is unregistered)

    def send(self, frame: bytes) -> None:
        for c in list(self.clients):
            try:
                c.send(frame)
            except BlockingIOError:
                pass  # a client that does not read loses telemetry, as on a slow serial link
            except OSError:
                self._drop(c)

    def _drop(self, c: socket.socket, sel: selectors.BaseSelector | None = None) -> None:
        """Forget a client: out of the selector *before* closing, or its file descriptor number,
        reused by the next client, would still be registered (and that client never read)."""
        self.clients.pop(c, None)
        sel = sel or self.selector
        if sel is not None:
            try:
                sel.unregister(c)
            except (KeyError, ValueError):
                pass
        c.close()

    def close(self) -> None:
        for c in list(self.clients):
            c.close()
        self.clients.clear()
        self.sock.close()


class UdpEndpoint:
    """UDP socket bound to ``bind``; sends to ``remote`` (if any) and to everyone who writes to it."""

    def __init__(self, bind: tuple[str, int], remote: tuple[str, int] | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.peers: dict[tuple[str, int], Peer] = {}
        self.remote = remote
        if remote is not None:
            self.peers[remote] = Peer(f"udp {remote[0]}:{remote[1]}")
        host, port = self.sock.getsockname()
        self.address = f"udp:{host}:{port}" + (f"->{remote[0]}:{remote[1]}" if remote else "")
        self.trusted = False  # accepts unsigned frames while signing is on (ArduPilot's channel 0)

    def send(self, frame: bytes) -> None:
        for addr in list(self.peers):
            try:
                self.sock.sendto(frame, addr)
            except OSError:
                pass  # nobody listening (ECONNREFUSED on loopback) or buffer full: datagram lost

    def receive(self, counters: dict[str, int]) -> list[tuple[Peer, list[mavlink.MAVLink_message]]]:
        """Read what is queued (up to 64 datagrams): the messages of each, with the peer that sent it."""
        out: list[tuple[Peer, list[mavlink.MAVLink_message]]] = []
        for _ in range(64):
            try:
                data, addr = self.sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue  # ICMP port unreachable surfaces here on Linux
            peer = self.peers.get(addr)
            if peer is None:
                if len(self.peers) >= _MAX_UDP_PEERS:
                    # forget the oldest learnt peer, keep the configured remote
                    for a in list(self.peers):
                        if a != self.remote:
                            del self.peers[a]
                            break
                peer = self.peers[addr] = Peer(f"udp {addr[0]}:{addr[1]}")
            out.append((peer, _parse(peer, data, counters)))
        return out

    def close(self) -> None:
        self.sock.close()


_SIGNING_COUNTERS = {v: f"signing_{v.value}" for v in Verdict if v is not Verdict.OK}


class VehicleLink:
    """All MAVLink endpoints of one vehicle plus its encoder; implements the autopilot's Outbox.

    ``unsigned_ok``: message ids admitted unsigned while signing is on (the flavour's);
    ``trust_primary``: the first endpoint added admits unsigned frames too (ArduPilot's channel 0);
    ``signing_store``: the vehicle's key store file (None = keys live in memory only).
    """

    def __init__(
        self,
        sysid: int,
        selector: selectors.BaseSelector,
        tlog: TlogWriter | None,
        unsigned_ok: frozenset[int] = frozenset(),
        trust_primary: bool = False,
        signing_store: Path | None = None,
    ) -> None:
        self.sysid = sysid
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.selector = selector
        self.tlog = tlog
        self.tcp: list[TcpServer] = []
        self.udp: list[UdpEndpoint] = []
        self.trust_primary = trust_primary
        self.signing = VehicleSigning(self.mav, unsigned_ok, signing_store)
        self.counters: dict[str, int] = {"bad_frames": 0, "rx": 0, "tx": 0}
        self.counters.update({name: 0 for name in _SIGNING_COUNTERS.values()})

    @property
    def signing_rejected(self) -> int:
        """Frames dropped by the signature check so far (all reasons)."""
        return sum(self.counters[name] for name in _SIGNING_COUNTERS.values())

    def add_tcp_server(self, host: str, port: int) -> TcpServer:
        """Listen for TCP clients on ``host:port``."""
        srv = TcpServer(host, port, self.selector)
        srv.trusted = self.trust_primary and not (self.tcp or self.udp)
        self.tcp.append(srv)
        self.selector.register(srv.sock, selectors.EVENT_READ, (self, srv, "accept"))
        return srv

    def add_udp(self, bind: tuple[str, int], remote: tuple[str, int] | None) -> UdpEndpoint:
        """A UDP endpoint bound to ``bind`` that also sends to ``remote``."""
        ep = UdpEndpoint(bind, remote)
        ep.trusted = self.trust_primary and not (self.tcp or self.udp)
        self.udp.append(ep)
        self.selector.register(ep.sock, selectors.EVENT_READ, (self, ep, "udp"))
        return ep

    @property
    def addresses(self) -> list[str]:
        """Human-readable endpoint list."""
        return [e.address for e in (*self.tcp, *self.udp)]

    def _own(self, m: mavlink.MAVLink_message) -> bool:
        """Our own autopilot's message echoed back (a companion on the same system id is accepted)."""
        return m.get_srcSystem() == self.sysid and m.get_srcComponent() == 1

    def _admit(
        self, peer: Peer, trusted: bool, msgs: list[mavlink.MAVLink_message]
    ) -> list[mavlink.MAVLink_message]:
        """Others' messages that pass the signature check (all of them while signing is off)."""
        out = []
        for m in msgs:
            if self._own(m):
                continue
            verdict = self.signing.check(m, trusted)
            if verdict is Verdict.OK:
                out.append(m)
                continue
            self.counters[_SIGNING_COUNTERS[verdict]] += 1
            if not peer.signing_warned:
                peer.signing_warned = True
                logger.warning(
                    "vehicle %d: dropped %s from %s: %s (signing is on); further frames from it are only counted",
                    self.sysid, m.get_type(), peer.label, verdict.value.replace("_", " "),
                )  # fmt: skip
        return out

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Pack once (signed while a key is installed), send everywhere, log to the tlog."""
        self.signing.stamp()
        frame = msg.pack(self.mav)
        self.counters["tx"] += 1
        for ep in (*self.tcp, *self.udp):
            ep.send(frame)
        if self.tlog is not None:
            self.tlog.write(frame)

    def on_readable(
        self, endpoint: TcpServer | UdpEndpoint, kind: str, sock: socket.socket
    ) -> list[mavlink.MAVLink_message]:
        """Handle a readable socket of this link; returns complete, valid messages from others."""
        if kind == "accept":
            assert isinstance(endpoint, TcpServer)
            try:
                conn, addr = endpoint.sock.accept()
            except OSError:
                return []
            if len(endpoint.clients) >= _MAX_TCP_CLIENTS:
                conn.close()
                return []
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                self.selector.register(conn, selectors.EVENT_READ, (self, endpoint, "tcp"))
            except (KeyError, ValueError) as err:  # never send to a client that cannot be read
                logger.warning("vehicle %d: TCP client %s:%d refused: %s", self.sysid, *addr, err)
                conn.close()
                return []
            endpoint.clients[conn] = Peer(f"tcp {addr[0]}:{addr[1]}")
            logger.info("vehicle %d: TCP client %s:%d connected", self.sysid, *addr)
            return []
        if kind == "tcp":
            assert isinstance(endpoint, TcpServer)
            peer = endpoint.clients.get(sock)
            if peer is None:
                return []
            try:
                data = sock.recv(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return []
            except OSError:
                data = b""
            if not data:
                endpoint._drop(sock, self.selector)
                return []
            return self.ingest(peer, data, endpoint.trusted)
        assert isinstance(endpoint, UdpEndpoint)
        msgs = []
        for udp_peer, got in endpoint.receive(self.counters):
            msgs.extend(self._admit(udp_peer, endpoint.trusted, got))
        return self._record(msgs)

    def ingest(self, peer: Peer, data: bytes, trusted: bool = False) -> list[mavlink.MAVLink_message]:
        """Bytes received from ``peer`` (on a ``trusted`` port or not): its complete, valid messages
        from others that pass the signature check (the rest is counted)."""
        return self._record(self._admit(peer, trusted, _parse(peer, data, self.counters)))

    def _record(self, msgs: list[mavlink.MAVLink_message]) -> list[mavlink.MAVLink_message]:
        self.counters["rx"] += len(msgs)
        if self.tlog is not None:
            for m in msgs:
                self.tlog.write(m.get_msgbuf())
        return msgs

    def flush_stale(self, now_s: float, stale_s: float = 0.3) -> list[mavlink.MAVLink_message]:
        """Messages recovered from partial frames that stopped growing (a corrupted length byte)."""
        out: list[mavlink.MAVLink_message] = []
        for ep in (*self.tcp, *self.udp):
            peers = ep.clients.values() if isinstance(ep, TcpServer) else ep.peers.values()
            for peer in peers:
                out.extend(self.ingest_stale(peer, now_s, stale_s, ep.trusted))
        return out

    def ingest_stale(
        self, peer: Peer, now_s: float, stale_s: float, trusted: bool = False
    ) -> list[mavlink.MAVLink_message]:
        """Messages recovered from ``peer``'s partial frame if it is older than ``stale_s`` seconds
        (others' only, signature-checked)."""
        return self._admit(peer, trusted, peer.take_stale(now_s, stale_s, self.counters))

    def close(self) -> None:
        """Close every socket and the tlog; persist the signing timestamp."""
        self.signing.save()
        for ep in (*self.tcp, *self.udp):
            try:
                self.selector.unregister(ep.sock)
            except (KeyError, ValueError):
                pass
            if isinstance(ep, TcpServer):
                for c in list(ep.clients):
                    try:
                        self.selector.unregister(c)
                    except (KeyError, ValueError):
                        pass
            ep.close()
        if self.tlog is not None:
            self.tlog.close()

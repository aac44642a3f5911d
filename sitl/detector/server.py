"""Detector server loop: a ZMQ REP socket answering detection requests with any backend.

Backend-agnostic: a backend is anything with ``detect_request(DetectRequest) -> list[Detection]``
and a ``latency_ms`` (added delay, ms). Every request gets exactly one reply: a malformed request
(unknown version, corrupt image, bad arrays) or a backend failure gives an error reply and the
server keeps serving. :meth:`DetectorServer.handle` is the pure frames -> frames step.

With ``cfg.curve_keys_dir`` set the REP socket is a CURVE server (key pair ``<curve_key_name>``)
whose ZAP handler admits only the detector link's keys of that directory (its ``detector.allow``,
else the drones' keys: :func:`companion.link.curve.allowed_names`).
A refused client never gets a reply (ZMQ drops it during the handshake); each refusal is logged
and counted in :class:`ServerStats`: an unknown key by the ZAP handler, a plaintext client or one
holding the wrong server key by the socket's handshake monitor.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import zmq

from companion.link.curve import HandshakeMonitor, ZapHandler, load_keypair, make_curve_server
from companion.perception.protocol import (
    Detection,
    DetectReply,
    DetectRequest,
    ProtocolError,
    decode_request,
    encode_reply,
)
from sitl.config import DetectorServerConfig

__all__ = ["DetectorBackend", "DetectorServer", "ServerStats"]

log = logging.getLogger(__name__)


class DetectorBackend(Protocol):
    """A detection backend the server can run (SITL ground truth, SAM3)."""

    @property
    def latency_ms(self) -> float: ...

    def detect_request(self, req: DetectRequest) -> list[Detection]: ...


@dataclass(slots=True)
class ServerStats:
    """Counters: requests answered, error replies, detections returned, and connection handshakes:
    ``admitted`` (CURVE clients with a listed key), ``refused_key`` (CURVE clients with an unlisted
    key), ``refused_handshake`` (plaintext clients on a CURVE server, clients with the wrong server
    key, CURVE clients on a plaintext server, and connections closed mid-handshake: a plaintext
    client often hangs up on the mismatch before the server reads its greeting, and a client that
    gives up waiting looks the same)."""

    requests: int = 0
    errors: int = 0
    detections: int = 0
    admitted: int = 0
    refused_key: int = 0
    refused_handshake: int = 0

    @property
    def refused(self) -> int:
        """Every refused connection attempt."""
        return self.refused_key + self.refused_handshake


def _lenient_ids(frame: bytes) -> tuple[int, int]:
    """req_id and frame_id from a header that may be otherwise invalid (0, -1 if unreadable)."""
    try:
        head = json.loads(frame)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return 0, -1
    if not isinstance(head, dict):
        return 0, -1
    req_id, frame_id = head.get("req_id", 0), head.get("frame_id", -1)
    return (
        req_id if isinstance(req_id, int) else 0,
        frame_id if isinstance(frame_id, int) else -1,
    )


class DetectorServer:
    """Serves ``backend`` on a REP socket bound to ``bind`` (e.g. ``tcp://127.0.0.1:5555``).

    ``cfg`` (None = defaults: plain TCP) turns CURVE on. With CURVE the server runs the ZAP handler
    of ``context``, so give it a context no other CURVE socket of the process uses.
    """

    def __init__(
        self,
        backend: DetectorBackend,
        bind: str,
        context: zmq.Context | None = None,
        cfg: DetectorServerConfig | None = None,
    ) -> None:
        self.backend = backend
        self.bind = bind
        self.cfg = cfg if cfg is not None else DetectorServerConfig()
        self._own_context = context is None
        self._ctx = zmq.Context() if context is None else context
        self._sock: zmq.Socket | None = None
        self._zap: ZapHandler | None = None
        self._monitor: HandshakeMonitor | None = None
        self.stats = ServerStats()

    @property
    def curve(self) -> bool:
        """True when clients must use CURVE."""
        return self.cfg.curve_keys_dir is not None

    def handle(self, frames: list[bytes]) -> list[bytes]:
        """One request's frames -> the reply's frames; never raises for bad input."""
        t0 = time.perf_counter()
        req_id, frame_id = _lenient_ids(frames[0]) if frames else (0, -1)
        h = w = 1
        try:
            req = decode_request(frames)
            req_id, frame_id = req.req_id, req.frame_id
            h, w = req.rgb.shape[:2]
            dets = self.backend.detect_request(req)
            error: str | None = None
        except (ProtocolError, ValueError) as err:
            dets, error = [], str(err).splitlines()[0] if str(err) else type(err).__name__
        except Exception as err:  # a backend bug must not stop the server
            log.exception("backend failed")
            dets, error = (
                [],
                f"backend failure: {type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}",
            )
        latency = float(self.backend.latency_ms)
        if latency > 0:
            time.sleep(latency / 1000.0)
        self.stats.requests += 1
        if error is not None:
            self.stats.errors += 1
            log.warning("request %d (frame %d): %s", req_id, frame_id, error)
        self.stats.detections += len(dets)
        server_ms = (time.perf_counter() - t0) * 1000.0
        reply = DetectReply(dets, server_ms, error, req_id=req_id, frame_id=frame_id)
        try:
            return encode_reply(reply, h, w)
        except ProtocolError as err:
            self.stats.errors += 1
            bad = DetectReply([], server_ms, f"backend returned a bad mask: {err}", req_id, frame_id)
            return encode_reply(bad, h, w)

    def open(self) -> zmq.Socket:
        """Bind the REP socket (idempotent); raises zmq.ZMQError if the address is taken and
        :class:`~companion.link.curve.CurveError` (one line) if CURVE keys are missing."""
        if self._sock is None:
            mine = None
            if self.cfg.curve_keys_dir is not None:
                keys = Path(self.cfg.curve_keys_dir)
                mine = load_keypair(keys, self.cfg.curve_key_name)
                self._zap = ZapHandler.from_dir(self._ctx, keys, "detector")
            sock = self._ctx.socket(zmq.REP)
            sock.setsockopt(zmq.LINGER, 0)
            if mine is not None:
                make_curve_server(sock, mine)
            self._monitor = HandshakeMonitor(sock, server=True, curve=mine is not None)
            try:
                sock.bind(self.bind)
            except zmq.ZMQError:
                self._monitor.close()
                self._monitor = None
                sock.close(linger=0)
                raise
            self._sock = sock
            log.info("detector serving on %s%s", self.bind, " (CURVE)" if mine is not None else "")
        return self._sock

    def pump_auth(self) -> None:
        """Answer pending ZAP requests and count handshake outcomes (non-blocking)."""
        if self._zap is not None:
            self._zap.handle()
            self.stats.admitted = self._zap.admitted
            self.stats.refused_key = self._zap.refused
        if self._monitor is not None:
            for event, reason in self._monitor.poll():
                if event != zmq.EVENT_HANDSHAKE_FAILED_AUTH:  # ZAP refusals are counted by the handler
                    self.stats.refused_handshake += 1
                st = self.stats
                log.warning(
                    "refused a connection on %s: %s (%d refused so far: %d unknown keys, %d failed handshakes)",
                    self.bind,
                    reason,
                    st.refused,
                    st.refused_key,
                    st.refused_handshake,
                )

    def serve(
        self, stop: threading.Event | None = None, max_requests: int | None = None, poll_ms: int = 100
    ) -> int:
        """Answer requests until ``stop`` is set or ``max_requests`` were served; returns the count."""
        sock = self.open()
        poller = zmq.Poller()
        poller.register(sock, zmq.POLLIN)
        for aux in (self._zap, self._monitor):
            if aux is not None:
                poller.register(aux.socket, zmq.POLLIN)
        served = 0
        while (stop is None or not stop.is_set()) and (max_requests is None or served < max_requests):
            ready = dict(poller.poll(poll_ms))
            if not ready:
                continue
            self.pump_auth()
            if sock not in ready:
                continue
            frames = sock.recv_multipart()
            sock.send_multipart(self.handle(frames))
            served += 1
        self.pump_auth()
        return served

    def close(self) -> None:
        """Close the sockets (and the context if this server made it)."""
        if self._monitor is not None:
            self._monitor.close()
            self._monitor = None
        if self._sock is not None:
            self._sock.close(linger=0)
            self._sock = None
        if self._zap is not None:
            self._zap.close()
            self._zap = None
        if self._own_context:
            self._ctx.term()

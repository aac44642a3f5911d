"""Detector server loop: a ZMQ REP socket answering detection requests with any backend.

Backend-agnostic: a backend is anything with ``detect_request(DetectRequest) -> list[Detection]``
and a ``latency_ms`` (added delay, ms). Every request gets exactly one reply: a malformed request
(unknown version, corrupt image, bad arrays) or a backend failure gives an error reply and the
server keeps serving. :meth:`DetectorServer.handle` is the pure frames -> frames step.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from typing import Protocol

import zmq

from companion.perception.protocol import (
    Detection,
    DetectReply,
    DetectRequest,
    ProtocolError,
    decode_request,
    encode_reply,
)

__all__ = ["DetectorBackend", "DetectorServer", "ServerStats"]

log = logging.getLogger(__name__)


class DetectorBackend(Protocol):
    """A detection backend the server can run (SITL ground truth, SAM3)."""

    @property
    def latency_ms(self) -> float: ...

    def detect_request(self, req: DetectRequest) -> list[Detection]: ...


@dataclass(slots=True)
class ServerStats:
    """Counters: requests answered, error replies, detections returned."""

    requests: int = 0
    errors: int = 0
    detections: int = 0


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
    """Serves ``backend`` on a REP socket bound to ``bind`` (e.g. ``tcp://127.0.0.1:5555``)."""

    def __init__(self, backend: DetectorBackend, bind: str, context: zmq.Context | None = None) -> None:
        self.backend = backend
        self.bind = bind
        self._own_context = context is None
        self._ctx = zmq.Context() if context is None else context
        self._sock: zmq.Socket | None = None
        self.stats = ServerStats()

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
        """Bind the REP socket (idempotent); raises zmq.ZMQError if the address is taken."""
        if self._sock is None:
            sock = self._ctx.socket(zmq.REP)
            sock.setsockopt(zmq.LINGER, 0)
            sock.bind(self.bind)
            self._sock = sock
            log.info("detector serving on %s", self.bind)
        return self._sock

    def serve(
        self, stop: threading.Event | None = None, max_requests: int | None = None, poll_ms: int = 100
    ) -> int:
        """Answer requests until ``stop`` is set or ``max_requests`` were served; returns the count."""
        sock = self.open()
        served = 0
        while (stop is None or not stop.is_set()) and (max_requests is None or served < max_requests):
            if not sock.poll(poll_ms, zmq.POLLIN):
                continue
            frames = sock.recv_multipart()
            sock.send_multipart(self.handle(frames))
            served += 1
        return served

    def close(self) -> None:
        """Close the socket (and the context if this server made it)."""
        if self._sock is not None:
            self._sock.close(linger=0)
            self._sock = None
        if self._own_context:
            self._ctx.term()

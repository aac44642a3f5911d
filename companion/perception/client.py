"""ZMQ detector client: a down, slow or restarted server never blocks past one query's deadline.

Each query sends one request on a REQ socket and waits for its reply up to ``timeout_ms`` from the
first send (the query's deadline): a reply that comes at any time within it is used, however slow
the server. A slow server is never sent the request twice (a REP server answers one request after
another, so a re-send would only queue behind the first and delay every later query). The request
is re-sent only when the server's connection drops mid-query (the server died or restarted: what
it was working on is lost), at most ``retries`` times within the same deadline, each on a fresh
socket (lazy pirate). When the deadline passes the socket is closed (linger 0), so the late reply is
dropped, and :meth:`DetectorClient.detect` returns None ("no answer"); a call therefore never takes
much longer than ``timeout_ms``. :func:`query_outcome` is this behaviour as a pure function of the
server's reply time (the evaluation's detector-latency fault uses it). An error reply or a
malformed reply also gives None; every outcome is counted in :attr:`DetectorClient.stats`.

With CURVE keys (``perception.curve_keys_dir``) the socket is a CURVE client that pins the server's
public key. ZMQ never tells a REQ socket that its handshake failed - the request just gets no
reply - so the client watches its socket's handshake events (:class:`~companion.link.curve.
HandshakeMonitor`): a refused key, a wrong server key or a plaintext/CURVE mismatch ends the query
at once with None, ``stats.handshake_failures`` counted and a one-line reason in ``last_error``
(logged as a warning when it changes), instead of waiting out the deadline.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import zmq

from companion.config import PerceptionConfig
from companion.core.types import Pose
from companion.link.curve import (
    HandshakeMonitor,
    KeyPair,
    load_keypair,
    load_public_key,
    make_curve_client,
)
from companion.perception.protocol import (
    Detection,
    DetectRequest,
    ProtocolError,
    StoredFrame,
    decode_reply,
    encode_request,
)

__all__ = ["ClientStats", "Detector", "DetectorClient", "query_outcome"]

log = logging.getLogger(__name__)


class Detector(Protocol):
    """What the Agent needs from a detector: detections for the prompt, or None for no answer."""

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> list[Detection] | None: ...


@dataclass(slots=True)
class ClientStats:
    """Counters of a client: requests sent (re-sends included), replies used, queries past their
    deadline, error replies, bad replies, reconnects, server connections dropped mid-query, failed
    connection handshakes (refused key, wrong server key, CURVE mismatch)."""

    requests: int = 0
    replies: int = 0
    timeouts: int = 0
    errors: int = 0
    bad_replies: int = 0
    reconnects: int = 0
    disconnects: int = 0
    handshake_failures: int = 0
    last_rtt_ms: float = 0.0
    last_server_ms: float = 0.0


def query_outcome(reply_ms: float, timeout_ms: float) -> tuple[bool, float]:
    """What :meth:`DetectorClient.detect` does with a live server that replies ``reply_ms`` after the
    request: (answered, ms until detect returns). A reply within the deadline ``timeout_ms`` is used
    when it comes; a later one is dropped and the call gives up at the deadline (a live server's
    connection does not drop, so nothing is re-sent)."""
    if not (reply_ms >= 0 and math.isfinite(reply_ms)):
        raise ValueError(f"reply_ms must be a finite number of ms >= 0, got {reply_ms!r}")
    if reply_ms <= timeout_ms:
        return True, float(reply_ms)
    return False, float(timeout_ms)


class DetectorClient:
    """Lazy-pirate REQ client of the detector server (wire format in :mod:`.protocol`).

    ``endpoint`` e.g. ``tcp://127.0.0.1:5555``; ``timeout_ms`` the deadline of one query from its
    first send; ``retries`` re-sends when the server's connection drops mid-query; ``context`` a shared :class:`zmq.Context` (a private one when None);
    ``default_meta`` is merged into every request's camera metadata (e.g. ``{"vehicle_id": 2}`` so a
    SITL detector fed by the camera streams finds the drone's frames); ``curve`` = (our key pair,
    the server's public key) makes it a CURVE client (None: plain TCP).
    """

    def __init__(
        self,
        endpoint: str,
        timeout_ms: int,
        retries: int,
        context: zmq.Context | None = None,
        encoding: str = "jpeg",
        jpeg_quality: int = 90,
        min_mask_px: int = 0,
        default_meta: dict[str, Any] | None = None,
        curve: tuple[KeyPair, bytes] | None = None,
    ) -> None:
        if timeout_ms < 1 or retries < 0:
            raise ValueError(f"timeout_ms must be >= 1 and retries >= 0, got {timeout_ms}, {retries}")
        self.endpoint = endpoint
        self.timeout_ms = int(timeout_ms)
        self.retries = int(retries)
        self.encoding = encoding
        self.jpeg_quality = int(jpeg_quality)
        self.min_mask_px = int(min_mask_px)
        self.default_meta = dict(default_meta or {})
        self._own_context = context is None
        self._ctx = zmq.Context() if context is None else context
        self.curve = curve
        self._sock: zmq.Socket | None = None
        self._monitor: HandshakeMonitor | None = None
        self._poller: zmq.Poller | None = None
        self._req_id = 0
        self._reported: str | None = None
        self.stats = ClientStats()
        self.last_error: str | None = None

    @classmethod
    def from_config(
        cls,
        cfg: PerceptionConfig,
        context: zmq.Context | None = None,
        default_meta: dict[str, Any] | None = None,
        node_id: int | str | None = None,
    ) -> DetectorClient:
        """A client with the endpoint, timeout, retries, encoding and mask floor of ``cfg``.

        With ``cfg.curve_keys_dir`` set it uses CURVE with the key pair of ``node_id`` (drone id,
        or a name) and the server key ``cfg.curve_server_key``; a missing key raises
        :class:`~companion.link.curve.CurveError` (one line).
        """
        curve = None
        if cfg.curve_keys_dir is not None:
            if node_id is None:
                raise ValueError("perception.curve_keys_dir is set: the client needs its node id")
            keys = Path(cfg.curve_keys_dir)
            curve = (load_keypair(keys, node_id), load_public_key(keys, cfg.curve_server_key))
        return cls(
            cfg.endpoint,
            cfg.timeout_ms,
            cfg.retries,
            context=context,
            encoding=cfg.encoding,
            jpeg_quality=cfg.jpeg_quality,
            min_mask_px=cfg.min_mask_px,
            default_meta=default_meta,
            curve=curve,
        )

    def _socket(self) -> zmq.Socket:
        if self._sock is None:
            sock = self._ctx.socket(zmq.REQ)
            sock.setsockopt(zmq.LINGER, 0)
            if self.curve is not None:
                make_curve_client(sock, *self.curve)
            self._monitor = HandshakeMonitor(
                sock, server=False, curve=self.curve is not None, watch_disconnects=True
            )
            self._poller = zmq.Poller()
            self._poller.register(sock, zmq.POLLIN)
            self._poller.register(self._monitor.socket, zmq.POLLIN)
            sock.connect(self.endpoint)
            self._sock = sock
        return self._sock

    def _drop_socket(self) -> None:
        if self._monitor is not None:
            self._monitor.close()
            self._monitor = None
        self._poller = None
        if self._sock is not None:
            self._sock.close(linger=0)
            self._sock = None

    def _wait(self, sock: zmq.Socket, deadline: float) -> list[bytes] | str | bool | None:
        """The reply's frames, a handshake failure's reason, True when the server's connection
        dropped, or None when ``deadline`` (perf_counter s) passed first."""
        poller, monitor = self._poller, self._monitor
        if poller is None or monitor is None:  # only when called without _socket()
            return None
        dropped = monitor.disconnected
        while True:
            left_ms = max(0, math.ceil((deadline - time.perf_counter()) * 1000.0))
            ready = dict(poller.poll(left_ms))
            if sock in ready:
                return sock.recv_multipart()
            if monitor.socket in ready:
                failures = monitor.poll()
                if failures:
                    return failures[-1][1]
                if monitor.disconnected > dropped:
                    return True
            if left_ms == 0 or not ready:
                return None

    def detect_stored(
        self, prompt: str, frame_id: int, rgb: np.ndarray, pose: Pose, time_s: float
    ) -> list[Detection] | None:
        """Detections of ``prompt`` in a stored frame (keyframe memory): ``rgb`` uint8 (H, W, 3) taken
        at ``pose`` at time ``time_s`` (s); the request says so (``stored``), so a backend that needs
        the frame's ground truth renders it at that pose instead of looking up a stream frame."""
        return self.detect(prompt, frame_id, rgb, stored=StoredFrame(pose, float(time_s)))

    def detect(
        self,
        prompt: str,
        frame_id: int,
        rgb: np.ndarray,
        camera_meta: dict[str, Any] | None = None,
        stored: StoredFrame | None = None,
    ) -> list[Detection] | None:
        """Detections of ``prompt`` in ``rgb`` uint8 (H, W, 3), or None when no usable answer came in time."""
        self._req_id += 1
        meta = {**self.default_meta, **(camera_meta or {})}
        req = DetectRequest(prompt, int(frame_id), rgb, meta, req_id=self._req_id, stored=stored)
        try:
            frames = encode_request(req, self.encoding, self.jpeg_quality)
        except ProtocolError as err:
            self.last_error = str(err)
            self.stats.errors += 1
            log.warning("detector request not sent: %s", err)
            return None
        t0 = time.perf_counter()
        deadline = t0 + self.timeout_ms / 1000.0
        sends = 0
        while True:
            sock = self._socket()
            if sends == 0 and self._monitor is not None:
                # a drop between queries is not this query's (the socket reconnected by itself);
                # a handshake that failed meanwhile is
                failures = self._monitor.poll()
                if failures:
                    self._handshake_failed(failures[-1][1])
                    return None
            self.stats.requests += 1
            sends += 1
            try:
                sock.send_multipart(frames, copy=False)
            except zmq.ZMQError as err:
                log.warning("detector send failed: %s", err)
                self._reconnect()
                if sends > self.retries:
                    break
                continue
            got = self._wait(sock, deadline)
            if isinstance(got, list):
                return self._handle(got, t0)
            if isinstance(got, str):
                self._handshake_failed(got)
                return None
            if got is True:
                self.stats.disconnects += 1
                self._reconnect()
                if sends <= self.retries and time.perf_counter() < deadline:
                    log.info("detector %s: connection dropped mid-query, re-sending", self.endpoint)
                    continue
                self.last_error = "connection dropped"
                log.info("detector %s: connection dropped mid-query, no re-sends left", self.endpoint)
                return None
            break
        self.stats.timeouts += 1
        log.info("detector %s: no reply within the %d ms deadline", self.endpoint, self.timeout_ms)
        self._reconnect()
        self.last_error = "timeout"
        return None

    def _reconnect(self) -> None:
        self._drop_socket()
        self.stats.reconnects += 1

    def _handshake_failed(self, reason: str) -> None:
        """No retry: the same keys would fail the same way; the next query tries a fresh socket."""
        self.stats.handshake_failures += 1
        mode = "CURVE" if self.curve is not None else "plaintext"
        self.last_error = f"detector {self.endpoint}: {mode} handshake failed: {reason}"
        if self.last_error != self._reported:
            log.warning("%s; no detections until this is fixed", self.last_error)
            self._reported = self.last_error
        else:
            log.debug("%s", self.last_error)
        self._reconnect()

    def _handle(self, frames: list[bytes], t0: float) -> list[Detection] | None:
        self.stats.last_rtt_ms = (time.perf_counter() - t0) * 1000.0
        try:
            reply = decode_reply(frames)
        except ProtocolError as err:
            self.stats.bad_replies += 1
            self.last_error = str(err)
            log.warning("bad detector reply dropped: %s", err)
            return None
        if reply.req_id != self._req_id:
            self.stats.bad_replies += 1
            self.last_error = f"reply to request {reply.req_id}, expected {self._req_id}"
            log.warning("detector reply dropped: %s", self.last_error)
            return None
        self.stats.last_server_ms = reply.server_ms
        if reply.error is not None:
            self.stats.errors += 1
            self.last_error = reply.error
            log.warning("detector error: %s", reply.error)
            return None
        self.stats.replies += 1
        self.last_error = None
        self._reported = None
        return [d for d in reply.detections if d.area_px >= self.min_mask_px]

    def close(self) -> None:
        """Close the socket (and the context if this client made it)."""
        self._drop_socket()
        if self._own_context:
            self._ctx.term()

    def __enter__(self) -> DetectorClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

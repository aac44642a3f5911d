"""Feeds the SITL detector backend from the SITL's camera streams (``goalswarm detector --camera URL``).

The real-time SITL publishes every vehicle's frames on a ZMQ PUB (codec:
:mod:`companion.link.camera_codec`: vehicle id, per-vehicle frame id, pose, rgb, depth, instance
ids). A standalone SITL detector subscribes to those streams and keeps the recent frames' instance
ids and depth in a :class:`~sitl.detector.backend.GroundTruthStore` keyed by (vehicle id, frame id); a
request then needs only the prompt, the frame id, the image and ``meta.vehicle_id``.
Malformed stream messages are dropped and counted.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence

import zmq

from companion.link.camera_codec import TOPIC, CameraCodecError, decode_frame
from sitl.detector.backend import GroundTruthStore

__all__ = ["CameraStreamSubscriber"]

log = logging.getLogger(__name__)


class CameraStreamSubscriber:
    """A thread that SUBscribes to ``endpoints`` and puts each frame's ground truth into ``store``."""

    def __init__(
        self, endpoints: Sequence[str], store: GroundTruthStore, context: zmq.Context | None = None
    ) -> None:
        if not endpoints:
            raise ValueError("need at least one camera stream endpoint")
        self.endpoints = list(endpoints)
        self.store = store
        self._own_context = context is None
        self._ctx = zmq.Context() if context is None else context
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames = 0
        self.dropped = 0

    def start(self) -> None:
        """Connect and start receiving in a daemon thread (idempotent)."""
        if self._thread is not None:
            return
        sock = self._ctx.socket(zmq.SUB)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RCVHWM, 8)
        sock.setsockopt(zmq.SUBSCRIBE, TOPIC)
        for ep in self.endpoints:
            sock.connect(ep)
        self._thread = threading.Thread(target=self._run, args=(sock,), name="camera-sub", daemon=True)
        self._thread.start()
        log.info("subscribed to camera streams %s", ", ".join(self.endpoints))

    def _run(self, sock: zmq.Socket) -> None:
        try:
            while not self._stop.is_set():
                if not sock.poll(100, zmq.POLLIN):
                    continue
                parts = sock.recv_multipart()
                try:
                    msg = decode_frame(parts)
                except CameraCodecError as err:
                    self.dropped += 1
                    log.warning("camera stream message dropped: %s", err)
                    continue
                self.store.put(msg.frame_id, msg.instance_id, msg.depth_m, msg.vehicle_id)
                self.frames += 1
        finally:
            sock.close(linger=0)

    def stop(self) -> None:
        """Stop the thread and close the socket (and the context if this subscriber made it)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._own_context:
            self._ctx.term()

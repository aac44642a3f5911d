"""Camera sources of the companion: a small Protocol a real camera driver can implement, and the
ZMQ subscriber of the SITL's per-vehicle camera stream.

A :class:`CameraSource` hands out the newest RGB-D frame; older frames are dropped (the loop
wants what the camera sees now, not a backlog). Frames a decoder rejects are dropped and counted.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import zmq

from companion.core.types import Pose

__all__ = ["CameraFrame", "CameraSource", "FrameDecodeError", "FrameMetaDetector", "ZmqCameraSource"]

log = logging.getLogger(__name__)


class FrameDecodeError(ValueError):
    """A camera message could not be decoded; ``str()`` is one line."""


@dataclass(frozen=True, slots=True, eq=False)
class CameraFrame:
    """One RGB-D frame: ``rgb`` uint8 (H, W, 3), ``depth_m`` float32 (H, W) metres (0 = no return),
    ``frame_id`` the sender's counter, ``time_s`` its capture time (sender's clock, s), and ``pose``
    the ENU pose it was taken from when the source knows it (the SITL does; a real camera: None,
    the companion then uses the autopilot's pose). ``meta`` holds extra per-frame arrays that are
    forwarded to the detector as ``camera_meta`` (the SITL's ``instance_id`` image, which its
    ground-truth detector backend needs)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    frame_id: int
    time_s: float
    pose: Pose | None = None
    meta: dict[str, Any] = field(default_factory=dict)


class CameraSource(Protocol):
    """What the companion needs from a camera."""

    def latest(self, timeout_s: float) -> CameraFrame | None:
        """The newest frame not handed out before, waiting up to ``timeout_s``; None if none came."""
        ...

    def close(self) -> None:
        """Release the camera."""
        ...


FrameDecoder = Callable[[list[bytes]], CameraFrame]


class ZmqCameraSource:
    """SUB to a camera stream endpoint; ``decode`` turns one multipart message into a frame.

    Keeps only the newest frame: every call drains what is queued. ``dropped`` counts messages
    the decoder rejected, ``received`` the good ones. ``clock`` (monotonic s) times the waits.
    """

    def __init__(
        self,
        endpoint: str,
        decode: FrameDecoder,
        context: zmq.Context | None = None,
        high_water_mark: int = 4,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.endpoint = endpoint
        self._clock = clock
        self._decode = decode
        self._own_context = context is None
        self._ctx = context or zmq.Context()
        self._sock = self._ctx.socket(zmq.SUB)
        self._sock.setsockopt(zmq.RCVHWM, high_water_mark)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.SUBSCRIBE, b"")
        try:
            self._sock.connect(endpoint)
        except zmq.ZMQError as err:
            self._sock.close()
            raise FrameDecodeError(f"cannot connect camera stream {endpoint!r}: {err}") from None
        self._last_id: int | None = None
        self.dropped = 0
        self.received = 0

    def _drain(self) -> CameraFrame | None:
        newest = None
        while True:
            try:
                parts = self._sock.recv_multipart(flags=zmq.NOBLOCK)
            except zmq.Again:
                return newest
            try:
                newest = self._decode(parts)
                self.received += 1
            except ValueError as err:  # FrameDecodeError, the codec's errors (ValueError subclasses)
                self.dropped += 1
                log.debug("dropped a camera message: %s", err)

    def flush(self, quiet_s: float = 0.1, max_s: float = 3.0) -> int:
        """Drop what is queued (the count) until nothing arrives for ``quiet_s`` (at most
        ``max_s``): the next :meth:`latest` returns a frame sent after that.

        Frames nobody reads wait in the publisher's queue and the SUB socket's (whose high-water
        mark keeps the oldest), so after a long wait (the takeoff) the first frames read are from
        its start: against PX4 SIH those carried the pose of its estimator before the GPS
        alignment (20 m off), and the first tick flew 1 m/s back towards a map it thought it had
        left."""
        n = self.received + self.dropped
        start = last = self._clock()
        while self._clock() - start < max_s:
            before = self.received + self.dropped
            frame = self._drain()
            if frame is not None:
                self._last_id = frame.frame_id
            now = self._clock()
            if self.received + self.dropped > before:
                last = now
            elif now - last >= quiet_s:
                break
            self._sock.poll(timeout=max(1, int(quiet_s * 500)))
        return self.received + self.dropped - n

    def latest(self, timeout_s: float) -> CameraFrame | None:
        """The newest frame not handed out before, waiting up to ``timeout_s`` seconds."""
        deadline = self._clock() + timeout_s
        while True:
            frame = self._drain()
            if frame is not None and frame.frame_id != self._last_id:
                self._last_id = frame.frame_id
                return frame
            left = deadline - self._clock()
            if left <= 0:
                return None
            self._sock.poll(timeout=max(1, int(left * 1000)))

    def close(self) -> None:
        """Close the socket (and the context when this source made it)."""
        self._sock.close(linger=0)
        if self._own_context:
            self._ctx.term()


class _MetaClient(Protocol):
    def detect(
        self, prompt: str, frame_id: int, rgb: np.ndarray, camera_meta: dict[str, Any] | None = None
    ) -> Any: ...


class FrameMetaDetector:
    """The Agent's ``Detector`` (``detect(prompt, frame_id, rgb)``) over a DetectorClient that also
    sends the current frame's ``meta`` arrays as ``camera_meta``.

    The app calls :meth:`attach` with each frame before the agent's tick, so a detection asked
    during that tick is for that frame (the agent's own ``frame_id`` numbering is kept); an image of
    another size than the attached frame gets no meta.
    """

    def __init__(self, client: _MetaClient) -> None:
        self.client = client
        self._frame: CameraFrame | None = None

    def attach(self, frame: CameraFrame) -> None:
        """Remember ``frame`` as the one the next detections are for."""
        self._frame = frame

    def bind(self, prompt: str, frame_id: int, rgb: np.ndarray) -> Callable[[], Any]:
        """The query about ``rgb`` with the attached frame's meta taken now, to run later
        (:class:`~companion.perception.background.BackgroundDetector` runs it on its thread)."""
        frame = self._frame
        same = frame is not None and np.shape(rgb)[:2] == frame.rgb.shape[:2]
        meta = dict(frame.meta) if same and frame is not None else None
        if meta is not None and "depth_m" not in meta and frame is not None:
            meta["depth_m"] = frame.depth_m
        return functools.partial(self.client.detect, prompt, frame_id, rgb, camera_meta=meta)

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> Any:
        """Forward to the client, with the attached frame's meta when it is that frame."""
        return self.bind(prompt, frame_id, rgb)()

    def close(self) -> None:
        """Close the wrapped client when it can be closed."""
        close = getattr(self.client, "close", None)
        if callable(close):
            close()

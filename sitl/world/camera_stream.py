"""Camera streams of the SITL: one ZMQ PUB per vehicle, frames encoded by :mod:`companion.link.camera_codec`.

:class:`CameraStreams` binds vehicle i's PUB at ``tcp://HOST:(base_port + i)`` (DESIGN §5:
6000 + i) and publishes a rendered frame with its pose, simulated time and a per-vehicle frame id.
Rendering can take tens of milliseconds, so in real-time mode :class:`CameraWorker` renders on
its own thread (the MAVLink loop keeps answering); in lockstep the runner calls
:meth:`CameraStreams.publish_now` after each step so every frame belongs to exactly one tick.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import zmq

from companion.core.types import Pose
from companion.link.camera_codec import CameraMessage, encode_frame

__all__ = ["CameraStreams", "CameraWorker"]

logger = logging.getLogger(__name__)

RenderFn = Callable[[int], Any]  # vehicle id -> sitl.world.camera.Frame (rgb, depth_m, instance_id, pose)


class CameraStreams:
    """PUB sockets of all vehicles; ``render(i)`` gives vehicle i's frame for its current pose."""

    def __init__(
        self,
        n_vehicles: int,
        render: RenderFn,
        host: str,
        base_port: int,
        compress: bool = False,
        context: zmq.Context | None = None,
    ) -> None:
        self._ctx = context or zmq.Context.instance()
        self._render = render
        self._compress = compress
        self._lock = threading.Lock()
        self.endpoints: list[str] = []
        self._socks: list[zmq.Socket] = []
        self._frame_ids = [0] * n_vehicles
        self.published = 0
        self.on_frame: Callable[[int, int, Any], None] | None = None  # (vehicle id, frame id, frame)
        for i in range(1, n_vehicles + 1):
            s = self._ctx.socket(zmq.PUB)
            s.setsockopt(zmq.SNDHWM, 4)
            s.setsockopt(zmq.LINGER, 0)
            ep = f"tcp://{host}:{base_port + i}"
            s.bind(ep)
            self._socks.append(s)
            self.endpoints.append(ep)

    def set_renderer(self, render: RenderFn) -> None:
        """Render frames with ``render`` from now on (camera-only mode renders external poses)."""
        self._render = render

    def publish_now(self, vehicle_id: int, sim_time_s: float) -> None:
        """Render vehicle ``vehicle_id`` and publish the frame (drops it if the subscriber is slow)."""
        frame = self._render(vehicle_id)
        pose: Pose = frame.pose
        with self._lock:
            fid = self._frame_ids[vehicle_id - 1]
            self._frame_ids[vehicle_id - 1] += 1
        if self.on_frame is not None:
            self.on_frame(vehicle_id, fid, frame)  # before publishing: a request may follow at once
        msg = CameraMessage(
            vehicle_id=vehicle_id,
            frame_id=fid,
            time_s=sim_time_s,
            wall_time_s=time.time(),
            pose=pose,
            rgb=frame.rgb,
            depth_m=frame.depth_m,
            instance_id=frame.instance_id,
        )
        try:
            self._socks[vehicle_id - 1].send_multipart(encode_frame(msg, self._compress), flags=zmq.NOBLOCK)
            self.published += 1
        except zmq.Again:
            pass

    def close(self) -> None:
        """Close the sockets."""
        for s in self._socks:
            s.close(0)


class CameraWorker(threading.Thread):
    """Publishes every vehicle's frame at ``rate_hz`` of wall time on a background thread."""

    def __init__(
        self, streams: CameraStreams, n_vehicles: int, rate_hz: float, sim_time: Callable[[], float]
    ) -> None:
        super().__init__(name="camera", daemon=True)
        self._streams = streams
        self._n = n_vehicles
        self._period_s = 1.0 / rate_hz
        self._sim_time = sim_time
        self._halt = threading.Event()
        self.errors = 0

    def run(self) -> None:
        nxt = time.monotonic()
        while not self._halt.is_set():
            for i in range(1, self._n + 1):
                try:
                    self._streams.publish_now(i, self._sim_time())
                except Exception as err:  # a render failure must not stop the stream
                    self.errors += 1
                    logger.warning("camera of vehicle %d failed: %s", i, err)
            nxt = max(nxt + self._period_s, time.monotonic())
            self._halt.wait(max(0.0, nxt - time.monotonic()))

    def stop(self) -> None:
        """Ask the thread to end and wait for it."""
        self._halt.set()
        self.join(timeout=5.0)

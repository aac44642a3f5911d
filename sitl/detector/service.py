"""The SITL's own detector service: the SITL detector backend for its world, fed by its own renders.

``goalswarm sitl --detector-bind URL`` serves :class:`sitl.detector.backend.SitlDetectorBackend` on a REP
socket (the perception branch's :class:`sitl.detector.server.DetectorServer` protocol). Every frame
the camera streams publish is also put into the backend's :class:`sitl.detector.backend.GroundTruthStore`
under its ``(vehicle_id, frame_id)``, so a companion asks with the frame id of the frame it got
(``DetectorClient(..., default_meta={"vehicle_id": i})``) and no ground truth travels twice.

The link is the config's ``detector_server`` (sitl.yaml): with ``curve_keys_dir`` set it is a CURVE
server with the key pair ``curve_key_name`` that admits only the keys of the directory's detector
allow-list (:func:`companion.link.curve.allowed_names`), exactly as ``goalswarm detector``.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import numpy as np

from sitl.config import SitlConfig

__all__ = ["DetectorService"]

logger = logging.getLogger(__name__)


class DetectorService:
    """Backend + ground-truth store + REP server on a thread; :meth:`on_frame` feeds it."""

    def __init__(self, scene: Any, cfg: SitlConfig, bind: str, seed: int, matcher: Any = None) -> None:
        """``matcher``: the text matcher (default: the bundled sentence-embedding one)."""
        from sitl.detector.backend import GroundTruthStore, SitlDetectorBackend
        from sitl.detector.server import DetectorServer
        from sitl.detector.textmatch import TextMatcher

        self.store = GroundTruthStore(cfg.detector.stream_capacity_frames)
        backend = SitlDetectorBackend(
            scene,
            cfg.detector,
            np.random.default_rng(seed),
            matcher if matcher is not None else TextMatcher(cache_size=cfg.detector.text_cache_size),
            store=self.store,
        )
        self.server = DetectorServer(backend, bind, cfg=cfg.detector_server)
        self.server.open()  # raises zmq.ZMQError if the address is taken, CurveError without keys
        self.bind = bind
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="detector", daemon=True)

    def _serve(self) -> None:
        try:
            self.server.serve(stop=self._halt)
        except Exception:  # the server answers bad requests itself; this is a socket failure
            logger.exception("detector server stopped")

    def start(self) -> None:
        """Start answering requests."""
        self._thread.start()

    def on_frame(self, vehicle_id: int, frame_id: int, frame: Any) -> None:
        """Remember a published frame's instance ids and depth for requests naming it."""
        self.store.put(frame_id, frame.instance_id, frame.depth_m, vehicle_id)

    def close(self) -> None:
        """Stop the server thread and close the socket."""
        self._halt.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self.server.close()

"""A synchronous detector seen as a deferred one, so the Agent has one detector path.

:class:`ImmediateDetector` wraps a :class:`~companion.perception.client.Detector`
(``detect(prompt, frame_id, rgb)``, answers within the call) as a
:class:`~companion.perception.deferred.DeferredDetector`: ``submit`` asks at once and keeps the
answer, ``collect`` hands it back on the same tick. An exception of the wrapped detector comes out of
``submit`` (the Agent counts it and fuses "no answer", as for a deferred detector that raises).

A stored-frame query (``submit_stored``: a keyframe of the memory, with its pose and capture time)
goes to the wrapped detector's ``detect_stored(prompt, frame_id, rgb, pose, time_s)`` where it has
one, else to its ``detect`` (a detector that looks only at the image, such as SAM3, needs nothing more).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from companion.core.types import Pose
from companion.perception.client import Detector
from companion.perception.protocol import Detection

__all__ = ["ImmediateDetector", "stored_detect"]


class ImmediateDetector:
    """``detector`` as submit/collect: each answer is collected on the tick it was asked."""

    def __init__(self, detector: Detector) -> None:
        self.detector = detector
        self._answers: list[tuple[int, list[Detection] | None]] = []

    def submit(self, prompt: str, frame_id: int, rgb: np.ndarray) -> None:
        """Ask ``prompt`` about frame ``frame_id`` now (``rgb`` uint8 (H, W, 3)); raises what detect raises."""
        self._answers.append((int(frame_id), self.detector.detect(prompt, frame_id, rgb)))

    def submit_stored(self, prompt: str, frame_id: int, rgb: np.ndarray, pose: Pose, time_s: float) -> None:
        """Ask ``prompt`` about a stored frame (its pose and capture time ``time_s``, s) now."""
        stored = stored_detect(self.detector)
        if callable(stored):
            dets = stored(prompt, frame_id, rgb, pose, time_s)
        else:
            dets = self.detector.detect(prompt, frame_id, rgb)
        self._answers.append((int(frame_id), dets))

    def collect(self) -> list[tuple[int, list[Detection] | None]]:
        """The answers since the last call: (frame id, detections or None), in query order."""
        out, self._answers = self._answers, []
        return out


def stored_detect(detector: Any) -> Any:
    """The ``detect_stored(prompt, frame_id, rgb, pose, time_s)`` of ``detector``, or of its
    ``client`` (the SITL frame-meta wrapper's DetectorClient), or None."""
    stored = getattr(detector, "detect_stored", None)
    if callable(stored):
        return stored
    stored = getattr(getattr(detector, "client", None), "detect_stored", None)
    return stored if callable(stored) else None

"""A synchronous detector seen as a deferred one, so the Agent has one detector path.

:class:`ImmediateDetector` wraps a :class:`~companion.perception.client.Detector`
(``detect(prompt, frame_id, rgb)``, answers within the call) as a
:class:`~companion.perception.deferred.DeferredDetector`: ``submit`` asks at once and keeps the
answer, ``collect`` hands it back on the same tick. An exception of the wrapped detector comes out of
``submit`` (the Agent counts it and fuses "no answer", as for a deferred detector that raises).
"""

from __future__ import annotations

import numpy as np

from companion.perception.client import Detector
from companion.perception.protocol import Detection

__all__ = ["ImmediateDetector"]


class ImmediateDetector:
    """``detector`` as submit/collect: each answer is collected on the tick it was asked."""

    def __init__(self, detector: Detector) -> None:
        self.detector = detector
        self._answers: list[tuple[int, list[Detection] | None]] = []

    def submit(self, prompt: str, frame_id: int, rgb: np.ndarray) -> None:
        """Ask ``prompt`` about frame ``frame_id`` now (``rgb`` uint8 (H, W, 3)); raises what detect raises."""
        self._answers.append((int(frame_id), self.detector.detect(prompt, frame_id, rgb)))

    def collect(self) -> list[tuple[int, list[Detection] | None]]:
        """The answers since the last call: (frame id, detections or None), in query order."""
        out, self._answers = self._answers, []
        return out

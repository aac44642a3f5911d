"""The perceive step of the loop (DESIGN §4.2): query every N-th tick, gate, confirm.

:class:`Perception` wraps any :class:`~companion.perception.client.Detector` (the ZMQ client, or an
in-process SITL detector in lockstep evaluation) with the schedule of ``query_every_ticks``, the
mask floor ``min_mask_px`` and a :class:`~companion.perception.gate.ConfirmationGate`. The Agent
calls :meth:`Perception.step` every tick; it returns None on ticks without a query.
"""

from __future__ import annotations

import logging

import numpy as np

from companion.config import PerceptionConfig
from companion.perception.client import Detector
from companion.perception.gate import ConfirmationGate, GateResult, filter_small

__all__ = ["Perception"]

log = logging.getLogger(__name__)


class Perception:
    """Detector + schedule + gate for one drone; ``prompt`` is the current goal text (None = idle)."""

    def __init__(self, detector: Detector, cfg: PerceptionConfig) -> None:
        self.detector = detector
        self.cfg = cfg
        self.gate = ConfirmationGate(
            cfg.tau_gate, cfg.confirm_count, cfg.confirm_window, cfg.gate_area_ref_frac
        )
        self.prompt: str | None = None
        self.queries = 0
        self.unanswered = 0

    def set_prompt(self, prompt: str | None) -> None:
        """Start a new goal (or stop with None): the confirmation history is cleared."""
        self.prompt = prompt.strip() if prompt else None
        self.gate.reset()

    def is_query_tick(self, tick: int) -> bool:
        """Whether the detector is asked on this tick (every ``query_every_ticks``, from tick 0)."""
        return tick % self.cfg.query_every_ticks == 0

    def step(self, tick: int, frame_id: int, rgb: np.ndarray) -> GateResult | None:
        """Query on query ticks; returns the gate's result, or None when no query was made."""
        if self.prompt is None or not self.is_query_tick(tick):
            return None
        self.queries += 1
        dets = self.detector.detect(self.prompt, frame_id, rgb)
        if dets is None:
            self.unanswered += 1
            return self.gate.observe(None, rgb.shape[0], rgb.shape[1])
        return self.gate.observe(filter_small(dets, self.cfg.min_mask_px), rgb.shape[0], rgb.shape[1])

"""Detection confidence (paper eq. 5), the confidence gate and multi-view confirmation.

Two numbers come out of one frame's detections:

- ``v_t`` = max_i s_i * |m_i| / (H * W), eq. 5 as written: the value-map observation;
- the gate value max_i s_i * min(1, (|m_i| / (H * W)) / area_ref_frac): the score, down-weighted
  only for masks smaller than ``area_ref_frac`` of the image. With ``area_ref_frac = 1`` it is eq. 5
  exactly; the default (PerceptionConfig.gate_area_ref_frac) keeps eq. 5's intent (small spurious
  masks count less) while a medium object at 1-3 m, which covers 2-30 % of the frame, can pass
  tau = 0.3. docs/notes/perception.md gives the reasoning.

Confirmation: the outcome of each answered query (gated or not) enters a sliding window of the last
``confirm_window`` answers; a goal is confirmed while that window holds ``confirm_count`` consecutive
gated answers. A query without an answer (None) is skipped: it neither breaks a run nor counts.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from companion.config import PerceptionConfig
from companion.perception.protocol import Detection

__all__ = [
    "ConfirmationGate",
    "GateResult",
    "aggregate_confidence",
    "best_detection",
    "filter_small",
    "gate_confidence",
]

log = logging.getLogger(__name__)


def aggregate_confidence(detections: Sequence[Detection], height_px: int, width_px: int) -> float:
    """Paper eq. 5: max over detections of score * mask area / image area, in [0, 1]; 0 if none."""
    if height_px <= 0 or width_px <= 0:
        raise ValueError(f"image size must be positive, got {height_px}x{width_px}")
    n = float(height_px * width_px)
    return max((d.score * d.area_px / n for d in detections), default=0.0)


def _gate_value(det: Detection, n_px: float, area_ref_frac: float) -> float:
    return det.score * min(1.0, det.area_px / n_px / area_ref_frac)


def gate_confidence(
    detections: Sequence[Detection], height_px: int, width_px: int, area_ref_frac: float
) -> float:
    """Score down-weighted for masks under ``area_ref_frac`` of the image (1.0 = eq. 5); 0 if none."""
    if not 0.0 < area_ref_frac <= 1.0:
        raise ValueError(f"area_ref_frac must be in (0, 1], got {area_ref_frac}")
    if height_px <= 0 or width_px <= 0:
        raise ValueError(f"image size must be positive, got {height_px}x{width_px}")
    n = float(height_px * width_px)
    return max((_gate_value(d, n, area_ref_frac) for d in detections), default=0.0)


def best_detection(
    detections: Sequence[Detection], height_px: int, width_px: int, area_ref_frac: float
) -> Detection | None:
    """The detection with the highest gate value (the mask to hand to mapping), None if none."""
    if not detections:
        return None
    n = float(height_px * width_px)
    return max(detections, key=lambda d: _gate_value(d, n, area_ref_frac))


def filter_small(detections: Sequence[Detection], min_mask_px: int) -> list[Detection]:
    """Drop detections whose mask has fewer than ``min_mask_px`` pixels."""
    return [d for d in detections if d.area_px >= min_mask_px]


@dataclass(frozen=True, slots=True)
class GateResult:
    """One query's outcome.

    ``answered``: the detector replied; ``gated``: the gate value reached tau; ``confirmed``: the
    window holds the required run; ``v_t``: eq. 5 (value-map observation, 0 when unanswered);
    ``v_gate``: the gated value; ``best``: the detection behind ``v_gate`` (None when none).
    """

    answered: bool
    gated: bool
    confirmed: bool
    v_t: float = 0.0
    v_gate: float = 0.0
    best: Detection | None = None


class ConfirmationGate:
    """Confidence gate tau plus confirmation by consecutive gated answers in a sliding window.

    ``area_ref_frac`` of the gate value (None = ``PerceptionConfig``'s default; 1.0 = eq. 5 as written).
    """

    @classmethod
    def from_config(cls, cfg: PerceptionConfig) -> ConfirmationGate:
        """The gate with tau, count, window and area reference of ``cfg``."""
        return cls(cfg.tau_gate, cfg.confirm_count, cfg.confirm_window, cfg.gate_area_ref_frac)

    def __init__(
        self, tau_gate: float, confirm_count: int, confirm_window: int, area_ref_frac: float | None = None
    ) -> None:
        if area_ref_frac is None:
            area_ref_frac = PerceptionConfig().gate_area_ref_frac
        if confirm_count < 1 or confirm_window < confirm_count:
            raise ValueError(
                f"need 1 <= confirm_count <= confirm_window, got {confirm_count} and {confirm_window}"
            )
        if not 0.0 < area_ref_frac <= 1.0:
            raise ValueError(f"area_ref_frac must be in (0, 1], got {area_ref_frac}")
        self.tau_gate = float(tau_gate)
        self.confirm_count = int(confirm_count)
        self.confirm_window = int(confirm_window)
        self.area_ref_frac = float(area_ref_frac)
        self._window: deque[bool] = deque(maxlen=self.confirm_window)

    def reset(self) -> None:
        """Forget the history (new goal prompt or new subtask)."""
        self._window.clear()

    @property
    def history(self) -> tuple[bool, ...]:
        """Gated outcomes of the answered queries in the window, oldest first."""
        return tuple(self._window)

    def _confirmed(self) -> bool:
        run = 0
        for gated in self._window:
            run = run + 1 if gated else 0
            if run >= self.confirm_count:
                return True
        return False

    def update(self, v: float | None) -> GateResult:
        """Feed one query's gate value (None = no answer); returns gated/confirmed."""
        if v is None:
            return GateResult(answered=False, gated=False, confirmed=self._confirmed())
        gated = float(v) >= self.tau_gate
        self._window.append(gated)
        return GateResult(
            answered=True, gated=gated, confirmed=self._confirmed(), v_t=float(v), v_gate=float(v)
        )

    def passes(self, detections: Sequence[Detection], height_px: int, width_px: int) -> bool:
        """Whether an answer with ``detections`` would gate (``v_gate >= tau_gate``), without
        recording it in the confirmation window."""
        return gate_confidence(detections, height_px, width_px, self.area_ref_frac) >= self.tau_gate

    def observe(self, detections: Sequence[Detection] | None, height_px: int, width_px: int) -> GateResult:
        """Feed one query's detections (None = no answer): gate on ``v_gate``, report eq. 5 ``v_t``."""
        if detections is None:
            return self.update(None)
        v_gate = gate_confidence(detections, height_px, width_px, self.area_ref_frac)
        res = self.update(v_gate)
        return GateResult(
            answered=True,
            gated=res.gated,
            confirmed=res.confirmed,
            v_t=aggregate_confidence(detections, height_px, width_px),
            v_gate=v_gate,
            best=best_detection(detections, height_px, width_px, self.area_ref_frac),
        )

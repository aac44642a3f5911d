"""Eq. 5 aggregation, the confidence gate and multi-view confirmation on scripted sequences."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import PerceptionConfig
from companion.perception.gate import (
    ConfirmationGate,
    aggregate_confidence,
    best_detection,
    filter_small,
    gate_confidence,
)
from companion.perception.protocol import Detection, box_from_mask

H, W = 360, 640


def _det(score: float, area_frac: float) -> Detection:
    mask = np.zeros((H, W), dtype=bool)
    mask.flat[: int(round(area_frac * H * W))] = True
    return Detection(score, box_from_mask(mask), mask, "chair")


def test_eq5_is_score_times_area_fraction() -> None:
    """v_t = max_i s_i |m_i| / (H W); no detections gives 0."""
    dets = [_det(0.9, 0.05), _det(0.5, 0.2)]
    assert aggregate_confidence(dets, H, W) == pytest.approx(0.1, abs=1e-4)
    assert aggregate_confidence([], H, W) == 0.0


def test_gate_value_reduces_to_eq5_and_lets_medium_objects_pass() -> None:
    """area_ref_frac = 1 is eq. 5; with the default 0.02 a 5 % chair at 0.9 passes tau and a 0.2 % mask is scaled down."""
    dets = [_det(0.9, 0.05)]
    assert gate_confidence(dets, H, W, 1.0) == pytest.approx(aggregate_confidence(dets, H, W))
    ref = PerceptionConfig().gate_area_ref_frac
    assert gate_confidence(dets, H, W, ref) == pytest.approx(0.9)
    assert gate_confidence([_det(0.9, 0.002)], H, W, ref) == pytest.approx(0.09, abs=1e-3)
    assert aggregate_confidence(dets, H, W) < PerceptionConfig().tau_gate


def test_best_detection_and_filter_small() -> None:
    """The best detection maximises the gate value; small masks are dropped by the pixel floor."""
    big, tiny = _det(0.6, 0.05), _det(0.95, 0.00005)
    assert best_detection([tiny, big], H, W, 0.02) is big
    assert best_detection([], H, W, 0.02) is None
    kept = filter_small([tiny, big], 20)
    assert len(kept) == 1 and kept[0] is big


def _run(gate: ConfirmationGate, seq: list[float | None]) -> list[tuple[bool, bool]]:
    return [(r.gated, r.confirmed) for r in (gate.update(v) for v in seq)]


def test_two_consecutive_gated_confirm() -> None:
    """Two consecutive answers >= tau confirm on the second; one alone does not."""
    gate = ConfirmationGate(0.3, 2, 3)
    assert _run(gate, [0.5, 0.6]) == [(True, False), (True, True)]


def test_gap_breaks_the_run() -> None:
    """G, not-G, G is not a confirmation; scores exactly at tau pass the gate."""
    gate = ConfirmationGate(0.3, 2, 3)
    assert _run(gate, [0.5, 0.1, 0.3]) == [(True, False), (False, False), (True, False)]


def test_no_answer_neither_breaks_nor_counts() -> None:
    """None between two gated answers keeps the run; None alone never confirms or gates."""
    gate = ConfirmationGate(0.3, 2, 3)
    assert _run(gate, [0.5, None, 0.5]) == [(True, False), (False, False), (True, True)]
    fresh = ConfirmationGate(0.3, 2, 3)
    res = fresh.update(None)
    assert not res.answered and not res.gated and not res.confirmed and fresh.history == ()


def test_confirmation_slides_out_of_the_window() -> None:
    """With a window of 3, G G x stays confirmed, G G x x no longer is."""
    gate = ConfirmationGate(0.3, 2, 3)
    out = _run(gate, [0.5, 0.5, 0.0, 0.0])
    assert [c for _, c in out] == [False, True, True, False]


def test_reset_forgets() -> None:
    """reset() (new prompt) clears the history."""
    gate = ConfirmationGate(0.3, 2, 3)
    gate.update(0.9)
    gate.reset()
    assert not gate.update(0.9).confirmed


def test_observe_reports_eq5_and_gate_value() -> None:
    """observe() gates on the area-normalised value, reports eq. 5 as v_t and the best mask."""
    gate = ConfirmationGate(0.3, 2, 3, area_ref_frac=0.02)
    chair = _det(0.8, 0.1)
    first = gate.observe([chair], H, W)
    second = gate.observe([chair], H, W)
    assert first.gated and not first.confirmed and second.confirmed
    assert second.v_t == pytest.approx(0.08, abs=1e-4) and second.v_gate == pytest.approx(0.8)
    assert second.best is chair
    assert not gate.observe([], H, W).gated
    assert not gate.observe(None, H, W).answered


def test_eq5_literal_gate_rejects_medium_objects() -> None:
    """The reason for the normalisation: with area_ref_frac = 1 a chair filling 10 % never confirms."""
    gate = ConfirmationGate(0.3, 2, 3, area_ref_frac=1.0)
    chair = _det(0.95, 0.1)
    assert not any(gate.observe([chair], H, W).confirmed for _ in range(5))


def test_bad_parameters_raise() -> None:
    """confirm_count larger than the window, or a bad area reference, is a ValueError."""
    with pytest.raises(ValueError):
        ConfirmationGate(0.3, 4, 3)
    with pytest.raises(ValueError):
        ConfirmationGate(0.3, 2, 3, area_ref_frac=0.0)


class _Scripted:
    """A Detector that plays back a script of answers (lists of detections or None)."""

    def __init__(self, script: list[list[Detection] | None]) -> None:
        self.script = list(script)
        self.calls: list[tuple[str, int]] = []

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> list[Detection] | None:
        self.calls.append((prompt, frame_id))
        return self.script.pop(0)


def test_perception_queries_every_third_tick_and_confirms() -> None:
    """Perception asks on ticks 0, 3, 6, ...; drops masks under min_mask_px; confirms after 2 gated answers."""
    from companion.perception.pipeline import Perception

    chair, speck = _det(0.9, 0.05), _det(0.99, 0.00002)
    det = _Scripted([[chair], None, [speck], [chair], [chair]])
    p = Perception(det, PerceptionConfig())
    rgb = np.zeros((H, W, 3), dtype=np.uint8)
    assert p.step(0, 0, rgb) is None  # no prompt yet
    p.set_prompt(" chair ")
    results = {t: p.step(t, 100 + t, rgb) for t in range(13)}
    asked = [t for t, r in results.items() if r is not None]
    assert asked == [0, 3, 6, 9, 12]
    assert [c[1] for c in det.calls] == [100, 103, 106, 109, 112] and det.calls[0][0] == "chair"
    seq = [(results[t].answered, results[t].gated, results[t].confirmed) for t in asked]
    assert seq == [
        (True, True, False),
        (False, False, False),
        (True, False, False),
        (True, True, False),
        (True, True, True),
    ]
    assert p.unanswered == 1 and p.queries == 5
    p.set_prompt("tv")
    assert p.gate.history == ()


def test_gate_defaults_come_from_the_config() -> None:
    """Without an explicit area reference the gate uses PerceptionConfig's; from_config copies all four values."""
    cfg = PerceptionConfig()
    assert ConfirmationGate(0.3, 2, 3).area_ref_frac == cfg.gate_area_ref_frac
    gate = ConfirmationGate.from_config(cfg.model_copy(update={"confirm_count": 3, "confirm_window": 4}))
    assert (gate.tau_gate, gate.confirm_count, gate.confirm_window) == (cfg.tau_gate, 3, 4)


def test_passes_tells_the_gate_outcome_without_recording_it() -> None:
    """passes() agrees with observe() on whether an answer gates, and leaves the window as it was."""
    gate = ConfirmationGate(0.3, 2, 3)
    strong, weak = [_det(0.9, 0.05)], [_det(0.1, 0.05)]
    assert gate.passes(strong, H, W) and not gate.passes(weak, H, W) and not gate.passes([], H, W)
    assert gate.history == ()
    assert gate.observe(strong, H, W).gated and not gate.observe(weak, H, W).gated

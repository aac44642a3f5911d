"""BackgroundDetector: the flight loop's detector queries run on a worker thread.

Checks that ``submit`` returns while the detector is still blocked, that answers come back tagged
with their frame, that a waiting query replaced by a newer one is answered "no answer" and counted,
that a raising detector answers "no answer" without killing the thread, that the frame meta is the
one attached when the query was submitted, and that the Agent treats it as a deferred detector.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from companion.link.camera import CameraFrame, FrameMetaDetector
from companion.perception.background import BackgroundDetector
from companion.perception.deferred import DeferredDetector

RGB = np.zeros((4, 6, 3), np.uint8)


class GatedDetector:
    """Blocks every detect() until ``release`` is set; records the frame ids it was asked about."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.started = threading.Event()
        self.asked: list[int] = []
        self.closed = False

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> list[str]:
        self.asked.append(frame_id)
        self.started.set()
        if not self.release.wait(5.0):
            raise TimeoutError("test never released the detector")
        return [f"{prompt}@{frame_id}"]

    def close(self) -> None:
        self.closed = True


def _collect_until(bg: BackgroundDetector, n: int, timeout_s: float = 5.0) -> list:
    out: list = []
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out += bg.collect()
        time.sleep(0.002)
    return out


def test_submit_does_not_wait_and_answers_carry_their_frame() -> None:
    inner = GatedDetector()
    bg = BackgroundDetector(inner)
    try:
        assert isinstance(bg, DeferredDetector)
        bg.submit("chair", 7, RGB)  # the detector blocks: submit must still return
        assert inner.started.wait(2.0)
        assert bg.collect() == []  # nothing back while the server has not answered
        inner.release.set()
        assert _collect_until(bg, 1) == [(7, ["chair@7"])]
        assert (bg.submitted, bg.answered, bg.superseded) == (1, 1, 0)
    finally:
        inner.release.set()
        bg.close()
    assert inner.closed


def test_waiting_query_replaced_by_newer_is_no_answer() -> None:
    inner = GatedDetector()
    bg = BackgroundDetector(inner)
    try:
        bg.submit("chair", 1, RGB)
        assert inner.started.wait(2.0)  # frame 1 in flight
        bg.submit("chair", 2, RGB)  # waits
        bg.submit("chair", 3, RGB)  # replaces frame 2
        inner.release.set()
        answers = _collect_until(bg, 3)
        assert (2, None) in answers and (1, ["chair@1"]) in answers and (3, ["chair@3"]) in answers
        assert inner.asked == [1, 3] and bg.superseded == 1
    finally:
        inner.release.set()
        bg.close()


def test_raising_detector_answers_none_and_thread_survives() -> None:
    calls = []

    class Flaky:
        def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> list[int]:
            calls.append(frame_id)
            if frame_id == 1:
                raise RuntimeError("server sent garbage")
            return [frame_id]

    bg = BackgroundDetector(Flaky())
    try:
        bg.submit("tv", 1, RGB)
        first = _collect_until(bg, 1)
        bg.submit("tv", 2, RGB)
        second = _collect_until(bg, 1)
        assert first == [(1, None)] and second == [(2, [2])] and bg.errors == 1
    finally:
        bg.close()


def test_meta_is_the_frame_attached_at_submit() -> None:
    seen: list[object] = []
    gate = threading.Event()

    class Client:
        def detect(self, prompt, frame_id, rgb, camera_meta=None):
            gate.wait(5.0)
            seen.append(camera_meta["instance_id"][0, 0])
            return []

    frame_a = CameraFrame(
        RGB, np.ones((4, 6), np.float32), 1, 0.0, None, {"instance_id": np.full((4, 6), 11)}
    )
    frame_b = CameraFrame(
        RGB, np.ones((4, 6), np.float32), 2, 0.1, None, {"instance_id": np.full((4, 6), 22)}
    )
    bg = BackgroundDetector(FrameMetaDetector(Client()))
    try:
        bg.attach(frame_a)
        bg.submit("chair", 1, frame_a.rgb)
        bg.attach(frame_b)  # the next tick's frame arrives before the query runs
        gate.set()
        assert _collect_until(bg, 1) == [(1, [])]
        assert seen == [11]
    finally:
        gate.set()
        bg.close()


def test_submit_after_close_is_no_answer() -> None:
    inner = GatedDetector()
    inner.release.set()
    bg = BackgroundDetector(inner)
    bg.close()
    bg.submit("chair", 9, RGB)
    assert bg.collect() == [(9, None)] and inner.asked == []

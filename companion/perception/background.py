"""Detector queries on a worker thread, so the flight loop never waits for the detector server.

The ZMQ :class:`~companion.perception.client.DetectorClient` blocks for its reply: up to its
deadline ``timeout_ms`` (1 s by default) when the server is slow or down, which would stall the
companion's 10 Hz loop and repeat the last setpoint meanwhile. :class:`BackgroundDetector` is a
:class:`~companion.perception.deferred.DeferredDetector` over any blocking detector: ``submit`` hands
the query to one worker thread and returns at once; ``collect`` returns the answers that came back
since the last call, each tagged with its frame id, and the Agent fuses each one with the pose and
depth of the frame it was asked about.

At most one query is in flight and one waits: a new query replaces a waiting one, whose answer is
"no answer" (counted in ``superseded``). A detector that raises answers "no answer" (counted in
``errors``). Only the worker thread touches the wrapped detector's socket after ``start``.

Stored-frame queries (``submit_stored``: keyframes of the memory, issue 16) wait in a slot of their
own (``stored_room`` says whether it is free) and are sent only when no live query waits, so the
re-query of the memory never delays live perception.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from companion.perception.immediate import stored_detect

__all__ = ["BackgroundDetector"]

log = logging.getLogger(__name__)

Answer = tuple[int, Any]  # (frame id, detections or None)


class BackgroundDetector:
    """Asks ``detector`` (``detect(prompt, frame_id, rgb)``, optionally ``bind``/``attach``/``client``)
    on a daemon thread; ``join_timeout_s`` bounds :meth:`close`'s wait for a query in flight."""

    def __init__(self, detector: Any, join_timeout_s: float = 2.0) -> None:
        self.detector = detector
        self.join_timeout_s = float(join_timeout_s)
        self.submitted = 0
        self.answered = 0
        self.superseded = 0
        self.errors = 0
        self._cv = threading.Condition()
        self._waiting: tuple[int, Callable[[], Any]] | None = None
        self._stored: tuple[int, Callable[[], Any]] | None = None
        self._answers: list[Answer] = []
        self._closed = False
        self._thread = threading.Thread(target=self._work, name="detector-queries", daemon=True)
        self._thread.start()

    @property
    def client(self) -> Any:
        """The wrapped detector's client (its counters go into the mission log), if it has one."""
        return getattr(self.detector, "client", None)

    def attach(self, frame: Any) -> None:
        """Forward the frame the next query is about (see FrameMetaDetector.attach)."""
        attach = getattr(self.detector, "attach", None)
        if callable(attach):
            attach(frame)

    def submit(self, prompt: str, frame_id: int, rgb: np.ndarray) -> None:
        """Queue a query about frame ``frame_id`` (uint8 (H, W, 3)); returns at once."""
        bind = getattr(self.detector, "bind", None)
        if callable(bind):
            job = bind(prompt, frame_id, rgb)  # captures what belongs to this frame now
        else:

            def job() -> Any:
                return self.detector.detect(prompt, frame_id, rgb)

        with self._cv:
            if self._closed:
                self._answers.append((int(frame_id), None))
                return
            if self._waiting is not None:
                self.superseded += 1
                self._answers.append((self._waiting[0], None))
            self._waiting = (int(frame_id), job)
            self.submitted += 1
            self._cv.notify()

    def stored_room(self) -> int:
        """How many stored-frame queries :meth:`submit_stored` takes now (0 or 1)."""
        with self._cv:
            return 0 if self._stored is not None or self._closed else 1

    def submit_stored(self, prompt: str, frame_id: int, rgb: np.ndarray, pose: Any, time_s: float) -> None:
        """Queue a query about a stored frame (``pose``, capture time ``time_s`` s); sent when no
        live query waits. The detector's ``detect_stored`` is used where it has one, else ``detect``."""
        stored = stored_detect(self.detector)

        def job() -> Any:
            if callable(stored):
                return stored(prompt, frame_id, rgb, pose, time_s)
            return self.detector.detect(prompt, frame_id, rgb)

        with self._cv:
            if self._closed:
                self._answers.append((int(frame_id), None))
                return
            if self._stored is not None:
                self.superseded += 1
                self._answers.append((self._stored[0], None))
            self._stored = (int(frame_id), job)
            self.submitted += 1
            self._cv.notify()

    def collect(self) -> list[Answer]:
        """The answers that arrived since the last call, oldest first."""
        with self._cv:
            out, self._answers = self._answers, []
        return out

    def _work(self) -> None:
        while True:
            with self._cv:
                while self._waiting is None and self._stored is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                if self._waiting is not None:
                    frame_id, job = self._waiting
                    self._waiting = None
                else:
                    assert self._stored is not None
                    frame_id, job = self._stored
                    self._stored = None
            try:
                dets = job()
            except Exception as err:  # a broken adapter must not end the thread
                with self._cv:
                    self.errors += 1
                log.warning("detector query for frame %d failed: %s", frame_id, err)
                dets = None
            with self._cv:
                self.answered += 1
                self._answers.append((frame_id, dets))

    def close(self) -> None:
        """Stop the worker (after the query in flight, at most ``join_timeout_s``), then close the detector."""
        with self._cv:
            self._closed = True
            self._waiting = None
            self._stored = None
            self._cv.notify_all()
        self._thread.join(self.join_timeout_s)
        if self._thread.is_alive():
            log.warning("detector query thread still busy after %.1f s; closing anyway", self.join_timeout_s)
        close = getattr(self.detector, "close", None)
        if callable(close):
            close()

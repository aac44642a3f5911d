"""Lazy-pirate client against in-thread REP servers: slow server, error replies, stray replies, bad input."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator

import numpy as np
import pytest
import zmq

from companion.perception.client import DetectorClient
from companion.perception.protocol import Detection, DetectReply, DetectRequest, box_from_mask, encode_reply
from sitl.detector_server import DetectorServer
from tests.conftest import free_port

RGB = np.zeros((24, 32, 3), dtype=np.uint8)


class _Backend:
    """Full-frame detection after ``latency_ms``; an error for the prompt 'bad'."""

    def __init__(self, latency_ms: float) -> None:
        self.latency_ms = latency_ms

    def detect_request(self, req: DetectRequest) -> list[Detection]:
        if req.prompt == "bad":
            raise ValueError("no such thing")
        mask = np.ones(req.rgb.shape[:2], dtype=bool)
        return [Detection(0.7, box_from_mask(mask), mask, req.prompt)]


def _serve(server: DetectorServer, stop: threading.Event) -> threading.Thread:
    server.open()
    t = threading.Thread(target=server.serve, kwargs={"stop": stop, "poll_ms": 20}, daemon=True)
    t.start()
    return t


@pytest.fixture
def run_server() -> Iterator[Callable[[float], str]]:
    """Start an in-thread DetectorServer with the given latency; returns its endpoint."""
    started: list[tuple[DetectorServer, threading.Event, threading.Thread]] = []

    def start(latency_ms: float) -> str:
        endpoint = f"tcp://127.0.0.1:{free_port()}"
        server = DetectorServer(_Backend(latency_ms), endpoint)
        stop = threading.Event()
        started.append((server, stop, _serve(server, stop)))
        return endpoint

    yield start
    for server, stop, thread in started:
        stop.set()
        thread.join(timeout=5)
        server.close()


def test_answers_and_counts(run_server) -> None:
    """A healthy server's detections come back; requests and replies are counted."""
    with DetectorClient(run_server(0.0), timeout_ms=2000, retries=0) as client:
        dets = client.detect("chair", 1, RGB)
        assert dets is not None and dets[0].score == pytest.approx(0.7) and dets[0].mask.shape == (24, 32)
        assert client.stats.requests == 1 and client.stats.replies == 1 and client.last_error is None


def test_slow_server_gives_none_after_retries(run_server) -> None:
    """A server slower than the timeout gives None after retries+1 attempts, each a reconnect."""
    with DetectorClient(run_server(400.0), timeout_ms=50, retries=2) as client:
        assert client.detect("chair", 1, RGB) is None
        assert client.stats.timeouts == 3 and client.stats.reconnects == 3 and client.stats.requests == 3
        assert client.last_error == "timeout"


def test_error_reply_is_none_and_counted(run_server) -> None:
    """An error reply from the server (backend ValueError) gives None and its message in last_error."""
    with DetectorClient(run_server(0.0), timeout_ms=2000, retries=0) as client:
        assert client.detect("bad", 1, RGB) is None
        assert client.stats.errors == 1 and "no such thing" in (client.last_error or "")
        assert client.detect("chair", 2, RGB) is not None


def test_reply_to_another_request_is_dropped() -> None:
    """A reply whose req_id is not the request's is dropped and counted as a bad reply."""
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    ctx = zmq.Context()
    rep = ctx.socket(zmq.REP)
    rep.setsockopt(zmq.LINGER, 0)
    rep.bind(endpoint)

    def answer_wrong() -> None:
        if rep.poll(5000):
            rep.recv_multipart()
            rep.send_multipart(encode_reply(DetectReply([], 1.0, None, req_id=999), 24, 32))

    t = threading.Thread(target=answer_wrong, daemon=True)
    t.start()
    try:
        with DetectorClient(endpoint, timeout_ms=5000, retries=0, context=ctx) as client:
            assert client.detect("chair", 1, RGB) is None
            assert client.stats.bad_replies == 1 and "999" in (client.last_error or "")
    finally:
        t.join(timeout=5)
        rep.close()
        ctx.term()


def test_bad_image_is_not_sent() -> None:
    """An rgb that is not uint8 (H, W, 3) is an error counted locally; nothing is sent."""
    with DetectorClient(f"tcp://127.0.0.1:{free_port()}", timeout_ms=50, retries=0) as client:
        assert client.detect("chair", 1, np.zeros((4, 4), dtype=np.float32)) is None
        assert client.stats.errors == 1 and client.stats.requests == 0


def test_bad_parameters_raise() -> None:
    """A zero timeout or negative retries is a ValueError."""
    with pytest.raises(ValueError):
        DetectorClient("tcp://127.0.0.1:1", timeout_ms=0, retries=0)
    with pytest.raises(ValueError):
        DetectorClient("tcp://127.0.0.1:1", timeout_ms=10, retries=-1)

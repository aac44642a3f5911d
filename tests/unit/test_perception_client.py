"""Lazy-pirate client against in-thread REP servers: slow server, error replies, stray replies, bad input."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
import zmq

from companion.perception.client import DetectorClient
from companion.perception.protocol import Detection, DetectReply, DetectRequest, box_from_mask, encode_reply
from sitl.detector.server import DetectorServer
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


def test_slow_server_gives_none_at_the_deadline_without_resending(run_server) -> None:
    """A server slower than the deadline gives None once: a live slow server is never sent the
    request again (it would only queue behind the first), however many retries are allowed."""
    with DetectorClient(run_server(400.0), timeout_ms=50, retries=2) as client:
        assert client.detect("chair", 1, RGB) is None
        assert client.stats.timeouts == 1 and client.stats.reconnects == 1 and client.stats.requests == 1
        assert client.stats.disconnects == 0 and client.last_error == "timeout"


def test_late_reply_within_the_deadline_is_used(run_server) -> None:
    """A reply 300 ms late (more than the old per-attempt wait) is used when the deadline allows it."""
    with DetectorClient(run_server(300.0), timeout_ms=10000, retries=1) as client:
        dets = client.detect("chair", 1, RGB)
        assert dets is not None and client.stats.requests == 1 and client.stats.timeouts == 0


def _dropping_server(endpoint: str, ctx: zmq.Context, answer_after_restart: bool) -> threading.Thread:
    """A REP server that reads the first request and dies (closes its socket) without answering;
    with ``answer_after_restart`` a new one binds the same address and answers one request."""

    def run() -> None:
        rep = ctx.socket(zmq.REP)
        rep.setsockopt(zmq.LINGER, 0)
        rep.bind(endpoint)
        if rep.poll(10000):
            rep.recv_multipart()
        rep.close(linger=0)
        if not answer_after_restart:
            return
        # the dead socket's port is freed by ZMQ's I/O thread a moment after close(): bind again until
        # it is (bounded), as a restarted server process would be started again
        again = DetectorServer(_Backend(0.0), endpoint, context=ctx)
        for _ in range(200):
            try:
                again.open()
                break
            except zmq.ZMQError:
                again.close()
                time.sleep(0.05)
                again = DetectorServer(_Backend(0.0), endpoint, context=ctx)
        again.serve(max_requests=1, poll_ms=20)
        again.close()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


@pytest.mark.parametrize("retries", [0, 1])
def test_connection_dropped_mid_query_is_resent_on_a_fresh_socket(retries: int) -> None:
    """A server that dies with the request (its connection drops) is sent it again on a new socket
    when retries allow, and the restarted server's answer is used; with no retries the query ends
    at once with 'connection dropped' instead of waiting out the 20 s deadline."""
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    ctx = zmq.Context()
    t = _dropping_server(endpoint, ctx, answer_after_restart=retries > 0)
    try:
        with DetectorClient(endpoint, timeout_ms=20000, retries=retries, context=ctx) as client:
            dets = client.detect("chair", 1, RGB)
            assert client.stats.disconnects == 1 and client.stats.timeouts == 0
            if retries:
                assert dets is not None and client.stats.requests == 2 and client.stats.replies == 1
            else:
                assert dets is None and client.last_error == "connection dropped"
                assert client.stats.requests == 1
    finally:
        t.join(timeout=20)
        ctx.term()


def test_query_outcome_models_the_client() -> None:
    """query_outcome: a reply within the deadline is used when it comes, a later one is given up on
    at the deadline; a negative or NaN reply time is refused."""
    from companion.perception.client import query_outcome

    assert query_outcome(120.0, 1000) == (True, 120.0)
    assert query_outcome(1000.0, 1000) == (True, 1000.0)
    assert query_outcome(1000.5, 1000) == (False, 1000.0)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            query_outcome(bad, 1000)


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

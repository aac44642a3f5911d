"""CURVE on the detector link: a real ``goalswarm detector --curve-dir`` process on loopback.

Keys come from ``goalswarm keys generate --id 1 --name detector``. The authorised drone 1 gets
detections; an impostor drone 1 (a key the server does not list) and plaintext clients get no reply,
and the server logs and counts them; a client that pins the wrong server key gets no reply either
and says so in one line, without waiting out its timeouts.
"""

from __future__ import annotations

import json
import logging
import re
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zmq

from companion.cli import main
from companion.config import PerceptionConfig
from companion.link.curve import generate_keys, load_public_key
from companion.perception.client import DetectorClient
from companion.perception.protocol import DetectRequest, encode_request
from tests.conftest import free_port
from tests.integration.test_detector_server import INSTANCES, Server, _frame

pytestmark = pytest.mark.slow  # the server start loads torch and the text model

LOG_WAIT_S = 20.0
TOTALS = re.compile(r"(\d+) refused so far: (\d+) unknown keys, (\d+) failed handshakes")


@dataclass
class CurveServer:
    """The running server, its stderr log and the key directories of the clients."""

    server: Server
    log: Path
    keys: Path  # drone-1 and detector: the swarm's keys
    impostor: Path  # a drone-1 key the server does not know, and the real detector.key
    wrong_server: Path  # the real drone-1 keys, and a detector.key that is not the server's

    @property
    def endpoint(self) -> str:
        return f"tcp://127.0.0.1:{self.server.port}"

    def client(self, keys: Path, timeout_ms: int = 5000, retries: int = 0) -> DetectorClient:
        cfg = PerceptionConfig(
            endpoint=self.endpoint, timeout_ms=timeout_ms, retries=retries, curve_keys_dir=str(keys)
        )
        return DetectorClient.from_config(cfg, node_id=1)

    def wait_log(self, *needles: str) -> str:
        """The server's log once it contains every needle (fails after LOG_WAIT_S)."""
        deadline = time.monotonic() + LOG_WAIT_S
        while True:
            text = self.log.read_text()
            if all(n in text for n in needles):
                return text
            if time.monotonic() > deadline:
                pytest.fail(f"server log lacks {needles}: {text[-2000:]}")
            time.sleep(0.05)


@pytest.fixture(scope="module")
def curve(tmp_path_factory: pytest.TempPathFactory) -> Iterator[CurveServer]:
    tmp = tmp_path_factory.mktemp("detcurve")
    keys, impostor, wrong = tmp / "keys", tmp / "impostor", tmp / "wrong"
    assert main(["keys", "generate", "--dir", str(keys), "--id", "1", "--name", "detector"]) == 0
    generate_keys(impostor, 1)
    shutil.copy(keys / "detector.key", impostor / "detector.key")
    generate_keys(wrong, "detector")
    for name in ("drone-1.key", "drone-1.key_secret"):
        shutil.copy(keys / name, wrong / name)
    labels = tmp / "labels.json"
    labels.write_text(json.dumps(INSTANCES))
    srv = Server(labels, free_port(), tmp, "--curve-dir", str(keys))
    srv.start()
    logs = sorted(tmp.glob("server-*.err"))
    yield CurveServer(srv, logs[-1], keys, impostor, wrong)
    srv.stop()


def test_authorised_client_gets_detections(curve: CurveServer) -> None:
    """Drone 1 with its listed key and the server's public key is answered over CURVE."""
    rgb, meta = _frame()
    with curve.client(curve.keys) as client:
        dets = client.detect("couch", 1, rgb, meta)
        assert dets and dets[0].instance_id == 1
        assert client.stats.handshake_failures == 0 and client.last_error is None


def test_unknown_key_and_plaintext_clients_are_refused_and_counted(curve: CurveServer) -> None:
    """An unlisted key and two plaintext clients (a raw REQ socket and a DetectorClient) get no reply;
    the server logs each (the impostor's key named) with its running refusal counts."""
    rgb, meta = _frame()
    with curve.client(curve.impostor) as impostor:
        assert impostor.detect("couch", 1, rgb, meta) is None
        assert impostor.stats.handshake_failures == 1 and impostor.stats.replies == 0
        assert "refused our key" in (impostor.last_error or "")
    with DetectorClient(curve.endpoint, timeout_ms=5000, retries=0) as plain:
        assert plain.detect("couch", 1, rgb, meta) is None
        assert plain.stats.handshake_failures == 1
        assert "plaintext handshake failed" in (plain.last_error or "")
    ctx = zmq.Context()
    raw = ctx.socket(zmq.REQ)
    raw.linger = 0
    raw.sndtimeo = 2000  # a REQ whose every handshake fails may have no pipe to queue the request on
    raw.connect(curve.endpoint)
    try:
        try:
            raw.send_multipart(encode_request(DetectRequest("couch", 1, rgb, meta, req_id=1)))
        except zmq.Again:
            pass  # refused before the request could even be queued: no reply either
        else:
            assert raw.poll(1000, zmq.POLLIN) == 0  # ZMQ drops it during the handshake: never any reply
    finally:
        raw.close()
        ctx.term()
    key = load_public_key(curve.impostor, 1).decode()
    text = curve.wait_log(f"key {key} not authorised", "a plaintext client")
    totals = [tuple(int(v) for v in m.groups()) for m in TOTALS.finditer(text)]
    assert totals, text[-2000:]
    refused, unknown, failed = max(totals)
    assert unknown >= 1 and failed >= 1 and refused == unknown + failed


def test_wrong_server_key_is_reported_in_one_line(
    curve: CurveServer, caplog: pytest.LogCaptureFixture
) -> None:
    """Pinning a key that is not the server's gives no reply: each query ends at once with None,
    counted as a handshake failure (not a timeout), with one warning line naming the likely cause."""
    rgb, meta = _frame()
    caplog.set_level(logging.WARNING, logger="companion.perception.client")
    with curve.client(curve.wrong_server, timeout_ms=5000, retries=1) as client:
        assert client.detect("couch", 1, rgb, meta) is None
        assert client.detect("couch", 2, rgb, meta) is None
        assert client.stats.handshake_failures == 2 and client.stats.timeouts == 0
        assert client.stats.replies == 0
        err = client.last_error or ""
        assert "\n" not in err and "wrong server key" in err and curve.endpoint in err
    warnings = [r for r in caplog.records if r.name == "companion.perception.client"]
    assert len(warnings) == 1 and warnings[0].getMessage().startswith(err)
    curve.wait_log("CURVE hello not decryptable (the client has the wrong server key)")

"""CURVE on the detector link, the pieces: handshake-failure wording, key loading, the server's
counters (in-thread server on loopback), and the CLI's one-line errors."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zmq

from companion.config import PerceptionConfig
from companion.link.curve import CurveError, explain_handshake_failure, generate_keys
from companion.perception.client import DetectorClient
from sitl.config import DetectorServerConfig
from sitl.detector.server import DetectorServer
from tests.conftest import free_port
from tests.unit.test_perception_client import _Backend

RGB = np.zeros((24, 32, 3), dtype=np.uint8)
FAILED_AUTH = zmq.EVENT_HANDSHAKE_FAILED_AUTH
FAILED_PROTOCOL = zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
NO_DETAIL = zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
MISMATCH = zmq.PROTOCOL_ERROR_ZMTP_MECHANISM_MISMATCH
CRYPTO = zmq.PROTOCOL_ERROR_ZMTP_CRYPTOGRAPHIC


@pytest.mark.parametrize(
    ("event", "value", "server", "curve", "needle"),
    [
        (FAILED_AUTH, 400, True, True, "client key not authorised (ZAP status 400)"),
        (FAILED_AUTH, 400, False, True, "the server refused our key"),
        (FAILED_PROTOCOL, MISMATCH, True, True, "(a plaintext client)"),
        (FAILED_PROTOCOL, MISMATCH, True, False, "(a CURVE client; this server is plaintext)"),
        (FAILED_PROTOCOL, MISMATCH, False, True, "(the server does not use CURVE)"),
        (FAILED_PROTOCOL, MISMATCH, False, False, "(the server requires CURVE)"),
        (FAILED_PROTOCOL, CRYPTO, True, True, "the client has the wrong server key"),
        (FAILED_PROTOCOL, 0x10000003, True, True, "ZMTP protocol error 0x10000003"),
        (NO_DETAIL, 0, True, True, "closed during the handshake (a plaintext client, or one that gave up)"),
        (NO_DETAIL, 0, False, True, "wrong server key?"),
        (NO_DETAIL, 0, False, False, "does it require CURVE?"),
    ],
)
def test_handshake_failures_are_explained(
    event: int, value: int, server: bool, curve: bool, needle: str
) -> None:
    """Each monitor failure event reads as one line naming its likely cause, from either side."""
    text = explain_handshake_failure(event, value, server=server, curve=curve)
    assert text is not None and needle in text and "\n" not in text


def test_success_is_not_a_failure() -> None:
    assert explain_handshake_failure(zmq.EVENT_HANDSHAKE_SUCCEEDED, 0, server=True, curve=True) is None


def test_client_keys_missing_is_one_line(tmp_path: Path) -> None:
    """CURVE on: our secret, the server's public key and a node id are all needed, each a clear error."""
    cfg = PerceptionConfig(curve_keys_dir=str(tmp_path))
    with pytest.raises(CurveError, match="no secret key drone-1.key_secret"):
        DetectorClient.from_config(cfg, node_id=1)
    generate_keys(tmp_path, 1)
    with pytest.raises(CurveError, match="no public key detector.key"):
        DetectorClient.from_config(cfg, node_id=1)
    with pytest.raises(ValueError, match="needs its node id"):
        DetectorClient.from_config(cfg)


@pytest.fixture
def keys(tmp_path: Path) -> Path:
    d = tmp_path / "keys"
    for node in (1, "detector"):
        generate_keys(d, node)
    return d


@pytest.fixture
def curve_server(keys: Path) -> Iterator[DetectorServer]:
    server = DetectorServer(
        _Backend(0.0), f"tcp://127.0.0.1:{free_port()}", cfg=DetectorServerConfig(curve_keys_dir=str(keys))
    )
    server.open()
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, kwargs={"stop": stop, "poll_ms": 20}, daemon=True)
    thread.start()
    yield server
    stop.set()
    thread.join(timeout=5)
    server.close()


def test_server_counts_admitted_and_refused(curve_server: DetectorServer, keys: Path, tmp_path: Path) -> None:
    """One listed client is admitted and answered; one unlisted key and one plaintext client are
    refused, each in its own counter, and neither gets a reply."""
    endpoint = curve_server.bind
    other = tmp_path / "other"
    generate_keys(other, 1)
    (other / "detector.key").write_bytes((keys / "detector.key").read_bytes())
    cfg = PerceptionConfig(endpoint=endpoint, timeout_ms=2000, retries=0, curve_keys_dir=str(keys))
    with DetectorClient.from_config(cfg, node_id=1) as good:
        assert good.detect("chair", 1, RGB)
    bad_cfg = cfg.model_copy(update={"curve_keys_dir": str(other)})
    with DetectorClient.from_config(bad_cfg, node_id=1) as bad:
        assert bad.detect("chair", 1, RGB) is None and bad.stats.handshake_failures == 1
    with DetectorClient(endpoint, timeout_ms=2000, retries=0) as plain:
        assert plain.detect("chair", 1, RGB) is None and plain.stats.handshake_failures == 1
    for _ in range(250):  # the serve thread counts a refusal once it has read the ZAP / monitor event
        if curve_server.stats.refused_key >= 1 and curve_server.stats.refused_handshake >= 1:
            break
        time.sleep(0.02)
    st = curve_server.stats
    assert st.requests == 1 and st.admitted == 1 and st.refused_key == 1
    assert st.refused_handshake >= 1 and st.refused == st.refused_key + st.refused_handshake


def test_server_without_its_keys_is_one_line(tmp_path: Path) -> None:
    """CURVE on without detector.key_secret: open() raises a one-line CurveError, nothing stays bound."""
    generate_keys(tmp_path, 1)
    port = free_port()
    server = DetectorServer(
        _Backend(0.0), f"tcp://127.0.0.1:{port}", cfg=DetectorServerConfig(curve_keys_dir=str(tmp_path))
    )
    with pytest.raises(CurveError, match="no secret key detector.key_secret"):
        server.open()
    server.close()
    plain = DetectorServer(_Backend(0.0), f"tcp://127.0.0.1:{port}")
    plain.open()  # the port is free again
    plain.close()


def test_detector_cli_missing_keys_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`goalswarm detector --curve-dir D` without D/detector.key_secret: exit 2, one line, before any model loads."""
    from companion.cli import main

    labels = tmp_path / "labels.json"
    labels.write_text('[{"id": 1, "category": "chair"}]')
    argv = ["detector", "--backend", "sitl", "--instances", str(labels), "--curve-dir", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "no secret key detector.key_secret" in err and err.count("\n") == 1


def test_cli_flags_override_the_config() -> None:
    """--curve-dir / --curve-name win over detector_server of the config; absent flags keep it."""
    from sitl.config import SitlConfig
    from sitl.detector.cli import build_parser, server_config

    cfg = SitlConfig()
    cfg.detector_server.curve_keys_dir = "from-config"
    p = build_parser("goalswarm detector")
    kept = server_config(p.parse_args(["--backend", "sitl"]), cfg)
    assert kept.curve_keys_dir == "from-config" and kept.curve_key_name == "detector"
    over = server_config(p.parse_args(["--backend", "sitl", "--curve-dir", "k", "--curve-name", "det2"]), cfg)
    assert over.curve_keys_dir == "k" and over.curve_key_name == "det2"

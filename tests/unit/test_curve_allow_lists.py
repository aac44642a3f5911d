"""Per-link allow-lists of a CURVE keys directory: the swarm bus and the detector each admit only
their own peers (companion.link.curve.allowed_names), over real sockets on loopback."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zmq

from companion.cli import main
from companion.config import PerceptionConfig, SwarmConfig
from companion.link.curve import (
    CurveError,
    allowed_names,
    generate_keys,
    load_keypair,
    load_public_key,
    make_curve_client,
)
from companion.link.swarm import SwarmBus
from companion.perception.client import DetectorClient
from sitl.config import DetectorServerConfig
from sitl.detector.server import DetectorServer
from tests.conftest import free_port
from tests.unit.test_perception_client import _Backend

RGB = np.zeros((24, 32, 3), dtype=np.uint8)
NODES: tuple[int | str, ...] = (1, 2, "gcs", "detector")


@pytest.fixture
def keys(tmp_path: Path) -> Path:
    d = tmp_path / "keys"
    for node in NODES:
        generate_keys(d, node)
    return d


def test_default_members_without_allow_files(keys: Path) -> None:
    """No allow files: the swarm admits the drones and the ground station, the detector the drones;
    the detector's own key is on neither list."""
    assert allowed_names(keys, "swarm") == ["drone-1", "drone-2", "gcs"]
    assert allowed_names(keys, "detector") == ["drone-1", "drone-2"]
    with pytest.raises(CurveError, match="unknown link"):
        allowed_names(keys, "camera")


def test_keys_generate_writes_per_link_lists_and_respects_edits(tmp_path: Path) -> None:
    """`keys generate` writes swarm.allow and detector.allow; a name removed by hand (with a
    '# removed:' line) stays out when more keys are generated, new drones are appended; a listed
    name without a key file is a one-line error."""
    d = tmp_path / "k"
    assert main(["keys", "generate", "--dir", str(d), "--id", "1", "--id", "2", "--name", "gcs"]) == 0
    assert allowed_names(d, "swarm") == ["drone-1", "drone-2", "gcs"]
    assert allowed_names(d, "detector") == ["drone-1", "drone-2"]
    det = d / "detector.allow"
    det.write_text(det.read_text().replace("drone-2\n", "# removed: drone-2\n"))
    assert main(["keys", "generate", "--dir", str(d), "--id", "3", "--name", "detector"]) == 0
    assert allowed_names(d, "detector") == ["drone-1", "drone-3"]
    assert allowed_names(d, "swarm") == ["drone-1", "drone-2", "gcs", "drone-3"]
    det.write_text(det.read_text() + "drone-9\n")
    with pytest.raises(CurveError, match="lists drone-9, which has no drone-9.key"):
        allowed_names(d, "detector")


@pytest.fixture
def detector(keys: Path) -> Iterator[DetectorServer]:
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


def test_detector_refuses_the_ground_station_key_of_the_same_directory(
    detector: DetectorServer, keys: Path
) -> None:
    """The ground station's key, valid on the swarm bus of the same directory, is refused by the
    detector (a ZAP refusal, counted); a drone's key is answered."""
    cfg = PerceptionConfig(endpoint=detector.bind, timeout_ms=20000, retries=0, curve_keys_dir=str(keys))
    with DetectorClient.from_config(cfg, node_id=1) as drone:
        assert drone.detect("chair", 1, RGB) is not None
    with DetectorClient.from_config(cfg, node_id="gcs") as gcs:
        assert gcs.detect("chair", 1, RGB) is None and gcs.stats.handshake_failures == 1
    for _ in range(250):  # the serve thread counts the refusal once it has read the ZAP request
        if detector.stats.refused_key >= 1:
            break
        time.sleep(0.02)
    assert detector.stats.refused_key == 1 and detector.stats.admitted == 1


def test_swarm_bus_refuses_the_detector_key_of_the_same_directory(keys: Path) -> None:
    """A subscriber holding the detector server's key pair (same directory) is refused by a drone's
    swarm PUB; the ground station's key is admitted."""
    port = free_port()
    bus = SwarmBus(
        1, f"tcp://127.0.0.1:{port}", {}, cfg=SwarmConfig(), geom_crc=1, clock=time.monotonic,
        curve_keys_dir=keys,
    )  # fmt: skip
    ctx = zmq.Context()
    subs = []
    try:
        for name in ("detector", "gcs"):
            sub = ctx.socket(zmq.SUB)
            sub.linger = 0
            make_curve_client(sub, load_keypair(keys, name), load_public_key(keys, 1))
            sub.setsockopt(zmq.SUBSCRIBE, b"")
            sub.connect(f"tcp://127.0.0.1:{port}")
            subs.append(sub)
        for _ in range(500):  # until both handshakes have been decided
            bus.receive()
            if bus.stats["auth_refused"] + bus.stats["auth_admitted"] >= 2:
                break
            time.sleep(0.02)
        assert bus.stats["auth_refused"] == 1 and bus.stats["auth_admitted"] == 1
    finally:
        for sub in subs:
            sub.close(0)
        ctx.term()
        bus.close()


def test_sitl_built_in_detector_serves_curve_with_the_config_keys(keys: Path) -> None:
    """The SITL's own detector (``--detector-bind``) takes the config's detector_server link: with
    curve_keys_dir set, a drone's CURVE client is answered (an error reply: no such frame streamed)
    and a plaintext client gets no reply, a handshake failure."""
    from benchmarks.fuzzing.target_detector import LexicalMatcher
    from sitl.config import SitlConfig
    from sitl.detector.service import DetectorService
    from sitl.scene.generate import default_house

    cfg = SitlConfig()
    cfg.detector_server.curve_keys_dir = str(keys)
    cfg.detector.stream_wait_ms = 0.0
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    service = DetectorService(default_house(), cfg, endpoint, 0, matcher=LexicalMatcher())
    service.start()
    try:
        pcfg = PerceptionConfig(endpoint=endpoint, timeout_ms=20000, retries=0, curve_keys_dir=str(keys))
        with DetectorClient.from_config(pcfg, default_meta={"vehicle_id": 1}, node_id=1) as drone:
            assert drone.detect("chair", 99, RGB) is None
            assert drone.stats.errors == 1 and drone.stats.handshake_failures == 0
        with DetectorClient(endpoint, timeout_ms=20000, retries=0) as plain:
            assert plain.detect("chair", 99, RGB) is None and plain.stats.handshake_failures == 1
    finally:
        service.close()


def test_launch_checks_the_allow_lists_up_front(keys: Path) -> None:
    """`goalswarm launch` refuses, in one line and before starting anything, a mission whose drone
    is missing from a link's allow-list."""
    from companion.cli import CliError
    from companion.mission_config import MissionConfig
    from sitl.launch import check_curve_keys

    mission = MissionConfig(n_drones=2, curve_keys_dir=str(keys))
    check_curve_keys(mission)
    (keys / "detector.allow").write_text("drone-1\n")
    with pytest.raises(CliError, match="drone-2 is not on the detector allow-list"):
        check_curve_keys(mission)

"""Stored-frame requests (keyframe memory, issue 16) against a real ``goalswarm detector`` process.

The server runs the SITL backend on the built-in default house; a request about a stored frame
carries its pose and capture time instead of a stream frame's ground truth, and the server answers
it by rendering the instance ids again at that pose. A malformed stored-frame header gets the
protocol's error reply and the server keeps serving.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zmq

from companion.core.types import Pose
from companion.perception.client import DetectorClient
from companion.perception.protocol import DetectRequest, decode_reply, encode_request
from sitl.config import SitlConfig
from sitl.scene.spec import load_scene_spec
from sitl.world.camera import RaycastCamera
from tests.conftest import free_port
from tests.integration.test_detector_server import Server

pytestmark = pytest.mark.slow  # the server start loads torch and the text model


def _visible_instance(pose: Pose) -> tuple[int, str]:
    """The scene instance that covers most pixels from ``pose`` in the default house, and its category."""
    scene = load_scene_spec("default")
    cam = RaycastCamera(scene, SitlConfig().camera, None, None, threads=1)
    try:
        ids = cam.render(pose).instance_id
    finally:
        cam.close()
    counts = np.bincount(ids.ravel())
    counts[0] = 0
    best = int(np.argmax(counts))
    assert counts[best] > 2000, "the pose should see a piece of furniture"
    cat = next(i.category for i in scene.instances if int(i.id) == best)
    return best, cat


def _find_pose() -> tuple[Pose, int, str]:
    scene = load_scene_spec("default")
    x, y = scene.start_xy
    for yaw in np.linspace(0.0, 2 * np.pi, 8, endpoint=False):
        pose = Pose(float(x), float(y), 1.2, float(yaw))
        try:
            k, cat = _visible_instance(pose)
        except AssertionError:
            continue
        return pose, k, cat
    pytest.skip("no furniture in view from the default house's start")


@pytest.fixture(scope="module")
def house_server(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("stored")
    srv = Server(Path("unused"), free_port(), tmp)
    i = srv.argv.index("--instances")
    srv.argv[i : i + 2] = ["--scene", "default"]
    srv.start()
    yield srv
    srv.stop()


def test_stored_frame_is_answered_from_the_scene_at_its_pose(house_server: Server) -> None:
    """A stored-frame request (pose + capture time, no ground-truth arrays, a frame id no stream
    has) is answered with the instance seen from that pose, as a live frame's would be."""
    pose, instance, category = _find_pose()
    client = DetectorClient(f"tcp://127.0.0.1:{house_server.port}", timeout_ms=20000, retries=0)
    try:
        rgb = np.zeros((360, 640, 3), np.uint8)  # the SITL backend answers from the scene, not pixels
        dets = client.detect_stored(category, -7, rgb, pose, 12.5)
        assert dets is not None, client.last_error
        assert instance in {d.instance_id for d in dets}
        # the same request without "stored" has no ground truth: an error reply, no answer
        assert client.detect(category, -7, rgb) is None and client.stats.errors == 1
    finally:
        client.close()


@pytest.mark.parametrize(
    "stored",
    [
        {"pose": [1.0, 2.0], "time_s": 1.0},
        {"pose": [1.0, 2.0, 1.2, 0.0, 0.0, 0.0, float("nan")], "time_s": 1.0},
        {"pose": [1.0, 2.0, 1.2, 0.0, 0.0, 0.0, 0.0], "time_s": -1.0},
        {"pose": [1.0, 2.0, 1.2, 0.0, 0.0, 0.0, 0.0]},
        "pose",
    ],
)
def test_malformed_stored_frame_gets_error_reply(house_server: Server, stored: object) -> None:
    """A stored-frame header that is not a 7-number pose and a time >= 0 gets an error reply naming
    it; the server answers the next request."""
    rgb = np.zeros((360, 640, 3), np.uint8)
    frames = encode_request(DetectRequest("chair", -1, rgb, {}, req_id=5))
    header = json.loads(frames[0])
    header["stored"] = stored
    frames[0] = json.dumps(header, allow_nan=True).encode()
    ctx = zmq.Context()
    sock = ctx.socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVTIMEO, 20000)
    try:
        sock.connect(f"tcp://127.0.0.1:{house_server.port}")
        sock.send_multipart(frames)
        reply = decode_reply(sock.recv_multipart())
        assert reply.error is not None and "stored" in reply.error and reply.detections == []
    finally:
        sock.close()
        ctx.term()
    pose, _, category = _find_pose()
    client = DetectorClient(f"tcp://127.0.0.1:{house_server.port}", timeout_ms=20000, retries=0)
    try:
        assert client.detect_stored(category, -2, rgb, pose, 0.0) is not None
    finally:
        client.close()

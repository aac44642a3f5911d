"""Detector server (``goalswarm detector --backend sitl``) and client as separate processes on loopback."""

from __future__ import annotations

import json
import queue
import subprocess
import threading
import time
from dataclasses import dataclass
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
from tests.conftest import child_env, free_port, goalswarm_argv

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow  # each server start loads torch and the text model

INSTANCES = [
    {"id": 1, "category": "sofa", "description": "grey fabric sofa"},
    {"id": 2, "category": "chair", "description": "red wooden chair"},
    {"id": 3, "category": "chair", "description": "blue plastic chair"},
    {"id": 4, "category": "refrigerator", "description": "white steel refrigerator"},
    {"id": 5, "category": "tv", "description": "black flat screen tv"},
]
START_TIMEOUT_S = 90.0


class Server:
    """A ``goalswarm detector`` child process; ``start()`` waits for its 'serving' line."""

    def __init__(self, labels: Path, port: int, tmp: Path, *extra: str) -> None:
        self.argv = goalswarm_argv(
            "detector", "--backend", "sitl", "--instances", str(labels), "--no-noise",
            "--bind", f"tcp://127.0.0.1:{port}", *extra,
        )  # fmt: skip
        self.port = port
        self.tmp = tmp
        self.proc: subprocess.Popen[str] | None = None

    def start(self) -> None:
        err = (self.tmp / f"server-{time.monotonic_ns()}.err").open("w")
        self.proc = subprocess.Popen(
            self.argv, env=child_env(), stdout=subprocess.PIPE, stderr=err, text=True
        )
        lines: queue.Queue[str] = queue.Queue()
        stdout = self.proc.stdout
        assert stdout is not None
        threading.Thread(target=lambda: [lines.put(ln) for ln in stdout], daemon=True).start()
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                if "serving" in lines.get(timeout=0.5):
                    return
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
        self.stop()
        pytest.fail(f"detector server did not start: {err.name}")

    def kill(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.kill()


@dataclass
class Shared:
    """One server for the tests that do not kill it, subscribed to a camera PUB the test owns."""

    server: Server
    pub: zmq.Socket


@pytest.fixture(scope="module")
def shared(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("detector")
    labels = tmp / "labels.json"
    labels.write_text(json.dumps(INSTANCES))
    cam_port = free_port()
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.bind(f"tcp://127.0.0.1:{cam_port}")
    srv = Server(labels, free_port(), tmp, "--camera", f"tcp://127.0.0.1:{cam_port}")
    srv.start()
    yield Shared(srv, pub)
    srv.stop()
    pub.close()
    ctx.term()


@pytest.fixture
def server(tmp_path: Path):
    labels = tmp_path / "labels.json"
    labels.write_text(json.dumps(INSTANCES))
    srv = Server(labels, free_port(), tmp_path)
    srv.start()
    yield srv
    srv.stop()


def _frame() -> tuple[np.ndarray, dict[str, np.ndarray]]:
    ids = np.zeros((360, 640), dtype=np.int32)
    for k in range(1, 6):
        ids[100:250, (k - 1) * 120 : (k - 1) * 120 + 100] = k
    rgb = np.random.default_rng(0).integers(0, 256, (360, 640, 3), dtype=np.uint8)
    return rgb, {"instance_id": ids, "depth_m": np.full((360, 640), 2.0, dtype=np.float32)}


def test_synonyms_hit_the_right_category(shared: Shared) -> None:
    """couch -> sofa, fridge -> refrigerator, tv and television -> tv, red chair -> the red one, over loopback."""
    rgb, meta = _frame()
    with DetectorClient(f"tcp://127.0.0.1:{shared.server.port}", timeout_ms=5000, retries=0) as client:
        for frame_id, (prompt, want) in enumerate(
            [("couch", 1), ("fridge", 4), ("tv", 5), ("television", 5), ("red chair", 2)]
        ):
            dets = client.detect(prompt, frame_id, rgb, meta)
            assert dets, prompt
            assert dets[0].instance_id == want, prompt
            assert np.array_equal(dets[0].mask, meta["instance_id"] == want)
        assert client.stats.timeouts == 0 and client.stats.errors == 0


def test_corrupt_image_gets_error_reply_and_server_keeps_serving(shared: Shared) -> None:
    """Garbage image bytes and an unknown version each get an error reply; the next good request is answered."""
    rgb, meta = _frame()
    frames = encode_request(DetectRequest("chair", 1, rgb, meta, req_id=1), "jpeg")
    ctx = zmq.Context()
    sock = ctx.socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVTIMEO, 20000)
    sock.connect(f"tcp://127.0.0.1:{shared.server.port}")
    try:
        sock.send_multipart([frames[0], b"\xff\xd8\xff corrupt", *frames[2:]])
        bad = decode_reply(sock.recv_multipart())
        assert bad.error is not None and "decoded" in bad.error and bad.req_id == 1
        head = json.loads(frames[0])
        sock.send_multipart([json.dumps({**head, "v": 7}).encode(), *frames[1:]])
        assert "version" in (decode_reply(sock.recv_multipart()).error or "")
        sock.send_multipart(frames)
        good = decode_reply(sock.recv_multipart())
        assert good.error is None and {d.instance_id for d in good.detections} == {2, 3}
    finally:
        sock.close()
        ctx.term()
    assert shared.server.proc is not None and shared.server.proc.poll() is None


def test_killed_server_gives_no_detection_then_recovers(server: Server) -> None:
    """After SIGKILL a query gets None at its deadline (never hangs); once restarted, the same client
    detects again.

    The reply times here are not the test's to control, so no outcome depends on one: the queries
    to a live server have a 60 s deadline (whenever the answer comes, it is used), and the query
    to the dead server gets no reply at all, whatever its deadline (0.3 s). Only the bound on that
    query's wait is a time check, with a 10 s margin: it proves the call ends instead of blocking.
    """
    rgb, meta = _frame()
    live_ms, dead_ms = 60000, 300
    with DetectorClient(f"tcp://127.0.0.1:{server.port}", live_ms, retries=1) as client:
        first = client.detect("sofa", 1, rgb, meta)
        assert first and first[0].instance_id == 1
        server.kill()
        client.timeout_ms = dead_ms
        t0 = time.monotonic()
        assert client.detect("sofa", 2, rgb, meta) is None
        elapsed_s = time.monotonic() - t0
        # the drop may be seen before the query (nothing re-sent) or during it (one re-send that the
        # dead server cannot answer either): one timeout in both cases
        assert client.stats.timeouts == 1 and client.last_error == "timeout"
        assert client.stats.requests - 1 in (1, 2)
        assert elapsed_s < dead_ms / 1000.0 + 10.0
        client.timeout_ms = live_ms
        server.start()
        got = None
        for frame_id in range(3, 6):  # a query sent while the new server still binds waits for it
            got = client.detect("sofa", frame_id, rgb, meta)
            if got is not None:
                break
        assert got and got[0].instance_id == 1


class _WithMeta:
    """The companion's frame adapter, reduced: each query carries the frame's instance ids and depth."""

    def __init__(self, client: DetectorClient, meta: dict[str, np.ndarray]) -> None:
        self.client = client
        self.meta = meta

    def bind(self, prompt: str, frame_id: int, rgb: np.ndarray):  # noqa: ANN201 - a job
        return lambda: self.client.detect(prompt, frame_id, rgb, self.meta)

    def close(self) -> None:
        self.client.close()


def _predicted(latency_s: float, timeout_ms: float, dt_s: float) -> bool:
    """Whether the eval's model (sitl.eval.faults.DelayedFrameDetector) says a lone query is answered."""
    from sitl.eval.faults import DelayedFrameDetector

    class One:
        def detect(self, prompt, instance_id, depth_m):  # noqa: ANN001, ANN202
            return ["hit"]

    model = DelayedFrameDetector(One(), latency_s, dt_s, timeout_ms)
    ids, depth = np.zeros((2, 2), np.int32), np.zeros((2, 2), np.float32)
    model.put(0, ids, depth)
    model.submit("sofa", 0)
    for tick in range(1, 1000):
        model.put(tick, ids, depth)
        got = model.collect()
        if got:
            assert [fid for fid, _ in got] == [0]
            return got[0][1] is not None
    raise AssertionError("the model never answered")


LATENCIES_S = (0.0, 0.3, 1.6)  # within the shipped 1 s deadline (0.3 s was lost by the old client), past it


@pytest.fixture(scope="module")
def slow_servers(tmp_path_factory: pytest.TempPathFactory):
    """One detector server per latency of LATENCIES_S (its own sitl.yaml ``detector.latency_ms``),
    started together."""
    tmp = tmp_path_factory.mktemp("latency")
    labels = tmp / "labels.json"
    labels.write_text(json.dumps(INSTANCES))
    servers = {}
    for latency_s in LATENCIES_S:
        cfg = tmp / f"sitl-{latency_s}.yaml"
        cfg.write_text(f"detector:\n  latency_ms: {latency_s * 1000.0}\n")
        servers[latency_s] = Server(labels, free_port(), tmp, "--config", str(cfg))
    starts = [threading.Thread(target=s.start) for s in servers.values()]
    for t in starts:
        t.start()
    for t in starts:
        t.join()
    yield servers
    for srv in servers.values():
        srv.stop()


@pytest.mark.parametrize("latency_s", LATENCIES_S)
def test_eval_latency_model_predicts_the_shipped_client(slow_servers, latency_s: float) -> None:
    """The real server with an added latency, asked through what the companion ships (its config's
    perception settings, the DetectorClient and the BackgroundDetector worker), answers or times out
    each query exactly as the eval's detector-latency model predicts for that latency.

    The server is warmed first (a 60 s-deadline query loads the prompt), and the frame is tiny, so
    its own work is a few ms beside the latency; the latencies sit far from the 1 s deadline
    (0.7 s under it, 0.6 s over): an answered case would need the loaded machine to add 0.7 s, and
    a timed-out case cannot be answered however fast the machine is.
    """
    from companion.config import CompanionConfig, load_config
    from companion.perception.background import BackgroundDetector

    srv = slow_servers[latency_s]
    endpoint = f"tcp://127.0.0.1:{srv.port}"
    shipped = load_config(ROOT / "configs" / "companion.yaml", CompanionConfig)
    perception = shipped.perception.model_copy(update={"endpoint": endpoint})
    ids = np.zeros((24, 32), dtype=np.int32)
    ids[4:20, 4:28] = 1
    rgb = np.zeros((24, 32, 3), dtype=np.uint8)
    meta = {"instance_id": ids, "depth_m": np.full((24, 32), 2.0, dtype=np.float32)}
    with DetectorClient(endpoint, timeout_ms=60000, retries=0) as warm:
        assert warm.detect("sofa", 0, rgb, meta) is not None
    want = _predicted(latency_s, perception.timeout_ms, shipped.timing.dt_s)
    assert want == (latency_s < 1.0)
    client = DetectorClient.from_config(perception)
    worker = BackgroundDetector(_WithMeta(client, meta), join_timeout_s=10.0)
    outcomes = []
    try:
        for frame_id in range(1, 4):  # one at a time, as the Agent's queries every 0.75 s are
            worker.submit("sofa", frame_id, rgb)
            end = time.monotonic() + 60.0
            got: list = []
            while not got and time.monotonic() < end:
                time.sleep(0.02)
                got = worker.collect()
            assert [fid for fid, _ in got] == [frame_id]
            outcomes.append(got[0][1] is not None)
            if got[0][1] is not None:
                assert got[0][1][0].instance_id == 1
    finally:
        worker.close()
    assert outcomes == [want] * 3
    assert client.stats.timeouts == (0 if want else 3) and client.stats.requests == 3


def test_ground_truth_from_the_sitl_camera_stream(shared: Shared) -> None:
    """With --camera the server keys frames by (vehicle, frame id) from a camera PUB; requests carry no arrays.

    The test process plays the SITL: it publishes vehicle 2's frame 7 with camera_codec until the
    detector has it; a client with meta vehicle_id = 2 then gets the sofa for 'couch' on frame 7,
    and an error (None, counted) for a frame that was never published.
    """
    from companion.core.types import Pose
    from companion.link.camera_codec import CameraMessage, encode_frame

    rgb, meta = _frame()
    msg = CameraMessage(
        2, 7, 1.0, time.time(), Pose(0.0, 0.0, 1.3), rgb, meta["depth_m"], meta["instance_id"]
    )
    stop = threading.Event()

    def publish() -> None:
        while not stop.is_set():
            shared.pub.send_multipart(encode_frame(msg, compress=True))
            stop.wait(0.05)

    feeder = threading.Thread(target=publish, daemon=True)
    feeder.start()
    try:
        endpoint = f"tcp://127.0.0.1:{shared.server.port}"
        with DetectorClient(endpoint, 5000, 0, default_meta={"vehicle_id": 2}) as client:
            dets = None
            for _ in range(40):  # until the SUB has joined and received the frame
                dets = client.detect("couch", 7, rgb)
                if dets is not None:
                    break
            assert dets and dets[0].instance_id == 1
            assert np.array_equal(dets[0].mask, meta["instance_id"] == 1)
            errors = client.stats.errors
            assert client.detect("couch", 999, rgb) is None
            assert client.stats.errors == errors + 1 and "frame 999" in (client.last_error or "")
    finally:
        stop.set()
        feeder.join(timeout=5)


# ----------------------------------------------------------------------------- stored-frame requests
# (keyframe memory, issue 16): the server runs the SITL backend on the built-in default house; a
# request about a stored frame carries its pose and capture time instead of a stream frame's ground
# truth, and the server answers it by rendering the instance ids again at that pose. A malformed
# stored-frame header gets the protocol's error reply and the server keeps serving.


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

"""Small parts of the companion app: mission config (ports, overrides, strictness), the camera
stream subscriber (newest frame, bad messages dropped and counted), the detector meta adapter and
the companion CLI's input checks."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
import zmq

from companion.app_cli import default_camera_url, default_mavlink_url
from companion.config import ConfigError, load_config
from companion.core.types import Pose
from companion.link.camera import CameraFrame, FrameMetaDetector, ZmqCameraSource
from companion.link.camera_codec import CameraMessage, decode_frame, encode_frame
from companion.mission_config import MissionConfig, load_mission
from tests.conftest import child_env, free_port


def test_mission_urls_follow_autopilot_conventions() -> None:
    """Vehicle i = autopilot instance i-1: ArduPilot TCP 5760 + 10 (i-1), PX4 UDP 14540 + (i-1)."""
    m = MissionConfig()
    assert m.mavlink_url(1) == "tcp:127.0.0.1:5760" and m.mavlink_url(2) == "tcp:127.0.0.1:5770"
    assert MissionConfig(flavor="px4").mavlink_url(2) == "udpin:127.0.0.1:14541"
    assert m.camera_url(2) == "tcp://127.0.0.1:6002" == default_camera_url(2)
    assert default_mavlink_url("ardupilot", 2) == m.mavlink_url(2)
    assert default_mavlink_url("px4", 1) == "udpin:127.0.0.1:14540"
    o = MissionConfig(drones=[{"id": 2, "mavlink": "/dev/ttyACM0", "offset_enu_m": [1, 2, 0]}])
    assert o.mavlink_url(2) == "/dev/ttyACM0" and o.drone(2).offset_enu_m == (1.0, 2.0, 0.0)


def test_shipped_mission_loads_and_bad_keys_fail(tmp_path) -> None:
    """configs/mission.yaml is valid (paths resolved); an unknown key or a drone id > n_drones is one line."""
    m = load_mission("configs/mission.yaml")
    assert m.n_drones == 2 and m.companion_config and m.companion_config.endswith("configs/companion.yaml")
    bad = tmp_path / "m.yaml"
    bad.write_text("n_drones: 1\ndrones: [{id: 2}]\n")
    with pytest.raises(ConfigError, match="n_drones"):
        load_config(bad, MissionConfig)


def _msg(i: int) -> CameraMessage:
    return CameraMessage(
        vehicle_id=1, frame_id=i, time_s=0.25 * i, wall_time_s=0.0, pose=Pose(1.0, 2.0, 1.3, 0.5),
        rgb=np.full((6, 8, 3), i, np.uint8), depth_m=np.ones((6, 8), np.float32),
        instance_id=np.zeros((6, 8), np.int32),
    )  # fmt: skip


def _decode(parts: list[bytes]) -> CameraFrame:
    m = decode_frame(parts)
    return CameraFrame(m.rgb, m.depth_m, m.frame_id, m.time_s, m.pose, {"instance_id": m.instance_id})


def test_camera_source_newest_frame_and_bad_dropped() -> None:
    """Queued frames collapse to the newest; a garbage message is dropped and counted; none -> None."""
    ctx = zmq.Context()
    port = free_port()
    pub = ctx.socket(zmq.PUB)
    pub.bind(f"tcp://127.0.0.1:{port}")
    src = ZmqCameraSource(f"tcp://127.0.0.1:{port}", _decode, context=ctx)
    try:
        time.sleep(0.3)  # slow joiner
        pub.send_multipart([b"cam", b"not json"])
        for i in (1, 2, 3):
            pub.send_multipart(encode_frame(_msg(i)))
        time.sleep(0.2)
        frame = src.latest(timeout_s=1.0)
        assert frame is not None and frame.frame_id == 3 and frame.pose == Pose(1.0, 2.0, 1.3, 0.5)
        assert src.dropped == 1
        assert src.latest(timeout_s=0.1) is None  # the same frame is not handed out twice
    finally:
        src.close()
        pub.close(linger=0)
        ctx.term()


def test_flush_drops_the_frames_queued_while_nobody_read() -> None:
    """A SUB socket nobody reads keeps the oldest frames (its high-water mark drops the newer ones):
    flush() drops them, and the next latest() is a frame sent after the flush."""
    ctx = zmq.Context()
    port = free_port()
    pub = ctx.socket(zmq.PUB)
    pub.bind(f"tcp://127.0.0.1:{port}")
    src = ZmqCameraSource(f"tcp://127.0.0.1:{port}", _decode, context=ctx, high_water_mark=2)
    try:
        time.sleep(0.3)  # slow joiner
        for i in range(1, 30):  # 29 frames while nobody reads: the queue keeps the first ones
            pub.send_multipart(encode_frame(_msg(i)))
        time.sleep(0.3)
        assert src.flush() >= 1
        assert src.latest(timeout_s=0.1) is None
        pub.send_multipart(encode_frame(_msg(100)))
        frame = src.latest(timeout_s=1.0)
        assert frame is not None and frame.frame_id == 100
    finally:
        src.close()
        pub.close(linger=0)
        ctx.term()


def test_frame_meta_detector_forwards_instance_ids() -> None:
    """The attached frame's instance ids (and depth) go to the client as camera_meta."""
    seen = {}

    class Client:
        def detect(self, prompt, frame_id, rgb, camera_meta=None):
            seen.update(prompt=prompt, frame_id=frame_id, meta=camera_meta)
            return []

    det = FrameMetaDetector(Client())
    frame = _decode(encode_frame(_msg(5)))
    det.attach(frame)
    assert det.detect("chair", 17, frame.rgb) == []
    assert seen["frame_id"] == 17 and set(seen["meta"]) == {"instance_id", "depth_m"}
    det.detect("chair", 18, np.zeros((3, 3, 3), np.uint8))
    assert seen["meta"] is None


def test_companion_cli_bad_input_is_one_line() -> None:
    """goalswarm companion with a bad --id exits 2 with one line (run as the console script runs it:
    ``python -m companion.cli`` makes a second CliError class in __main__, see docs/notes/mavlink.md)."""
    argv = [sys.executable, "-c", "import sys; from companion.cli import main; sys.exit(main(sys.argv[1:]))"]
    proc = subprocess.run(
        [*argv, "companion", "--id", "0"], env=child_env(), capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and "--id" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_gcs_tap_forwards_and_keeps_gcs_commands() -> None:
    """GcsTap: the agent gets every message (also those the app polled while paused), the app gets
    the GcsCommands, and other bus methods (peers(), ...) pass through."""
    from companion.app_bus import GcsTap
    from companion.link.messages import GcsCommand, Heartbeat

    class Bus:
        def __init__(self) -> None:
            self.inbox: list = []

        def send(self, msg) -> None:
            pass

        def receive(self) -> list:
            out, self.inbox = self.inbox, []
            return out

        def peers(self) -> dict:
            return {2: "info"}

    bus = Bus()
    tap = GcsTap(bus)
    hb = Heartbeat(x_m=0, y_m=0, z_m=0, yaw_rad=0)
    bus.inbox = [hb, GcsCommand(command="abort")]
    assert [c.command for c in tap.take_gcs()] == ["abort"]  # agent did not poll: tap polls itself
    assert tap.receive()[0] is hb  # ...and keeps the messages for the agent
    bus.inbox = [GcsCommand(command="set_prompt", prompt="sofa")]
    assert len(tap.receive()) == 1 and [c.prompt for c in tap.take_gcs()] == ["sofa"]
    assert tap.peers() == {2: "info"} and tap.received["GcsCommand"] == 2

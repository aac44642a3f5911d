"""Camera streams of ``goalswarm sitl`` over ZMQ: frames with pose/ids that match MAVLink, and camera-only mode."""

from __future__ import annotations

import math
import re
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import zmq
from mav_helpers import M, command, connect, wait_for
from sitl_proc import sitl_process

from companion.link.camera_codec import CameraMessage, decode_frame
from tests.conftest import child_env, free_port, goalswarm_argv, stop_process


def _noise_free_config(directory: Path) -> Path:
    """A SITL config whose detector emulation has no noise (deterministic answers)."""
    path = directory / "sitl.yaml"
    path.write_text("detector:\n  enabled: false\n")
    return path


def _subscriber(port: int) -> zmq.Socket:
    s = zmq.Context.instance().socket(zmq.SUB)
    s.setsockopt(zmq.SUBSCRIBE, b"cam")
    s.setsockopt(zmq.RCVTIMEO, 15000)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(f"tcp://127.0.0.1:{port}")
    return s


def _frame(sub: zmq.Socket) -> CameraMessage:
    return decode_frame(sub.recv_multipart())


@pytest.mark.slow
def test_camera_stream_matches_mavlink_pose() -> None:
    """Frames arrive with increasing ids, the right vehicle id, images of the camera's size and the MAVLink pose; the gimbal command tilts them."""
    mav_port, cam_port = free_port(), free_port()
    with sitl_process(
        "--scene",
        "3",
        "--base-port",
        str(mav_port),
        "--gcs-port",
        "0",
        "--camera-base-port",
        str(cam_port - 1),
        "--camera-rate",
        "4",
    ) as proc:
        sub = _subscriber(cam_port)
        conn = connect("ardupilot", mav_port)
        f1, f2 = _frame(sub), _frame(sub)
        assert f1.vehicle_id == 1 and f2.frame_id > f1.frame_id and f2.time_s >= f1.time_s
        assert (
            f1.rgb.shape == (360, 640, 3)
            and f1.depth_m.shape == (360, 640)
            and f1.instance_id.dtype == np.int32
        )
        assert np.count_nonzero(f1.depth_m) > 0 and f1.depth_m.max() <= 5.0
        lp = wait_for(conn, lambda m: True, 5, "position", ["LOCAL_POSITION_NED"])
        # LOCAL_NED x north = ENU y, y east = ENU x, z down = -ENU z
        assert (f2.pose.x_m, f2.pose.y_m, f2.pose.z_m) == pytest.approx((lp.y, lp.x, -lp.z), abs=0.01)
        assert (
            command(
                conn, 1, M.MAV_CMD_DO_MOUNT_CONTROL, -30.0, 0, 0, 0, 0, 0, M.MAV_MOUNT_MODE_MAVLINK_TARGETING
            )
            == 0
        )
        deadline = time.monotonic() + 10
        pitch = 0.0
        while time.monotonic() < deadline and abs(pitch - math.radians(-30)) > 1e-3:
            pitch = _frame(sub).pose.cam_pitch_rad
        assert pitch == pytest.approx(math.radians(-30), abs=1e-3)
        sub.close()
        conn.close()
    # the stop line reports each vehicle's contacts and least clearance to the scene (issue 17)
    assert re.search(
        r"contacts per vehicle \[0\], least clearance per vehicle \[(\d+\.\d\d|-)\] m", proc.exit_stderr
    ), proc.exit_stderr


@pytest.mark.slow
def test_camera_only_follows_external_autopilot() -> None:
    """``--camera-only`` renders for the pose another autopilot reports: the frames climb when it takes off."""
    ext_port, cam_port = free_port(), free_port()
    with sitl_process("--base-port", str(ext_port), "--gcs-port", "0", "--speedup", "2"):
        autopilot_url = f"tcp:127.0.0.1:{ext_port}"
        cam_args = [
            "--camera-only",
            "--autopilot",
            autopilot_url,
            "--scene",
            "3",
            "--camera-base-port",
            str(cam_port - 1),
            "--camera-rate",
            "5",
        ]
        with sitl_process(*cam_args):
            sub = _subscriber(cam_port)
            z0 = _frame(sub).pose.z_m
            conn = connect("ardupilot", ext_port)
            wait_for(
                conn,
                lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
                10,
                "armable",
                ["SYS_STATUS"],
            )
            assert command(conn, 1, M.MAV_CMD_DO_SET_MODE, 1, 4) == 0
            assert command(conn, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert command(conn, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.2) == 0
            deadline = time.monotonic() + 15
            z = z0
            while time.monotonic() < deadline and z < z0 + 1.1:
                z = _frame(sub).pose.z_m
            assert z > z0 + 1.1, (z0, z)
            # the gimbal: camera-only asks for the mount's attitude (EXTRA3 / MOUNT_STATUS) and
            # renders the pitch the autopilot reports
            assert command(conn, 1, M.MAV_CMD_DO_MOUNT_CONTROL, -30, 0, 0, 0, 0, 0, 2) == 0
            deadline = time.monotonic() + 15
            pitch = 0.0
            while time.monotonic() < deadline and abs(pitch + 30.0) > 1.0:
                pitch = math.degrees(_frame(sub).pose.cam_pitch_rad)
            assert abs(pitch + 30.0) <= 1.0, pitch
            sub.close()
            conn.close()


@pytest.mark.slow
def test_sitl_serves_its_own_detector(tmp_path: Path) -> None:
    """``--detector-bind``: a request naming a streamed frame (vehicle id + frame id) finds the instance in view."""
    from companion.perception.client import DetectorClient
    from sitl.scene.generate import generate_house

    mav_port, cam_port, det_port = free_port(), free_port(), free_port()
    args = [
        "--scene",
        "3",
        "--base-port",
        str(mav_port),
        "--gcs-port",
        "0",
        "--camera-base-port",
        str(cam_port - 1),
    ]
    args += ["--detector-bind", f"tcp://127.0.0.1:{det_port}", "--config", str(_noise_free_config(tmp_path))]
    with sitl_process(*args, ready_timeout_s=90):
        sub = _subscriber(cam_port)
        frame = _frame(sub)
        ids, counts = np.unique(frame.instance_id[frame.instance_id > 0], return_counts=True)
        assert ids.size, "nothing but structure in view"
        biggest = int(ids[np.argmax(counts)])
        category = generate_house(3).instance(biggest).category
        client = DetectorClient(
            f"tcp://127.0.0.1:{det_port}", timeout_ms=20000, retries=1, default_meta={"vehicle_id": 1}
        )
        try:
            dets = client.detect(category, frame.frame_id, frame.rgb)
        finally:
            client.close()
        assert dets is not None and dets, f"no {category} found in frame {frame.frame_id}"
        best = max(dets, key=lambda d: d.score)
        assert np.count_nonzero(best.mask & (frame.instance_id == biggest)) > 0
        sub.close()


@pytest.mark.slow
def test_camera_only_started_before_its_autopilot_waits_for_it() -> None:
    """README order with ArduCopter: camera-only may start before the autopilot's port is open
    (ArduCopter opens 5762 only after a client is on 5760); it retries instead of exiting."""
    ext_port, cam_port = free_port(), free_port()
    cam_args = [
        "--camera-only", "--autopilot", f"tcp:127.0.0.1:{ext_port}", "--scene", "3",
        "--camera-base-port", str(cam_port - 1), "--camera-rate", "5",
    ]  # fmt: skip
    proc = subprocess.Popen(
        goalswarm_argv("sitl", *cam_args), env=child_env(), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        time.sleep(5.0)  # longer than pymavlink's own connect retries
        assert proc.poll() is None, proc.stderr.read()[-500:] if proc.stderr else ""
        with sitl_process("--base-port", str(ext_port), "--gcs-port", "0"):
            assert proc.stdout is not None
            deadline = time.monotonic() + 60
            lines = []
            while time.monotonic() < deadline:
                line = proc.stdout.readline()
                lines.append(line)
                if line.strip() == "ready" or (not line and proc.poll() is not None):
                    break
            assert lines and lines[-1].strip() == "ready", lines
            sub = _subscriber(cam_port)
            assert _frame(sub).pose is not None
            sub.close()
    finally:
        stop_process(proc)
        for s in (proc.stdout, proc.stderr):
            if s is not None:
                s.close()

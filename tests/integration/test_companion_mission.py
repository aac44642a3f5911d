"""The companion app against the real ``goalswarm sitl`` (with a scene and camera stream):

- ``test_app_flies_sitl_with_camera``: CompanionApp with a scripted agent receives the SITL's
  rendered RGB-D frames over ZMQ (camera_codec), the frame pose agrees with the autopilot's,
  the frames' instance ids reach the detector as camera_meta, STOP lands and the logs are written.
- ``test_two_drone_mission_finds_target`` (issue 8 must-show): ``goalswarm launch`` with 2 drones
  over MAVLink in the built-in house; a drone STOPs next to a chair (1 m, 1.75 m from a held view), map deltas crossed the
  real swarm bus, launch exits 0. Needs the Agent (companion/agent.py, from main): skipped with
  that reason where it is missing.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.app import AppSettings, CompanionApp
from companion.app_cli import _camera_decoder
from companion.config import CompanionConfig
from companion.link.camera import FrameMetaDetector, ZmqCameraSource
from companion.link.mavlink import AutopilotLink
from companion.missionlog import MissionLog
from tests.conftest import child_env, free_port, goalswarm_argv
from tests.integration.companion_helpers import LINK, _wait_ready
from tests.unit.app_doubles import AgentDouble, Cmd, Obs

ROOT = Path(__file__).resolve().parents[2]


class TurningAgent(AgentDouble):
    """Turns in place for ``n`` ticks, querying the detector each tick, then STOPs."""

    def __init__(self, detector: FrameMetaDetector, n: int) -> None:
        self.detector, self.n = detector, n
        self.obs: list[Obs] = []

    def set_goal(self, prompt: str) -> None:
        self.prompt = prompt

    def step(self, obs: Obs) -> Cmd:
        from companion.core.types import VelocityCommand

        self.obs.append(obs)
        self.detector.detect(self.prompt, self.detector._frame.frame_id, obs.rgb)  # type: ignore[union-attr]
        if obs.tick >= self.n:
            return Cmd(VelocityCommand(stop=True), stop=True, phase="stop")
        return Cmd(VelocityCommand(yaw_rate_rad_s=0.8))

    def snapshot(self) -> dict:
        return {"ticks": len(self.obs)}


class RecordingClient:
    def __init__(self) -> None:
        self.metas: list[dict] = []

    def detect(self, prompt, frame_id, rgb, camera_meta=None):
        self.metas.append(camera_meta or {})
        return []


@pytest.mark.slow
def test_app_flies_sitl_with_camera(tmp_path: Path) -> None:
    """Frames from the SITL stream reach the agent with poses matching the autopilot; STOP lands."""
    base, cam_base = free_port(), free_port()
    argv = goalswarm_argv(
        "sitl", "--vehicles", "1", "--scene", "7", "--flavor", "ardupilot", "--base-port", str(base + 10),
        "--gcs-port", "0", "--camera-base-port", str(cam_base - 1), "--speedup", "1",
    )  # fmt: skip
    proc = subprocess.Popen(
        argv, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    link = AutopilotLink(f"tcp:127.0.0.1:{base + 10}", LINK, 10.0, source_system=201)
    camera = ZmqCameraSource(f"tcp://127.0.0.1:{cam_base}", _camera_decoder())
    try:
        _wait_ready(proc)
        link.connect()
        client = RecordingClient()
        detector = FrameMetaDetector(client)
        agent = TurningAgent(detector, n=8)
        settings = AppSettings(drone_id=1, goal="chair", max_ticks=50, reconnect_timeout_s=5.0)
        app = CompanionApp(
            CompanionConfig(), settings, link, camera, agent, Obs, MissionLog(tmp_path, 1), None, detector
        )
        out = app.run()
        assert out.goal_found and out.landed, out
        assert len(agent.obs) == 9
        for ob in agent.obs[2:]:
            assert ob.rgb.shape == (360, 640, 3) and ob.depth_m.shape == (360, 640)
            assert float(np.count_nonzero(ob.depth_m)) > 0
        st_pose = agent.obs[-1].pose
        assert abs(st_pose.z_m - 1.31) < 0.4
        assert all("instance_id" in m and m["instance_id"].shape == (360, 640) for m in client.metas)
        yaws = [o.pose.yaw_rad for o in agent.obs]
        assert (
            max(abs(math.remainder(b - a, 2 * math.pi)) for a, b in zip(yaws, yaws[1:], strict=False)) > 0.05
        )
        assert (tmp_path / "drone1_summary.json").exists()
    finally:
        camera.close()
        link.close()
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.slow
# ArduPilot only in the suite (about 2 min here); the same mission over PX4 ("px4" here, speed-up 1)
# passed by hand in 136 s - PX4 flight itself is in test_companion_link.py for both flavours.
@pytest.mark.parametrize("flavor", ["ardupilot"])
def test_two_drone_mission_finds_target(tmp_path: Path, flavor: str) -> None:
    """2 drones over MAVLink find a chair in the built-in house and STOP next to it (within 1 m, or
    1.75 m from a held view); map deltas crossed the real swarm bus; launch prints the summary and
    exits 0."""
    from sitl.scene.generate import default_house

    mission = yaml.safe_load((ROOT / "configs" / "mission.yaml").read_text())
    mission.update(
        flavor=flavor,
        # PX4's offboard-loss failsafe (COM_OF_LOSS_T, sim seconds) fires when the loaded SITL stalls
        # for half of it at speed-up 2 on this 2-core machine; real time leaves the full second
        speedup=2.0 if flavor == "ardupilot" else 1.0,
        run_dir=str(tmp_path / "runs"),
        ardupilot_base_port=free_port() + 100,
        px4_base_port=free_port() + 100,
        px4_local_base_port=free_port() + 100,
        camera_base_port=free_port() + 100,
        detector_port=free_port(),
        gcs_udp_port=0,
        sitl_config=str(ROOT / "configs" / "sitl.yaml"),
        companion_config=str(ROOT / "configs" / "companion.yaml"),
    )
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(mission))
    # the swarm PUB ports of the drones come from companion.yaml (7000 + i): give this run its own
    comp = yaml.safe_load((ROOT / "configs" / "companion.yaml").read_text())
    comp["swarm"]["pub_base_port"] = free_port() + 200
    comp["swarm"]["gcs_endpoint"] = f"tcp://127.0.0.1:{free_port()}"
    (tmp_path / "companion.yaml").write_text(yaml.safe_dump(comp))
    mission["companion_config"] = str(tmp_path / "companion.yaml")
    path.write_text(yaml.safe_dump(mission))
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        goalswarm_argv("launch", str(path), "--run-dir", str(run_dir), "--timeout", "600"),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=700,
    )
    logs = "\n".join(
        f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted((run_dir / "logs").glob("*.log"))
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr + logs
    summary = json.loads((run_dir / "launch_summary.json").read_text())
    chairs = default_house().instances_of("chair")
    found = [d for d in summary["drones"] if d["goal_found"]]
    assert found, proc.stdout
    # the goal point is a viewpoint within planner.viewpoint_radius_m of the detected object and the
    # drone STOPs within planner.stop_cells map cells of it (DESIGN §4); or, where it already saw the
    # object from up to planner.hold_view_m, it STOPs there once the check saw the object's mask
    # within verify.held_range_m
    pc, mc, vc = comp["planner"], comp["map"], comp["verify"]
    bound_m = max(pc["viewpoint_radius_m"] + pc["stop_cells"] * mc["cell_m"], vc["held_range_m"])
    for d in found:
        x, y = d["final_pose"]["x_m"], d["final_pose"]["y_m"]
        dist = min(
            math.hypot(
                max(c.bbox_min[0] - x, 0, x - c.bbox_max[0]), max(c.bbox_min[1] - y, 0, y - c.bbox_max[1])
            )
            for c in chairs
        )
        assert dist <= bound_m, (d, dist)
    for d in summary["drones"]:
        assert d["extra"]["bus_received"].get("MapDelta", 0) > 0, d
    # each companion read the vehicle's braking (the SITL's WPNAV_ACCEL and PSC_JERK_XY) at connect
    texts = [p.read_text() for p in sorted((run_dir / "logs").glob("*.log"))]
    companions = [t for t in texts if "autopilot on" in t]
    assert len(companions) == 2, logs
    line = "braking from the autopilot (WPNAV_ACCEL, PSC_JERK_XY): 4.00 m/s^2, jerk 20.0 m/s^3"
    for t in companions:
        assert line in t, t[-2000:]
    print(proc.stdout, file=sys.stderr)

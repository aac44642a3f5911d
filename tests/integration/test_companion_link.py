"""The companion's MAVLink link against the real ``goalswarm sitl`` process, both flavours:
connect and detect the flavour, the per-flavour takeoff sequence, ENU velocity setpoints move the
vehicle, a ground station switching the mode away from GUIDED/OFFBOARD stops the commanding at once,
landing. Plus the same link against a real ArduPilot SITL and a real PX4 SITL (SIH) when installed."""

from __future__ import annotations

import math
import os
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as m2

from companion.core.types import VelocityCommand
from companion.link.braking import Braking, read_braking
from companion.link.mavlink import AutopilotLink
from companion.link.mavlink_flight import FlightController
from companion.link.mavlink_modes import ARDUCOPTER_MODES, PX4_MAIN_MODES, Flavor
from companion.mission_config import LinkConfig
from tests.conftest import child_env, free_port, goalswarm_argv, stop_process
from tests.integration.companion_helpers import (
    LINK,
    _wait_ready,
)


@pytest.fixture(params=[Flavor.ARDUPILOT, Flavor.PX4], ids=["ardupilot", "px4"])
def sitl(request) -> Iterator[tuple[Flavor, str, int]]:
    """A 1-vehicle SITL of the flavour on free ports: (flavour, companion URL, gcs UDP port)."""
    flavor = request.param
    udp = socket.SOCK_DGRAM
    gcs_port = free_port(udp)
    if flavor is Flavor.ARDUPILOT:
        base = free_port()
        url = f"tcp:127.0.0.1:{base + 10}"
        extra = ["--base-port", str(base + 10)]
    else:
        base = free_port(udp)
        url = f"udpin:127.0.0.1:{base}"
        extra = ["--base-port", str(base), "--px4-local-base", str(free_port(udp))]
    argv = goalswarm_argv(
        "sitl", "--vehicles", "1", "--scene", "none", "--flavor", flavor.value, "--gcs-port", str(gcs_port),
        "--camera-rate", "0", "--speedup", "2", *extra,
    )  # fmt: skip
    proc = subprocess.Popen(
        argv, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        _wait_ready(proc)
        yield flavor, url, gcs_port
    finally:
        stop_process(proc)


def _gcs_set_mode(gcs_port: int, flavor: Flavor, name: str) -> None:
    """Play the ground station: listen on the SITL's GCS port, send DO_SET_MODE from there."""
    gcs = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{gcs_port}", source_system=255, dialect="ardupilotmega"
    )
    try:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None, "no heartbeat on the GCS port"
        if flavor is Flavor.ARDUPILOT:
            params = (m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUCOPTER_MODES[name], 0)
        else:
            params = (m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODES[name], 0)
        for _ in range(3):
            gcs.mav.command_long_send(1, 1, m2.MAV_CMD_DO_SET_MODE, 0, *params, 0, 0, 0, 0)
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
            if ack is not None and ack.command == m2.MAV_CMD_DO_SET_MODE:
                break
    finally:
        gcs.close()


@pytest.mark.slow
def test_link_flies_the_sitl(sitl) -> None:
    """Flavour detected, takeoff to 1.3 m, +x ENU velocity moves the vehicle east, a GCS mode change
    stops the commanding at once (and GUIDED/OFFBOARD again resumes it), landing disarms."""
    flavor, url, gcs_port = sitl
    link = AutopilotLink(url, LINK, 20.0, source_system=201)
    try:
        assert link.connect() is flavor
        fc = FlightController(link)
        st = fc.takeoff(1.3)
        assert st.pose is not None and st.pose.z_m > 1.0 and st.armed
        x0 = st.pose.x_m
        assert link.set_velocity(VelocityCommand(vx_m_s=0.6))
        time.sleep(2.0)
        st = link.state()
        assert st.pose is not None and st.pose.x_m - x0 > 0.5 and abs(st.pose.y_m) < 0.3
        hold = "LOITER" if flavor is Flavor.ARDUPILOT else "POSCTL"
        _gcs_set_mode(gcs_port, flavor, hold)
        link.wait_until(lambda s: s.mode == hold, 5.0, hold)
        assert link.taken_over() and not link.commanding()
        sent = link.setpoints_sent
        assert not link.set_velocity(VelocityCommand(vx_m_s=0.6))
        time.sleep(0.5)
        if flavor is Flavor.ARDUPILOT:
            assert link.setpoints_sent == sent  # silence outside GUIDED
        # PX4 keeps a zero-velocity keep-alive so that OFFBOARD can be selected again
        back = "GUIDED" if flavor is Flavor.ARDUPILOT else "OFFBOARD"
        _gcs_set_mode(gcs_port, flavor, back)
        link.wait_until(lambda s: s.mode == back, 5.0, back)
        assert link.commanding()
        st = fc.land()
        assert st.landed or not st.armed
    finally:
        link.close()


@pytest.mark.slow
def test_link_reads_the_vehicles_braking_parameters(sitl) -> None:
    """PARAM_REQUEST_READ by name over the real link: ArduPilot answers WPNAV_ACCEL (400 cm/s^2, the
    vehicle model's limit) and PSC_JERK_XY, which become the braking model (4 m/s^2); a name the
    autopilot lacks is left out after the timeout; PX4's INT32 values are decoded from their bytes,
    and PX4 has no braking parameters to read."""
    flavor, url, _ = sitl
    link = AutopilotLink(url, LINK, 20.0, source_system=201)
    try:
        assert link.connect() is flavor
        if flavor is Flavor.ARDUPILOT:
            got = link.read_params(["WPNAV_ACCEL", "PSC_JERK_XY", "NO_SUCH_PARAM"], 2.0)
            assert got == {"WPNAV_ACCEL": 400.0, "PSC_JERK_XY": 20.0}
            assert read_braking(link, flavor, 2.0) == Braking(4.0, 20.0, "WPNAV_ACCEL, PSC_JERK_XY")
        else:
            assert link.read_params(["MAV_SYS_ID", "MPC_ACC_HOR"], 2.0) == {
                "MAV_SYS_ID": 1.0,
                "MPC_ACC_HOR": 4.0,
            }
            assert read_braking(link, flavor, 2.0) is None
    finally:
        link.close()


_ARDUCOPTER = os.environ.get("GOALSWARM_ARDUCOPTER") or shutil.which("arducopter")

# What sim_vehicle.py's copter defaults set that a bare ``arducopter`` needs: a frame (quad, plus),
# and a servo tilt gimbal on SERVO9 with its attitude in the EXTRA3 stream of the serial ports that
# camera-only uses, so the companion's DO_MOUNT_CONTROL has a mount to move (stock SITL has MNT1_TYPE
# 0: no mount). The companion's own port (SERIAL0) streams no EXTRA3: the link asks for the gimbal's
# attitude itself once the gimbal has accepted a command.
_ARDUCOPTER_DEFAULTS = """FRAME_CLASS 1
FRAME_TYPE 0
MNT1_TYPE 1
SERVO9_FUNCTION 7
SR1_EXTRA3 10
SR2_EXTRA3 10
INS_ACCOFFS_X 0.001
INS_ACCOFFS_Y 0.001
INS_ACCOFFS_Z 0.001
INS_ACCSCAL_X 1.001
INS_ACCSCAL_Y 1.001
INS_ACCSCAL_Z 1.001
INS_ACC2OFFS_X 0.001
INS_ACC2OFFS_Y 0.001
INS_ACC2OFFS_Z 0.001
INS_ACC2SCAL_X 1.001
INS_ACC2SCAL_Y 1.001
INS_ACC2SCAL_Z 1.001
"""
# the INS_ACC* lines: as ArduPilot's own SITL defaults (Tools/autotest/default_params/copter.parm),
# small accelerometer offsets so the INS counts as calibrated; without them ArduCopter 4.5.7 refuses
# to arm ("PreArm: 3D Accel calibration needed")


@pytest.mark.slow
@pytest.mark.skipif(
    _ARDUCOPTER is None,
    reason="no real ArduCopter SITL binary (set GOALSWARM_ARDUCOPTER or put arducopter on PATH)",
)
def test_real_ardupilot_sitl_camera_only(tmp_path) -> None:
    """A real ArduCopter SITL: the link takes off in GUIDED, the gimbal takes the companion's pitch
    and the link's state reports it, and ``goalswarm sitl --camera-only`` renders frames at the pose
    that ArduPilot reports (steps in docs/notes/mavlink.md)."""
    port = free_port()
    assert _ARDUCOPTER is not None
    defaults = tmp_path / "copter.parm"
    defaults.write_text(_ARDUCOPTER_DEFAULTS)
    ap = subprocess.Popen(
        [_ARDUCOPTER, "--model", "+", "--speedup", "1", "--defaults", str(defaults), "-I0", "--base-port", str(port)],
        cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
    )  # fmt: skip
    procs = [ap]
    # ArduCopter opens its second and third TCP ports only once a client is on the first: connect the
    # companion's link first, then start camera-only on port + 2
    link = AutopilotLink(
        f"tcp:127.0.0.1:{port}", LinkConfig(connect_timeout_s=60, ready_timeout_s=120), 10.0, 1
    )
    source = None
    try:
        assert link.connect() is Flavor.ARDUPILOT
        # ArduCopter's own defaults (WPNAV_ACCEL 250 cm/s^2, PSC_JERK_XY 5 m/s^3) set the braking model
        assert read_braking(link, Flavor.ARDUPILOT, 10.0) == Braking(2.5, 5.0, "WPNAV_ACCEL, PSC_JERK_XY")
        source = _camera_only(f"tcp:127.0.0.1:{port + 2}", procs)
        st = FlightController(link).takeoff(1.5)
        assert st.pose is not None and st.pose.z_m > 1.2
        frame = source.latest(timeout_s=20.0)
        assert frame is not None and frame.depth_m.shape == (360, 640)
        pitch = math.radians(-30.0)
        deadline = time.monotonic() + 20.0
        while True:  # as the mission loop: the gimbal setpoint every tick (sent only when it changes)
            link.set_camera_pitch(pitch)
            pose = link.state().pose
            if pose is not None and abs(pose.cam_pitch_rad - pitch) < math.radians(3.0):
                break
            assert time.monotonic() < deadline, (
                f"the link's camera pitch stayed at {pose and pose.cam_pitch_rad}"
            )
            time.sleep(0.1)
        assert link.fixed_camera_pitch_rad is None
        FlightController(link).land()
    finally:
        if source is not None:
            source.close()
        link.close()
        for p in reversed(procs):
            stop_process(p)


def _camera_only(autopilot_url: str, procs: list[subprocess.Popen]):  # type: ignore[type-arg]
    """Start ``goalswarm sitl --camera-only`` on scene 7 against the autopilot at ``autopilot_url``
    (appended to ``procs``) and return a camera source on its stream."""
    from companion.link.camera import ZmqCameraSource
    from companion.link.camera_codec import decode_frame

    cam_port = free_port()
    procs.append(subprocess.Popen(
        goalswarm_argv(
            "sitl", "--camera-only", "--autopilot", autopilot_url, "--scene", "7",
            "--camera-base-port", str(cam_port - 1),
        ),
        env=child_env(), stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
    ))  # fmt: skip
    return ZmqCameraSource(f"tcp://127.0.0.1:{cam_port}", lambda parts: _frame(decode_frame(parts)))


def _frame(msg):  # CameraMessage -> CameraFrame
    from companion.link.camera import CameraFrame

    return CameraFrame(
        msg.rgb, msg.depth_m, msg.frame_id, msg.time_s, msg.pose, {"instance_id": msg.instance_id}
    )


def _px4_sitl() -> str | None:
    return os.environ.get("GOALSWARM_PX4_SITL") or shutil.which("px4")


_PX4 = _px4_sitl()


def _px4_instance() -> int:
    """A PX4 SITL instance number whose UDP ports are free here: instance i listens on 14580 + i
    (offboard/API link, sending to 14540 + i), 18570 + i (GCS link), 14280 + i, 13030 + i and
    19450 + i (payload, gimbal, SIH display links)."""
    for i in range(9, 0, -1):  # instance 0 (the default ports) is left to whoever flies by hand
        ports = (14540 + i, 14580 + i, 18570 + i, 14280 + i, 13030 + i, 19450 + i)
        try:
            for p in ports:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.bind(("127.0.0.1", p))
        except OSError:
            continue
        return i
    pytest.skip("no PX4 SITL instance with free UDP ports")


@pytest.mark.slow
@pytest.mark.skipif(
    _PX4 is None,
    reason="no PX4 SITL binary (set GOALSWARM_PX4_SITL to build/px4_sitl_*/bin/px4 or put px4 on PATH)",
)
def test_real_px4_sih_camera_only(tmp_path) -> None:
    """A real PX4 SITL with its built-in simulator (SIH, airframe 10040_sihsim_quadx): the link
    detects PX4, takes off in OFFBOARD, an east (ENU +x) velocity moves the vehicle east, a mode
    change is seen before the next 1 Hz heartbeat (CURRENT_MODE) and OFFBOARD resumes the
    commanding, the stock vehicle's lack of a gimbal means a fixed camera, ``goalswarm sitl
    --camera-only`` renders at the pose PX4 reports, and AUTO.LAND lands (docs/notes/real_autopilots.md)."""
    from sitl.scene.spec import load_scene_spec

    assert _PX4 is not None
    px4 = Path(_PX4).resolve()
    etc = px4.parent.parent / "etc"  # the build folder's ROMFS copy (build/px4_sitl_*/etc)
    assert etc.is_dir(), f"{etc}: no PX4 ROMFS next to the binary (expected build/px4_sitl_*/bin/px4)"
    i = _px4_instance()
    log = (tmp_path / "px4.log").open("w")
    ap = subprocess.Popen(
        [str(px4), "-d", str(etc), "-w", str(tmp_path / "px4"), "-i", str(i)],
        cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT,
        env={**os.environ, "PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim"},
    )  # fmt: skip
    procs = [ap]
    x0, y0 = load_scene_spec("7").start_xy  # camera-only puts PX4's local origin there, as --offset
    link = AutopilotLink(
        f"udpin:127.0.0.1:{14540 + i}",
        LinkConfig(connect_timeout_s=60, ready_timeout_s=120, offset_enu_m=(x0, y0, 0.0)),
        10.0,
        source_system=201,
        target_system=i + 1,  # PX4 SITL: MAV_SYS_ID = instance + 1
    )
    source = None
    try:
        assert link.connect() is Flavor.PX4
        # camera-only on PX4's GCS link: it answers whoever sends to its own port
        source = _camera_only(f"udpout:127.0.0.1:{18570 + i}", procs)
        fc = FlightController(link)
        st = fc.takeoff(1.5)
        assert st.pose is not None and st.pose.z_m > 1.2 and st.mode == "OFFBOARD" and st.armed
        xa, ya = st.pose.x_m, st.pose.y_m
        assert link.set_velocity(VelocityCommand(vx_m_s=0.6))
        # PX4 SIH reaches 0.4-0.5 m/s of it about a second later (once its takeoff ramp is over)
        st = link.wait_until(lambda s: s.pose is not None and s.pose.x_m - xa > 0.6, 8.0, "0.6 m east")
        assert link.hover()
        assert st.pose is not None and abs(st.pose.y_m - ya) < 0.4
        # the frame's pose is PX4's (camera-only: local origin at the start, at the airframe's
        # half height): the same place as the link's, within what the vehicle moves in a frame.
        # The camera stream queued frames while nobody read it (on the ground): skip those
        deadline = time.monotonic() + 10.0
        while True:
            frame = source.latest(timeout_s=2.0)
            pose = link.state().pose
            assert frame is not None and pose is not None and frame.depth_m.shape == (360, 640)
            if (
                math.hypot(frame.pose.x_m - pose.x_m, frame.pose.y_m - pose.y_m) < 0.3
                and abs(frame.pose.z_m - pose.z_m) < 0.3
                and abs(math.remainder(frame.pose.yaw_rad - pose.yaw_rad, math.tau)) < 0.2
            ):
                break
            assert time.monotonic() < deadline, f"frames at {frame.pose}, PX4 at {pose}"
        deadline = time.monotonic() + 15.0
        while link.fixed_camera_pitch_rad is None:  # SIH has no gimbal: the command goes unanswered
            link.set_camera_pitch(math.radians(-30.0))
            assert time.monotonic() < deadline, "the gimbal command was neither answered nor given up on"
            time.sleep(0.1)
        # a mode change away from OFFBOARD (as a failsafe or the pilot) stops the commanding at once
        t0 = time.monotonic()
        assert link.command_long(
            m2.MAV_CMD_DO_SET_MODE, (m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODES["AUTO"], 3)
        ) == 0  # fmt: skip
        link.wait_until(lambda s: s.mode == "AUTO.LOITER", 5.0, "AUTO.LOITER")
        assert link.taken_over() and not link.commanding()
        assert time.monotonic() - t0 < 0.8  # PX4's HEARTBEAT comes once a second
        fc.set_mode("OFFBOARD")  # PX4 accepts it: the keep-alive setpoints kept flowing
        assert link.commanding()
        st = fc.land()
        assert st.landed or not st.armed
    finally:
        if source is not None:
            source.close()
        link.close()
        for p in reversed(procs):
            stop_process(p)
        log.close()

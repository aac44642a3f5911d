"""Faults on the companion <-> autopilot path (issue 10), against the real ``goalswarm sitl``
(ArduPilot flavour, built-in house, speed-up 2) and the CompanionApp flying a scripted patrol over
MAVLink through a TCP relay in the test; an independent pymavlink observer on the SITL's
ground-station port records what the vehicle does. Two faults in one flight, asserted apart:

1. "Setpoint stream cut: the SITL vehicle holds within its timeout; the companion resumes when the
   link returns." The relay goes silent for 5 s (longer than ``link_lost_s``, so the companion sees
   the link lost and reopens it). ArduPilot's documented GUIDED behaviour: a velocity target is
   followed for GUID_TIMEOUT (3 s) after the last update, then the vehicle stops and holds position,
   still in GUIDED. Then the relay forwards again and the companion's setpoints move the vehicle.
2. "SITL restarted: the companion reconnects." ``goalswarm sitl`` is SIGKILLed mid-flight and
   started again on the same ports: the companion's log goes lost -> connected, it sees the
   autopilot's time since boot go back, does not re-arm a vehicle whose autopilot rebooted in the
   air (the pilot's call), ends the mission with ``autopilot_rebooted`` and does not crash.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as m2

from companion.app import AppSettings, CompanionApp, Outcome
from companion.app_cli import _camera_decoder
from companion.config import CompanionConfig
from companion.core.types import VelocityCommand
from companion.link.camera import ZmqCameraSource
from companion.link.mavlink import AutopilotLink
from companion.link.mavlink_modes import ARDUCOPTER_MODES, PX4_MAIN_MODES
from companion.mission_config import LinkConfig
from companion.missionlog import MissionLog
from sitl.autopilot.flavor import px4_custom_mode
from sitl.config import SitlConfig
from tests.conftest import child_env, goalswarm_argv
from tests.integration.fault_helpers import (
    LogTail,
    TcpRelay,
    Telemetry,
    UdpRelay,
    free_base,
    speed_m_s,
    wait_for,
)
from tests.unit.app_doubles import AgentDouble, Cmd, Obs

SPEEDUP = 2.0
CUT_S = 5.0  # wall seconds: past link_lost_s (3 s), so the companion loses and reopens the link
PX4_CUT_S = 2.0  # wall seconds at real time: twice COM_OF_LOSS_T (the companion keeps its link)
PATROL_M_S = 0.3  # along y, where the start room of the built-in house has 2.7 m either side
PATROL_HALF_M = 0.5
AP = SitlConfig().autopilot
VEH = SitlConfig().vehicle
LINK = LinkConfig()


class PatrolAgent(AgentDouble):
    """Flies north and south at PATROL_M_S between y0 -/+ PATROL_HALF_M (y0: where it started);
    STOPs once ``stop`` is set."""

    def __init__(self, stop: threading.Event) -> None:
        self.stop = stop
        self.y0: float | None = None
        self.dir = 1.0

    def set_goal(self, prompt: str) -> None:
        self.prompt = prompt

    def step(self, obs: Obs) -> Cmd:
        y = obs.pose.y_m
        if self.y0 is None:
            self.y0 = y
        if self.stop.is_set():
            return Cmd(VelocityCommand(stop=True), stop=True, phase="stop")
        if y > self.y0 + PATROL_HALF_M:
            self.dir = -1.0
        elif y < self.y0 - PATROL_HALF_M:
            self.dir = 1.0
        return Cmd(VelocityCommand(vy_m_s=self.dir * PATROL_M_S), phase="patrol")

    def snapshot(self) -> dict:
        return {"dir": self.dir}


def _sitl_argv(flavor: str, base: int, cam: int, gcs: int, speedup: float) -> list[str]:
    extra = ["--px4-local-base", str(free_base())] if flavor == "px4" else []
    return goalswarm_argv(
        "sitl", "--vehicles", "1", "--scene", "7", "--flavor", flavor, "--base-port", str(base),
        "--gcs-port", str(gcs), "--camera-base-port", str(cam - 1), "--speedup", str(speedup), *extra,
    )  # fmt: skip


def _start_sitl(argv: list[str]) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        argv, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.strip() == "ready":
            return proc
    raise AssertionError(f"goalswarm sitl exited with {proc.wait()} before 'ready'")


@pytest.fixture
def flight(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[dict]:
    """SITL + observer + relay + the app flying its patrol in a thread; torn down afterwards.

    ArduPilot: TCP relay, SITL at SPEEDUP. PX4: UDP relay, SITL in real time (PX4's 1 s
    COM_OF_LOSS_T would be half a second of wall time at speed-up 2: a stall of the loaded machine,
    not the fault, could trip it)."""
    flavor = getattr(request, "param", "ardupilot")
    speedup = SPEEDUP if flavor == "ardupilot" else 1.0
    cam, gcs = free_base(), free_base()
    relay: TcpRelay | UdpRelay
    if flavor == "ardupilot":
        base = free_base()
        relay = TcpRelay(base)
        url = f"tcp:127.0.0.1:{relay.port}"
    else:
        client = free_base()
        relay = UdpRelay(client)
        base, url = relay.port, f"udpin:127.0.0.1:{client}"
    argv = _sitl_argv(flavor, base, cam, gcs, speedup)
    obs = Telemetry(gcs)
    procs = [_start_sitl(argv)]
    link = AutopilotLink(url, LINK, 10.0 * speedup, source_system=201)
    camera = ZmqCameraSource(f"tcp://127.0.0.1:{cam}", _camera_decoder())
    stop = threading.Event()
    settings = AppSettings(drone_id=1, goal="chair", max_ticks=100_000, speedup=speedup)
    result: dict[str, Outcome | BaseException] = {}
    thread: threading.Thread | None = None
    try:
        link.connect()
        app = CompanionApp(
            CompanionConfig(), settings, link, camera, PatrolAgent(stop), Obs, MissionLog(tmp_path, 1)
        )

        def fly() -> None:
            try:
                result["out"] = app.run()
            except BaseException as err:  # reported by the test, not lost in the thread
                result["out"] = err

        thread = threading.Thread(target=fly, name="companion", daemon=True)
        thread.start()
        yield {"argv": argv, "procs": procs, "relay": relay, "obs": obs, "stop": stop, "thread": thread,
               "result": result, "log": LogTail(tmp_path / "drone1.jsonl"), "tmp": tmp_path,
               "gcs": gcs, "link": link}  # fmt: skip
    finally:
        stop.set()
        if thread is not None:
            thread.join(timeout=30)  # the app lands after the STOP
        link.close()
        camera.close()
        relay.close()
        obs.close()
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.wait(timeout=15)


def _moving(obs: Telemetry, since: float, min_m_s: float = 0.8 * PATROL_M_S) -> float | None:
    """Arrival time of the first position after ``since`` showing the patrol speed, else None."""
    return next((t for t, m in obs.positions(since) if speed_m_s(m) >= min_m_s), None)


@pytest.mark.slow
def test_setpoint_cut_then_sitl_restart(flight: dict) -> None:
    """Cut: the vehicle keeps its last velocity for GUID_TIMEOUT, then holds (speed < 5 cm/s,
    within 15 cm, GUIDED, armed) within GUID_TIMEOUT + its velocity lag + one telemetry period; the
    companion logs the link lost and, once the relay forwards again, reconnects and moves the
    vehicle again. Restart: lost -> connected, the reboot is seen, no re-arm, autopilot_rebooted."""
    obs, relay, log = flight["obs"], flight["relay"], flight["log"]
    report: dict[str, float] = {}
    # --- the patrol is under way, mid-leg
    wait_for(lambda: _moving(obs, time.monotonic() - 0.3), 60, "the patrol flying", log.poll)
    relay.cut()
    t_cut = time.monotonic()
    ts_cut = obs.positions(t_cut - 0.5, t_cut)[-1][1].time_boot_ms  # the vehicle's clock at the cut, ms
    time.sleep(CUT_S)  # the fault itself: the link stays silent this long
    relay.restore()
    t_back = time.monotonic()
    t_moving = wait_for(lambda: _moving(obs, t_back), 30, "the vehicle moving again", log.poll)
    report["resume_after_s"] = t_moving - t_back

    # 1. the vehicle under the cut (the vehicle's own clock, ms)
    cut = [(m.time_boot_ms, m) for t, m in obs.positions(t_cut, t_back)]
    coast = [m for ts, m in cut if ts <= ts_cut + (AP.guided_timeout_s - 0.5) * 1000]
    assert coast and all(speed_m_s(m) > 0.8 * PATROL_M_S for m in coast), "stopped before GUID_TIMEOUT"
    hold = next(ts for ts, m in cut if speed_m_s(m) < 0.05)
    report["hold_after_s"] = (hold - ts_cut) / 1000.0
    bound = AP.guided_timeout_s + 3 * VEH.tau_s + 1.0 / AP.telemetry_rate_hz
    assert report["hold_after_s"] <= bound, report
    held = [m for ts, m in cut if ts >= hold]
    assert max(abs(m.x - held[0].x) + abs(m.y - held[0].y) for m in held) < 0.15, "drifted in hold"
    assert all(speed_m_s(m) < 0.05 for m in held[-5:])
    hbs = [m for _, m in obs.heartbeats(t_cut, t_back)]
    assert hbs and all(m.custom_mode == ARDUCOPTER_MODES["GUIDED"] for m in hbs)
    assert all(m.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED for m in hbs)
    # the companion saw the link go and come back, and commands again
    log.poll()
    lost = [r for r in log.between(t_cut, t_back) if not r["connected"]]
    assert lost, "the companion never logged the link lost"
    report["companion_lost_after_s"] = lost[0]["clock_s"] - t_cut
    again = [r for r in log.after(t_back) if r["phase"] == "patrol" and r["connected"] and r["commanding"]]
    assert again and again[0]["reconnects"] >= 1, "the companion did not resume over a reopened link"
    report["companion_resumed_after_s"] = again[0]["clock_s"] - t_back

    # 2. SITL restarted mid-flight on the same ports
    procs = flight["procs"]
    procs[0].kill()
    procs[0].wait(timeout=10)
    t_kill = time.monotonic()
    procs.append(_start_sitl(flight["argv"]))
    t_ready = time.monotonic()
    flight["thread"].join(timeout=60)
    out = flight["result"].get("out")
    assert isinstance(out, Outcome), f"the companion crashed: {out!r}"
    assert out.reason == "autopilot_rebooted" and not out.error, out
    log.poll()
    recs = log.after(t_kill)
    down = [r for r in recs if not r["connected"]]
    # "connected" stays true for up to link_lost_s (3 s) after the last heartbeat of the killed SITL
    # (ticks then still go to the dead socket), and a restart quicker than that is seen as a reboot with
    # no "link lost" tick at all. The companion is back when it logs the reboot: seen only in a
    # heartbeat of the new SITL, over a new connection.
    seen = [r for r in recs if r["phase"] == "autopilot_rebooted"]
    assert seen, "the companion never logged the restarted SITL"
    up = seen[0]
    assert (
        up["connected"] and up["clock_s"] >= t_ready and not any(r["clock_s"] > up["clock_s"] for r in down)
    )
    assert up["reboots"] == 1 and up["reconnects"] > again[0]["reconnects"]
    report["link_lost_logged"] = float(bool(down))
    report["restart_ready_s"] = t_ready - t_kill
    report["reconnected_after_ready_s"] = up["clock_s"] - t_ready
    assert not any(r["phase"] == "patrol" for r in recs if r["clock_s"] >= up["clock_s"]), (
        "flew a rebooted vehicle"
    )
    time.sleep(1.0)  # the rebooted vehicle is left as it is: on the ground, disarmed
    hbs = [m for _, m in obs.heartbeats(t_ready)]
    assert hbs and not any(m.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED for m in hbs), "re-armed"
    (flight["tmp"] / "faults_report.json").write_text(json.dumps(report))
    print(f"faults link: {json.dumps(report)}", file=sys.stderr)


def _gcs_set_mode(port: int, name: str) -> int:
    """Play the pilot: a ground station on the SITL's GCS port selects PX4 mode ``name``; the ACK."""
    from pymavlink import mavutil

    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, dialect="ardupilotmega")
    try:
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
        main = PX4_MAIN_MODES[name]
        for _ in range(3):
            gcs.mav.command_long_send(
                1, 1, m2.MAV_CMD_DO_SET_MODE, 0, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, 0, 0, 0, 0, 0
            )
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
            if ack is not None and ack.command == m2.MAV_CMD_DO_SET_MODE:
                return int(ack.result)
        raise AssertionError(f"no ACK for mode {name}")
    finally:
        gcs.close()


@pytest.mark.slow
@pytest.mark.parametrize("flight", ["px4"], indirect=True)
def test_px4_setpoint_cut_failsafe_and_offboard_again(flight: dict) -> None:
    """PX4: with the setpoint stream cut the vehicle keeps its last velocity for COM_OF_LOSS_T, then
    the offboard-loss failsafe switches to POSCTL (COM_OBL_RC_ACT 0) and it holds within that
    timeout + its velocity lag + one telemetry period. When the link returns the companion does not
    fight the failsafe: it stays paused but streams setpoints again, so the pilot's OFFBOARD
    request is accepted (PX4 wants the stream first); then the companion moves the vehicle again."""
    obs, relay, log, link = flight["obs"], flight["relay"], flight["log"], flight["link"]
    report: dict[str, float] = {}
    wait_for(lambda: _moving(obs, time.monotonic() - 0.3), 60, "the patrol flying", log.poll)
    relay.cut()
    t_cut = time.monotonic()
    ts_cut = obs.positions(t_cut - 0.5, t_cut)[-1][1].time_boot_ms
    time.sleep(PX4_CUT_S)
    relay.restore()
    t_back = time.monotonic()
    cut = [(m.time_boot_ms, m) for t, m in obs.positions(t_cut, t_back)]
    coast = [m for ts, m in cut if ts <= ts_cut + (AP.setpoint_timeout_s - 0.5) * 1000]
    assert coast and all(speed_m_s(m) > 0.8 * PATROL_M_S for m in coast), "stopped before COM_OF_LOSS_T"
    hold = next(ts for ts, m in cut if speed_m_s(m) < 0.05)
    report["hold_after_s"] = (hold - ts_cut) / 1000.0
    assert report["hold_after_s"] <= AP.setpoint_timeout_s + 3 * VEH.tau_s + 1.0 / AP.telemetry_rate_hz
    held = [m for ts, m in cut if ts >= hold]
    assert max(abs(m.x - held[0].x) + abs(m.y - held[0].y) for m in held) < 0.15, "drifted in hold"
    posctl = px4_custom_mode(PX4_MAIN_MODES["POSCTL"])
    wait_for(lambda: link.state().mode == "POSCTL", 10, "the companion seeing POSCTL", log.poll)
    assert link.taken_over(), "the companion fights the failsafe"
    # the pilot hands control back: accepted only because the companion streams again
    sent = link.setpoints_sent
    wait_for(lambda: link.setpoints_sent > sent + 3, 10, "keep-alive setpoints", log.poll)
    t_sel = time.monotonic()
    assert _gcs_set_mode(flight["gcs"], "OFFBOARD") == m2.MAV_RESULT_ACCEPTED
    t_moving = wait_for(lambda: _moving(obs, t_sel), 30, "the vehicle moving again", log.poll)
    report["moving_after_offboard_s"] = t_moving - t_sel
    log.poll()
    paused = [r for r in log.between(t_back, t_sel) if r["phase"] == "paused"]
    assert paused and all(r["mode"] == "POSCTL" for r in paused)
    assert any(r["phase"] == "patrol" and r["mode"] == "OFFBOARD" for r in log.after(t_sel))
    hbs = [m.custom_mode for _, m in obs.heartbeats(t_cut, t_sel)]
    assert posctl in hbs and all(
        m.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED for _, m in obs.heartbeats(t_cut)
    )
    flight["stop"].set()
    flight["thread"].join(timeout=30)
    out = flight["result"].get("out")
    assert isinstance(out, Outcome) and out.reason == "goal_found" and out.landed, out
    print(f"faults px4: {json.dumps(report)}", file=sys.stderr)

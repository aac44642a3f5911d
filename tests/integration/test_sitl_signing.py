"""MAVLink 2 signing against the real ``goalswarm sitl`` process on loopback: plain pymavlink clients
with the right key, a wrong key and none; the companion's AutopilotLink installing its key
(SETUP_SIGNING, persisted across a SITL restart) and then flying the signed vehicle; MAVProxy's
``signing`` module setting the key up the way it does on a real ArduPilot."""

from __future__ import annotations

import hashlib
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mav_helpers import M, wait_for
from pymavlink import mavutil
from sitl_proc import sitl_process

from companion.link.mavlink import AutopilotLink, AutopilotLinkError
from companion.link.mavlink_flight import FlightController
from companion.link.mavlink_modes import Flavor
from companion.link.signing import Verdict, check_frame, write_key
from companion.mission_config import LinkConfig, LinkSigningConfig
from tests.conftest import child_env, free_port, stop_process

PASSPHRASE = "goalswarm-test"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()  # MAVProxy's key for the passphrase
WRONG = hashlib.sha256(b"not the key").digest()
GUIDED = 4
_LOCAL = Path(sys.executable).parent / "mavproxy.py"  # the venv's, as in test_sitl_mavproxy.py
MAVPROXY = str(_LOCAL) if _LOCAL.is_file() else shutil.which("mavproxy.py")


def _rejected(stderr: str) -> dict[str, int]:
    """The SITL's stop line: frames rejected by signing, per reason."""
    m = re.search(
        r"rejected by signing \(unsigned (\d+), bad signature (\d+), replay (\d+), old timestamp (\d+)\)",
        stderr,
    )
    assert m, stderr[-500:]
    return dict(
        zip(("unsigned", "bad_signature", "replay", "old_timestamp"), map(int, m.groups()), strict=True)
    )


def _client(port: int, sysid: int, key: bytes | None) -> mavutil.mavfile:
    """A pymavlink TCP client with its own system id, signing with ``key`` once MAVLink 2 is up."""
    conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=sysid, source_component=190)
    # any first frame (telemetry flows at once) switches pymavlink to MAVLink 2, which signing needs
    assert conn.recv_match(blocking=True, timeout=10) is not None
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    return conn


def _ack(conn: mavutil.mavfile, command: int, sysid: int) -> int:
    ack = wait_for(
        conn,
        lambda m: m.command == command and m.target_system == sysid,
        5.0,
        f"ACK of {command}",
        ["COMMAND_ACK"],
    )
    return ack.result


@pytest.mark.slow
def test_pymavlink_only_the_key_commands(tmp_path: Path) -> None:
    """Signing key installed at start: the vehicle's frames are signed with it; the client with the key
    switches to GUIDED and arms; unsigned and wrongly signed commands never get an ACK and are counted."""
    key_file = tmp_path / "k.hex"
    write_key(key_file, KEY)
    port = free_port()
    with sitl_process(
        "--base-port", str(port), "--gcs-port", "0", "--speedup", "4", "--signing-key", str(key_file)
    ) as proc:
        outsiders = {240: _client(port, 240, None), 241: _client(port, 241, WRONG)}
        for conn in outsiders.values():
            conn.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
            conn.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        right = _client(port, 242, KEY)
        hb = wait_for(right, lambda m: m.get_signed(), 5, "a HEARTBEAT pymavlink verified", ["HEARTBEAT"])
        assert check_frame(KEY, hb.get_msgbuf(), 1, 1, {}, 0)[0] is Verdict.OK
        wait_for(right, lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK, 10,
                 "pre-arm ok", ["SYS_STATUS"])  # fmt: skip
        right.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
        assert _ack(right, M.MAV_CMD_DO_SET_MODE, 242) == M.MAV_RESULT_ACCEPTED
        right.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert _ack(right, M.MAV_CMD_COMPONENT_ARM_DISARM, 242) == M.MAV_RESULT_ACCEPTED
        wait_for(right, lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 5, "armed", ["HEARTBEAT"])
        # every client gets every frame the vehicle sends: an ACK to an outsider would be in these
        seen = [
            m
            for c in (*outsiders.values(), right)
            for m in iter(lambda c=c: c.recv_match(blocking=False), None)
        ]
        assert not [m for m in seen if m.get_type() == "COMMAND_ACK" and m.target_system in outsiders]
        for conn in (*outsiders.values(), right):
            conn.close()
    rejected = _rejected(proc.exit_stderr)
    assert rejected["unsigned"] >= 2 and rejected["bad_signature"] >= 2, rejected


@pytest.mark.slow
def test_companion_installs_key_then_flies_signed(tmp_path: Path) -> None:
    """The companion's link installs its key on a keyless SITL (SETUP_SIGNING) and connects once the
    vehicle signs with it; the SITL keeps the key over a restart, where the link takes off with it and a
    link with a wrong key is refused (the vehicle's frames fail its check)."""
    key_file = tmp_path / "k.hex"
    write_key(key_file, KEY)
    wrong_file = tmp_path / "wrong.hex"
    write_key(wrong_file, WRONG)
    store = tmp_path / "store"
    port = free_port()
    url = f"tcp:127.0.0.1:{port}"
    args = ("--base-port", str(port), "--gcs-port", "0", "--speedup", "4", "--signing-store", str(store))
    install = LinkConfig(
        connect_timeout_s=10, signing=LinkSigningConfig(key_file=str(key_file), install=True)
    )
    with sitl_process(*args):
        link = AutopilotLink(url, install, 10.0, source_system=201)
        try:
            assert link.connect() is Flavor.ARDUPILOT
        finally:
            link.close()
    assert (store / "vehicle1.signing").read_bytes()[:32] == KEY
    signed = LinkConfig(connect_timeout_s=10, ready_timeout_s=10, takeoff_timeout_s=15,
                        signing=LinkSigningConfig(key_file=str(key_file)))  # fmt: skip
    with sitl_process(*args) as proc:
        wrong = AutopilotLink(
            url,
            LinkConfig(connect_timeout_s=1.0, signing=LinkSigningConfig(key_file=str(wrong_file))),
            10.0,
            202,
        )
        with pytest.raises(AutopilotLinkError, match="failed the signature check"):
            wrong.connect()
        link = AutopilotLink(url, signed, 10.0, source_system=201)
        try:
            assert link.connect() is Flavor.ARDUPILOT
            st = FlightController(link).takeoff(1.0)
            assert st.armed and st.pose is not None and st.pose.z_m > 0.8
            assert link.signer is not None and link.signer.rejected == 0
        finally:
            link.close()
    assert _rejected(proc.exit_stderr)["bad_signature"] >= 1  # the wrong link's heartbeats and requests


@pytest.mark.slow
@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed")
def test_mavproxy_signing_setup(tmp_path: Path) -> None:
    """MAVProxy's ``signing setup PASSPHRASE`` installs SHA-256(passphrase) on the SITL (stored), its signed
    commands are obeyed; after ``signing disable`` its (unsigned) arm command is dropped, and with
    ``signing key`` again the next command is obeyed."""
    port = free_port()
    store = tmp_path / "store"
    with sitl_process("--base-port", str(port), "--gcs-port", "0", "--signing-store", str(store)) as sitl:
        proc = subprocess.Popen(
            [MAVPROXY, "--master", f"tcp:127.0.0.1:{port}", "--state-basedir", str(tmp_path),
             "--default-modules", "mode,cmdlong,arm,signing"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=child_env(), cwd=tmp_path,
        )  # fmt: skip
        lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()  # type: ignore[union-attr]
        seen: list[str] = []

        def send(cmd: str) -> None:
            assert proc.stdin is not None
            proc.stdin.write(cmd + "\n")
            proc.stdin.flush()

        def expect(pattern: str) -> int:
            """Index in ``seen`` of the first new line matching ``pattern``."""
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                try:
                    seen.append(lines.get(timeout=0.2))
                except queue.Empty:
                    continue
                if re.search(pattern, seen[-1]):
                    return len(seen) - 1
            raise AssertionError(f"MAVProxy never printed {pattern!r}; last lines: {seen[-15:]}")

        try:
            expect(r"Mode STABILIZE")
            send(f"signing setup {PASSPHRASE}")
            expect(r"Setup signing key")
            send("mode GUIDED")
            expect(r"DO_SET_MODE: ACCEPTED")
            send("signing disable")
            expect(r"Disabled signing")
            start = len(seen)
            send("arm throttle")  # unsigned now: dropped by the SITL
            send(f"signing key {PASSPHRASE}")
            expect(r"Setup signing key")
            send("mode BRAKE")  # signed again; same TCP stream, so the arm was handled (dropped) before it
            expect(r"DO_SET_MODE: ACCEPTED")
            assert not [s for s in seen[start:] if "COMPONENT_ARM_DISARM" in s], seen[start:]
            send("exit")
        finally:
            stop_process(proc)
    assert (store / "vehicle1.signing").read_bytes()[:32] == KEY
    assert _rejected(sitl.exit_stderr)["unsigned"] >= 1

"""Ground-station config, CLI flags and the optional MAVLink telemetry listener."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from companion.cli import CliError
from companion.config import ConfigError, load_config
from gcs.cli import build_parser, configure
from gcs.config import GcsConfig
from gcs.telemetry import MavlinkTelemetry, decode_telemetry

ROOT = Path(__file__).resolve().parents[2]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_shipped_yaml_equals_defaults() -> None:
    """configs/gcs.yaml repeats the model's defaults; the default bind is loopback."""
    cfg = load_config(ROOT / "configs" / "gcs.yaml", GcsConfig)
    assert cfg == GcsConfig()
    assert cfg.bind.startswith("127.0.0.1:")


def test_bad_config_is_one_line(tmp_path: Path) -> None:
    """An unknown key or out-of-range value is a one-line ConfigError naming the key."""
    f = tmp_path / "gcs.yaml"
    f.write_text("update_hz: -3\n")
    with pytest.raises(ConfigError, match="update_hz") as info:
        load_config(f, GcsConfig)
    assert "\n" not in str(info.value)


def test_flags_override_the_config() -> None:
    """--drones, --base-port, --origin and --bind reach the effective configs; a bad bind is a CliError."""
    p = build_parser("goalswarm gcs")
    cfg, ccfg = configure(
        p.parse_args(
            ["--drones", "3", "--base-port", "9000", "--origin", "1.5", "-2", "--bind", "127.0.0.1:9999"]
        )
    )
    assert cfg.drones == [1, 2, 3] and ccfg.swarm.pub_base_port == 9000
    assert cfg.map_origin_enu_m == (1.5, -2.0) and cfg.bind == "127.0.0.1:9999"
    for bad in (["--bind", "nowhere"], ["--bind", "127.0.0.1:99999"], ["--drones", "0"]):
        with pytest.raises(CliError):
            configure(p.parse_args(bad))


def _mav(sysid: int):  # noqa: ANN202 - pymavlink's MAVLink object
    return mavutil.mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)


def test_decode_heartbeat_and_battery() -> None:
    """HEARTBEAT gives mode + armed of an autopilot (not of a GCS); SYS_STATUS the battery fraction."""
    mav = _mav(2)
    hb = mav.heartbeat_encode(
        mavutil.mavlink.MAV_TYPE_QUADROTOR,
        mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        4,
        4,
    )
    hb.pack(mav)
    assert decode_telemetry(hb) == (2, "GUIDED", True, None)
    gcs_hb = mav.heartbeat_encode(
        mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
    )
    gcs_hb.pack(mav)
    assert decode_telemetry(gcs_hb) is None
    st = mav.sys_status_encode(0, 0, 0, 0, 12000, -1, 57, 0, 0, 0, 0, 0, 0)
    st.pack(mav)
    assert decode_telemetry(st) == (2, None, None, 0.57)


def test_listener_receives_udp_telemetry() -> None:
    """MavlinkTelemetry on a UDP port hears a vehicle's heartbeat and battery sent there."""
    port = _free_udp_port()
    tel = MavlinkTelemetry(f"udpin:127.0.0.1:{port}")
    out = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    try:
        got: list = []
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end and not ({u[0] for u in got} == {1} and any(u[3] for u in got)):
            out.mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3
            )
            out.mav.sys_status_send(0, 0, 0, 0, 12000, -1, 80, 0, 0, 0, 0, 0, 0)
            time.sleep(0.1)
            got += tel.poll()
        assert any(u[0] == 1 and u[2] is False and u[1] for u in got), got
        assert any(u[3] == pytest.approx(0.8) for u in got), got
    finally:
        out.close()
        tel.close()

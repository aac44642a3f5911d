"""Every message type the autopilot handles, with random field values, is handled without an exception escaping."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.flavor import ARDUPILOT, PX4
from tests.unit.autopilot_helpers import GCS, make, run

M = mavlink
HANDLED = [
    "COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
    "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "MISSION_REQUEST_LIST", "MISSION_COUNT",
    "MISSION_CLEAR_ALL", "MISSION_REQUEST_INT", "MISSION_REQUEST", "TIMESYNC", "PING", "SET_MODE",
    "REQUEST_DATA_STREAM", "GIMBAL_MANAGER_SET_PITCHYAW", "SET_GPS_GLOBAL_ORIGIN",
]  # fmt: skip
_INT_RANGES = {
    "uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint64_t": (0, 2**63 - 1), "int64_t": (-(2**63), 2**63 - 1),
}  # fmt: skip
_FLOATS = np.array([0.0, 1.0, -1.0, np.nan, np.inf, -np.inf, 1e30, -1e30, 3.4e38, 21196.0, 4.0, 6.0, 148.0])


def _value(rng: np.random.Generator, ftype: str, name: str, commands: list[int]):
    if ftype in ("float", "double"):
        return float(rng.choice(_FLOATS)) if rng.random() < 0.6 else float(rng.normal(0, 1e3))
    if ftype == "char":
        return bytes(rng.integers(0, 256, int(rng.integers(0, 17))).tolist())
    lo, hi = _INT_RANGES[ftype]
    if name == "command":
        return int(rng.choice(commands))
    if name == "target_system":
        return int(rng.choice([0, 1, 2, 255]))
    if name == "target_component":
        return int(rng.choice([0, 1, 154, 190]))
    if rng.random() < 0.3:
        return int(rng.choice([lo, hi, 0]))
    return int(rng.integers(max(lo, -(2**31)), min(hi, 2**31 - 1), endpoint=True))


def _random_message(rng: np.random.Generator, name: str) -> mavlink.MAVLink_message:
    cls = getattr(M, f"MAVLink_{name.lower()}_message")
    commands = [400, 176, 22, 21, 20, 17, 178, 179, 512, 520, 511, 510, 205, 1000, 31999, 0, 65535]
    args = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # wire order
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        alen = lengths[fname]
        if alen and ftype != "char":
            args.append([_value(rng, ftype, fname, commands) for _ in range(alen)])
        else:
            args.append(_value(rng, ftype, fname, commands))
    msg = cls(*args)
    msg.pack(GCS)
    return msg


def test_random_field_values_never_raise() -> None:
    """2000 random messages per flavour (NaN, inf, extremes, random commands and targets) leave the autopilot working."""
    rng = np.random.default_rng(3)
    for flavor in (ARDUPILOT, PX4):
        ap, veh, out = make(flavor)
        run(ap, veh, 1.1)
        for _ in range(2000):
            ap.handle(_random_message(rng, str(rng.choice(HANDLED))))
            ap.update(0.05)
            veh.step(0.05)
            s = veh.state
            assert np.isfinite([s.x_m, s.y_m, s.z_m, s.vx_m_s, s.vy_m_s, s.vz_m_s, s.yaw_rad]).all()
        assert "bad_message" not in ap.counters  # every handler validated its input, none raised
        ap.send_built(M.MAVLINK_MSG_ID_HEARTBEAT)
        assert out.of("HEARTBEAT")

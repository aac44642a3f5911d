"""The autopilot's flight-mode machine as a pure step (sitl.autopilot.modes): it never changes the
state it is given, returns the new one, the velocity and the events; same input, same output."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.flavor import ARDUPILOT, PX4, Flavor
from sitl.autopilot.modes import FlightState, ModeChanged, ModeContext, StatusText, step_modes
from sitl.autopilot.params import ParamStore, default_params
from sitl.config import AutopilotConfig, VehicleConfig
from sitl.world.vehicle import VehicleState

M = mavlink


def _ctx(flavor: Flavor) -> ModeContext:
    cfg, vcfg = AutopilotConfig(), VehicleConfig()
    params = ParamStore(default_params(flavor, 1, cfg, vcfg), flavor.int_params_bytewise)
    return ModeContext(flavor, cfg, vcfg, 3.0, params.get)


def _flying(flavor: Flavor, mode: str, **kw: object) -> FlightState:
    st = FlightState(
        mode=flavor.mode(mode),
        home_m=np.zeros(3),
        hold_m=np.array([0.0, 0.0, 1.2]),
        speed_limit_m_s=1.0,
        time_boot_s=30.0,
        armed=True,
        flown=True,
    )
    for k, v in kw.items():
        setattr(st, k, v)
    return st


AIR = VehicleState(0.5, 0.0, 1.2)


def test_step_does_not_change_its_input_and_is_deterministic() -> None:
    """The input state is untouched; two steps of equal inputs give equal outputs."""
    ctx = _ctx(ARDUPILOT)
    st = _flying(ARDUPILOT, "GUIDED")
    before = st.copy()
    a = step_modes(st, ctx, AIR, 0.05)
    b = step_modes(st, ctx, AIR, 0.05)
    for f in dataclasses.fields(FlightState):
        x, y = getattr(st, f.name), getattr(before, f.name)
        assert np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y, f.name
    assert a.state is not st and a.velocity == b.velocity and a.events == b.events
    assert a.velocity[0] < 0  # holds hold_m: back toward x = 0


def test_px4_offboard_loss_is_a_mode_change_event() -> None:
    """PX4 OFFBOARD with no setpoint for longer than COM_OF_LOSS_T: the step returns the failsafe's
    STATUSTEXT and the mode change as events, and the new state is in the failsafe mode."""
    ctx = _ctx(PX4)
    st = _flying(PX4, "OFFBOARD", last_setpoint_s=0.0)
    out = step_modes(st, ctx, AIR, 0.05)
    assert st.mode.name == "OFFBOARD"  # unchanged input
    texts = [e for e in out.events if isinstance(e, StatusText)]
    changes = [e for e in out.events if isinstance(e, ModeChanged)]
    assert texts and texts[0].severity == M.MAV_SEVERITY_CRITICAL and "offboard signal lost" in texts[0].text
    assert changes == [ModeChanged("OFFBOARD", out.state.mode.name, "(offboard loss)")]
    assert out.state.mode.name != "OFFBOARD"


def test_touchdown_disarms_after_land_disarm_s() -> None:
    """LAND on the floor: 'Landed' once, then after land_disarm_s a disarm event and armed False."""
    ctx = _ctx(ARDUPILOT)
    floor = VehicleState(0.0, 0.0, 0.0)
    st = _flying(ARDUPILOT, "LAND")
    out = step_modes(st, ctx, floor, 0.05)
    assert [e.text for e in out.events if isinstance(e, StatusText)] == ["Landed"] and out.state.armed
    later = out.state.copy()
    later.time_boot_s += ctx.cfg.land_disarm_s + 0.05
    out2 = step_modes(later, ctx, floor, 0.05)
    assert not out2.state.armed and later.armed
    assert [e.text for e in out2.events if isinstance(e, StatusText)] == ["Disarming motors"]
    assert math.isclose(out2.velocity[2], -0.1)

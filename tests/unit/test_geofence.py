"""The companion's geofence (issue 10): over random states and commands, no setpoint leaves the limits."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.agent import Agent, Observation
from companion.config import CompanionConfig
from companion.core.geofence import Fence, fence_velocity
from companion.core.types import Pose, VelocityCommand

FENCE = Fence(-11.5, 11.5, -11.5, 11.5, 0.5, 3.2, 1.0, 1.0, math.radians(120))
DT = 0.25
anyf = st.floats(allow_nan=True, allow_infinity=True, width=64)
pos = st.floats(-20.0, 20.0)
alt = st.floats(0.0, 5.0)


def _inside_or_closer(p: float, v: float, lo: float, hi: float) -> bool:
    q = p + v * DT
    if lo <= p <= hi:
        return lo - 1e-9 <= q <= hi + 1e-9
    return abs(q - min(max(q, lo), hi)) <= abs(p - min(max(p, lo), hi)) + 1e-9


@settings(max_examples=500, deadline=None)
@given(x=pos, y=pos, z=alt, vx=anyf, vy=anyf, vz=anyf, wz=anyf)
def test_fenced_setpoint_stays_inside(
    x: float, y: float, z: float, vx: float, vy: float, vz: float, wz: float
) -> None:
    """A fenced command is finite, within the speed limits, keeps an inside drone inside for the next
    tick (and brings an outside one closer), never climbs above max_alt_m and never descends below min_alt_m."""
    out = fence_velocity(VelocityCommand(vx, vy, vz, wz), Pose(x, y, z), z, FENCE, DT)
    vals = (out.vx_m_s, out.vy_m_s, out.vz_m_s, out.yaw_rate_rad_s)
    assert all(math.isfinite(v) for v in vals)
    assert math.hypot(out.vx_m_s, out.vy_m_s) <= FENCE.max_speed_m_s + 1e-9
    assert abs(out.vz_m_s) <= FENCE.max_vz_m_s + 1e-9
    assert abs(out.yaw_rate_rad_s) <= FENCE.max_yaw_rate_rad_s + 1e-9
    assert _inside_or_closer(x, out.vx_m_s, FENCE.min_x_m, FENCE.max_x_m)
    assert _inside_or_closer(y, out.vy_m_s, FENCE.min_y_m, FENCE.max_y_m)
    z1 = z + out.vz_m_s * DT
    assert z1 <= max(z, FENCE.max_alt_m) + 1e-9
    if out.vz_m_s < 0:
        assert z1 >= FENCE.min_alt_m - 1e-9


def test_inside_commands_pass_unchanged() -> None:
    """A command that keeps the drone well inside is not altered."""
    cmd = VelocityCommand(0.5, -0.3, 0.2, 0.4, -0.5)
    assert fence_velocity(cmd, Pose(0.0, 0.0, 1.5), 1.5, FENCE, DT) == cmd


@settings(max_examples=30, deadline=None)
@given(x=st.floats(-13.0, 13.0), y=st.floats(-13.0, 13.0), z=st.floats(0.2, 4.0), yaw=st.floats(-4.0, 4.0))
def test_agent_commands_are_fenced(x: float, y: float, z: float, yaw: float) -> None:
    """Whatever state the Agent is in, its command respects the map square and altitude limits."""
    cfg = CompanionConfig()
    cfg.camera = cfg.camera.model_copy(update={"height_px": 45, "width_px": 80})
    agent = Agent(1, cfg, None, None, np.random.default_rng(0), 1, (0.0, 0.0))
    agent.set_goal("chair")
    depth = np.full((45, 80), 2.0, np.float32)
    out = agent.step(Observation(np.zeros((45, 80, 3), np.uint8), depth, Pose(x, y, z, yaw), 0, 0.0)).velocity
    half = cfg.map.size_m / 2 - cfg.agent.fence_margin_m
    for p, v in ((x, out.vx_m_s), (y, out.vy_m_s)):
        assert _inside_or_closer(p, v, -half, half)
    assert z + out.vz_m_s * cfg.timing.dt_s <= max(z, cfg.agent.max_alt_m) + 1e-9

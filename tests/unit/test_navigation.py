"""Depth-sector controller: sectors, unknown handling, cascade, limits, and a boxed-in escape."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import NavigationConfig
from companion.core.navigation import DepthSectorController, OccupancyView
from companion.core.types import Pose
from tests.unit.navigation_helpers import (
    CAM,
    DT,
    GEOM,
    _collides,
    _pocket,
    _render,
    _wall,
)


@pytest.mark.parametrize("use_map", [True, False])
def test_boxed_in_drone_escapes_within_30_ticks(use_map: bool) -> None:
    """Facing the closed end of a pocket (depth all 0: closer than 0.5 m), with the path leading out
    behind it, a kinematic drone leaves the pocket within 30 ticks without colliding."""
    grid = _pocket()
    ctl = DepthSectorController(NavigationConfig(), DT, np.random.default_rng(3), CAM)
    occ = OccupancyView(grid, GEOM) if use_map else None
    x, y, yaw = 0.0, 0.0, 0.0
    assert not _render(grid, Pose(x, y, 1.5, yaw)).any()  # really nothing valid
    for tick in range(30):
        pose = Pose(x, y, 1.5, yaw)
        cmd = ctl.step(_render(grid, pose), pose, (-3.0, 0.0), False, occ)
        nx, ny = x + cmd.vx_m_s * DT, y + cmd.vy_m_s * DT
        assert not _collides(grid, nx, ny), f"collision at tick {tick}"
        x, y, yaw = nx, ny, yaw + cmd.yaw_rate_rad_s * DT
        if x < -1.5:
            break
    assert x < -1.5, (x, y)


def test_zero_depth_is_not_free() -> None:
    """An image with no valid depth is 'unknown': blocked without a map, resolved by the map if given."""
    ctl = DepthSectorController(NavigationConfig(), DT, np.random.default_rng(0), CAM)
    zero = np.zeros((CAM.height_px, CAM.width_px), np.float32)
    pose = Pose(0.0, 0.0, 1.5, 0.0)
    rd = ctl.sectors(zero, pose, 1.0)
    assert rd.unknown.all() and rd.blocked.all()
    empty = OccupancyView(np.zeros((200, 200), bool), GEOM)
    rd = ctl.sectors(zero, pose, 1.0, empty)
    assert not rd.blocked.any()
    close = np.zeros((200, 200), bool)
    _wall(close, 0.3, -0.3, 0.35, 0.3)
    rd = ctl.sectors(zero, pose, 1.0, OccupancyView(close, GEOM))
    assert rd.blocked[2] and rd.distance_m[2] == pytest.approx(0.3, abs=0.05)
    mixed = zero.copy()
    mixed[:, :30] = 4.0  # a third of the centre sector (columns 26-37) reads far, the rest nothing
    rd = ctl.sectors(mixed, pose, 1.0, OccupancyView(close, GEOM))
    assert not rd.unknown[2] and rd.blocked[2]  # the map's close wall wins over the far valid pixels


def test_unknown_sector_remembers_a_close_reading() -> None:
    """A sector that read 0.8 m and then goes invalid (drone came closer) stays blocked without a map."""
    ctl = DepthSectorController(NavigationConfig(), DT, np.random.default_rng(0), CAM)
    img = np.full((CAM.height_px, CAM.width_px), 0.8, np.float32)
    ctl.step(img, Pose(0.0, 0.0, 1.5), (5.0, 0.0), False)
    ctl.step(np.zeros_like(img), Pose(0.2, 0.0, 1.5), (5.0, 0.0), False)
    rd = ctl.last_reading
    assert rd is not None and rd.unknown.all() and rd.blocked.all()
    assert rd.distance_m[2] == pytest.approx(0.6)


def test_cascade_order_and_mean_distance() -> None:
    """Clear view -> toward waypoint; centre blocked -> turn to the clearest side; goal -> straight at goal."""
    ctl = DepthSectorController(NavigationConfig(), DT, np.random.default_rng(0), CAM)
    far = np.full((CAM.height_px, CAM.width_px), 4.0, np.float32)
    pose = Pose(0.0, 0.0, 1.5, 0.0)
    cmd = ctl.step(far, pose, (2.0, 0.0), False)
    assert cmd.vx_m_s == pytest.approx(1.0) and cmd.vy_m_s == pytest.approx(0.0)  # 0.25 m per 0.25 s
    assert ctl.last_action == "waypoint"
    wall = far.copy()
    wall[:, :40] = 0.7  # left and centre blocked, right clear
    cmd = ctl.step(wall, pose, (2.0, 0.0), False)
    assert ctl.last_action == "avoid" and cmd.yaw_rate_rad_s < 0 and cmd.vx_m_s == 0.0
    assert ctl.last_reading is not None and ctl.last_reading.distance_m[0] == pytest.approx(0.7)
    goal = DepthSectorController(NavigationConfig(), DT, np.random.default_rng(0), CAM)
    near = np.full_like(far, 0.7)  # 0.7 m: blocked when exploring, fine in exploit mode (0.5 m)
    cmd = goal.step(near, Pose(0.0, 0.0, 1.5, 0.0), (0.12, 0.05), True)
    assert goal.last_action == "goal"
    assert math.hypot(cmd.vx_m_s, cmd.vy_m_s) * DT == pytest.approx(0.13)  # lands on the goal, no overshoot
    assert cmd.vy_m_s / cmd.vx_m_s == pytest.approx(0.05 / 0.12)  # straight at it


def test_stuck_triggers_seeded_escape() -> None:
    """No progress for more than 10 ticks -> back off and turn for escape_ticks ticks; same seed, same escape."""
    cfg = NavigationConfig()
    runs = []
    for _ in range(2):
        ctl = DepthSectorController(cfg, DT, np.random.default_rng(11), CAM)
        far = np.full((CAM.height_px, CAM.width_px), 4.0, np.float32)
        pose = Pose(0.0, 0.0, 1.5, 0.0)
        actions, cmds = [], []
        n_ok = cfg.stuck_ticks + 1  # the position is unchanged for > stuck_ticks intervals at the next tick
        for _ in range(n_ok + cfg.escape_ticks + 1):
            cmds.append(ctl.step(far, pose, (3.0, 0.0), False))
            actions.append(ctl.last_action)
        runs.append(cmds)
        assert actions == ["waypoint"] * n_ok + ["escape"] * cfg.escape_ticks + ["waypoint"]
        esc = cmds[n_ok]
        assert esc.vx_m_s < 0 and esc.yaw_rate_rad_s != 0.0
    assert runs[0] == runs[1]


def test_commands_respect_limits() -> None:
    """Whatever the inputs, one tick moves at most 0.25 m and turns at most 30 degrees."""
    cfg = NavigationConfig()
    ctl = DepthSectorController(cfg, DT, np.random.default_rng(1), CAM)
    rng = np.random.default_rng(2)
    for _ in range(200):
        depth = rng.uniform(0.0, 5.0, (CAM.height_px, CAM.width_px)).astype(np.float32)
        depth[rng.random(depth.shape) < 0.5] = 0.0
        pose = Pose(*rng.uniform(-2, 2, 2), 1.5, float(rng.uniform(-4, 4)))
        wp = tuple(rng.uniform(-5, 5, 2)) if rng.random() < 0.9 else None
        cmd = ctl.step(depth, pose, wp, bool(rng.random() < 0.3))
        assert math.hypot(cmd.vx_m_s, cmd.vy_m_s) * DT <= cfg.max_step_m + 1e-9
        assert abs(cmd.yaw_rate_rad_s) * DT <= math.radians(cfg.max_turn_deg) + 1e-9
        assert cmd.vz_m_s == 0.0 and not cmd.stop
    with pytest.raises(ValueError, match="depth_m must be"):
        ctl.step(np.zeros(5), Pose(0, 0, 1), None, False)
    img = np.zeros((CAM.height_px, CAM.width_px), np.float32)
    with pytest.raises(ValueError, match="pose must be finite"):
        ctl.step(img, Pose(float("nan"), 0, 1), None, False)
    with pytest.raises(ValueError, match="waypoint must be finite"):
        ctl.step(img, Pose(0, 0, 1), (float("inf"), 0.0), False)


def test_pitched_camera_uses_horizontal_distance() -> None:
    """Looking down 30 deg, returns below the image centre are nearer horizontally than their z-depth."""
    ctl = DepthSectorController(NavigationConfig(), DT, np.random.default_rng(0), CAM)
    h = CAM.height_px
    img = np.zeros((h, CAM.width_px), np.float32)
    rows = np.arange(h // 2, h)
    img[rows] = 2.0  # only the lower half of the image has returns
    pitch = math.radians(-30.0)
    rd = ctl.sectors(img, Pose(0.0, 0.0, 1.5, 0.0, cam_pitch_rad=pitch), 1.0)
    band = int(round(h * NavigationConfig().band_fraction))
    r0 = (h - band) // 2
    used = rows[(rows >= r0) & (rows < r0 + band)]
    expect = float(np.mean(2.0 * (math.cos(pitch) + (used - (h - 1) / 2.0) / CAM.focal_px * math.sin(pitch))))
    assert rd.distance_m[2] == pytest.approx(expect)
    assert rd.distance_m[2] < 2.0 * math.cos(pitch)


def test_turn_slowdown_scales_the_speed_by_the_turn_rate() -> None:
    """A waypoint 3 m away at 40 deg off the heading (inside the 45 deg forward cone, turning at the
    30 deg/tick limit): without ``turn_slowdown`` full speed forward, with it 0; at 15 deg off
    (half the turn limit) half the speed; straight ahead, full speed either way."""
    far = np.full((CAM.height_px, CAM.width_px), 4.0, np.float32)
    pose = Pose(0.0, 0.0, 1.5, 0.0)
    speeds = {}
    for slow in (False, True):
        for deg in (40.0, 15.0, 0.0):
            ctl = DepthSectorController(
                NavigationConfig(turn_slowdown=slow), DT, np.random.default_rng(1), CAM
            )
            a = math.radians(deg)
            v = ctl.step(far, pose, (3.0 * math.cos(a), 3.0 * math.sin(a)), False)
            speeds[slow, deg] = math.hypot(v.vx_m_s, v.vy_m_s)
    full = speeds[False, 0.0]
    assert full > 0.9 and speeds[False, 40.0] == pytest.approx(full)
    assert speeds[True, 40.0] == 0.0
    assert speeds[True, 15.0] == pytest.approx(0.5 * full, rel=1e-6)
    assert speeds[True, 0.0] == pytest.approx(full)

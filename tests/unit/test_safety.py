"""The setpoint safety filter (companion/core/safety.py) on analytic scenes: it slows for what is in the
swept corridor (also beside the centre line), refuses motion into unseen space, keeps motion away
from a wall and turning, and blocks descent onto furniture."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import CameraConfig, MapConfig, SafetyConfig
from companion.core.grid import GridGeometry
from companion.core.projection import camera_rotation
from companion.core.safety import SafetyFilter, stopping_speed_m_s
from companion.core.types import Pose, VelocityCommand

CAM = CameraConfig()
MAP = MapConfig()
GEO = GridGeometry(MAP.width_cells, MAP.cell_m, 0.0, 0.0)
R_AIR = 0.17
# the corridor law alone; the others are tested below
CFG = SafetyConfig(
    guide_angle_deg=0.0, map_near_m=0.0, map_side_m=0.0, recover_speed_m_s=0.0, peer_margin_m=0.0
)
R = R_AIR + CFG.clearance_m


def _render(
    boxes: list[tuple[tuple[float, float, float], tuple[float, float, float]]], pose: Pose
) -> np.ndarray:
    """z-depth (H, W) of axis-aligned boxes (min corner, max corner) seen from ``pose`` (slab method);
    0 where nothing is within the camera's range."""
    h, w = CAM.height_px, CAM.width_px
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack(
        [(u - (w - 1) / 2) / CAM.focal_px, (v - (h - 1) / 2) / CAM.focal_px, np.ones_like(u, float)]
    )
    d = (camera_rotation(pose) @ rays.reshape(3, -1)).T  # world direction per unit z-depth
    o = np.array([pose.x_m, pose.y_m, pose.z_m + CAM.mount_offset_m])
    best = np.full(d.shape[0], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi in boxes:
            t1 = (np.array(lo) - o) / d
            t2 = (np.array(hi) - o) / d
            tmin = np.nanmax(np.minimum(t1, t2), axis=1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (tmax >= np.maximum(tmin, 0)) & (tmin > 0)
            best = np.where(hit & (tmin < best), tmin, best)
    z = best.reshape(h, w)  # rays have unit optical z, so t is the z-depth
    return np.where((z >= CAM.depth_min_m) & (z <= CAM.depth_max_m), z, 0.0).astype(np.float32)


def _maps(boxes=(), explored_box=None) -> tuple[np.ndarray, np.ndarray]:
    """Map obstacle cells under the boxes; explored = ``explored_box`` ((x0, y0), (x1, y1)) or everything."""
    w = GEO.width_cells
    obst = np.zeros((w, w), dtype=bool)
    rows, cols = np.mgrid[:w, :w]
    xs, ys = GEO.cell_to_world(rows, cols)
    for lo, hi in boxes:
        obst |= (xs >= lo[0]) & (xs <= hi[0]) & (ys >= lo[1]) & (ys <= hi[1])
    if explored_box is None:
        expl = np.ones((w, w), dtype=bool)
    else:
        (x0, y0), (x1, y1) = explored_box
        expl = (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)
    return obst, expl | obst


def _filter(cfg: SafetyConfig = CFG) -> SafetyFilter:
    return SafetyFilter(cfg, CAM, MAP, GEO, R_AIR)


POSE = Pose(0.0, 0.0, 1.3, 0.0)  # facing +x, camera level
FWD = VelocityCommand(1.0, 0.0, 0.0, 0.3, 0.0)


def test_stopping_speed_stops_within_the_distance() -> None:
    """v t + v^2 / 2a equals the free distance; 0 for none, monotone in distance."""
    t, a = CFG.reaction_s, CFG.brake_accel_m_s2
    for d in (0.05, 0.3, 1.0, 3.0):
        v = stopping_speed_m_s(d, t, a)
        assert v * t + v * v / (2 * a) == pytest.approx(d)
    assert stopping_speed_m_s(0.0, t, a) == 0.0 and stopping_speed_m_s(-1.0, t, a) == 0.0
    assert stopping_speed_m_s(0.3, t, a) < stopping_speed_m_s(0.6, t, a)


def test_wall_ahead_in_view_limits_speed_to_the_stopping_distance() -> None:
    """A wall 0.8 m ahead (camera sees it; the map does not know it yet): the free distance is 0.8 - R
    and the speed is what stops within it; the yaw rate is kept."""
    wall = ((0.8, -3.0, 0.0), (1.0, 3.0, 3.0))
    depth = _render([wall], POSE)
    obst, expl = _maps()
    res = _filter().filter(FWD, POSE, depth, obst, expl)
    assert res.free_m == pytest.approx(0.8 - R, abs=0.02)
    assert res.velocity.vx_m_s == pytest.approx(
        stopping_speed_m_s(res.free_m, CFG.reaction_s, CFG.brake_accel_m_s2), abs=0.02
    )
    assert res.velocity.vy_m_s == 0.0 and res.velocity.yaw_rate_rad_s == FWD.yaw_rate_rad_s
    assert res.action == "slowed"


def test_post_beside_the_centre_line_is_in_the_corridor() -> None:
    """A door post 0.2 m to the left of the flight line, 0.7 m ahead: outside a narrow centre sector
    but inside the 2 x 0.27 m swept corridor, so the drone slows; one 0.4 m to the side is ignored."""
    near_post = ((0.7, 0.2, 0.0), (0.8, 0.3, 2.2))
    far_post = ((0.7, 0.4, 0.0), (0.8, 0.5, 2.2))
    obst, expl = _maps()
    near = _filter().filter(FWD, POSE, _render([near_post], POSE), obst, expl)
    far = _filter().filter(FWD, POSE, _render([far_post], POSE), obst, expl)
    expect = 0.7 - math.sqrt(R * R - 0.2 * 0.2)
    assert near.free_m == pytest.approx(expect, abs=0.03)
    v = stopping_speed_m_s(near.free_m, CFG.reaction_s, CFG.brake_accel_m_s2)
    assert v < 1.0 and near.velocity.vx_m_s == pytest.approx(v)
    assert far.velocity.vx_m_s == pytest.approx(1.0) and far.action == "clear"


def test_backing_into_unseen_space_is_refused_and_into_mapped_space_allowed() -> None:
    """Velocity opposite to the camera: with the space behind unexplored the drone holds (turning still
    allowed); with it explored and free it backs at full speed; with a mapped wall behind it slows for it."""
    back = VelocityCommand(-0.5, 0.0, 0.0, 0.8, 0.0)
    depth = _render([], POSE)
    obst, expl = _maps(explored_box=((0.0, -2.0), (3.0, 2.0)))  # nothing behind the drone
    held = _filter().filter(back, POSE, depth, obst, expl)
    assert held.velocity.vx_m_s == 0.0 and held.action == "stopped"
    assert held.velocity.yaw_rate_rad_s == 0.8
    obst, expl = _maps(explored_box=((-5.0, -5.0), (5.0, 5.0)))
    free = _filter().filter(back, POSE, depth, obst, expl)
    assert free.velocity.vx_m_s == pytest.approx(-0.5)
    wall = ((-0.7, -3.0, 0.0), (-0.6, 3.0, 3.0))
    obst, expl = _maps([wall])
    fast_back = VelocityCommand(-1.0, 0.0, 0.0, 0.0, 0.0)
    slowed = _filter().filter(fast_back, POSE, depth, obst, expl)
    assert -1.0 < slowed.velocity.vx_m_s < 0.0
    assert slowed.free_m == pytest.approx(0.6 - R - 0.5 * GEO.cell_m, abs=0.03)


def test_moving_away_from_a_close_wall_is_allowed() -> None:
    """0.09 m from a wall ahead (inside the clearance, nearer than the depth minimum: the frame has no
    return from it), backing away into mapped free space is not limited by that wall, and moving on
    towards it is refused: from the local memory of the frame that saw it 0.5 m earlier, and from the
    map when the frame is mostly no-returns."""
    wall = ((0.26, -3.0, 0.0), (0.4, 3.0, 3.0))
    obst, expl = _maps([wall])
    res = _filter().filter(VelocityCommand(-0.4, 0.0, 0.0, 0.0, 0.0), POSE, _render([wall], POSE), obst, expl)
    assert res.velocity.vx_m_s == pytest.approx(-0.4)
    ahead = _filter().filter(FWD, POSE, _render([wall], POSE), obst, expl)
    assert ahead.velocity.vx_m_s == 0.0  # blank frame: the map
    f = _filter()
    back = Pose(-0.5, 0.0, 1.3, 0.0)
    f.filter(VelocityCommand(0.0, 0.0, 0.0, 0.0, 0.0), back, _render([wall], back), *_maps())
    remembered = f.filter(FWD, POSE, _render([wall], POSE), *_maps())  # map knows nothing: memory
    assert remembered.velocity.vx_m_s == 0.0


def test_no_descent_onto_furniture_near_the_band() -> None:
    """Over a mapped obstacle, descending is refused when the airframe is near the obstacle band's top,
    and allowed high above it or over free floor."""
    table = ((-0.5, -0.5, 0.0), (0.5, 0.5, 0.8))
    obst, expl = _maps([table])
    down = VelocityCommand(0.0, 0.0, -0.4, 0.0, 0.0)
    low = _filter().filter(down, Pose(0.0, 0.0, 2.0, 0.0), _render([], POSE), obst, expl)
    assert low.velocity.vz_m_s == 0.0 and low.action == "no_descent"
    high = _filter().filter(down, Pose(0.0, 0.0, 2.6, 0.0), _render([], POSE), obst, expl)
    assert high.velocity.vz_m_s == -0.4
    beside = _filter().filter(down, Pose(2.0, 0.0, 2.0, 0.0), _render([], POSE), obst, expl)
    assert beside.velocity.vz_m_s == -0.4


def test_disabled_filter_passes_the_setpoint() -> None:
    wall = ((0.3, -3.0, 0.0), (0.4, 3.0, 3.0))
    obst, expl = _maps([wall])
    res = _filter(SafetyConfig(enabled=False)).filter(FWD, POSE, _render([wall], POSE), obst, expl)
    assert res.velocity == FWD


def test_brakes_when_the_last_motion_runs_out_of_room() -> None:
    """After a full-speed setpoint towards +x, a wall appearing 0.6 m ahead makes the filter brake (no
    horizontal speed), even when the new setpoint points elsewhere; with room to stop it does not."""
    f = _filter()
    obst, expl = _maps()
    assert f.filter(FWD, POSE, _render([], POSE), obst, expl).velocity.vx_m_s == pytest.approx(1.0)
    wall = ((0.6, -3.0, 0.0), (0.7, 3.0, 3.0))
    side = VelocityCommand(0.0, 1.0, 0.0, 0.5, 0.0)
    res = f.filter(side, POSE, _render([wall], POSE), *_maps([wall]))
    assert res.action == "braked" and res.velocity.vx_m_s == 0.0 and res.velocity.vy_m_s == 0.0
    assert res.velocity.yaw_rate_rad_s == 0.5
    f2 = _filter()
    f2.filter(VelocityCommand(0.3, 0.0, 0.0, 0.0, 0.0), POSE, _render([], POSE), obst, expl)
    calm = f2.filter(side, POSE, _render([wall], POSE), *_maps([wall]))
    assert calm.action != "braked"


def test_map_near_counts_a_mapped_jamb_the_pitched_camera_cannot_see() -> None:
    """A door jamb at the drone's height 0.2 m beside the flight line, 0.35 m ahead, known only to the
    map (the camera, pitched 30 deg down, sees only floor): by default in-view motion ignores the map
    and goes on at full speed; with ``map_near_m`` the jamb is in the corridor and the drone slows."""
    pitched = Pose(0.0, 0.0, 1.5, 0.0, cam_pitch_rad=math.radians(-30.0))
    jamb = ((0.35, 0.15, 0.0), (0.45, 0.3, 2.2))
    obst, expl = _maps([jamb])
    depth = np.full((CAM.height_px, CAM.width_px), 1.2, dtype=np.float32)  # returns, none in the band
    default = _filter().filter(FWD, pitched, depth, obst, expl)
    near = _filter(CFG.model_copy(update={"map_near_m": 0.3})).filter(FWD, pitched, depth, obst, expl)
    assert default.velocity.vx_m_s == pytest.approx(1.0)
    assert near.velocity.vx_m_s < 0.8 and near.action == "slowed"
    assert near.free_m < 0.35


def test_map_side_counts_a_mapped_corner_beside_the_flight_line() -> None:
    """Third round: a wall corner at the drone's height 0.25 m beside the flight line, 0.5 m ahead, 27
    deg off the camera axis (outside its 42 deg view, so no depth point ever shows it at this range),
    known to the map. With map_near_m alone (0.1 m: only cells within 0.42 m of the drone) the corner
    is ignored and the drone flies on at 1 m/s into it (the traced contacts at 2 m altitude, dev seed
    37); with ``map_side_m`` 0.8 map cells outside the view within 0.8 m count and the drone slows
    so it can stop before touching it."""
    pitched = Pose(0.0, 0.0, 2.0, 0.0, cam_pitch_rad=math.radians(-30.0))
    corner = ((0.45, -0.35, 0.0), (0.95, -0.25, 2.6))  # its tip 0.5 m ahead, 0.25 m right of the line
    obst, expl = _maps([corner])
    depth = np.full((CAM.height_px, CAM.width_px), 2.5, dtype=np.float32)  # floor returns, none in the band
    near_only = _filter(CFG.model_copy(update={"map_near_m": 0.1})).filter(FWD, pitched, depth, obst, expl)
    default_cfg = SafetyConfig(guide_angle_deg=0.0, map_side_m=0.8)  # the value tried (off by default)
    side = _filter(default_cfg).filter(FWD, pitched, depth, obst, expl)
    assert near_only.velocity.vx_m_s == pytest.approx(1.0) and near_only.action == "clear"
    assert side.action == "slowed"
    assert side.free_m < 0.45
    v = side.velocity.vx_m_s
    assert v <= stopping_speed_m_s(side.free_m, default_cfg.reaction_s, default_cfg.brake_accel_m_s2) + 1e-9
    # a side cell beyond the corridor (its radius and half a cell, 0.345 m) does not slow it
    beside = ((0.35, -0.45, 0.0), (0.5, -0.36, 2.6))  # cell centres 0.375 m and more right of the line
    assert _filter(default_cfg).filter(FWD, pitched, depth, _maps([beside])[0], expl).action == "clear"
    # a cell inside the camera's view at the same range is left to the depth frame (drift-smeared map)
    ahead = ((0.55, -0.12, 0.0), (0.95, -0.08, 2.6))  # 8 deg off the axis, in view
    obst2, _ = _maps([ahead])
    in_view = _filter(default_cfg.model_copy(update={"map_near_m": 0.0}))
    assert in_view.filter(FWD, pitched, depth, obst2, expl).action == "clear"


def test_guidance_slides_past_a_post_instead_of_stalling() -> None:
    """A post 0.1 m left of the flight line, 0.5 m ahead, limits straight flight; with guide_angle_deg
    the filter flies a direction to the right that makes more progress along the setpoint than the
    straight limited speed, and the post is clear of that direction's corridor further than straight."""
    post = ((0.5, 0.05, 0.0), (0.6, 0.15, 2.2))
    obst, expl = _maps()
    depth = _render([post], POSE)
    straight = _filter().filter(FWD, POSE, depth, obst, expl)
    guided = _filter(CFG.model_copy(update={"guide_angle_deg": 45.0})).filter(FWD, POSE, depth, obst, expl)
    assert straight.action == "slowed"
    assert guided.action == "guided"
    assert guided.velocity.vy_m_s < 0.0  # away from the post
    assert guided.velocity.vx_m_s > straight.velocity.vx_m_s  # more progress along +x
    assert guided.free_m > straight.free_m
    assert math.hypot(guided.velocity.vx_m_s, guided.velocity.vy_m_s) <= 1.0 + 1e-9
    assert guided.velocity.yaw_rate_rad_s == FWD.yaw_rate_rad_s


def test_guidance_does_nothing_when_straight_is_clear_or_no_side_is_better() -> None:
    """Nothing ahead: the setpoint passes as it is; a wall across the whole view: every side direction
    is as blocked, so the filter only slows."""
    obst, expl = _maps()
    cfg = CFG.model_copy(update={"guide_angle_deg": 45.0})
    clear = _filter(cfg).filter(FWD, POSE, _render([], POSE), obst, expl)
    assert clear.action == "clear" and clear.velocity.vx_m_s == pytest.approx(1.0)
    wall = ((0.8, -3.0, 0.0), (1.0, 3.0, 3.0))
    walled = _filter(cfg).filter(FWD, POSE, _render([wall], POSE), obst, expl)
    assert walled.action in ("slowed", "stopped")
    assert walled.velocity.vy_m_s == 0.0


def test_peers_are_obstacles_in_the_corridor_when_enabled() -> None:
    """With peer_margin_m a peer 1.2 m ahead limits the speed to what stops short of its disc (its
    airframe radius plus the margin beyond our corridor); moving away from a peer that is already
    too close is not limited; with the default (0) peers change nothing."""
    depth = _render([], POSE)
    obst, expl = _maps()
    peer = np.array([[POSE.x_m + 1.2, POSE.y_m]])
    on = SafetyConfig(guide_angle_deg=0.0, map_near_m=0.0, map_side_m=0.0, peer_margin_m=0.3)
    res = _filter(on).filter(FWD, POSE, depth, obst, expl, peer)
    assert res.free_m == pytest.approx(1.2 - (R + R_AIR + 0.3), abs=1e-6)
    assert res.action == "slowed" and res.velocity.vx_m_s < FWD.vx_m_s
    close = np.array([[POSE.x_m - 0.3, POSE.y_m]])  # behind, inside the disc
    away = _filter(on).filter(FWD, POSE, depth, obst, expl, close)
    assert away.velocity.vx_m_s == pytest.approx(FWD.vx_m_s)
    off = _filter().filter(FWD, POSE, depth, obst, expl, peer)
    assert off.velocity == _filter().filter(FWD, POSE, depth, obst, expl).velocity


def test_a_crossing_peer_counts_along_its_path() -> None:
    """A peer 1.0 m ahead and 1.0 m to the left, flying across our line at 1 m/s: by its position
    alone it is not in the corridor; with its velocity, its path over the next second crosses the
    line 1.0 m ahead and the speed is limited to stop short of it. A peer flying away from the line
    does not limit us."""
    depth = _render([], POSE)
    obst, expl = _maps()
    on = SafetyConfig(guide_angle_deg=0.0, map_near_m=0.0, map_side_m=0.0, peer_margin_m=0.1)
    crossing = np.array([[POSE.x_m + 1.0, POSE.y_m + 1.0, 0.0, -1.0]])
    res = _filter(on).filter(FWD, POSE, depth, obst, expl, crossing)
    assert res.action == "slowed" and res.velocity.vx_m_s < FWD.vx_m_s
    assert res.free_m == pytest.approx(1.0 - (R + R_AIR + 0.1), abs=0.02)
    position_only = _filter(on).filter(FWD, POSE, depth, obst, expl, crossing[:, :2])
    assert position_only.action == "clear" and position_only.velocity.vx_m_s == pytest.approx(FWD.vx_m_s)
    leaving = np.array([[POSE.x_m + 1.0, POSE.y_m + 1.0, 0.0, 1.0]])
    assert _filter(on).filter(FWD, POSE, depth, obst, expl, leaving).action == "clear"
    no_predict = on.model_copy(update={"peer_predict_s": 0.0})
    assert _filter(no_predict).filter(FWD, POSE, depth, obst, expl, crossing).action == "clear"


def test_a_jerk_limited_brake_needs_more_room() -> None:
    """With a deceleration ramp (jerk) the stopping distance is longer (0.57 m from 0.75 m/s at 2.5 m/s^2
    and 5 m/s^3 after 0.4 s; 0.41 m without), the allowed speed lower, and that speed stops exactly
    within the free distance; without a jerk the closed form is unchanged."""
    from companion.core.safety import stopping_distance_m

    assert stopping_distance_m(0.75, 0.4, 2.5, 5.0) == pytest.approx(0.574, abs=1e-3)
    assert stopping_distance_m(0.75, 0.4, 2.5) == pytest.approx(0.4125)
    assert stopping_distance_m(0.2, 0.0, 2.5, 5.0) == pytest.approx(
        (2 / 3) * 0.2 * math.sqrt(0.08)
    )  # ramp only
    for free in (0.05, 0.3, 0.6, 1.5):
        v = stopping_speed_m_s(free, 0.4, 2.5, 5.0)
        assert v < stopping_speed_m_s(free, 0.4, 2.5)
        assert stopping_distance_m(v, 0.4, 2.5, 5.0) == pytest.approx(free, abs=1e-6)
        assert stopping_distance_m(stopping_speed_m_s(free, 0.4, 2.5), 0.4, 2.5) == pytest.approx(free)


def test_recovery_backs_away_from_a_wall_inside_the_clearance() -> None:
    """0.2 m from a wall ahead (inside the 0.32 m clearance disc; the frame that saw it 0.5 m earlier
    is remembered), the setpoint toward the wall is stopped; with recovery on the drone backs away
    from the wall (-x) at the recovery speed into mapped free space, keeping its yaw rate; off, it
    stays stopped. Into unexplored space behind, there is no way out and it stays stopped."""
    wall = ((0.2, -3.0, 0.0), (0.4, 3.0, 3.0))
    back = Pose(-0.5, 0.0, 1.3, 0.0)
    cmd = VelocityCommand(0.6, 0.0, 0.0, 0.3, 0.0)
    cfg_on = CFG.model_copy(update={"recover_speed_m_s": 0.2})
    for cfg, explored_box, expect_vx in (
        (CFG, None, 0.0),
        (cfg_on, None, -0.2),
        (cfg_on, ((0.0, -3.0), (3.0, 3.0)), 0.0),
    ):
        f = _filter(cfg)
        obst, expl = _maps([wall], explored_box)
        f.filter(VelocityCommand(0.0, 0.0, 0.0, 0.0, 0.0), back, _render([wall], back), obst, expl)
        res = f.filter(cmd, POSE, _render([wall], POSE), obst, expl)
        speed = math.hypot(res.velocity.vx_m_s, res.velocity.vy_m_s)
        assert speed == pytest.approx(abs(expect_vx), abs=1e-6), (cfg.recover_speed_m_s, explored_box)
        if expect_vx:  # straight away from the wall, within one 15 deg step
            assert math.degrees(math.atan2(res.velocity.vy_m_s, -res.velocity.vx_m_s)) == pytest.approx(
                0, abs=15
            )
        assert res.velocity.yaw_rate_rad_s == cmd.yaw_rate_rad_s
        assert res.action == ("recovered" if expect_vx else "stopped")


def test_recovery_leaves_a_drone_with_clearance_alone() -> None:
    """A hover 0.5 m from a wall (outside the clearance disc) is not moved; a corner inside the disc
    on two sides pushes the drone out diagonally, away from both walls."""
    cfg = CFG.model_copy(update={"recover_speed_m_s": 0.2})
    hover = VelocityCommand(0.0, 0.0, 0.0, 0.0, 0.0)
    far = ((0.5, -3.0, 0.0), (0.7, 3.0, 3.0))
    res = _filter(cfg).filter(hover, POSE, _render([far], POSE), *_maps([far]))
    assert res.action == "clear" and res.velocity.vx_m_s == 0.0 and res.velocity.vy_m_s == 0.0
    # a wall 0.2 m ahead (+x) and one 0.2 m to the right (-y, out of view: from the map)
    ahead = ((0.2, -3.0, 0.0), (0.4, 3.0, 3.0))
    right = ((-3.0, -0.4, 0.0), (3.0, -0.2, 3.0))
    f = _filter(cfg)
    back = Pose(-0.5, 0.3, 1.3, 0.0)  # clear of both: the frame that saw the wall ahead
    obst, expl = _maps([ahead, right])
    assert f.filter(hover, back, _render([ahead, right], back), obst, expl).action == "clear"
    res = f.filter(hover, POSE, _render([ahead, right], POSE), obst, expl)
    assert res.action == "recovered"
    assert res.velocity.vx_m_s < 0.0 and res.velocity.vy_m_s > 0.0
    assert math.hypot(res.velocity.vx_m_s, res.velocity.vy_m_s) == pytest.approx(0.2, abs=1e-6)

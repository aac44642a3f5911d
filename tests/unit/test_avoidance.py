"""The emulated autopilots' obstacle avoidance (sitl/autopilot/avoidance.py), pure functions."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as m2

from sitl.autopilot.avoidance import (
    Proximity,
    ardupilot_limit,
    parse_obstacle_distance,
    px4_limit,
    sqrt_controller,
)

MAV = m2.MAVLink(None, srcSystem=201, srcComponent=191)


def msg(distances: list[int], frame: int = m2.MAV_FRAME_BODY_FRD) -> m2.MAVLink_message:
    return MAV.obstacle_distance_encode(0, 4, distances, 5, 50, 500, 5.0, 0.0, frame)


def wall_ahead(d_cm: int, now_s: float = 0.0) -> Proximity:
    d = [501] * 72
    d[0] = d_cm
    p = parse_obstacle_distance(msg(d), now_s)
    assert p is not None
    return p


def test_parse_spec_values() -> None:
    d = [501] * 72
    d[0], d[1], d[2] = 120, 65535, 10  # obstacle, unknown, below min_distance (invalid)
    p = parse_obstacle_distance(msg(d), 3.0)
    assert p is not None and p.body and p.received_s == 3.0
    assert p.distance_m[0] == 1.2 and math.isnan(p.distance_m[1]) and math.isnan(p.distance_m[2])
    assert math.isinf(p.distance_m[3])
    assert p.angle_rad[18] == math.radians(90)
    assert parse_obstacle_distance(msg(d, frame=m2.MAV_FRAME_BODY_NED), 0.0) is None  # unsupported frame


def test_body_frame_sector_follows_the_heading() -> None:
    p = wall_ahead(100)
    # heading north (ENU yaw 90 deg): sector 0 points +y; sector 18 (right) points +x
    dirs = p.directions_enu(math.pi / 2)
    assert np.allclose(dirs[0], [0, 1], atol=1e-9) and np.allclose(dirs[18], [1, 0], atol=1e-9)


def test_px4_stops_cp_dist_short_and_off_when_negative() -> None:
    p = wall_ahead(100)
    v, hit = px4_limit((1.0, 0.0), 0.0, p, 0.1, 1.0, 0.4, 4.0, False, 1.0)
    assert hit and v == (0.0, 0.0)  # at CP_DIST: no further
    v, _ = px4_limit((-1.0, 0.0), 0.0, p, 0.1, 1.0, 0.4, 4.0, True, 1.0)
    assert v == (-1.0, 0.0)  # away from it: free (data behind says no obstacle)
    v, hit = px4_limit((1.0, 0.0), 0.0, p, 0.1, -1.0, 0.4, 4.0, False, 1.0)
    assert v == (1.0, 0.0) and not hit


def test_px4_no_data_and_stale_block_unless_go_no_data() -> None:
    d = [501] * 72
    d[0] = 65535
    p = parse_obstacle_distance(msg(d), 0.0)
    assert px4_limit((1.0, 0.0), 0.0, p, 0.1, 0.5, 0.4, 4.0, False, 1.0)[0] == (0.0, 0.0)
    assert px4_limit((1.0, 0.0), 0.0, p, 0.1, 0.5, 0.4, 4.0, True, 1.0)[0] == (1.0, 0.0)
    fresh = wall_ahead(400, now_s=0.0)
    assert px4_limit((1.0, 0.0), 0.0, fresh, 0.4, 0.5, 0.4, 4.0, False, 1.0)[0] == (1.0, 0.0)
    assert px4_limit((1.0, 0.0), 0.0, fresh, 0.6, 0.5, 0.4, 4.0, False, 1.0)[0] == (0.0, 0.0)  # > 0.5 s


def test_ardupilot_slide_keeps_the_parallel_part_stop_scales_all() -> None:
    p = wall_ahead(100)  # heading +x, wall 1 m ahead, margin 1 m: no closer
    v, hit = ardupilot_limit((0.7, 0.7), 0.0, p, 0.1, 1.0, 3.0, False, 1.0)
    assert hit and v[0] == 0.0 and v[1] == 0.7  # slide along the wall
    v, _ = ardupilot_limit((0.7, 0.7), 0.0, p, 0.1, 1.0, 3.0, True, 1.0)
    assert v == (0.0, 0.0)  # stop
    assert ardupilot_limit((0.7, 0.7), 0.0, p, 0.7, 1.0, 3.0, True, 1.0)[0] == (0.7, 0.7)  # stale: ignored
    assert ardupilot_limit((1.0, 0.0), 0.0, None, 0.0, 1.0, 3.0, True, 1.0)[0] == (1.0, 0.0)


def test_sqrt_controller_is_continuous() -> None:
    a, kp = 3.0, 1.0
    joint = a / kp**2
    assert sqrt_controller(joint, kp, a) == math.sqrt(2 * a * (joint - joint / 2))
    assert sqrt_controller(-1.0, kp, a) == 0.0 and sqrt_controller(0.5, kp, a) == 0.5

"""The look-again rules of companion/core/verify.py: gimbal aim, field of view, the hit test, verdicts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import CameraConfig
from companion.core.types import Pose
from companion.core.verify import (
    GoalCheck,
    Verdict,
    aim_pitch_rad,
    aim_view,
    gimbal_steps_rad,
    in_view,
    near_goal,
    object_points,
    unoccluded,
)
from tests.unit.projection_scenes import Box, render_depth

CAM = CameraConfig()
STEPS = gimbal_steps_rad(CAM)


@pytest.mark.parametrize(
    ("target_z", "horiz", "want_deg"),
    [(1.5, 2.0, 0.0), (0.3, 0.7, -60.0), (0.8, 2.0, -30.0), (0.0, 0.05, -90.0), (9.0, 1.0, 30.0)],
)
def test_aim_pitch_takes_the_nearest_reachable_step(target_z: float, horiz: float, want_deg: float) -> None:
    """Camera at 1.5 m: a level target gives 0, a low one close by -60, straight below -90, and a
    target far above is clamped to the gimbal's +30 limit."""
    assert [round(math.degrees(p)) for p in STEPS] == [-90, -60, -30, 0, 30]
    got = aim_pitch_rad((0.0, 0.0, 1.5), (horiz, 0.0, target_z), STEPS)
    assert math.degrees(got) == pytest.approx(want_deg)


def test_in_view_needs_bearing_elevation_and_range() -> None:
    """In view: ahead within the fields of view and the depth range; not behind, not too far off the
    image's vertical centre, not closer than depth_min."""
    pose = Pose(0.0, 0.0, 1.5, yaw_rad=0.0, cam_pitch_rad=math.radians(-30))
    ahead_low = (1.5, 0.0, 1.5 - 1.5 * math.tan(math.radians(30)))
    assert in_view(pose, ahead_low, CAM)
    assert not in_view(pose, (-1.5, 0.0, ahead_low[2]), CAM)  # behind
    assert not in_view(pose, (1.5, 0.0, 1.5), CAM)  # level: 30 deg above the image centre
    assert not in_view(pose, (0.2, 0.0, 1.4), CAM)  # under depth_min_m
    assert not in_view(pose, (1.5, 1.5, ahead_low[2]), CAM)  # 45 deg to the side, beyond hfov/2


def _wall_depth(pose: Pose, x_wall_m: float) -> np.ndarray:
    """z-depth image of a wall facing the camera at x = ``x_wall_m`` (the analytic renderer, no floor)."""
    return render_depth([Box((x_wall_m, -50.0, -50.0), (x_wall_m + 0.1, 50.0, 50.0))], pose, CAM, floor=False)


def test_an_object_behind_a_wall_is_occluded() -> None:
    """A 0.4 m object 1.5 m ahead: seen when the frame's surface at its pixels lies at its points
    (or there is no return), hidden by a wall 0.3 m in front of it (more than the 0.15 m tolerance),
    not hidden by a wall behind it; an object outside the image is not seen either."""
    pose = Pose(0.0, 0.0, 1.5, yaw_rad=0.0, cam_pitch_rad=math.radians(-30))
    xs, ys = np.meshgrid(np.linspace(1.5, 1.9, 5), np.linspace(-0.2, 0.2, 5))
    pts = object_points(np.column_stack([xs.ravel(), ys.ravel()]), (0.2, 0.8))
    assert pts.shape == (75, 3) and set(np.round(pts[:, 2], 2)) == {0.35, 0.5, 0.65}
    assert unoccluded(pose, pts, _wall_depth(pose, 1.5), CAM, 0.15)  # its own front face
    assert unoccluded(pose, pts, _wall_depth(pose, 3.0), CAM, 0.15)  # a wall behind it
    assert unoccluded(pose, pts, np.zeros((CAM.height_px, CAM.width_px), np.float32), CAM, 0.15)  # no returns
    assert not unoccluded(pose, pts, _wall_depth(pose, 1.2), CAM, 0.15)  # a wall 0.3 m in front
    assert unoccluded(pose, pts, _wall_depth(pose, 1.2), CAM, 0.4)  # ... within a looser tolerance
    behind = pts * np.array([-1.0, 1.0, 1.0])
    assert not unoccluded(pose, behind, _wall_depth(pose, 3.0), CAM, 0.15)
    assert not unoccluded(pose, np.zeros((0, 3)), _wall_depth(pose, 3.0), CAM, 0.15)


def test_object_points_are_capped() -> None:
    """At most ``max_points`` footprint points, each at three heights, the first and last kept."""
    fp = np.column_stack([np.arange(100.0), np.zeros(100)])
    pts = object_points(fp, (1.0, 0.0), max_points=10)
    assert pts.shape == (30, 3) and pts[:10, 0].min() == 0.0 and pts[:10, 0].max() == 99.0
    assert np.allclose(sorted(set(pts[:, 2])), [0.25, 0.5, 0.75])


def test_near_goal_is_any_point_within_the_radius() -> None:
    pts = np.array([[3.0, 0.0], [1.9, 0.0]])
    assert near_goal(pts, (1.0, 0.0), 1.0)
    assert not near_goal(pts, (1.0, 0.0), 0.8)
    assert not near_goal(np.zeros((0, 2)), (0.0, 0.0), 5.0)


def test_verdicts() -> None:
    """2 hits verify, 3 misses reject, whichever comes first; at the deadline the majority decides and
    a tie or no answer keeps the confirmation."""
    c = GoalCheck((1.0, 2.0, 0.5), start_tick=10, need_hits=2, need_misses=3, max_ticks=24)
    assert c.xy_m == (1.0, 2.0)
    for hit in (False, True, False):
        c.record(hit)
    assert c.verdict(11) is Verdict.PENDING
    c.record(True)
    assert c.verdict(11) is Verdict.VERIFIED
    r = GoalCheck((0.0, 0.0, 0.5), 0, 2, 3, 24)
    for hit in (False, True, False, False):
        r.record(hit)
    assert r.verdict(1) is Verdict.REJECTED
    t = GoalCheck((0.0, 0.0, 0.5), 0, 2, 3, 24)
    assert t.verdict(23) is Verdict.PENDING
    assert t.verdict(24) is Verdict.VERIFIED  # no answer in 24 ticks: the confirmation stands
    t.record(False)
    assert t.verdict(24) is Verdict.REJECTED
    t.record(True)
    assert t.verdict(24) is Verdict.VERIFIED  # a tie


def test_in_view_counts_an_object_whose_extent_reaches_into_the_frame() -> None:
    """A tall object whose middle lies below the field of view is in view when its top reaches into it
    (the 30 deg gimbal steps leave the middle outside the 24 deg vertical field often); a low one is not."""
    pose = Pose(0.0, 0.0, 1.5, yaw_rad=0.0, cam_pitch_rad=0.0)
    centre = (1.0, 0.0, 0.6)  # 42 deg below the axis
    assert not in_view(pose, centre, CAM)
    assert in_view(pose, centre, CAM, z_range_m=(0.0, 1.4))  # its top is 6 deg below the axis
    assert not in_view(pose, centre, CAM, z_range_m=(0.0, 1.0))  # top 27 deg below: outside


def test_aim_view_changes_height_to_centre_an_object_between_gimbal_steps() -> None:
    """An object 47 deg below a camera at 1.5 m lies between the -30 and -60 deg steps (outside both
    12 deg half fields): the aim keeps a step and moves the camera to the height that centres it, the
    nearest such height within the limits; with no feasible height it falls back to the nearest step."""
    cam_xyz, obj = (0.0, 0.0, 1.5), (0.86, 0.0, 0.57)
    pitch, z = aim_view(cam_xyz, obj, STEPS, 0.5, 2.1)
    assert math.degrees(pitch) == pytest.approx(-30.0)
    assert z == pytest.approx(0.57 + 0.86 * math.tan(math.radians(30.0)))  # 1.07 m, 0.43 m down
    elev = math.degrees(math.atan2(obj[2] - z, 0.86))
    assert elev == pytest.approx(-30.0)
    p2, z2 = aim_view(cam_xyz, obj, STEPS, 1.4, 2.1)  # may not go below 1.4 m: -60 deg from 2.06 m
    assert math.degrees(p2) == pytest.approx(-60.0) and z2 == pytest.approx(
        0.57 + 0.86 * math.tan(math.radians(60))
    )
    p3, z3 = aim_view(cam_xyz, obj, STEPS, 1.45, 1.55)  # nothing feasible: stay, nearest step
    assert z3 == 1.5 and p3 == aim_pitch_rad(cam_xyz, obj, STEPS)


def test_a_fixed_camera_aims_by_height_only() -> None:
    """With one pitch (no gimbal) the aim keeps it and moves the camera to the height that centres the object."""
    fixed = [math.radians(-30.0)]
    pitch, z = aim_view((0.0, 0.0, 1.5), (2.0, 0.0, 0.4), fixed, 0.5, 2.1)
    assert pitch == fixed[0] and z == pytest.approx(0.4 + 2.0 * math.tan(math.radians(30.0)))
    assert aim_pitch_rad((0.0, 0.0, 1.5), (2.0, 0.0, 3.0), fixed) == fixed[0]
    with pytest.raises(ValueError, match="pitch"):
        aim_pitch_rad((0.0, 0.0, 1.5), (2.0, 0.0, 3.0), [])

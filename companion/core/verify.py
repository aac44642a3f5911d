"""Looking again before a STOP (issue 15): aim the camera at a goal and decide from fresh answers.

A goal confirmed from afar (two gated answers in a row, often 2-4 m away) can be a confusion with a
similar object or a ghost detection. Before declaring it, the drone at the goal's viewpoint turns to
the object, points the gimbal at it and asks the detector again. :class:`GoalCheck` counts the
answers about frames that had the object in view: a *hit* is a gated detection whose projected mask
comes within ``radius_m`` of the object, a *miss* any other answer. ``hits`` hits verify the goal,
``misses`` misses reject it; when ``max_ticks`` pass first, the majority decides (a tie, and no
answer at all, keep the earlier confirmation: the check never turns a detector outage into a lost goal).

With a detector that errs independently from frame to frame, a hit rate p_true near the object and
p_false at a confusion give a verification probability of P(>= hits successes before misses
failures). For the defaults (3 and 4) and the SITL model's rates at about 1 m that is 0.998 for a true
goal (p_true ~ 0.89) and 0.002 for a confusion (p_false ~ 0.05); under the hard profile
(configs/eval/hard_detector.yaml: p_true ~ 0.75, p_false ~ 0.15) 0.96 and 0.05. A real detector's
errors on near-identical frames are correlated, so the check counts for less there: it is a close,
aimed second look, not a proof.

Everything here is pure: world ENU metres and radians in, verdicts out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from companion.config import CameraConfig
from companion.core.projection import camera_rotation
from companion.core.types import Pose, wrap_angle

__all__ = [
    "GoalCheck",
    "Verdict",
    "aim_pitch_rad",
    "aim_view",
    "gimbal_steps_rad",
    "in_view",
    "near_goal",
    "object_points",
    "unoccluded",
]


class Verdict(StrEnum):
    """Where a check stands."""

    PENDING = "pending"
    VERIFIED = "verified"
    REJECTED = "rejected"


def gimbal_steps_rad(camera: CameraConfig) -> list[float]:
    """The gimbal pitches (rad, positive up) the camera can take: multiples of ``pitch_step_deg``
    within ``pitch_min_deg`` .. ``pitch_max_deg`` (the paper's LOOK_UP / LOOK_DOWN actions)."""
    step = camera.pitch_step_deg
    lo = math.ceil(camera.pitch_min_deg / step - 1e-9)
    hi = math.floor(camera.pitch_max_deg / step + 1e-9)
    return [math.radians(k * step) for k in range(lo, hi + 1)]


def aim_pitch_rad(
    cam_xyz_m: tuple[float, float, float],
    target_xyz_m: tuple[float, float, float],
    pitches_rad: Sequence[float],
) -> float:
    """Of ``pitches_rad`` (the reachable gimbal pitches, rad, positive up; one for a fixed camera),
    the one that puts ``target_xyz_m`` nearest the image centre."""
    if not pitches_rad:
        raise ValueError("no reachable camera pitch")
    dx, dy = target_xyz_m[0] - cam_xyz_m[0], target_xyz_m[1] - cam_xyz_m[1]
    want = math.atan2(target_xyz_m[2] - cam_xyz_m[2], math.hypot(dx, dy))
    return min(pitches_rad, key=lambda p: (abs(p - want), p))


def aim_view(
    cam_xyz_m: tuple[float, float, float],
    target_xyz_m: tuple[float, float, float],
    pitches_rad: Sequence[float],
    z_min_m: float,
    z_max_m: float,
) -> tuple[float, float]:
    """Gimbal pitch (rad) and camera height (world z, m) that put ``target_xyz_m`` on the optical axis
    from the current horizontal position: of ``pitches_rad`` (reachable pitches; those from level to
    60 deg down are used, or the one of a fixed camera), the one whose height lies in [``z_min_m``,
    ``z_max_m``] nearest the current one. The 30 deg steps and a 24 deg vertical field leave bands of
    elevation no step sees, and a fixed camera sees one band only: a height change closes them. None
    feasible: the nearest pitch from the current height (:func:`aim_pitch_rad`)."""
    d = math.hypot(target_xyz_m[0] - cam_xyz_m[0], target_xyz_m[1] - cam_xyz_m[1])
    usable = [p for p in pitches_rad if -math.radians(60.0) - 1e-9 <= p <= 1e-9] or list(pitches_rad)
    best: tuple[float, float] | None = None
    for p in usable:
        if abs(p) >= math.radians(89.0):
            continue
        z = target_xyz_m[2] - d * math.tan(p)
        if z_min_m <= z <= z_max_m and (best is None or abs(z - cam_xyz_m[2]) < abs(best[1] - cam_xyz_m[2])):
            best = (p, z)
    if best is None:
        return aim_pitch_rad(cam_xyz_m, target_xyz_m, pitches_rad), cam_xyz_m[2]
    return best


def in_view(
    pose: Pose,
    target_xyz_m: tuple[float, float, float],
    camera: CameraConfig,
    margin_frac: float = 0.8,
    z_range_m: tuple[float, float] | None = None,
) -> bool:
    """True when the object at ``target_xyz_m`` is in the camera's view at ``pose`` (yaw and gimbal
    pitch; the airframe's roll and pitch are small and ignored): its centre within ``margin_frac`` of
    the half horizontal field of view and in depth range, and its vertical extent ``z_range_m``
    (world heights, m; None: the centre's height alone) overlapping ``margin_frac`` of the vertical one."""
    dx, dy = target_xyz_m[0] - pose.x_m, target_xyz_m[1] - pose.y_m
    horiz = math.hypot(dx, dy)
    rng = math.hypot(horiz, target_xyz_m[2] - pose.z_m)
    if not camera.depth_min_m <= rng <= camera.depth_max_m:
        return False
    bearing = abs(wrap_angle(math.atan2(dy, dx) - pose.yaw_rad))
    if bearing > margin_frac * math.radians(camera.hfov_deg) / 2.0:
        return False
    lo_z, hi_z = z_range_m if z_range_m is not None else (target_xyz_m[2], target_xyz_m[2])
    half_v = margin_frac * math.radians(camera.vfov_deg) / 2.0
    lo = math.atan2(min(lo_z, hi_z) - pose.z_m, horiz)
    hi = math.atan2(max(lo_z, hi_z) - pose.z_m, horiz)
    return bool(hi >= pose.cam_pitch_rad - half_v and lo <= pose.cam_pitch_rad + half_v)


def object_points(
    footprint_xy_m: NDArray[np.floating], z_range_m: tuple[float, float], max_points: int = 48
) -> NDArray[np.float64]:
    """World points (N, 3), m, standing for an object in the occlusion test: up to ``max_points`` of
    its footprint points (N, 2), evenly taken, each at the quarter, middle and three quarters of its
    vertical extent ``z_range_m``."""
    xy = np.asarray(footprint_xy_m, dtype=np.float64).reshape(-1, 2)
    if xy.shape[0] > max_points:
        xy = xy[np.linspace(0, xy.shape[0] - 1, max_points).round().astype(np.int64)]
    lo, hi = min(z_range_m), max(z_range_m)
    zs = [lo + 0.25 * (hi - lo), 0.5 * (lo + hi), lo + 0.75 * (hi - lo)]
    return np.concatenate([np.column_stack([xy, np.full(xy.shape[0], z)]) for z in zs])


def unoccluded(
    pose: Pose,
    points_xyz_m: NDArray[np.floating],
    depth_m: NDArray[np.floating],
    camera: CameraConfig,
    tol_m: float,
) -> bool:
    """True when the z-depth frame ``depth_m`` (H, W), m, taken at ``pose`` can show the object whose
    points are ``points_xyz_m`` (N, 3, world m): at least one point projects into the image within
    the camera's depth range, and at its pixel the frame holds either no valid return or a surface
    no nearer than the point less ``tol_m``. False when every such pixel shows something nearer
    (a wall or furniture between the camera and the object) or no point is in the image: an answer
    about such a frame says nothing about the object. The camera sits at the pose's position, as in
    :func:`companion.core.projection.mask_points_world`."""
    pts = np.asarray(points_xyz_m, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(depth_m)
    if pts.shape[0] == 0 or d.shape != (camera.height_px, camera.width_px):
        return False
    rel = pts - np.array([pose.x_m, pose.y_m, pose.z_m])
    opt = rel @ camera_rotation(pose)  # rows: R^T (world -> optical)
    z = opt[:, 2]
    front = (z >= camera.depth_min_m) & (z <= camera.depth_max_m)
    if not front.any():
        return False
    f = camera.focal_px
    u = np.round(opt[front, 0] / z[front] * f + (camera.width_px - 1) / 2.0).astype(np.int64)
    v = np.round(opt[front, 1] / z[front] * f + (camera.height_px - 1) / 2.0).astype(np.int64)
    zf = z[front]
    inside = (u >= 0) & (u < camera.width_px) & (v >= 0) & (v < camera.height_px)
    if not inside.any():
        return False
    measured = d[v[inside], u[inside]].astype(np.float64)
    valid = np.isfinite(measured) & (measured >= camera.depth_min_m) & (measured <= camera.depth_max_m)
    return bool(np.any(~valid | (measured >= zf[inside] - tol_m)))


def near_goal(points_xy_m: NDArray[np.floating], goal_xy_m: tuple[float, float], radius_m: float) -> bool:
    """True when any of the (N, 2) world points lies within ``radius_m`` of ``goal_xy_m``."""
    p = np.asarray(points_xy_m, dtype=np.float64).reshape(-1, 2)
    if p.shape[0] == 0:
        return False
    d2 = (p[:, 0] - goal_xy_m[0]) ** 2 + (p[:, 1] - goal_xy_m[1]) ** 2
    return bool(d2.min() <= radius_m * radius_m)


@dataclass(slots=True)
class GoalCheck:
    """One goal's check: the object at ``xyz_m`` (world, m; z the middle of its vertical extent
    ``z_range_m``), started on subtask tick ``start_tick``; ``need_hits`` / ``need_misses`` decide and
    ``max_ticks`` is the longest it may take."""

    xyz_m: tuple[float, float, float]
    start_tick: int
    need_hits: int
    need_misses: int
    max_ticks: int
    z_range_m: tuple[float, float] | None = None
    footprint_xy_m: NDArray[np.float64] | None = (
        None  # (N, 2) world m: the object's map cells, for the occlusion test
    )
    hits: int = 0
    misses: int = 0
    hit_range_m: float = math.inf  # the nearest any hit's mask came to the camera, horizontal m

    @property
    def xy_m(self) -> tuple[float, float]:
        """The object's position on the map, m."""
        return (self.xyz_m[0], self.xyz_m[1])

    def record(self, hit: bool) -> None:
        """Count one answer about a frame that had the object in view."""
        if hit:
            self.hits += 1
        else:
            self.misses += 1

    def verdict(self, tick: int) -> Verdict:
        """The decision on subtask tick ``tick`` (see the module docstring for the rule)."""
        if self.hits >= self.need_hits:
            return Verdict.VERIFIED
        if self.misses >= self.need_misses:
            return Verdict.REJECTED
        if tick - self.start_tick >= self.max_ticks:
            return Verdict.REJECTED if self.misses > self.hits else Verdict.VERIFIED
        return Verdict.PENDING

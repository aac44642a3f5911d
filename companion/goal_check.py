"""The look again before the STOP (issue 15), for one drone: which object to check, how its answers
count, and what a rejection drops.

The decision rule is pure (:class:`companion.core.verify.GoalCheck`); this class ties it to the
drone's maps and its subtask state: the object to look at (the goal channel's largest blob, with
the confirming mask's heights), which live answers count for a running check, and the objects a
check rejected (their goal cells are dropped for the subtask, also when peers' maps bring them
back), and what the drone does at the viewpoint each tick (:meth:`GoalChecker.decide`: look, settle,
STOP or allocate again). The Agent turns that into commands; the check's state lives in
its :class:`~companion.agent.SubtaskState` (``check``, ``check_target``, ``rejected``), so a new
prompt forgets it whole.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

from companion.config import CompanionConfig
from companion.core.goal import blob_near, disc_cells, largest_blob
from companion.core.grid import GridGeometry
from companion.core.projection import mask_points_world
from companion.core.semantic_map import SEMANTIC_BASE, SemanticMap
from companion.core.types import Pose
from companion.core.verify import GoalCheck, Verdict, aim_view, in_view, near_goal, object_points, unoccluded
from companion.perception.gate import ConfirmationGate
from companion.perception.protocol import Detection

if TYPE_CHECKING:
    from companion.agent import SubtaskState

__all__ = ["CheckStep", "GoalChecker"]

log = logging.getLogger(__name__)

GOAL_CHANNEL = SEMANTIC_BASE  # slot 0
XY = tuple[float, float]


@dataclass(frozen=True, slots=True)
class CheckStep:
    """What a drone at a goal's viewpoint does this tick (:meth:`GoalChecker.decide`).

    ``look``: keep looking (turn to the object at ``object_xy``, aim the camera); ``settle``: the
    check verified the goal, hover until at rest; ``stop``: STOP here, the goal point ``goal_xy``
    and the object ``object_xy`` (world m); ``reallocate``: the check is over without a STOP (the
    goal rejected, a held view that did not hold, no goal cells left, or the drone came to rest too
    far from where it checked) and the drone allocates again now."""

    kind: Literal["look", "settle", "stop", "reallocate"]
    goal_xy: XY | None = None
    object_xy: XY | None = None


class GoalChecker:
    """One drone's goal checks (module docstring). ``maps`` are the maps whose goal channel a
    rejection clears (the drone's own and the fused one); ``stats`` is the Agent's counter."""

    def __init__(
        self,
        cfg: CompanionConfig,
        geometry: GridGeometry,
        maps: tuple[SemanticMap, ...],
        stats: Counter[str],
    ) -> None:
        self.cfg = cfg
        self.geometry = geometry
        self.maps = maps
        self.stats = stats

    # ---------------------------------------------------------------- the object and its height
    def z_range(self, z_range_m: tuple[float, float] | None) -> tuple[float, float]:
        """A measured vertical extent, else floor to twice ``verify.default_z_m`` (world m)."""
        if z_range_m is not None:
            return z_range_m
        floor = self.cfg.map.floor_z_m
        return (floor, floor + 2.0 * self.cfg.verify.default_z_m)

    def goal_object(
        self, semantic_map: SemanticMap, st: SubtaskState, near_xy: XY | None = None
    ) -> tuple[tuple[float, float, float], tuple[float, float], NDArray[np.float64]] | None:
        """The object to look at: the centroid of the goal-channel blob nearest ``near_xy`` (the
        viewpoint planned to it; None: the largest blob), with the vertical extent of the confirming
        mask's points (else :meth:`z_range`'s default), its middle as the height, and the blob's
        cells as world points (N, 2) (world m); None when the goal channel is empty."""
        goal = semantic_map.data[GOAL_CHANNEL]
        if near_xy is None:
            blob = largest_blob(goal)
        else:
            r, c = self.geometry.world_to_cell(*near_xy)
            blob = blob_near(goal, (float(r), float(c)))
        if blob is None:
            return None
        x, y = self.geometry.cell_to_world(*blob[1])
        zr = self.z_range(st.goal_z_range_m)
        fx, fy = self.geometry.cell_to_world(blob[0][:, 0], blob[0][:, 1])
        footprint = np.column_stack([np.asarray(fx, dtype=np.float64), np.asarray(fy, dtype=np.float64)])
        return (float(x), float(y), 0.5 * (zr[0] + zr[1])), zr, footprint

    # ---------------------------------------------------------------- a running check
    def begin(
        self, st: SubtaskState, semantic_map: SemanticMap, target: XY | None, near_xy: XY | None = None
    ) -> bool:
        """Start a check, from the viewpoint ``target`` (the STOP point), of the planned-to object: the
        blob nearest ``near_xy`` (the centroid of the blob the viewpoint was chosen for; None: the blob
        nearest ``target``); False when there is no goal cell left to look at (a peer's goal withdrawn)."""
        obj = self.goal_object(semantic_map, st, near_xy if near_xy is not None else target)
        if obj is None:
            return False
        v = self.cfg.verify
        st.check = GoalCheck(obj[0], st.tick, v.hits, v.misses, v.max_ticks, obj[1], obj[2])
        st.check_target = target
        self.stats["checks"] += 1
        return True

    def decide(
        self,
        st: SubtaskState,
        gate: ConfirmationGate,
        semantic_map: SemanticMap,
        target: XY | None,
        here_xy: XY,
        speed_m_s: float,
    ) -> CheckStep:
        """One tick at the goal's viewpoint ``target`` of a drone at ``here_xy`` moving at
        ``speed_m_s`` (measured): start the check if none runs, read its verdict, and decide.

        A first look from a held view (``st.goal_held``) decides only a STOP: the object not seen
        (a smaller mask from farther away gates less often), or seen only beyond
        ``verify.held_range_m`` (a misplaced blob, a neighbour's detections), and the drone flies to
        the standoff and checks again there (``st.no_hold``). A verified goal is STOPped at once the
        drone is at rest (:meth:`settle`)."""
        if st.verified is not None:
            return self.settle(st, here_xy, speed_m_s)
        if st.check is None and not self.begin(st, semantic_map, target, st.goal_object_xy):
            st.assignment, st.replan_now = None, True  # no goal cells left to look at: allocate again
            return CheckStep("reallocate")
        check = st.check
        assert check is not None
        held = st.goal_held
        verdict = self.verdict(st, gate, final=not held)
        too_far = verdict is Verdict.VERIFIED and check.hit_range_m > self.cfg.verify.held_range_m
        if held and (verdict is Verdict.REJECTED or too_far):
            if too_far:
                self.stats["checks_held_too_far"] += 1  # (a failed look counts as checks_held_failed)
            self._end_check(st)
            st.no_hold = True
            return CheckStep("reallocate")
        if verdict is Verdict.VERIFIED:
            st.verified = (st.check_target, check.xy_m)
            return self.settle(st, here_xy, speed_m_s)
        if verdict is Verdict.REJECTED:
            return CheckStep("reallocate")  # (the verdict dropped the object and its confirmation)
        return CheckStep("look", st.check_target, check.xy_m)

    def settle(self, st: SubtaskState, here_xy: XY, speed_m_s: float) -> CheckStep:
        """After a verified check: hover while the measured speed is above
        ``verify.stop_speed_m_s`` (at most ``settle_max_ticks``), then STOP - unless braking carried
        the drone more than ``stop_drift_m`` from the point it checked from: then the check is
        dropped and it allocates again from where it is (a held view is judged afresh there)."""
        vc = self.cfg.verify
        assert st.verified is not None
        target, object_xy = st.verified
        if speed_m_s > vc.stop_speed_m_s and st.settle_ticks < vc.settle_max_ticks:
            st.settle_ticks += 1
            self.stats["stop_settle_ticks"] += 1
            return CheckStep("settle", target, object_xy)
        if target is not None and math.dist(here_xy, target) > vc.stop_drift_m:
            self.stats["stops_drifted"] += 1
            log.info(
                "came to rest %.2f m from where it checked: allocating again", math.dist(here_xy, target)
            )
            self._end_check(st)
            return CheckStep("reallocate")
        return CheckStep("stop", target, object_xy)

    @staticmethod
    def _end_check(st: SubtaskState) -> None:
        """The running check is over without a STOP: forget it (and a verified result waiting for
        rest, and a held view) and allocate again on this tick."""
        st.check = st.check_target = st.verified = None
        st.settle_ticks, st.goal_held = 0, False
        st.assignment, st.replan_now = None, True

    def verdict(self, st: SubtaskState, gate: ConfirmationGate, final: bool = True) -> Verdict:
        """The running check's verdict at this subtask tick, counted; a rejection drops the object
        (:meth:`reject`) unless the check is not ``final`` (a first look from a held view, which
        the caller follows with a look from the standoff)."""
        check = st.check
        assert check is not None
        verdict = check.verdict(st.tick)
        if verdict is Verdict.VERIFIED:
            self.stats["checks_verified"] += 1
            if check.hits + check.misses == 0:
                self.stats["checks_unanswered"] += 1
        elif verdict is Verdict.REJECTED and not final:
            self.stats["checks_held_failed"] += 1
        elif verdict is Verdict.REJECTED:
            self.stats["checks_rejected"] += 1
            log.info(
                "goal at (%.2f, %.2f) rejected: %d hits, %d misses", *check.xy_m, check.hits, check.misses
            )
            self.reject(st, gate, check.xy_m)
        return verdict

    def aim(
        self, st: SubtaskState, pose: Pose, pitches_rad: list[float], ceiling_m: float
    ) -> tuple[float, float]:
        """Gimbal pitch (rad) and camera height above the floor (m) that look at the running check's
        object from ``pose``, below ``ceiling_m`` (above the floor) less the ceiling margin
        (:func:`companion.core.verify.aim_view`)."""
        check = st.check
        assert check is not None
        floor, cam, alt = self.cfg.map.floor_z_m, self.cfg.camera, self.cfg.altitude
        pitch, z_cam = aim_view(
            (pose.x_m, pose.y_m, pose.z_m + cam.mount_offset_m),
            check.xyz_m,
            pitches_rad,
            floor + alt.min_alt_m,
            floor + ceiling_m - alt.ceiling_margin_m,
        )
        return pitch, z_cam - floor

    def count(
        self,
        st: SubtaskState,
        gate: ConfirmationGate,
        dets: list[Detection],
        depth_m: NDArray[np.float32],
        pose: Pose,
        subtask_tick: int,
    ) -> None:
        """Count a live answer for the running check: only about a frame taken since the check began
        with the object in view and, by the frame's depth, not hidden behind something nearer
        (``verify.occlusion_tol_m``); a hit is any gating detection whose mask comes near the object."""
        v, cam = self.cfg.verify, self.cfg.camera
        check = st.check
        if check is None or subtask_tick < check.start_tick:
            return
        if not in_view(pose, check.xyz_m, cam, v.view_margin_frac, check.z_range_m):
            self.stats["check_out_of_view"] += 1
            return
        if (
            v.occlusion_tol_m is not None
            and check.footprint_xy_m is not None
            and check.z_range_m is not None
            and not unoccluded(
                pose, object_points(check.footprint_xy_m, check.z_range_m), depth_m, cam, v.occlusion_tol_m
            )
        ):
            self.stats["check_occluded"] += 1  # a wall or furniture stands in front of it: no answer
            return
        hit = False
        for d in dets:
            if not gate.passes([d], cam.height_px, cam.width_px):
                continue
            try:
                pts = mask_points_world(d.mask, depth_m, pose, cam)
            except ValueError:
                continue
            if near_goal(pts[:2].T, check.xy_m, v.radius_m):
                hit = True
                # where the detector actually sees the object: the 10th percentile of the mask's
                # horizontal distances (robust to a few background pixels at its edge)
                d_m = np.hypot(pts[0] - pose.x_m, pts[1] - pose.y_m)
                check.hit_range_m = min(check.hit_range_m, float(np.percentile(d_m, 10)))
                break
        check.record(hit)
        self.stats["check_hits" if hit else "check_misses"] += 1

    # ---------------------------------------------------------------- rejected objects
    def rejected_xy(self, st: SubtaskState, xy: XY) -> bool:
        """Whether world point ``xy`` (m) lies at an object a check of this subtask rejected."""
        r = self.cfg.verify.reject_radius_m
        return any(math.dist(xy, q) <= r for q in st.rejected)

    def rejected_at(self, st: SubtaskState, rc: NDArray[np.int64]) -> bool:
        """Whether the centroid of map cells ``rc`` (N, 2) lies at an object a check rejected."""
        if not st.rejected:
            return False
        x, y = self.geometry.cell_to_world(rc[:, 0].mean(), rc[:, 1].mean())
        return self.rejected_xy(st, (float(x), float(y)))

    def reject(self, st: SubtaskState, gate: ConfirmationGate, xy: XY) -> None:
        """The check rejected the object at ``xy``: drop its goal cells (now and as they come back
        from peers), forget the confirmation and allocate again at once."""
        st.rejected.append((float(xy[0]), float(xy[1])))
        self.drop_rejected(st)
        self._end_check(st)
        st.confirmed, st.announced, st.goal_xy, st.goal_z_range_m = False, False, None, None
        st.goal_object_xy = None
        st.candidate = None
        gate.reset()

    def drop_rejected(self, st: SubtaskState) -> None:
        """Zero the goal-channel cells within ``verify.reject_radius_m`` of every rejected object in
        the maps (peers' map deltas may carry them back)."""
        if not st.rejected:
            return
        radius_cells = self.cfg.verify.reject_radius_m / self.cfg.map.cell_m
        for xy in st.rejected:
            rc = disc_cells(self.geometry, xy, radius_cells)
            for m in self.maps:
                m.data[GOAL_CHANNEL, rc[:, 0], rc[:, 1]] = 0

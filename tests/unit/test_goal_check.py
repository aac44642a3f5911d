"""The goal check's answer counting (companion/goal_check.py): what counts as an answer about the object."""

from __future__ import annotations

import math

import numpy as np

from companion.core.types import Pose
from companion.goal_check import GOAL_CHANNEL
from tests.unit.agent_helpers import make_agent, small_config
from tests.unit.projection_scenes import Box, render_depth


def test_an_answer_about_a_frame_blind_to_the_object_is_no_miss() -> None:
    """A check of an object 1.2 m ahead: an empty answer about a frame whose depth shows a wall 0.3 m in
    front of the object is not counted (``check_occluded``); the same answer about a frame that shows
    the object's face is a miss; with ``verify.occlusion_tol_m`` None the blind frame is a miss too."""
    for tol, want_misses in ((0.15, [0, 1]), (None, [1, 2])):
        cfg = small_config()
        cfg.verify = cfg.verify.model_copy(update={"occlusion_tol_m": tol})
        agent = make_agent(3, None, cfg)
        st, geom = agent.subtask, agent.geometry
        r, c = geom.world_to_cell(np.array([1.2, 1.5]), np.array([-0.2, 0.2]))
        agent.semantic_map.data[GOAL_CHANNEL, int(r[0]) : int(r[1]) + 1, int(c[0]) : int(c[1]) + 1] = 200
        st.goal_z_range_m = (0.2, 0.8)
        assert agent.checker.begin(st, agent.semantic_map, (0.0, 0.0))
        check = st.check
        assert check is not None and check.footprint_xy_m is not None
        pose = Pose(0.0, 0.0, 1.5, yaw_rad=0.0, cam_pitch_rad=math.radians(-30))
        misses = []
        for wall_x in (0.9, 1.2):  # a wall 0.3 m in front of the object, then the object's face
            wall = Box((wall_x, -50.0, -50.0), (wall_x + 0.1, 50.0, 50.0))
            depth = render_depth([wall], pose, cfg.camera, floor=False)
            agent.checker.count(st, agent.gate, [], depth, pose, st.tick)
            misses.append(check.misses)
        assert misses == want_misses
        assert agent.stats["check_occluded"] == (1 if tol is not None else 0)


def test_the_check_looks_at_the_object_its_viewpoint_was_chosen_for() -> None:
    """Two goal blobs, a large one 7 m away (a peer's goal cells, say) and the small one the viewpoint
    was planned to: the check looks at the small one, whose footprint it keeps; with no viewpoint
    given it is the largest blob. (Looking at the far one, never in view, a check ended unanswered and
    its STOP was false: dev seed 108, hard detector.)"""
    agent = make_agent(3, None, small_config())
    st, geom, goal = agent.subtask, agent.geometry, agent.semantic_map.data[GOAL_CHANNEL]
    r, c = geom.world_to_cell(np.array([1.2, 1.4, 6.0, 7.0]), np.array([0.0, 0.2, 5.0, 6.0]))
    goal[int(r[0]) : int(r[1]) + 1, int(c[0]) : int(c[1]) + 1] = 200  # 0.2 x 0.2 m near the viewpoint
    goal[int(r[2]) : int(r[3]) + 1, int(c[2]) : int(c[3]) + 1] = 200  # 1 x 1 m, 7 m away
    assert agent.checker.begin(st, agent.semantic_map, (0.5, 0.1))
    assert st.check is not None and st.check.footprint_xy_m is not None
    assert math.dist(st.check.xy_m, (1.3, 0.1)) < 0.1
    assert st.check.footprint_xy_m[:, 0].max() < 1.5
    far = agent.checker.goal_object(agent.semantic_map, st)
    assert far is not None and math.dist(far[0][:2], (6.5, 5.5)) < 0.1


def test_the_check_follows_the_blob_its_viewpoint_was_planned_for() -> None:
    """The viewpoint stands inside another blob (a peer's announced goal disc under the drone): given
    the planned blob's centroid the check looks at that blob, not at the one under the camera (looking
    down on it, the object was never in view, the check ran out unanswered and its STOP was false:
    hard-detector dev seed 117)."""
    agent = make_agent(3, None, small_config())
    st, geom, goal = agent.subtask, agent.geometry, agent.semantic_map.data[GOAL_CHANNEL]
    r, c = geom.world_to_cell(np.array([1.2, 1.5, -0.1, 0.1]), np.array([-0.2, 0.2, -0.1, 0.1]))
    goal[int(r[0]) : int(r[1]) + 1, int(c[0]) : int(c[1]) + 1] = 200  # planned: 0.35 m ahead
    goal[int(r[2]) : int(r[3]) + 1, int(c[2]) : int(c[3]) + 1] = 200  # under the viewpoint (0, 0)
    assert agent.checker.begin(st, agent.semantic_map, (0.0, 0.0), (1.35, 0.0))
    assert st.check is not None and math.dist(st.check.xy_m, (1.35, 0.0)) < 0.1
    st.check = None
    assert agent.checker.begin(st, agent.semantic_map, (0.0, 0.0))  # no centroid: the nearest blob
    assert st.check is not None and math.dist(st.check.xy_m, (0.0, 0.0)) < 0.1


def test_a_verified_check_stops_only_at_rest_and_near_where_it_checked() -> None:
    """After a verified check (``st.verified``): moving faster than ``verify.stop_speed_m_s`` the
    drone settles (at most ``settle_max_ticks`` ticks, then it STOPs anyway); at rest within
    ``stop_drift_m`` of the point it checked from it STOPs there; at rest farther away the check is
    dropped and it allocates again, its held view judged afresh."""
    cfg = small_config()
    vc = cfg.verify
    agent = make_agent(3, None, cfg)
    checker, st = agent.checker, agent.subtask
    here, obj = (0.0, 0.0), (1.2, 0.0)
    st.verified = (here, obj)
    fast = vc.stop_speed_m_s + 0.3
    kinds = [checker.settle(st, here, fast).kind for _ in range(vc.settle_max_ticks + 1)]
    assert kinds == ["settle"] * vc.settle_max_ticks + ["stop"]
    st.settle_ticks = 0
    step = checker.settle(st, (here[0] + vc.stop_drift_m - 0.05, 0.0), 0.0)
    assert (step.kind, step.goal_xy, step.object_xy) == ("stop", here, obj)
    st.goal_held = True
    step = checker.settle(st, (here[0] + vc.stop_drift_m + 0.05, 0.0), 0.0)
    assert step.kind == "reallocate"
    assert st.verified is None and st.check is None and not st.goal_held and st.replan_now
    assert agent.stats["stops_drifted"] == 1 and agent.stats["stop_settle_ticks"] == vc.settle_max_ticks

"""Typed configuration of the companion (and everything that shares its parameters).

Every parameter of the paper is a field here with the paper's value as its default; the YAML
files in ``configs/`` repeat them with a comment on where each value comes from. Models are
strict: an unknown key, a wrong type or an out-of-range value is an error, reported by
:func:`load_config` as one line naming the file, the key and the problem.

This module is part of the public API: ``sitl`` and ``gcs`` import the models they share
(camera intrinsics, map geometry) from here so that both sides of a link agree.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

__all__ = [
    "AgentConfig",
    "AltitudeConfig",
    "BiddingConfig",
    "CameraConfig",
    "CompanionConfig",
    "ConfigError",
    "FrontierConfig",
    "MapConfig",
    "MemoryConfig",
    "NavigationConfig",
    "ObstacleConfig",
    "PerceptionConfig",
    "PlannerConfig",
    "SafetyConfig",
    "StrictModel",
    "SwarmConfig",
    "TimingConfig",
    "ValueMapConfig",
    "VerifyConfig",
    "check_strategy",
    "load_config",
    "parse_config",
]


class ConfigError(ValueError):
    """A configuration file could not be read or validated; ``str()`` is one line."""


class StrictModel(BaseModel):
    """Base of every config model: unknown keys are errors, values are validated on assignment."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


class MapConfig(StrictModel):
    """Top-down semantic occupancy map (paper §III-B, DESIGN §3)."""

    size_m: float = Field(24.0, gt=0, description="physical extent L of the square map, m")
    cell_m: float = Field(0.05, gt=0, le=1.0, description="xy resolution r, m per cell")
    z_res_m: float = Field(0.05, gt=0, le=1.0, description="height resolution r_z of the voxel grid, m")
    n_semantic: int = Field(16, ge=1, le=64, description="K semantic channels (slot 0 = current goal)")
    agent_height_m: float = Field(1.41, gt=0, description="h_a, sets the top of the obstacle band")
    band_min_m: float = Field(0.25, ge=0, description="bottom of the obstacle band above the floor, m")
    band_margin_m: float = Field(0.5, ge=0, description="top of band = h_a + this, m")
    tau_map: int = Field(
        1, ge=0, description="a cell is an obstacle when more than tau_map voxels of its band column are hit"
    )
    origin_enu_m: tuple[float, float] | None = Field(
        None, description="world position of the map centre; None = the scene's centre (set by the mission)"
    )
    floor_z_m: float = Field(0.0, description="floor height in the world frame, m")
    pixel_stride: int = Field(
        2, ge=1, le=16, description="project every n-th depth pixel in u and v (speed; 1 = all pixels)"
    )
    ray_stride: int = Field(
        4, ge=1, le=32, description="trace the free space of every n-th depth pixel in u and v (speed)"
    )
    azimuth_bins: int = Field(
        720, ge=36, le=7200, description="angular bins of the per-frame polar free-space raster (0.5 deg)"
    )

    @property
    def width_cells(self) -> int:
        """W = floor(L / r)."""
        return int(math.floor(self.size_m / self.cell_m + 1e-9))

    @property
    def band_max_m(self) -> float:
        """Top of the obstacle band above the floor, m."""
        return self.agent_height_m + self.band_margin_m

    @property
    def n_channels(self) -> int:
        """2 + K: obstacle, explored, then the semantic slots."""
        return 2 + self.n_semantic


class CameraConfig(StrictModel):
    """Pinhole RGB-D camera (paper §IV-A, DESIGN §3)."""

    height_px: int = Field(360, ge=8)
    width_px: int = Field(640, ge=8)
    hfov_deg: float = Field(42.0, gt=1, lt=179)
    depth_min_m: float = Field(0.5, ge=0)
    depth_max_m: float = Field(5.0, gt=0)
    mount_offset_m: float = Field(
        0.0,
        description="camera height above the vehicle position, m (DESIGN §3: the camera is at the vehicle)",
    )
    pitch_step_deg: float = Field(30.0, gt=0, le=90, description="LOOK_UP/DOWN step")
    pitch_min_deg: float = Field(-90.0, ge=-90, le=0)
    pitch_max_deg: float = Field(30.0, ge=0, le=90)

    @model_validator(mode="after")
    def _depth_range(self) -> CameraConfig:
        if self.depth_max_m <= self.depth_min_m:
            raise ValueError("depth_max_m must be greater than depth_min_m")
        return self

    @property
    def focal_px(self) -> float:
        """f = W / (2 tan(phi/2)), pixels (paper eq. 1); square pixels."""
        return self.width_px / (2.0 * math.tan(math.radians(self.hfov_deg) / 2.0))

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view implied by the focal length and image height."""
        return math.degrees(2.0 * math.atan(self.height_px / (2.0 * self.focal_px)))


class ValueMapConfig(StrictModel):
    """Bayesian value map (paper eqs. 6-8)."""

    mu0: float = Field(0.5, ge=0, le=1, description="prior mean")
    var0: float = Field(0.5, gt=0, le=1, description="prior variance")
    c_min: float = Field(0.25, ge=0, lt=1, description="confidence floor at the edge of the cone")
    eps: float = Field(1e-6, gt=0, description="regulariser of eqs. 6-7")
    depth_falloff_m: float = Field(
        5.0, gt=0, description="confidence is scaled by (1 - d/depth_falloff_m) clipped to [c_min, 1]"
    )


class PerceptionConfig(StrictModel):
    """Detector client, gate and confirmation (paper §IV-B)."""

    endpoint: str = Field("tcp://127.0.0.1:5555", min_length=1)
    query_every_ticks: int = Field(3, ge=1)
    tau_gate: float = Field(0.3, ge=0, le=1, description="confidence gate tau on v_t")
    confirm_count: int = Field(2, ge=1, description="consecutive gated detections to confirm")
    confirm_window: int = Field(3, ge=1, description="sliding window of queries for confirmation")
    timeout_ms: int = Field(
        1000,
        ge=1,
        description="deadline of one query from its send: a reply within it is used, a later one dropped",
    )
    retries: int = Field(
        1, ge=0, description="re-sends (on a fresh socket) when the server's connection drops mid-query"
    )
    jpeg_quality: int = Field(90, ge=10, le=100)
    encoding: str = Field("jpeg", pattern="^(jpeg|png)$", description="image encoding on the wire")
    min_mask_px: int = Field(20, ge=0, description="masks smaller than this are dropped")
    gate_area_ref_frac: float = Field(
        0.02,
        gt=0,
        le=1,
        description="gate on score * min(1, mask fraction / this); 1.0 = eq. 5 as written (see notes)",
    )
    curve_keys_dir: str | None = Field(
        None,
        description="directory of CURVE keys (this drone's secret, the server's public key); None = plain TCP",
    )
    curve_server_key: str = Field(
        "detector", min_length=1, description="name of the detector server's key file (<name>.key)"
    )
    background_queries: bool = Field(
        True,
        description="the companion asks the detector on a worker thread (the loop never waits for a "
        "reply; answers are fused with the frame they are about); False = block for each reply",
    )


class FrontierConfig(StrictModel):
    """Frontier extraction and UCB utility (paper eq. 9)."""

    min_size_cells: int = Field(8, ge=1, description="clusters smaller than this are not frontiers")
    ucb_beta: float = Field(1.7, ge=0, description="beta of the UCB")
    ucb_radius_m: float = Field(0.5, gt=0, description="R: footprint radius for the medians")


class BiddingConfig(StrictModel):
    """Cost-utility bidding (paper eqs. 10-11)."""

    w_utility: float = Field(1.0, ge=0, description="w1")
    w_cost: float = Field(0.1, ge=0, description="w2, per metre of geodesic cost")
    w_size: float = Field(0.005, ge=0, description="w3, per frontier cell")
    sep_lambda: float = Field(0.5, ge=0, description="lambda of the separation penalty, per metre")
    d_min_m: float = Field(3.0, ge=0, description="d_min of the separation penalty")
    tau_goal: float = Field(
        0.3,
        ge=0,
        le=1,
        description="mu~ (value map or goal-channel confidence) above which a confirmed goal is exploited",
    )
    goal_handoff: bool = Field(
        True,
        description="yield a goal only to a nearer peer that reports exploiting it (False: to any nearer peer)",
    )
    claim_timeout_s: float = Field(5.0, gt=0, description="a claim not renewed for this long is released")
    claim_radius_m: float = Field(
        1.0, ge=0, description="two claims closer than this are the same frontier (a conflict)"
    )
    reached_m: float = Field(0.5, gt=0, description="a frontier target closer than this counts as reached")


class PlannerConfig(StrictModel):
    """Fast-marching geodesic planner."""

    plan_cell_m: float = Field(0.10, gt=0, description="planning grid resolution (coarser than the map)")
    airframe_radius_m: float = Field(0.17, gt=0)
    inflate_margin_m: float = Field(
        0.15, ge=0, description="added to the radius when inflating obstacles (>= safety.clearance_m)"
    )
    start_escape_m: float = Field(
        1.5,
        ge=0,
        description="a drone whose cell lies inside mapped obstacles with no free cell within the "
        "inflation radius + 2 cells is connected to the nearest free cell within this distance, m",
    )
    stop_cells: int = Field(3, ge=0, description="STOP within this many 5 cm map cells of the goal point")
    viewpoint_radius_m: float = Field(
        1.0, gt=0, description="goal point = free cell within this of the object"
    )
    viewpoint_standoff_m: float = Field(
        0.8, ge=0, description="goal point preferably this far from the object (the goal check sees it whole)"
    )
    viewpoint_line_of_sight: bool = Field(
        True,
        description="prefer goal points with a straight line to the object's nearest cell free of mapped obstacles",
    )
    hold_view_m: float = Field(
        1.5,
        ge=0,
        description="a drone already this close to the object (and no nearer than the standoff), on a "
        "reachable cell with a clear line to it, checks and STOPs where it is, m; 0 = always fly to the standoff",
    )
    waypoint_lookahead_m: float = Field(0.75, gt=0)
    unknown_is_free: bool = Field(True, description="plan through unexplored cells (optimistic)")
    unknown_reach_m: float | None = Field(
        1.0, gt=0, description="unknown cells are free only this close to explored ones; None = everywhere"
    )
    window_margin_m: float = Field(
        1.0, ge=0, description="cost fields cover the explored bounding box plus this margin"
    )
    fmm_order: int = Field(
        1, ge=1, le=2, description="finite-difference order of scikit-fmm (1 is ~15 % faster)"
    )
    narrow_band_m: float | None = Field(
        6.0,
        gt=0,
        description="replan first within this geodesic range; the full field only if a frontier beyond could win",
    )


class NavigationConfig(StrictModel):
    """Reactive depth-sector controller (paper §III-E)."""

    n_sectors: int = Field(5, ge=1)
    d_safe_m: float = Field(1.0, gt=0)
    d_safe_exploit_m: float = Field(0.5, gt=0)
    min_valid_fraction: float = Field(
        0.2, ge=0, le=1, description="a sector with fewer valid depth pixels is 'unknown', not free"
    )
    stuck_ticks: int = Field(10, ge=1)
    stuck_eps_m: float = Field(0.05, ge=0, description="moved less than this = unchanged position")
    escape_ticks: int = Field(4, ge=1)
    max_step_m: float = Field(0.25, gt=0, description="most distance per tick")
    max_turn_deg: float = Field(30.0, gt=0, description="most heading change per tick")
    heading_gain: float = Field(1.0, gt=0, description="yaw rate = gain * heading error / dt, clipped")
    forward_cone_deg: float = Field(45.0, gt=0, description="move forward only when |heading error| < this")
    turn_slowdown: bool = Field(
        False,
        description="scale the forward speed by 1 - |yaw rate| / max yaw rate: no full speed while turning "
        "fast (a real autopilot turns faster than it changes the velocity's direction)",
    )
    band_fraction: float = Field(
        0.5, gt=0, le=1, description="sectors use this central fraction of the image rows"
    )
    escape_speed_fraction: float = Field(
        0.5, gt=0, le=1, description="back-off speed during an escape, as a fraction of the speed limit"
    )


class AltitudeConfig(StrictModel):
    """Altitude phases and the vertical-speed PID."""

    survey_m: float = Field(3.0, gt=0)
    room_m: float = Field(2.0, gt=0)
    inspect_m: float = Field(1.5, gt=0)
    takeoff_m: float = Field(1.31, gt=0, description="hover height after takeoff")
    ceiling_margin_m: float = Field(0.4, ge=0)
    survey_ticks: int = Field(8, ge=0, description="ticks spent in survey after start/each subtask")
    kp: float = Field(1.3, ge=0, description="vz per m of altitude error, 1/s")
    ki: float = Field(
        0.0,
        ge=0,
        description="1/s^2; 0 by design: altitude already integrates vz (see tests/unit/test_altitude.py)",
    )
    kd: float = Field(0.15, ge=0, description="derivative on the measured altitude, dimensionless")
    vz_max_m_s: float = Field(1.0, gt=0)
    integral_limit: float = Field(1.0, gt=0)
    vertical_tau_s: float = Field(
        0.3, gt=0, description="first-order lag of the vehicle's vz tracking (model)"
    )
    survey_pitch_deg: float = Field(-30.0, ge=-90, le=30)
    room_pitch_deg: float = Field(-30.0, ge=-90, le=30)
    inspect_pitch_deg: float = Field(0.0, ge=-90, le=30)
    min_alt_m: float = Field(0.5, gt=0, description="lowest altitude target whatever the ceiling")
    inspect_hold_ticks: int = Field(
        12, ge=0, description="stay in inspect this many ticks after the last gated detection"
    )


class TimingConfig(StrictModel):
    """Loop timing (DESIGN §4)."""

    dt_s: float = Field(0.25, gt=0)
    sync_every_ticks: int = Field(25, ge=1)
    subtask_budget_ticks: int = Field(500, ge=1)
    setpoint_rate_hz: float = Field(10.0, gt=0)


class SwarmConfig(StrictModel):
    """ZMQ swarm bus (DESIGN §7)."""

    pub_endpoint_template: str = Field("tcp://127.0.0.1:{port}", min_length=1)
    pub_base_port: int = Field(7000, ge=1, le=65000)
    gcs_endpoint: str = Field("tcp://127.0.0.1:7100")
    peers: list[int] = Field(default_factory=list, description="ids of the other drones")
    heartbeat_hz: float = Field(2.0, gt=0)
    peer_timeout_s: float = Field(3.0, gt=0)
    curve_keys_dir: str | None = Field(None, description="directory of CURVE keys; None = plain TCP")
    map_request_retry_s: float = Field(
        1.0, gt=0, description="resend a MapRequest to a newly met peer this often until its FullMap arrives"
    )
    max_receive_per_call: int = Field(
        2000, ge=1, description="most frames one receive() drains, so a flood cannot stall the loop"
    )
    hwm_messages: int = Field(1000, ge=1, description="ZMQ send/receive high-water mark per socket, messages")
    sim_latency_ticks: int = Field(
        1, ge=1, description="in-memory bus (lockstep eval): a message sent at tick t arrives at t + this"
    )
    sim_loss_prob: float = Field(
        0.0, ge=0, lt=1, description="in-memory bus: probability that one delivery to one peer is lost"
    )


class AgentConfig(StrictModel):
    """How the Agent strings the parts together (choices the paper leaves open)."""

    replan_every_ticks: int = Field(4, ge=1, description="frontiers + allocation every this many ticks")
    replan_stagger: bool = Field(
        True,
        description="drone i allocates on ticks where (tick + i - 1) % replan_every_ticks == 0, not all on "
        "the same tick: each bids with the claims its peers made since its last allocation",
    )
    approach_m: float = Field(
        0.6, gt=0, description="inside this distance of the goal point fly straight at it"
    )
    ceiling_m: float | None = Field(
        None, gt=0, description="ceiling height above the floor if the mission knows it; None = estimated"
    )
    default_ceiling_m: float = Field(2.5, gt=0, description="assumed ceiling until one is measured")
    fence_margin_m: float = Field(0.5, ge=0, description="geofence: keep this far inside the map square")
    max_alt_m: float = Field(3.2, gt=0, description="geofence: never climb above this camera height")
    goal_min_cells: int = Field(3, ge=1, description="goal-channel cells needed before a goal is planned to")
    goal_blob: Literal["nearest", "largest"] = Field(
        "nearest",
        description="which goal-channel blob is the goal: the one whose viewpoint is nearest by geodesic "
        "cost among those of goal_min_cells cells or more, or the largest",
    )
    search_when_no_frontiers: bool = Field(
        True,
        description="issue 15: with no reachable frontier, fly to space not yet searched for this prompt",
    )
    search_var_frac: float = Field(
        0.9, gt=0, le=1, description="a cell is unsearched while its value-map variance exceeds this x var0"
    )
    search_block_m: float = Field(
        1.0, gt=0, description="unsearched cells are grouped into blocks of this side, m"
    )
    search_min_cells: int = Field(
        40, ge=1, description="a block needs this many unsearched cells to be a target"
    )
    landing_clear_m: float = Field(
        0.6,
        gt=0,
        description="after the goal, land only where mapped obstacles are this far (airframe 0.17 + clearance "
        "0.15 + the drift of a landing, 0.26 m on a real ArduCopter), m",
    )
    landing_search_m: float = Field(
        2.0, gt=0, description="after the goal, land at the nearest spot clear of obstacles within this, m"
    )
    lookaround_ticks: int = Field(
        12, ge=0, description="ticks turning in place at the start of each subtask (0 = none)"
    )
    lookaround_full: bool = Field(
        False,
        description="the turn ends early only for a goal the drone confirmed live or holds a view of, not "
        "for one remembered or announced farther away (a nearer instance may be in sight of the start)",
    )
    lookaround_low_ticks: int = Field(
        0,
        ge=0,
        description="then ticks of a second turn with the camera at lookaround_low_pitch_deg (a low object "
        "next to the drone is below the view at the room pitch); none with a fixed camera (0 = none)",
    )
    lookaround_low_pitch_deg: float = Field(
        -60.0, ge=-90.0, le=0.0, description="the second turn's gimbal pitch (the nearest gimbal step), deg"
    )
    lookaround_query_every_ticks: int = Field(
        1, ge=1, description="detector queries during the look-around, every this many ticks"
    )
    search_relax: float = Field(
        0.5,
        gt=0,
        lt=1,
        description="once nothing is unsearched, the variance threshold shrinks by this per step",
    )
    search_relax_steps: int = Field(
        3, ge=0, description="relaxed thresholds tried before any explored free block is a target"
    )


class SafetyConfig(StrictModel):
    """Contact-free flight: the setpoint filter of companion/core/safety.py (issue 17)."""

    enabled: bool = Field(True, description="limit every setpoint to what the drone can stop within")
    clearance_m: float = Field(0.15, ge=0, description="kept from geometry beyond the airframe radius, m")
    lookahead_m: float = Field(2.0, gt=0, description="obstacles are looked for this far along the motion, m")
    reaction_s: float = Field(
        0.4, ge=0, description="a held setpoint (one 0.25 s tick) plus the vehicle's velocity lag, s"
    )
    brake_accel_m_s2: float = Field(3.0, gt=0, description="deceleration counted on when braking, m/s^2")
    jerk_m_s3: float | None = Field(
        None,
        gt=0,
        description="the deceleration ramps up at this jerk (a jerk-limited autopilot: ArduCopter "
        "PSC_JERK_XY, default 5), m/s^3; None = at once (our SITL's vehicle model)",
    )
    brake_from_autopilot: bool = Field(
        True,
        description="at connect, read the vehicle's own braking (ArduCopter WPNAV_ACCEL, PSC_JERK_XY) and "
        "use it instead of brake_accel_m_s2 / jerk_m_s3 (companion/link/braking.py; PX4: the config's)",
    )
    fov_margin_deg: float = Field(
        3.0, ge=0, description="motion counts as in view within the half field of view less this, deg"
    )
    airframe_half_height_m: float = Field(0.1, gt=0, description="half the airframe's height, m")
    band_margin_m: float = Field(
        0.1, ge=0, description="depth points this far above/below the airframe count, m"
    )
    pixel_stride: int = Field(4, ge=1, le=32, description="every n-th depth pixel in u and v is checked")
    memory_ticks: int = Field(
        20, ge=1, description="depth points of this many recent frames are kept as a local obstacle memory"
    )
    max_points_per_frame: int = Field(
        2000, ge=10, description="a frame's band points are thinned to this many"
    )
    min_valid_fraction: float = Field(
        0.2, ge=0, le=1, description="a frame with fewer valid depth pixels also consults the map ahead"
    )
    descent_guard_m: float = Field(
        0.1, ge=0, description="no descent over a map obstacle below this above the obstacle band's top, m"
    )
    guide_angle_deg: float = Field(
        45.0,
        ge=0,
        le=90,
        description="when the corridor ahead limits the speed, try directions up to this far either side "
        "(15 deg steps) and fly the one that makes most progress along the setpoint (as PX4's CP_GUIDE_ANG); "
        "0 = off",
    )
    map_near_m: float = Field(
        0.1,
        ge=0,
        description="map obstacles within this of the airframe's edge count in every direction, also in view "
        "(a pitched camera does not see its own height band up close), m; 0 = only out of view",
    )
    map_side_m: float = Field(
        0.8,
        ge=0,
        description="map obstacles within this of the drone and outside the camera's horizontal view count "
        "also for motion in view (the corridor's sides near the drone are never in the camera's view: a wall "
        "corner beside the flight line; docs/notes/safety.md), m; 0 = off",
    )
    recover_speed_m_s: float = Field(
        0.2,
        ge=0,
        description="when the setpoint is stopped and an obstacle lies within the clearance disc (airframe "
        "radius + clearance_m), back away from it at up to this speed, where the way out is known free "
        "(an overshoot into a wall on a real autopilot otherwise forbids every motion), m/s; 0 = off",
    )
    peer_margin_m: float = Field(
        0.1,
        ge=0,
        description="peers count as discs of the airframe radius plus this margin in the corridor (where "
        "peer_predict_s says), m; 0 = off (peers are not obstacles: the SITL's collider does not know them)",
    )
    peer_predict_s: float = Field(
        1.0,
        ge=0,
        description="a peer counts along its path over this time ahead (its last "
        "heartbeat moved on by the velocity it commanded, for the heartbeat's age up to this), s; 0 = the "
        "heartbeat's position only",
    )


class ObstacleConfig(StrictModel):
    """OBSTACLE_DISTANCE to the autopilot (companion/core/obstacle.py; issue 17)."""

    enabled: bool = Field(True, description="send OBSTACLE_DISTANCE from the depth frames and the map")
    rate_hz: float = Field(10.0, gt=0, description="send rate, Hz (the link's own thread, not the tick)")
    max_age_s: float = Field(
        1.0, gt=0, description="sectors older than this are not sent (the autopilot's timeout then acts), s"
    )
    band_half_height_m: float = Field(
        0.3, gt=0, description="depth points this far above/below the vehicle count as obstacles, m"
    )
    floor_clear_m: float = Field(
        0.15, ge=0, description="points lower than this above the floor are floor, m"
    )
    pixel_stride: int = Field(4, ge=1, le=32, description="every n-th depth pixel in u and v is used")
    rays_per_sector: int = Field(3, ge=1, le=16, description="map rays spread over each 5 deg sector")


class MemoryConfig(StrictModel):
    """Keyframe memory across subtasks (companion/core/keyframes.py; issue 16)."""

    enabled: bool = Field(True, description="remember frames for the next prompts")
    max_frames: int = Field(256, ge=1, description="keyframes kept at most")
    max_bytes: int = Field(20_000_000, ge=100_000, description="bytes of compressed keyframes kept at most")
    coverage_cell_m: float = Field(0.2, gt=0, description="coverage is counted on cells of this side, m")
    min_new_frac: float = Field(
        0.2, ge=0, le=1, description="a frame is kept if this fraction of what it sees no keyframe sees"
    )
    same_view_overlap: float = Field(
        0.8, gt=0, le=1, description="a frame seeing this much of a keyframe's space, and more, replaces it"
    )
    min_view_cells: int = Field(10, ge=1, description="frames that see fewer coverage cells are ignored")
    jpeg_quality: int = Field(90, ge=10, le=100, description="JPEG quality of the stored rgb")
    queries_per_tick: int = Field(
        2, ge=1, description="stored-frame detector queries submitted per tick after a new prompt"
    )
    focus: bool = Field(
        False, description="after a gated stored answer, ask next about the frames that saw the same place"
    )


class VerifyConfig(StrictModel):
    """Looking again before a STOP (companion/core/verify.py; issue 15)."""

    enabled: bool = Field(True, description="at the goal's viewpoint, ask the detector again before the STOP")
    hits: int = Field(3, ge=1, description="answers seeing the goal that verify it")
    misses: int = Field(4, ge=1, description="answers not seeing it (object in view) that reject it")
    max_ticks: int = Field(24, ge=1, description="longest check, ticks; then the majority decides")
    query_every_ticks: int = Field(
        1, ge=1, description="detector queries while checking, every this many ticks"
    )
    radius_m: float = Field(1.0, gt=0, description="a hit's mask comes within this of the object, m")
    reject_radius_m: float = Field(
        1.0, gt=0, description="goal cells within this of a rejected object are dropped, m"
    )
    held_range_m: float = Field(
        1.75,
        gt=0,
        description="a check from a held view (planner.hold_view_m) STOPs only if a hit's mask came this near "
        "the camera (10th percentile of its points, horizontal m); else the drone flies to the standoff",
    )
    default_z_m: float = Field(
        0.5, ge=0, description="object height above the floor when none was measured, m"
    )
    stop_speed_m_s: float = Field(
        0.15,
        ge=0,
        description="a verified goal is STOPped at only once the drone's measured horizontal speed is below "
        "this, m/s (a real autopilot brakes with a ramp: ArduCopter carried a STOP 0.7 m on)",
    )
    settle_max_ticks: int = Field(
        8, ge=0, description="longest wait for the drone to come to rest before a STOP, ticks"
    )
    stop_drift_m: float = Field(
        0.3,
        gt=0,
        description="at rest farther than this from the point it checked from, the drone does not STOP: "
        "it allocates again (a held view is judged afresh where it came to rest), m",
    )
    view_margin_frac: float = Field(
        0.8,
        gt=0,
        le=1,
        description="an answer counts when the object is within this of the half fields of view",
    )
    aim_candidates: bool = Field(
        True, description="also point the gimbal at an unconfirmed candidate while turning to it"
    )
    occlusion_tol_m: float | None = Field(
        None,
        ge=0,
        description="an answer counts only when the frame's depth shows no surface nearer than one of"
        " the object's points less this, m (None: no occlusion test)",
    )


class CompanionConfig(StrictModel):
    """Everything one drone's companion needs (configs/companion.yaml)."""

    strategy: str = Field("goalswarm", min_length=1)
    map: MapConfig = Field(default_factory=MapConfig)
    camera: CameraConfig = Field(default_factory=CameraConfig)
    value_map: ValueMapConfig = Field(default_factory=ValueMapConfig)
    perception: PerceptionConfig = Field(default_factory=PerceptionConfig)
    frontier: FrontierConfig = Field(default_factory=FrontierConfig)
    bidding: BiddingConfig = Field(default_factory=BiddingConfig)
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    navigation: NavigationConfig = Field(default_factory=NavigationConfig)
    altitude: AltitudeConfig = Field(default_factory=AltitudeConfig)
    timing: TimingConfig = Field(default_factory=TimingConfig)
    swarm: SwarmConfig = Field(default_factory=SwarmConfig)
    agent: AgentConfig = Field(default_factory=AgentConfig)
    memory: MemoryConfig = Field(default_factory=MemoryConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    obstacle: ObstacleConfig = Field(default_factory=ObstacleConfig)
    verify: VerifyConfig = Field(default_factory=VerifyConfig)

    @field_validator("strategy")
    @classmethod
    def _known_strategy(cls, value: str) -> str:
        return check_strategy(value)


def check_strategy(name: str) -> str:
    """``name`` if it is a registered allocation strategy, else ValueError (one line, the known names)."""
    from companion.core.allocation import STRATEGIES  # late: allocation imports this module

    if name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r} (known: {', '.join(sorted(STRATEGIES))})")
    return name


M = TypeVar("M", bound=BaseModel)


def _format_error(source: str, err: ValidationError) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "<root>"
    msg = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    more = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{source}: {loc}: {msg}{more}"


def parse_config(data: Any, model: type[M], source: str = "<config>") -> M:
    """Validate a mapping against ``model``; raises :class:`ConfigError` with one line."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: <root>: expected a mapping, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_error(source, err)) from None


def load_config(path: str | Path | None, model: type[M]) -> M:
    """Load a YAML file into ``model``; ``None`` gives the defaults.

    Raises :class:`ConfigError` (one line: file, key, problem) for a missing or unreadable file,
    bad YAML, an unknown key, a wrong type or an out-of-range value.
    """
    if path is None:
        return model()
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{p}: cannot read: {err.strerror or err}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "<yaml>"
        problem = getattr(err, "problem", None) or "invalid YAML"
        raise ConfigError(f"{p}: {where}: {problem}") from None
    return parse_config(data, model, str(p))

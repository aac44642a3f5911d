"""Typed configuration of the simulated world: scenes, vehicles, camera noise, detector emulation, autopilot.

Loaded from ``configs/sitl.yaml`` with :func:`companion.config.load_config`; the camera
intrinsics are the companion's :class:`~companion.config.CameraConfig` so both sides agree.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from companion.config import CameraConfig, StrictModel

__all__ = [
    "DEFAULT_CATEGORIES",
    "AutopilotConfig",
    "BuildingKind",
    "CameraNoiseConfig",
    "DetectorNoiseConfig",
    "SceneConfig",
    "SimCameraConfig",
    "SigningConfig",
    "SitlConfig",
    "VehicleConfig",
]

DEFAULT_CATEGORIES: tuple[str, ...] = (
    "chair",
    "table",
    "sofa",
    "bed",
    "toilet",
    "tv",
    "plant",
    "refrigerator",
    "sink",
    "bathtub",
    "mirror",
    "statue",
    "bookshelf",
    "cabinet",
    "lamp",
    "oven",
)


BuildingKind = Literal["house", "office", "school", "warehouse", "large"]
"""What :func:`sitl.scene.generate.generate_house` builds: a house (the default split), one of the
large split's buildings, or ``large`` = office, school, warehouse for seed mod 3 = 0, 1, 2."""


class SceneConfig(StrictModel):
    """Procedural building generator: houses (default) and the large split's buildings."""

    building: BuildingKind = Field(
        "house", description="house | office | school | warehouse | large (the three by seed mod 3)"
    )
    map_size_m: float = Field(
        24.0, gt=0, description="side of the square mission map the building must fit (map.size_m), m"
    )

    categories: list[str] = Field(
        default_factory=lambda: list(DEFAULT_CATEGORIES), min_length=1, max_length=64
    )
    rooms_min: int = Field(4, ge=1)
    rooms_max: int = Field(12, ge=1)
    extent_min_m: float = Field(10.0, gt=0, description="house footprint, longer side, m")
    extent_max_m: float = Field(22.0, gt=0, description="longer side at most; must fit map_size_m, m")
    wall_height_min_m: float = Field(2.5, gt=0)
    wall_height_max_m: float = Field(3.0, gt=0)
    wall_thickness_m: float = Field(0.12, gt=0)
    door_width_m: float = Field(1.0, ge=0.9, description="door gap width (>= 0.9 m)")
    min_passage_m: float = Field(0.5, gt=0, description="every instance reachable by a path this wide")
    min_room_side_m: float = Field(2.6, gt=0, description="no room narrower than this, m")
    reach_m: float = Field(
        0.8, gt=0, description="an instance counts as reachable if the path gets this close to it, m"
    )
    door_clear_m: float = Field(0.9, ge=0, description="furniture-free depth on both sides of a door, m")
    start_clear_m: float = Field(2.0, gt=0, description="side of the furniture-free square at the start, m")
    truth_cell_m: float = Field(0.1, gt=0, description="cell of the reachability check grid, m")
    truth_z_min_m: float = Field(0.05, ge=0, description="reachability check: obstacles from this height")
    truth_z_max_m: float = Field(2.2, gt=0, description="... up to this height (below every ceiling), m")
    corridor_width_m: float = Field(
        2.2, ge=1.2, description="large buildings: width of the corridor the rooms open onto, m"
    )
    bay_depth_max_m: float = Field(
        8.5, gt=0, description="large buildings: a row of rooms deeper than this is split in two, m"
    )

    @model_validator(mode="after")
    def _ranges(self) -> SceneConfig:
        if self.rooms_max < self.rooms_min:
            raise ValueError("rooms_max must be >= rooms_min")
        if self.extent_max_m < self.extent_min_m:
            raise ValueError("extent_max_m must be >= extent_min_m")
        if self.extent_max_m > self.map_size_m:
            raise ValueError(f"extent_max_m {self.extent_max_m} does not fit the {self.map_size_m} m map")
        if self.wall_height_max_m < self.wall_height_min_m:
            raise ValueError("wall_height_max_m must be >= wall_height_min_m")
        if self.truth_z_max_m >= self.wall_height_min_m:
            raise ValueError("truth_z_max_m must be below wall_height_min_m")
        if len(set(self.categories)) != len(self.categories):
            raise ValueError("categories must be unique")
        return self


class VehicleConfig(StrictModel):
    """Multirotor model: first-order velocity tracking with limits and a cylinder airframe."""

    tau_s: float = Field(0.15, gt=0, description="first-order lag of horizontal velocity tracking")
    tau_z_s: float = Field(0.3, gt=0, description="first-order lag of vertical velocity tracking")
    tau_yaw_s: float = Field(0.1, gt=0, description="first-order lag of yaw-rate tracking")
    max_speed_m_s: float = Field(1.0, gt=0, description="horizontal speed limit (0.25 m per 0.25 s tick)")
    max_vz_m_s: float = Field(1.0, gt=0)
    max_accel_m_s2: float = Field(4.0, gt=0)
    max_yaw_rate_rad_s: float = Field(2.0944, gt=0, description="30 deg per 0.25 s tick")
    radius_m: float = Field(0.17, gt=0, description="airframe cylinder radius")
    height_m: float = Field(0.2, gt=0, description="airframe cylinder height, centred on the position")
    physics_dt_s: float = Field(0.05, gt=0, description="integration step")
    gimbal_rate_rad_s: float = Field(3.0, gt=0, description="camera pitch slew rate")
    collision_voxel_m: float = Field(
        0.05, gt=0, le=0.2, description="voxel of the collision grid (stops ~1.6, at most ~3.2 voxels early)"
    )


class SimCameraConfig(CameraConfig):
    """The companion's camera intrinsics plus how the simulated world renders them."""

    backend: Literal["raster", "raycast"] = Field(
        "raster",
        description="raster: OpenGL on a headless EGL context (raycast, with one warning, where none can"
        " be made); raycast: Embree",
    )


class CameraNoiseConfig(StrictModel):
    """Optional seeded depth noise of the simulated camera."""

    enabled: bool = False
    sigma_m_per_m2: float = Field(
        0.001, ge=0, description="depth noise std = k * d^2 (structured-light style)"
    )
    dropout: float = Field(0.0, ge=0, le=1, description="fraction of pixels reported invalid (0)")


class DetectorNoiseConfig(StrictModel):
    """Seeded noise model of the SITL detector backend (sitl/detector/backend.py and docs/protocol.md describe it)."""

    enabled: bool = True
    miss_base: float = Field(0.05, ge=0, le=1, description="miss probability of a large near object")
    miss_per_m: float = Field(0.06, ge=0, description="added miss probability per metre of distance")
    miss_small_area_frac: float = Field(
        0.004, ge=0, le=1, description="masks below this image fraction are missed more often"
    )
    miss_small: float = Field(0.5, ge=0, le=1, description="extra miss probability of a small mask")
    score_sigma: float = Field(0.08, ge=0, description="Gaussian noise on the score")
    confusion_rate: float = Field(
        0.05, ge=0, le=1, description="chance a semantically close category is reported"
    )
    ghost_rate: float = Field(0.01, ge=0, le=1, description="chance per frame of a ghost detection")
    latency_ms: float = Field(0.0, ge=0, description="added server latency")
    match_threshold: float = Field(
        0.45, ge=-1, le=1, description="prompt/description cosine similarity to count"
    )
    category_margin: float = Field(
        0.1, ge=0, le=2, description="a match must be within this of the best category's similarity"
    )
    sim_full: float = Field(0.85, gt=-1, le=1, description="similarity that gives the full score")
    score_max: float = Field(0.95, gt=0, le=1, description="score of a perfect, fully visible match")
    full_visibility_area_frac: float = Field(
        0.01, gt=0, le=1, description="visibility = min(1, sqrt(mask fraction / this))"
    )
    hard_categories: list[str] = Field(
        default_factory=lambda: ["mirror", "statue"], description="categories SAM3 scores low"
    )
    hard_score_factor: float = Field(0.45, ge=0, le=1, description="score scale of hard categories")
    confusion_min_sim: float = Field(
        0.5, ge=-1, le=1, description="non-matching categories at least this similar can be confused"
    )
    confusion_score: float = Field(0.45, ge=0, le=1, description="mean score of a confusion")
    ghost_score_min: float = Field(0.2, ge=0, le=1)
    ghost_score_max: float = Field(0.6, ge=0, le=1)
    ghost_area_min_frac: float = Field(0.005, gt=0, le=1, description="ghost rectangle area, image fraction")
    ghost_area_max_frac: float = Field(0.05, gt=0, le=1)
    report_threshold: float = Field(0.1, ge=0, le=1, description="detections under this are not reported")
    depth_unknown_m: float = Field(5.0, gt=0, description="distance assumed when a mask has no valid depth")
    stream_wait_ms: float = Field(
        100.0, ge=0, description="how long a request waits for its frame to arrive on the camera stream"
    )
    stream_capacity_frames: int = Field(16, ge=1, description="recent frames kept per vehicle for lookup")
    prompt_cache_size: int = Field(
        1024, ge=1, description="prompts whose per-instance scores are kept (least recently used dropped)"
    )
    text_cache_size: int = Field(
        4096, ge=1, description="texts (prompts, descriptions) whose embeddings the text matcher keeps"
    )

    @model_validator(mode="after")
    def _detector_ranges(self) -> DetectorNoiseConfig:
        if self.sim_full <= self.match_threshold:
            raise ValueError("sim_full must be greater than match_threshold")
        if self.ghost_score_max < self.ghost_score_min or self.ghost_area_max_frac < self.ghost_area_min_frac:
            raise ValueError("ghost_*_max must be >= ghost_*_min")
        return self


class DetectorServerConfig(StrictModel):
    """The detector server's link (``goalswarm detector``): optional CURVE (docs/protocol.md)."""

    curve_keys_dir: str | None = Field(
        None,
        description="directory of CURVE keys: the server's secret and its clients' public keys; None = plain",
    )
    curve_key_name: str = Field(
        "detector", min_length=1, description="name of the server's own key files (<name>.key_secret)"
    )


class AutopilotConfig(StrictModel):
    """MAVLink autopilot emulation (sitl/autopilot/; docs/notes/mavsitl.md)."""

    flavor: str = Field("ardupilot", pattern="^(ardupilot|px4)$")
    origin_lat_deg: float = Field(
        47.397742, ge=-90, le=90, description="geodetic position of world (0, 0, 0)"
    )
    origin_lon_deg: float = Field(8.545594, ge=-180, le=180)
    origin_alt_m: float = Field(488.0, description="AMSL altitude of the floor, m")
    gps_enabled: bool = Field(False, description="indoors: no GPS; readiness from the local position")
    setpoint_timeout_s: float = Field(
        1.0, gt=0, description="PX4 COM_OF_LOSS_T: offboard setpoint loss -> failsafe after this long"
    )
    guided_timeout_s: float = Field(
        3.0, gt=0, description="ArduPilot GUID_TIMEOUT: GUIDED velocity target stops after this long"
    )
    geofence_margin_m: float = Field(0.5, ge=0, description="fence = scene bounds grown by this")
    max_alt_m: float = Field(3.5, gt=0, description="fence ceiling above the floor, m")
    battery_capacity_s: float = Field(1200.0, gt=0, description="hover endurance for the battery model")
    takeoff_alt_m: float = Field(
        1.31, gt=0, description="default takeoff height (PX4 MIS_TAKEOFF_ALT); DESIGN hover height"
    )
    rtl_alt_m: float = Field(2.0, gt=0, description="RTL_ALT / RTL_RETURN_ALT, kept under indoor ceilings")
    land_speed_m_s: float = Field(0.5, gt=0, description="descent speed of LAND (ArduPilot LAND_SPEED)")
    land_disarm_s: float = Field(2.0, ge=0, description="disarm this long after touchdown (COM_DISARM_LAND)")
    land_detect_s: float = Field(
        1.0, gt=0, description="land detector: descending, climb rate this long inside the band = landed"
    )
    land_detect_vz_m_s: float = Field(
        0.2, gt=0, description="land detector climb-rate band, m/s (ArduPilot 20 cm/s; PX4 LNDMC_Z_VEL_MAX)"
    )
    preflight_disarm_s: float = Field(
        10.0, ge=0, description="armed on the ground without takeoff -> disarm (DISARM_DELAY); 0 = never"
    )
    ekf_init_s: float = Field(1.0, ge=0, description="position estimate becomes valid this long after boot")
    pos_gain_1_s: float = Field(1.0, gt=0, description="position controller P gain, (m/s) per m")
    yaw_gain_1_s: float = Field(2.0, gt=0, description="yaw controller P gain, (rad/s) per rad")
    telemetry_rate_hz: float = Field(10.0, gt=0, description="default rate of the position/attitude stream")
    arrive_radius_m: float = Field(0.1, gt=0, description="takeoff/RTL legs count as reached within this")
    home_max_alt_diff_m: float = Field(
        50_000.0, gt=0, description="DO_SET_HOME farther above/below the EKF origin is refused (ArduCopter)"
    )
    px4_cp_offboard: bool = Field(
        False,
        description="PX4 flavour: apply Collision Prevention (CP_DIST) to OFFBOARD velocity setpoints too; "
        "PX4 documents it for Position mode only, so a real PX4 does not (an experiment switch)",
    )


class SigningConfig(StrictModel):
    """MAVLink 2 message signing of the emulated autopilots (sitl/autopilot/signing.py; docs/protocol.md)."""

    key_file: str | None = Field(
        None, description="key installed on every vehicle at start (32 raw bytes or 64 hex); None = none"
    )
    store_dir: str | None = Field(
        None,
        description="vehicle i keeps its key + timestamp in DIR/vehicle<i>.signing; None = in memory only",
    )
    trust_primary_link: bool = Field(
        False, description="the primary endpoint accepts unsigned frames (ArduPilot's channel 0 / USB)"
    )


class SitlConfig(StrictModel):
    """Everything the simulated world needs (configs/sitl.yaml)."""

    camera: SimCameraConfig = Field(default_factory=SimCameraConfig)
    camera_noise: CameraNoiseConfig = Field(default_factory=CameraNoiseConfig)
    scene: SceneConfig = Field(default_factory=SceneConfig)
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    detector: DetectorNoiseConfig = Field(default_factory=DetectorNoiseConfig)
    detector_server: DetectorServerConfig = Field(default_factory=DetectorServerConfig)
    autopilot: AutopilotConfig = Field(default_factory=AutopilotConfig)
    signing: SigningConfig = Field(default_factory=SigningConfig)
    camera_rate_hz: float = Field(4.0, gt=0, description="camera stream rate per vehicle")
    camera_only_connect_s: float = Field(
        120.0,
        gt=0,
        description="--camera-only: keep trying to reach each autopilot this long (ArduCopter opens its "
        "second and third TCP ports only after a client connects to the first), s",
    )
    render_threads: int = Field(
        0,
        ge=0,
        le=64,
        description="render threads per camera: raycast threads, or llvmpipe's LP_NUM_THREADS of the process"
        " (0 = the cores, raycast at most 4)",
    )

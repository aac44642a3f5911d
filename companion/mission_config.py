"""Typed configuration of a flight: the MAVLink link (:class:`LinkConfig`) and a whole mission
(:class:`MissionConfig`, ``configs/mission.yaml``) that ``goalswarm launch`` starts and that each
``goalswarm companion`` reads its own drone's settings from.

Loaded with :func:`companion.config.load_config`; unknown keys are errors.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, field_validator, model_validator

from companion.config import CompanionConfig, StrictModel, load_config

__all__ = [
    "DroneConfig",
    "LinkConfig",
    "LinkSigningConfig",
    "MissionConfig",
    "load_mission",
]


class LinkSigningConfig(StrictModel):
    """MAVLink 2 signing of the link (companion/link/mavlink_signing.py; docs/protocol.md)."""

    key_file: str | None = Field(
        None, description="32-byte key file (raw or 64 hex, `goalswarm keys signing`); None = signing off"
    )
    link_id: int = Field(0, ge=0, le=255, description="link id the companion's signatures carry")
    install: bool = Field(
        False,
        description="send SETUP_SIGNING with the key after connecting (autopilot disarmed, trusted link)",
    )

    @model_validator(mode="after")
    def _install_needs_key(self) -> LinkSigningConfig:
        if self.install and not self.key_file:
            raise ValueError("install needs key_file")
        return self


class LinkConfig(StrictModel):
    """MAVLink link to one autopilot (companion/link/mavlink.py)."""

    connect_timeout_s: float = Field(30.0, gt=0, description="wait this long for the autopilot heartbeat")
    link_lost_s: float = Field(3.0, gt=0, description="no autopilot heartbeat for this long = link lost")
    reconnect_timeout_s: float = Field(
        60.0, gt=0, description="after a lost link, give up (and end the mission) after this long"
    )
    telemetry_rate_hz: float = Field(20.0, gt=0, description="LOCAL_POSITION_NED / ATTITUDE rate asked for")
    status_rate_hz: float = Field(2.0, gt=0, description="EXTENDED_SYS_STATE / SYS_STATUS / EKF rate")
    heartbeat_hz: float = Field(1.0, gt=0, description="own HEARTBEAT rate (onboard controller)")
    command_timeout_s: float = Field(1.0, gt=0, description="wait this long for a COMMAND_ACK")
    command_retries: int = Field(3, ge=0, description="resends of an unanswered command")
    ready_timeout_s: float = Field(60.0, gt=0, description="wait this long for EKF / home before arming")
    takeoff_timeout_s: float = Field(30.0, gt=0)
    land_timeout_s: float = Field(60.0, gt=0)
    takeoff_tolerance_m: float = Field(0.2, gt=0, description="takeoff done within this of the altitude")
    px4_prestream_s: float = Field(
        1.0, gt=0, description="PX4: stream setpoints this long before switching to OFFBOARD"
    )
    climb_speed_m_s: float = Field(0.5, gt=0, description="PX4 climb-to-takeoff-altitude speed")
    px4_mute_unused: bool = Field(
        True,
        description="PX4: ask the autopilot to stop the high-rate messages of its onboard link that the "
        "link never reads (IMU, odometry, targets, ...: ~250 of ~330 a second), which the reader must parse",
    )
    px4_hold_position: bool = Field(
        True,
        description="PX4: once stopped, hold the horizontal position (x/y position setpoint) while the "
        "commanded horizontal velocity is zero; PX4 drifts under a zero-velocity setpoint",
    )
    px4_hold_speed_m_s: float = Field(
        0.15, gt=0, description="PX4: latch the hold point once the horizontal speed is below this"
    )
    px4_hold_after_s: float = Field(
        0.75, gt=0, description="PX4: ... or this long after the horizontal command became zero"
    )
    px4_hold_max_m: float = Field(
        1.0, gt=0, description="PX4: drop the hold point when the vehicle is farther than this (frame reset)"
    )
    source_system: int | None = Field(
        None,
        ge=1,
        le=255,
        description="companion's MAVLink system id; None = 200 + drone id (not the vehicle's own id)",
    )
    source_component: int = Field(191, ge=1, le=255, description="MAV_COMP_ID_ONBOARD_COMPUTER")
    param_timeout_s: float = Field(
        3.0, gt=0, description="how long a parameter read at connect waits for the autopilot's answers"
    )
    param_store_max: int = Field(
        1024, ge=1, description="PARAM_VALUEs pymavlink keeps per sender (least recently set dropped)"
    )
    param_senders_max: int = Field(
        4, ge=1, description="senders (system, component) whose PARAM_VALUEs pymavlink keeps"
    )
    require_gps: bool = Field(
        False, description="wait for a 3D GPS fix before arming (outdoors); indoors the EKF local position"
    )
    set_origin: bool = Field(
        True, description="send SET_GPS_GLOBAL_ORIGIN when the autopilot has no home (no GPS indoors)"
    )
    origin_wait_s: float = Field(
        5.0, ge=0, description="wait this long for the vehicle's GPS_GLOBAL_ORIGIN / HOME_POSITION first"
    )
    origin_wait_gps_s: float = Field(
        60.0,
        ge=0,
        description="the same wait when the vehicle reports a GPS receiver (GPS_RAW_INT fix type >= NO_FIX): "
        "it sets its own origin once the GPS has a fix",
    )
    fixed_camera_pitch_deg: float = Field(
        0.0, ge=-90, le=90, description="camera pitch when the vehicle has no gimbal (fixed mount), deg"
    )
    origin_lat_deg: float = Field(47.397742, ge=-90, le=90)
    origin_lon_deg: float = Field(8.545594, ge=-180, le=180)
    origin_alt_m: float = Field(488.0)
    offset_enu_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0),
        description="added to the autopilot's local position to get the mission frame (per drone)",
    )
    signing: LinkSigningConfig = Field(default_factory=LinkSigningConfig)


class DroneConfig(StrictModel):
    """Per-drone overrides of a mission (all optional)."""

    id: int = Field(ge=1, le=250)
    mavlink: str | None = Field(None, description="connection string; None = the SITL default for the id")
    camera: str | None = Field(None, description="camera stream endpoint; None = the SITL default")
    offset_enu_m: tuple[float, float, float] | None = None


class MissionConfig(StrictModel):
    """One search mission: N drones, one goal, a scene, how to reach each process."""

    name: str = Field("mission", min_length=1)
    goal: str = Field("chair", min_length=1, description="free-text target prompt")
    n_drones: int = Field(2, ge=1, le=16)
    scene: str = Field("default", min_length=1, description="'default', a seed number or a scene file")
    flavor: str = Field("ardupilot", pattern="^(ardupilot|px4)$")
    speedup: float = Field(1.0, gt=0, le=20, description="SITL real-time factor; companion loop follows")
    max_ticks: int = Field(500, ge=1, description="step budget per drone (ticks of timing.dt_s)")
    land_at_end: bool = Field(True, description="land when the goal is found or the budget is spent")
    run_dir: str = Field("runs/launch", min_length=1, description="logs and results go under here")
    host: str = Field("127.0.0.1", min_length=1)
    ardupilot_base_port: int = Field(5760, ge=1, le=65000, description="vehicle i on TCP base + 10 (i - 1)")
    px4_base_port: int = Field(14540, ge=1, le=65000, description="vehicle i on UDP base + (i - 1)")
    px4_local_base_port: int = Field(
        14580, ge=1, le=65000, description="PX4 vehicle i sends from base + (i - 1)"
    )
    gcs_udp_port: int = Field(14550, ge=0, le=65535, description="SITL's ground-station UDP output (0 = off)")
    camera_base_port: int = Field(6000, ge=1, le=65000, description="camera stream of vehicle i: base + i")
    detector_port: int = Field(5555, ge=1, le=65535)
    start_detector: bool = Field(True, description="start a standalone SITL detector server")
    start_gcs: bool = Field(False, description="also start the ground-station web page")
    gcs_bind: str = Field("127.0.0.1:8080", min_length=1)
    sitl_config: str | None = Field(None, description="configs/sitl.yaml-like file; None = defaults")
    companion_config: str | None = Field(None, description="configs/companion.yaml-like; None = defaults")
    curve_keys_dir: str | None = Field(
        None,
        description="CURVE keys of every drone, the detector (and gcs): turns CURVE on for the swarm "
        "bus and the detector link; None = as the companion config says",
    )
    seed: int = Field(0, ge=0, description="seed of every companion's RNG (plus the drone id)")
    drones: list[DroneConfig] = Field(default_factory=list, description="per-drone overrides")
    link: LinkConfig = Field(default_factory=LinkConfig)

    @field_validator("goal", "name", "scene")
    @classmethod
    def _not_blank(cls, value: str) -> str:
        if not value.strip():
            raise ValueError("must not be blank")
        return value

    @model_validator(mode="after")
    def _drones_in_range(self) -> MissionConfig:
        for d in self.drones:
            if d.id > self.n_drones:
                raise ValueError(f"drones: id {d.id} > n_drones {self.n_drones}")
        return self

    def drone(self, drone_id: int) -> DroneConfig:
        """The overrides of one drone (defaults when the mission names none)."""
        for d in self.drones:
            if d.id == drone_id:
                return d
        return DroneConfig(id=drone_id)

    def mavlink_url(self, drone_id: int) -> str:
        """pymavlink connection string of drone ``drone_id``: the autopilots' multi-vehicle convention
        (ArduPilot ``-I n`` on TCP 5760 + 10 n, PX4 instance n on UDP 14540 + n, with n = id - 1)."""
        own = self.drone(drone_id).mavlink
        if own:
            return own
        if self.flavor == "ardupilot":
            return f"tcp:{self.host}:{self.ardupilot_base_port + 10 * (drone_id - 1)}"
        return f"udpin:{self.host}:{self.px4_base_port + drone_id - 1}"

    def camera_url(self, drone_id: int) -> str:
        """ZMQ endpoint of drone ``drone_id``'s camera stream."""
        own = self.drone(drone_id).camera
        return own or f"tcp://{self.host}:{self.camera_base_port + drone_id}"

    def detector_url(self) -> str:
        """ZMQ endpoint of the detector server."""
        return f"tcp://{self.host}:{self.detector_port}"

    def resolve(self, base: Path) -> MissionConfig:
        """Copy with relative file paths made relative to ``base`` (the mission file's folder)."""
        out = self.model_copy(deep=True)
        for key in ("sitl_config", "companion_config", "curve_keys_dir"):
            value = getattr(out, key)
            if value and not Path(value).is_absolute():
                setattr(out, key, str((base / value).resolve()))
        return out

    def companion(self) -> CompanionConfig:
        """The companion configuration the mission names (defaults when none)."""
        return load_config(self.companion_config, CompanionConfig)


def load_mission(path: str | Path) -> MissionConfig:
    """Load a mission file; relative config paths resolve against the repository root or the file."""
    p = Path(path)
    mission = load_config(p, MissionConfig)
    return mission.resolve(_base_for(p, mission))


def _base_for(path: Path, mission: MissionConfig) -> Path:
    """Folder that relative paths in ``mission`` are taken from: the file's, else its parent's."""
    for base in (path.resolve().parent, path.resolve().parent.parent):
        names = [v for v in (mission.sitl_config, mission.companion_config, mission.curve_keys_dir) if v]
        if all((base / n).exists() for n in names):
            return base
    return path.resolve().parent

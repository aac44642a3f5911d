"""Typed configuration of the benchmark (``configs/eval/*.yaml``).

An :class:`EvalConfig` names the configurations to compare (strategy + number of drones + overrides
of the companion config), the episode layout, the simulated swarm bus and the statistics. Loaded once
by the CLI with :func:`companion.config.load_config`.
"""

from __future__ import annotations

import copy
from typing import Any

from pydantic import Field, model_validator

from companion.config import CompanionConfig, ConfigError, MapConfig, StrictModel, parse_config
from sitl.config import SceneConfig, SitlConfig

__all__ = [
    "BusSimConfig",
    "EvalConfig",
    "FaultConfig",
    "OdomNoiseConfig",
    "RunSpec",
    "SeedSplit",
    "deep_merge",
]


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``base`` with ``override`` merged in recursively (override wins)."""
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


class OdomNoiseConfig(StrictModel):
    """Odometry error of the pose the Agent sees (docs/evaluation.md, "Faults"); defaults = typical indoor VIO.

    Dead reckoning in the horizontal plane: every tick the true displacement is scaled by ``1 + s``
    (``s`` drawn once per drone and episode, N(0, ``scale_sigma``)) and rotated by the heading error,
    and a random walk of ``xy_walk_m_per_sqrt_m`` per square-root metre flown is added. The heading
    error is a random walk of ``yaw_walk_rad_per_sqrt_s`` per square-root second. White measurement
    noise is added on top (x, y, z, yaw); height has no drift (a downward rangefinder holds it).
    With the defaults the horizontal error at the end of an eval episode's flight (~35 m of searching)
    is about 1.3 % of the distance flown (median), 2.3 % RMS on a 60 m straight line (docs/evaluation.md).
    """

    scale_sigma: float = Field(
        0.01, ge=0, le=0.5, allow_inf_nan=False, description="std of the odometry scale error (fraction)"
    )
    xy_walk_m_per_sqrt_m: float = Field(
        0.06, ge=0, le=1, allow_inf_nan=False, description="xy random walk per axis, m per sqrt(m) flown"
    )
    yaw_walk_rad_per_sqrt_s: float = Field(
        0.003, ge=0, le=1, allow_inf_nan=False, description="heading random walk, rad per sqrt(s)"
    )
    xy_white_m: float = Field(0.02, ge=0, le=1, allow_inf_nan=False, description="white noise per axis, m")
    z_white_m: float = Field(0.02, ge=0, le=1, allow_inf_nan=False, description="white noise of height, m")
    yaw_white_rad: float = Field(
        0.005, ge=0, le=0.5, allow_inf_nan=False, description="white noise of heading, rad"
    )


class FaultConfig(StrictModel):
    """Faults injected into one configuration's runs; every default is "no fault"."""

    bus_loss_prob: float | None = Field(
        None,
        ge=0,
        lt=1,
        allow_inf_nan=False,
        description="each swarm-bus delivery is lost with this probability; None = the eval's bus.loss_prob",
    )
    bus_latency_ticks: int | None = Field(
        None, ge=1, description="swarm-bus latency in ticks; None = the eval's bus.latency_ticks"
    )
    odom_noise: OdomNoiseConfig | None = Field(
        None, description="odometry error of the pose the Agent sees; None = the true pose"
    )
    detector_latency_s: float = Field(
        0.0,
        ge=0,
        le=60,
        allow_inf_nan=False,
        description="detections of a frame reach the Agent this many seconds later, rounded up to whole ticks",
    )

    def any(self) -> bool:
        """Whether any fault is switched on."""
        return (
            self.bus_loss_prob is not None
            or self.bus_latency_ticks is not None
            or self.odom_noise is not None
            or self.detector_latency_s > 0.0
        )


class RunSpec(StrictModel):
    """One configuration of the comparison: an allocation strategy flown by ``n_agents`` drones."""

    strategy: str = Field(
        ..., min_length=1, description="allocation strategy name (companion.core.allocation)"
    )
    n_agents: int = Field(..., ge=1, le=16)
    overrides: dict[str, Any] = Field(default_factory=dict, description="merged into the companion config")
    faults: FaultConfig = Field(
        default_factory=FaultConfig, description="faults of this configuration's runs"
    )


class BusSimConfig(StrictModel):
    """Simulated swarm bus of the lockstep runner (InMemoryHub)."""

    latency_ticks: int | None = Field(
        None, ge=1, description="a message sent at tick t arrives at t + this; None = swarm.sim_latency_ticks"
    )
    loss_prob: float | None = Field(
        None, ge=0, lt=1, description="loss probability of one delivery; None = swarm.sim_loss_prob"
    )


class SeedSplit(StrictModel):
    """An inclusive range of scene seeds."""

    first: int = Field(..., ge=0)
    last: int = Field(..., ge=0)

    @model_validator(mode="after")
    def _order(self) -> SeedSplit:
        if self.last < self.first:
            raise ValueError("last must be >= first")
        return self


class EvalConfig(StrictModel):
    """Everything ``goalswarm eval`` needs besides the seeds and the output folder."""

    configs: dict[str, RunSpec] = Field(..., min_length=1)
    baseline: str = Field("goalswarm", description="paired differences are taken against this configuration")
    subtasks_per_episode: int = Field(5, ge=1, description="GOAT-style object subtasks per episode")
    max_agents: int = Field(
        8, ge=1, le=16, description="start poses drawn per episode; a run with n drones uses the first n"
    )
    start_radius_m: float = Field(
        1.5, gt=0, description="starts are drawn within this of the scene's start point"
    )
    start_min_sep_m: float = Field(0.6, gt=0, description="least distance between two drones' starts")
    start_clearance_m: float = Field(
        0.3, ge=0, description="a start keeps this beyond the airframe radius from walls and furniture, m"
    )
    first_goal_min_geodesic_m: float = Field(
        1.5, ge=0, description="the first goal's viewpoints are at least this far (geodesic) from every start"
    )
    viewpoint_radius_m: float = Field(
        1.0, gt=0, description="viewpoints lie within this of an instance footprint"
    )
    success_radius_m: float = Field(1.0, gt=0, description="a STOP within this of a viewpoint succeeds")
    truth_z_m: float | None = Field(
        None, gt=0, description="flight height of the ground-truth free space; None = altitude.inspect_m"
    )
    coverage_every_ticks: int = Field(25, ge=1, description="coverage of the fused map is sampled this often")
    bootstrap_samples: int = Field(2000, ge=100, description="paired bootstrap resamples")
    stats_seed: int = Field(0, ge=0, description="seed of the bootstrap resampling")
    bus: BusSimConfig = Field(default_factory=BusSimConfig)
    companion: dict[str, Any] = Field(
        default_factory=dict, description="overrides of the companion config (all runs)"
    )
    sitl: dict[str, Any] = Field(default_factory=dict, description="overrides of the SITL config")
    dev_seeds: SeedSplit = Field(default_factory=lambda: SeedSplit(first=0, last=999))
    val_unseen_seeds: SeedSplit = Field(default_factory=lambda: SeedSplit(first=10000, last=10024))

    @model_validator(mode="after")
    def _check(self) -> EvalConfig:
        if self.baseline not in self.configs:
            raise ValueError(f"baseline {self.baseline!r} is not one of the configs")
        for name, spec in self.configs.items():
            if spec.n_agents > self.max_agents:
                raise ValueError(f"config {name!r}: n_agents {spec.n_agents} > max_agents {self.max_agents}")
        # every run's companion and SITL config must be valid now, not fail each unit later
        for name in self.configs:
            self.companion_config(name)
        self.sitl_config()
        return self

    @model_validator(mode="after")
    def _map_fits(self) -> EvalConfig:
        """The buildings must be generated for the map the drones fly (sitl scene.map_size_m = map.size_m)."""

        def _get(d: Any, section: str, key: str) -> Any:
            sub = d.get(section) if isinstance(d, dict) else None
            return sub.get(key) if isinstance(sub, dict) else None

        scene_m = _get(self.sitl, "scene", "map_size_m")
        scene_m = SceneConfig().map_size_m if scene_m is None else scene_m
        for name, spec in self.configs.items():
            size_m = _get(spec.overrides, "map", "size_m")
            size_m = _get(self.companion, "map", "size_m") if size_m is None else size_m
            size_m = MapConfig().size_m if size_m is None else size_m
            if not isinstance(size_m, int | float) or not isinstance(scene_m, int | float):
                continue  # a wrong type is reported by the full config parse
            if abs(float(size_m) - float(scene_m)) > 1e-9:
                raise ValueError(
                    f"config {name!r}: companion map.size_m {size_m:g} m but sitl scene.map_size_m "
                    f"{scene_m:g} m (buildings are made for the map they are flown on)"
                )
        return self

    def select(self, names: list[str]) -> EvalConfig:
        """This config restricted to ``names`` (the baseline is kept if present); ConfigError if unknown."""
        unknown = [n for n in names if n not in self.configs]
        if unknown:
            raise ConfigError(
                f"unknown configuration(s): {', '.join(unknown)} (have: {', '.join(self.configs)})"
            )
        keep = {n: self.configs[n] for n in self.configs if n in names}
        baseline = self.baseline if self.baseline in keep else next(iter(keep))
        return self.model_copy(update={"configs": keep, "baseline": baseline})

    def companion_config(self, name: str) -> CompanionConfig:
        """The companion config of configuration ``name``: defaults + global + per-run overrides + strategy."""
        spec = self.configs[name]
        data = deep_merge(CompanionConfig().model_dump(), self.companion)
        data = deep_merge(data, spec.overrides)
        data["strategy"] = spec.strategy
        return parse_config(data, CompanionConfig, f"eval config {name!r}")

    def bus_for(self, name: str) -> BusSimConfig:
        """The simulated bus of configuration ``name``: ``bus`` with the configuration's fault overrides."""
        f = self.configs[name].faults
        return BusSimConfig(
            latency_ticks=f.bus_latency_ticks if f.bus_latency_ticks is not None else self.bus.latency_ticks,
            loss_prob=f.bus_loss_prob if f.bus_loss_prob is not None else self.bus.loss_prob,
        )

    def sitl_config(self) -> SitlConfig:
        """The SITL config: defaults + ``sitl`` overrides."""
        return parse_config(
            deep_merge(SitlConfig().model_dump(), self.sitl), SitlConfig, "eval sitl overrides"
        )

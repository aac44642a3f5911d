"""Typed configuration of the benchmark (``configs/eval/*.yaml``).

An :class:`EvalConfig` names the configurations to compare (strategy + number of drones + overrides
of the companion config), the episode layout, the simulated swarm bus and the statistics. Loaded once
by the CLI with :func:`companion.config.load_config`.
"""

from __future__ import annotations

import copy
from typing import Any

from pydantic import Field, model_validator

from companion.config import CompanionConfig, ConfigError, StrictModel, parse_config
from sitl.config import SitlConfig

__all__ = ["BusSimConfig", "EvalConfig", "RunSpec", "SeedSplit", "deep_merge"]


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``base`` with ``override`` merged in recursively (override wins)."""
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


class RunSpec(StrictModel):
    """One configuration of the comparison: an allocation strategy flown by ``n_agents`` drones."""

    strategy: str = Field(
        ..., min_length=1, description="allocation strategy name (companion.core.allocation)"
    )
    n_agents: int = Field(..., ge=1, le=16)
    overrides: dict[str, Any] = Field(default_factory=dict, description="merged into the companion config")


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

    def sitl_config(self) -> SitlConfig:
        """The SITL config: defaults + ``sitl`` overrides."""
        return parse_config(
            deep_merge(SitlConfig().model_dump(), self.sitl), SitlConfig, "eval sitl overrides"
        )

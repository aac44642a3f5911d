"""Fuzzing of GoalSwarm's input surfaces: a seeded mutation engine and one target per surface.

Targets (:data:`TARGETS`, name -> factory of a :class:`~benchmarks.fuzzing.engine.Target`):

- ``sitl_mavlink``: bytes into the SITL autopilot (per-peer parser -> message handlers);
- ``companion_mavlink``: bytes into the companion's MAVLink receive path (pymavlink -> link state);
- ``swarm_codec``: swarm bus frames into the bus and the agent (decode -> map fusion);
- ``detector_protocol``: detector requests into the server and replies into the client.

Used by ``benchmarks/fuzz.py`` (the long job), ``benchmarks/bench_fuzz.py`` (short, in
``benchmarks/run.py``) and ``tests/unit/test_fuzz_short.py``.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable

import numpy as np

from benchmarks.fuzzing.engine import Report, Target, replay, run_target

__all__ = ["TARGETS", "Report", "Target", "make", "replay", "run_target", "target_rng"]


def _sitl() -> Target:
    from benchmarks.fuzzing.target_sitl import make_target

    return make_target()


def _companion() -> Target:
    from benchmarks.fuzzing.target_companion import make_target

    return make_target()


def _swarm() -> Target:
    from benchmarks.fuzzing.target_swarm import make_target

    return make_target()


def _detector() -> Target:
    from benchmarks.fuzzing.target_detector import make_target

    return make_target()


TARGETS: dict[str, Callable[[], Target]] = {
    "sitl_mavlink": _sitl,
    "companion_mavlink": _companion,
    "swarm_codec": _swarm,
    "detector_protocol": _detector,
}


def make(name: str) -> Target:
    """A fresh target by name (KeyError listing the names if unknown)."""
    if name not in TARGETS:
        raise KeyError(f"unknown fuzz target {name!r}; known: {', '.join(TARGETS)}")
    return TARGETS[name]()


def target_rng(seed: int, name: str) -> np.random.Generator:
    """The generator of one target's inputs: independent per target, the same for the same seed."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])

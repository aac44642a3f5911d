"""Eval backends for the signal tests: the grid world of test_eval_runner, except that building the
scene of any seed >= 1 blocks forever, so a run's seed-0 units finish (and are recorded) while its
workers stay busy until someone stops them (importable by worker processes)."""

from __future__ import annotations

import dataclasses
import threading
from typing import Any

from test_eval_runner import fake_backends


def _scene(seed: int, cfg: Any) -> Any:
    if seed >= 1:
        threading.Event().wait()  # never set: the worker is busy until it is terminated
    return fake_backends().scene(seed, cfg)


def blocking_backends() -> Any:
    """fake_backends() whose scenes of seeds >= 1 never finish building."""
    return dataclasses.replace(fake_backends(), scene=_scene)

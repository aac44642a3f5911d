"""Eval backends for the signal and crash tests: the grid world of test_eval_runner, except that
building the scene of any seed >= 1 blocks forever (``blocking_backends``: a run's seed-0 units finish
and are recorded while its workers stay busy until someone stops them), or that building the scene of
seed 1 kills the worker process with SIGSEGV (``crashing_backends``: a crash in native code).
Importable by worker processes."""

from __future__ import annotations

import dataclasses
import os
import signal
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


def _crashing_scene(seed: int, cfg: Any) -> Any:
    if seed == 1:
        os.kill(os.getpid(), signal.SIGSEGV)  # the worker dies as a segfault in native code would
    return fake_backends().scene(seed, cfg)


def crashing_backends() -> Any:
    """fake_backends() whose scene of seed 1 kills the worker process."""
    return dataclasses.replace(fake_backends(), scene=_crashing_scene)

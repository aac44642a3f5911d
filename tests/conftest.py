"""Shared fixtures: how tests start GoalSwarm processes (real processes on loopback)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def goalswarm_argv(*args: str) -> list[str]:
    """argv that runs the ``goalswarm`` CLI of this checkout with this interpreter."""
    return [sys.executable, "-m", "companion.cli", *args]


def child_env(**extra: str) -> dict[str, str]:
    """Environment for child processes: this checkout importable, BLAS single-threaded, no hub access."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(
        OPENBLAS_NUM_THREADS="1",
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        HF_HUB_OFFLINE="1",
        TRANSFORMERS_OFFLINE="1",
    )
    env.update(extra)
    return env


def sigint_default() -> None:
    """`preexec_fn` for a child that a test interrupts: SIGINT back to its default action.

    A shell starts background jobs with SIGINT ignored and children inherit that, so without this a
    Ctrl-C test would pass or fail by how the suite was started, not by what the product does."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A currently free loopback port."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def repo_root() -> Path:
    return ROOT


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0, sig: int = signal.SIGTERM) -> None:
    """Send ``sig`` to a child still running, wait up to ``timeout_s``, then SIGKILL it (5 s more)."""
    if proc.poll() is not None:
        return
    proc.send_signal(sig)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)

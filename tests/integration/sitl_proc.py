"""Helpers of the SITL integration tests: start ``goalswarm sitl`` as a process and stop it."""

from __future__ import annotations

import contextlib
import subprocess
import time
from collections.abc import Iterator

from tests.conftest import child_env, goalswarm_argv, stop_process


@contextlib.contextmanager
def sitl_process(*args: str, ready_timeout_s: float = 30.0) -> Iterator[subprocess.Popen]:
    """Run ``goalswarm sitl ARGS`` until the block ends; waits for its ``ready`` line.

    Without ``--scene`` in ``args`` it runs the empty world (``--scene none``: no meshes, no camera).
    After a clean exit the process's stderr (its stop line with the counters) is ``proc.exit_stderr``.
    """
    if "--scene" not in args:
        args = (*args, "--scene", "none")
    proc = subprocess.Popen(
        goalswarm_argv("sitl", *args),
        env=child_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + ready_timeout_s
        assert proc.stdout is not None
        while True:
            line = proc.stdout.readline()
            if line.strip() == "ready":
                break
            if not line and proc.poll() is not None:
                err = proc.stderr.read() if proc.stderr else ""
                raise RuntimeError(f"goalswarm sitl exited with {proc.returncode}: {err.strip()[-500:]}")
            if time.monotonic() > deadline:
                raise TimeoutError("goalswarm sitl did not become ready")
        yield proc
        assert proc.poll() is None, "goalswarm sitl died during the test"
        proc.terminate()
        proc.wait(timeout=15)
        err = proc.stderr.read() if proc.stderr else ""
        proc.exit_stderr = err  # type: ignore[attr-defined]
        assert proc.returncode == 0 and "Traceback" not in err, (
            f"unclean exit {proc.returncode}: {err[-800:]}"
        )
    finally:
        stop_process(proc)
        for s in (proc.stdout, proc.stderr):
            if s is not None:
                s.close()

"""What the companion-link integration tests share: the link timeouts against the SITL and the
wait for a SITL process to be ready. A helper module."""

from __future__ import annotations

import subprocess
import time

from companion.mission_config import LinkConfig

LINK = LinkConfig(connect_timeout_s=20, ready_timeout_s=20, takeoff_timeout_s=30, land_timeout_s=30)


def _wait_ready(proc: subprocess.Popen[str], timeout_s: float = 60.0) -> str:
    """Read the SITL's stdout until its 'ready' line; the text so far."""
    assert proc.stdout is not None
    out: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        out.append(line)
        if line.strip() == "ready":
            return "".join(out)
    proc.kill()
    raise AssertionError("goalswarm sitl did not get ready:\n" + "".join(out))

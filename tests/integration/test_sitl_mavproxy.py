"""MAVProxy, scripted through its stdin, connects to ``goalswarm sitl``, reads mode and parameters, sets both."""

from __future__ import annotations

import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from sitl_proc import sitl_process

from tests.conftest import child_env, free_port, stop_process

# the venv's script beside this interpreter first (CI runs .venv/bin/python without activating the venv)
_LOCAL = Path(sys.executable).parent / "mavproxy.py"
MAVPROXY = str(_LOCAL) if _LOCAL.is_file() else shutil.which("mavproxy.py")


def _expect(lines: queue.Queue, pattern: str, timeout_s: float, seen: list[str]) -> re.Match:
    deadline = time.monotonic() + timeout_s
    rx = re.compile(pattern)
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            continue
        seen.append(line)
        m = rx.search(line)
        if m:
            return m
    raise AssertionError(f"MAVProxy never printed {pattern!r}; last lines: {seen[-15:]}")


@pytest.mark.slow
@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed")
def test_mavproxy_reads_mode_and_params(tmp_path: Path) -> None:
    """MAVProxy sees the ArduPilot vehicle, its mode (STABILIZE), fetches all parameters, changes mode and a parameter."""
    port = free_port()
    with sitl_process("--base-port", str(port), "--gcs-port", "0"):
        proc = subprocess.Popen(
            [MAVPROXY, "--master", f"tcp:127.0.0.1:{port}", "--state-basedir", str(tmp_path),
             "--default-modules", "param,mode,cmdlong,arm"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=child_env(), cwd=tmp_path,
        )  # fmt: skip
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()  # type: ignore[union-attr]
        seen: list[str] = []

        def send(cmd: str) -> None:
            assert proc.stdin is not None
            proc.stdin.write(cmd + "\n")
            proc.stdin.flush()

        try:
            _expect(lines, r"Mode STABILIZE", 30, seen)
            n = int(_expect(lines, r"Received (\d+) parameters", 30, seen).group(1))
            assert n >= 40
            send("param show RTL_ALT")
            _expect(lines, r"RTL_ALT\s+200", 10, seen)
            send("mode GUIDED")
            _expect(lines, r"Mode GUIDED", 10, seen)
            send("param set RTL_ALT 250")
            time.sleep(0.5)
            send("param show RTL_ALT")
            _expect(lines, r"RTL_ALT\s+250", 10, seen)
            send("exit")
        finally:
            stop_process(proc)
    parm = (tmp_path / "mav.parm").read_text()
    assert re.search(r"SYSID_THISMAV\s+1", parm) and "FENCE_ALT_MAX" in parm

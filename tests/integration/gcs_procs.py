"""Process helpers for the ground-station integration tests: the swarm sim and ``goalswarm gcs``."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from tests.conftest import child_env, free_port, goalswarm_argv

HERE = Path(__file__).resolve().parent


class Proc:
    """A child process whose stdout+stderr lines are collected by a reader thread."""

    def __init__(self, argv: list[str]) -> None:
        self.argv = argv
        self.p = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=child_env(),
            start_new_session=True,
        )
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_line(self, pred: Any, timeout_s: float) -> str:
        """The first output line with ``pred(line)`` true; AssertionError with the tail if none in time."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            for line in list(self.lines):
                if pred(line):
                    return line
            if self.p.poll() is not None and not self._t.is_alive():
                break
            time.sleep(0.1)
        raise AssertionError(
            f"{Path(self.argv[1]).name}: no matching line; tail:\n" + "\n".join(self.lines[-25:])
        )

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after 5 s."""
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(5)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)


def start_sim(base_port: int, gcs_endpoint: str, *extra: str) -> Proc:
    """``tests/integration/swarm_sim.py`` with 2 drones."""
    return Proc(
        [
            sys.executable,
            str(HERE / "swarm_sim.py"),
            "--drones",
            "2",
            "--base-port",
            str(base_port),
            "--gcs-endpoint",
            gcs_endpoint,
            *extra,
        ]
    )


def start_gcs(base_port: int, gcs_endpoint: str, *extra: str) -> tuple[Proc, str]:
    """``goalswarm gcs`` on a free loopback port; returns the process and its base URL (serving)."""
    port = free_port()
    proc = Proc(
        goalswarm_argv(
            "gcs",
            "--bind",
            f"127.0.0.1:{port}",
            "--drones",
            "2",
            "--base-port",
            str(base_port),
            "--command-endpoint",
            gcs_endpoint,
            *extra,
        )
    )
    url = f"http://127.0.0.1:{port}"
    t_end = time.monotonic() + 30
    while time.monotonic() < t_end:
        try:
            get_json(url + "/api/stats")
            return proc, url
        except (OSError, urllib.error.URLError):
            if proc.p.poll() is not None:
                break
            time.sleep(0.2)
    proc.stop()
    raise AssertionError("gcs did not serve; output:\n" + "\n".join(proc.lines[-20:]))


def get_json(url: str) -> Any:
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.loads(r.read())


def post_json(url: str, body: dict[str, Any]) -> tuple[int, Any]:
    req = urllib.request.Request(
        url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"}
    )
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def free_base_port(n: int = 3) -> int:
    """A base port P with P+1..P+n free (probed, best effort)."""
    for _ in range(50):
        base = free_port() - 1
        import socket

        ok = True
        for k in range(1, n + 1):
            with socket.socket() as s:
                try:
                    s.bind(("127.0.0.1", base + k))
                except OSError:
                    ok = False
                    break
        if ok:
            return base
    raise RuntimeError("no free port range")

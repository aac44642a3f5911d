"""Helpers of the fault integration tests: follow a mission log while it is written, wait on it,
pause a TCP link, and write a mission with its own free ports.

Mission logs (``drone<i>.jsonl``) carry ``clock_s``, the companion's ``time.monotonic()``; that
clock is system-wide, so a test compares it directly with its own ``time.monotonic()`` fault times.
"""

from __future__ import annotations

import json
import os
import selectors
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[2]
Record = dict[str, Any]


class LogTail:
    """The records of a JSONL mission log, read incrementally (a torn last line waits for its end)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.records: list[Record] = []
        self._offset = 0

    def poll(self) -> list[Record]:
        """Read what was appended since the last call; returns the new records."""
        try:
            with self.path.open("rb") as fh:
                fh.seek(self._offset)
                data = fh.read()
        except FileNotFoundError:
            return []
        end = data.rfind(b"\n") + 1
        self._offset += end
        new = [json.loads(line) for line in data[:end].splitlines() if line.strip()]
        self.records.extend(new)
        return new

    def after(self, clock_s: float) -> list[Record]:
        """Records logged at or after ``clock_s`` (time.monotonic())."""
        return [r for r in self.records if r["clock_s"] >= clock_s]

    def between(self, t0: float, t1: float) -> list[Record]:
        """Records logged in [t0, t1]."""
        return [r for r in self.records if t0 <= r["clock_s"] <= t1]


def wait_for(pred: Callable[[], Any], timeout_s: float, what: str, step: Callable[[], None]) -> Any:
    """Call ``step`` then ``pred`` every 50 ms until ``pred`` is truthy; its value. A bound on a
    failure, not a speed check: the time it took is measured from the logs, not from here."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        step()
        got = pred()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def _ephemeral_low() -> int:
    """Lowest port the kernel hands out to outgoing connections (Linux; 32768 elsewhere)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


_cursor = [20000 + (os.getpid() * 97) % 8000]  # where the next search starts (per process)


def free_base(offsets: tuple[int, ...] = (0,)) -> int:
    """A port ``b`` such that every ``b + k`` for ``k`` in ``offsets`` is free on loopback now (TCP
    and UDP). Taken below the ephemeral range: a port from ``bind(0)`` can be given to some
    outgoing connection (ZMQ's, pymavlink's) before the process meant to listen on it binds it."""
    span = max(offsets) + 1
    top = _ephemeral_low() - span
    for _ in range(2000):
        b = _cursor[0]
        _cursor[0] = b + span if b + 2 * span < top else 20000
        try:
            for k in offsets:
                for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
                    with socket.socket(socket.AF_INET, kind) as s:
                        s.bind(("127.0.0.1", b + k))
        except OSError:
            continue
        return b
    raise RuntimeError(f"no free run of ports {offsets} below {top}")


def mission_files(tmp_path: Path, **extra: Any) -> Path:
    """A 2-drone mission YAML on free ports under ``tmp_path`` (own swarm ports in its companion.yaml)."""
    mission = yaml.safe_load((ROOT / "configs" / "mission.yaml").read_text())
    comp = yaml.safe_load((ROOT / "configs" / "companion.yaml").read_text())
    comp["swarm"]["pub_base_port"] = free_base((1, 2))
    comp["swarm"]["gcs_endpoint"] = f"tcp://127.0.0.1:{free_base()}"
    (tmp_path / "companion.yaml").write_text(yaml.safe_dump(comp))
    mission.update(
        run_dir=str(tmp_path / "runs"),
        ardupilot_base_port=free_base((0, 10)),
        px4_base_port=free_base((0, 1)),
        px4_local_base_port=free_base((0, 1)),
        camera_base_port=free_base((1, 2)),
        detector_port=free_base(),
        gcs_udp_port=0,
        sitl_config=str(ROOT / "configs" / "sitl.yaml"),
        companion_config=str(tmp_path / "companion.yaml"),
    )
    mission.update(extra)
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(mission))
    return path


class _Cuttable:
    """The switch of a relay: :meth:`cut` drops everything from now on, :meth:`restore` forwards again."""

    _cut: threading.Event

    def cut(self) -> None:
        """Drop everything from now on."""
        self._cut.set()

    def restore(self) -> None:
        """Forward again."""
        self._cut.clear()


class TcpRelay(_Cuttable):
    """A TCP relay on loopback between a MAVLink client and a TCP server, that can be cut.

    Every connection to ``port`` gets its own upstream connection to ``upstream_port``. While
    :meth:`cut` is in effect, bytes in both directions are read and dropped (a radio link that went
    silent: no TCP reset, nothing arrives); :meth:`restore` lets them through again. Runs in a
    thread until :meth:`close`.
    """

    def __init__(self, upstream_port: int) -> None:
        self.upstream = ("127.0.0.1", upstream_port)
        self._listen = socket.create_server(("127.0.0.1", 0))
        self._listen.setblocking(False)
        self.port = int(self._listen.getsockname()[1])
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._listen, selectors.EVENT_READ, None)
        self._cut = threading.Event()
        self._stop = threading.Event()
        self.dropped_bytes = 0
        self.forwarded_bytes = 0
        self.upstream_bytes = 0  # of those, client -> server
        self._clients: set[socket.socket] = set()
        self.connections = 0
        self._thread = threading.Thread(target=self._run, name="tcp-relay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._sel.select(timeout=0.05):
                if key.data is None:
                    self._accept()
                    continue
                src, dst = key.fileobj, key.data
                try:
                    data = src.recv(65536)  # type: ignore[union-attr]
                except OSError:
                    data = b""
                if not data:
                    self._drop(src, dst)  # type: ignore[arg-type]
                    continue
                if self._cut.is_set():
                    self.dropped_bytes += len(data)
                    continue
                try:
                    dst.sendall(data)
                    self.forwarded_bytes += len(data)
                    if src in self._clients:
                        self.upstream_bytes += len(data)
                except OSError:
                    self._drop(src, dst)  # type: ignore[arg-type]

    def _accept(self) -> None:
        try:
            client, _ = self._listen.accept()
        except OSError:
            return
        try:
            server = socket.create_connection(self.upstream, timeout=2.0)
        except OSError:
            client.close()  # the server is down: the client sees its connection closed
            return
        self.connections += 1
        self._clients.add(client)
        for a, b in ((client, server), (server, client)):
            a.setblocking(True)
            self._sel.register(a, selectors.EVENT_READ, b)

    def _drop(self, a: socket.socket, b: socket.socket) -> None:
        for s in (a, b):
            try:
                self._sel.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()

    def close(self) -> None:
        """Stop the thread and close every socket."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        for key in list(self._sel.get_map().values()):
            key.fileobj.close()  # type: ignore[union-attr]
        self._sel.close()


class Telemetry:
    """An independent observer of the SITL: pymavlink on the SITL's ground-station UDP port,
    keeping every LOCAL_POSITION_NED and HEARTBEAT of ``sysid`` with its arrival time.

    ``samples`` holds (time.monotonic(), message); the vehicle's own clock is ``time_boot_ms``.
    """

    def __init__(self, port: int, sysid: int = 1) -> None:
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254)
        self.sysid = sysid
        self.samples: list[tuple[float, Any]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.conn.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"], blocking=True, timeout=0.1)
            if m is not None and m.get_srcSystem() == self.sysid:
                with self._lock:
                    self.samples.append((time.monotonic(), m))

    def positions(self, t0: float = 0.0, t1: float = float("inf")) -> list[tuple[float, Any]]:
        """LOCAL_POSITION_NED received in [t0, t1] (time.monotonic())."""
        with self._lock:
            return [(t, m) for t, m in self.samples if t0 <= t <= t1 and m.get_type() == "LOCAL_POSITION_NED"]

    def heartbeats(self, t0: float = 0.0, t1: float = float("inf")) -> list[tuple[float, Any]]:
        """Autopilot HEARTBEATs received in [t0, t1]."""
        with self._lock:
            return [(t, m) for t, m in self.samples if t0 <= t <= t1 and m.get_type() == "HEARTBEAT"]

    def close(self) -> None:
        """Stop listening."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()


def speed_m_s(msg: Any) -> float:
    """Horizontal speed of a LOCAL_POSITION_NED, m/s."""
    return float((msg.vx**2 + msg.vy**2) ** 0.5)


class UdpRelay(_Cuttable):
    """A UDP relay on loopback for the PX4 convention, that can be cut.

    The autopilot sends to ``port`` (its client port); the relay passes that on to ``client_port``
    (where the companion listens) from a second socket, and what the companion sends back to that
    socket goes to whoever the autopilot's datagrams came from. :meth:`cut` drops every datagram
    both ways until :meth:`restore`.
    """

    def __init__(self, client_port: int) -> None:
        self.client = ("127.0.0.1", client_port)
        self._ap_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._ap_side.bind(("127.0.0.1", 0))
        self.port = int(self._ap_side.getsockname()[1])
        self._client_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._client_side.bind(("127.0.0.1", 0))
        self._autopilot: tuple[str, int] | None = None
        self._cut = threading.Event()
        self._stop = threading.Event()
        self.dropped = 0
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._ap_side, selectors.EVENT_READ)
        self._sel.register(self._client_side, selectors.EVENT_READ)
        self._thread = threading.Thread(target=self._run, name="udp-relay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._sel.select(timeout=0.05):
                sock = key.fileobj
                try:
                    data, addr = sock.recvfrom(65536)  # type: ignore[union-attr]
                except OSError:
                    continue
                if self._cut.is_set():
                    self.dropped += 1
                    continue
                try:
                    if sock is self._ap_side:
                        self._autopilot = addr
                        self._client_side.sendto(data, self.client)
                    elif self._autopilot is not None:
                        self._ap_side.sendto(data, self._autopilot)
                except OSError:
                    pass  # nobody listening yet: the datagram is lost, as on a radio link

    def close(self) -> None:
        """Stop the thread and close both sockets."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sel.close()
        self._ap_side.close()
        self._client_side.close()

"""Swarm bus between real processes on loopback: map sync, garbage handling, lost peers."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import zmq

from companion.config import CompanionConfig, SwarmConfig
from companion.core.grid import geometry_from_map_config
from companion.link import cellcode
from companion.link.codec import (
    FORMAT_VERSION,
    Claim,
    FullMap,
    Heartbeat,
    MapDelta,
    PeerValueLayers,
    encode,
    fuse_map,
    geometry_checksum,
)
from companion.link.swarm import SwarmBus
from tests.conftest import ROOT, child_env, free_port

CFG = CompanionConfig()
GEOM = geometry_from_map_config(CFG.map.width_cells, CFG.map.cell_m, (0.0, 0.0))
CRC = geometry_checksum(GEOM, CFG.map.n_channels)
HELPER = [sys.executable, str(ROOT / "tests" / "integration" / "swarm_peer.py")]
WAIT_S = 40.0  # generous: the machine is shared; this bounds a failure, it is not a speed check


def _swarm_cfg(**kw: float) -> SwarmConfig:
    return SwarmConfig(heartbeat_hz=10.0, map_request_retry_s=0.3, **kw)


def _wait(cond: Callable[[], bool], step: Callable[[], None], timeout_s: float = WAIT_S) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        step()
        if cond():
            return True
        time.sleep(0.02)
    return False


@pytest.fixture
def helper_proc() -> Iterator[Callable[..., subprocess.Popen[str]]]:
    procs: list[subprocess.Popen[str]] = []

    def start(*args: str) -> subprocess.Popen[str]:
        p = subprocess.Popen(
            [*HELPER, *args], env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=10)


class Receiver:
    """The test's drone: a SwarmBus that fuses what drone 2 sends into its own empty map."""

    def __init__(self, bus: SwarmBus) -> None:
        self.bus = bus
        self.map = np.zeros((CFG.map.n_channels, GEOM.width_cells, GEOM.width_cells), np.uint8)
        self.layers = PeerValueLayers(GEOM.width_cells, CFG.value_map.mu0, CFG.value_map.var0)
        self.deltas = 0
        self.fulls = 0

    def step(self) -> None:
        for msg in self.bus.receive():
            if isinstance(msg, MapDelta):
                fuse_map(msg, self.map)
                self.layers.apply(msg)
                self.fulls += isinstance(msg, FullMap)
                self.deltas += not isinstance(msg, FullMap)
        if self.bus.heartbeat_due():
            self.bus.send(Heartbeat(x_m=0.0, y_m=0.0, z_m=2.0, yaw_rad=0.0))


def _run_sync(helper_proc: Callable[..., subprocess.Popen[str]], tmp_path: Path, late_join: bool) -> Receiver:
    p1, p2 = free_port(), free_port()
    out = tmp_path / "sender.npz"
    proc = helper_proc(
        "--id", "2", "--pub", f"tcp://127.0.0.1:{p2}", "--peer", f"1=tcp://127.0.0.1:{p1}",
        "--ticks", "120", "--sync-every", "10", "--out", str(out), "--linger-s", "20",
    )  # fmt: skip
    assert proc.stdout is not None
    if late_join:  # start our bus only after the sender has published some deltas
        for line in proc.stdout:
            if line.strip() == "delta 4":
                break
        else:
            pytest.fail(f"helper exited early: {proc.stderr.read() if proc.stderr else ''}")
    bus = SwarmBus(
        1,
        f"tcp://127.0.0.1:{p1}",
        {2: f"tcp://127.0.0.1:{p2}"},
        cfg=_swarm_cfg(),
        geom_crc=CRC,
        clock=time.monotonic,
        map_shape=(CFG.map.n_channels, GEOM.width_cells),
    )
    rx = Receiver(bus)
    try:

        def synced() -> bool:
            if not out.exists():
                return False
            with np.load(out) as f:
                return bool(np.array_equal(f["map_data"], rx.map))

        assert _wait(synced, rx.step), f"map never matched; stats {dict(bus.stats)}"
        with np.load(out) as f:
            sent_mean_q, sent_var_q = f["mean_q"], f["var_q"]
        mean, var = rx.layers.layer(2)
        assert np.array_equal(cellcode.quantise_mean(mean), sent_mean_q)
        assert np.array_equal(cellcode.quantise_var(var), sent_var_q)
        assert bus.stats["malformed"] == 0 and bus.stats["stale"] == 0
    finally:
        bus.close()
    return rx


def test_two_processes_deltas_reproduce_sender_map(helper_proc, tmp_path: Path) -> None:
    """A drone in another process streams 12 deltas; our fused map and its value layers equal its own exactly."""
    rx = _run_sync(helper_proc, tmp_path, late_join=False)
    assert rx.deltas >= 1 and rx.fulls >= 1


def test_late_joiner_catches_up_with_full_map(helper_proc, tmp_path: Path) -> None:
    """Joining after 4 deltas were published: a MapRequest brings a FullMap, later deltas complete it."""
    rx = _run_sync(helper_proc, tmp_path, late_join=True)
    assert rx.fulls >= 1
    assert rx.bus.stats["full_maps_received"] >= 1 and rx.bus.stats["map_requests_sent"] >= 1


def test_garbage_is_counted_not_raised() -> None:
    """Random bytes, truncated frames, a wrong version, a wrong geometry and a replay are dropped and counted."""
    port = free_port()
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.linger = 0
    pub.bind(f"tcp://127.0.0.1:{port}")
    bus = SwarmBus(
        1, f"tcp://127.0.0.1:{free_port()}", {2: f"tcp://127.0.0.1:{port}"},
        cfg=_swarm_cfg(), geom_crc=CRC, clock=time.monotonic,
    )  # fmt: skip
    got: list[object] = []
    try:
        seqs = iter(range(1, 10**6))

        def probe() -> None:
            seq = next(seqs)
            pub.send(encode(Heartbeat(sender=2, seq=seq, geom_crc=CRC, x_m=0, y_m=0, z_m=1, yaw_rad=0)))
            got.extend(bus.receive())

        # slow joiner: wait until the subscription is live before the real test frames
        assert _wait(lambda: bool(got), probe)
        time.sleep(0.1)
        bus.receive()
        rng = np.random.default_rng(0)
        good = encode(Heartbeat(sender=2, seq=10**7, geom_crc=CRC, x_m=1.0, y_m=2.0, z_m=1.0, yaw_rad=0.0))
        wrong_version = good[:2] + bytes([FORMAT_VERSION + 1]) + good[3:]
        wrong_geom = encode(
            Heartbeat(sender=2, seq=10**7 + 1, geom_crc=CRC ^ 1, x_m=1, y_m=2, z_m=1, yaw_rad=0)
        )
        frames = [rng.integers(0, 256, int(n), dtype=np.uint8).tobytes() for n in rng.integers(0, 300, 50)]
        frames += [good[:k] for k in (0, 5, 20, 30)] + [wrong_version, wrong_geom, good, good]
        base = dict(bus.stats)
        for f in frames:
            pub.send(f)
        msgs: list[object] = []

        def delta(key: str) -> int:
            return bus.stats[key] - base.get(key, 0)

        assert _wait(
            lambda: delta("received") >= 1 and delta("stale") >= 1, lambda: msgs.extend(bus.receive())
        )
        assert [m.seq for m in msgs if isinstance(m, Heartbeat)] == [10**7]
        assert delta("malformed") == 54  # 50 random frames + 4 truncated ones
        assert delta("wrong_version") == 1 and delta("wrong_geometry") == 1 and delta("stale") == 1
    finally:
        bus.close()
        pub.close(0)
        ctx.term()


def test_silent_peer_is_lost_and_its_claims_released(helper_proc) -> None:
    """A peer process that claims a frontier is killed; after peer_timeout_s it is lost and its claim is gone."""
    p1, p2 = free_port(), free_port()
    proc = helper_proc(
        "--id", "2", "--pub", f"tcp://127.0.0.1:{p2}", "--peer", f"1=tcp://127.0.0.1:{p1}",
        "--ticks", "100000", "--sync-every", "1000",
    )  # fmt: skip
    bus = SwarmBus(
        1, f"tcp://127.0.0.1:{p1}", {2: f"tcp://127.0.0.1:{p2}"},
        cfg=_swarm_cfg(peer_timeout_s=1.0), geom_crc=CRC, clock=time.monotonic,
    )  # fmt: skip
    try:
        assert _wait(lambda: 2 in bus.active_claims(), bus.receive)
        claim = bus.active_claims()[2]
        assert isinstance(claim, Claim) and claim.frontier_id == 7
        assert not bus.peers()[2].lost
        proc.kill()
        proc.wait(timeout=10)
        assert _wait(lambda: bus.peers()[2].lost, bus.receive)
        assert 2 not in bus.active_claims()
        assert bus.stats["peers_lost"] == 1 and bus.stats["claims_released"] == 1
    finally:
        bus.close()

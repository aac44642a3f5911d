"""CURVE on the swarm bus: `goalswarm keys`, authorised peers talk, an unauthorised one is refused and counted."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.link.curve import generate_keys
from companion.link.swarm import BusError, SwarmBus
from tests.conftest import ROOT, child_env, free_port, goalswarm_argv
from tests.integration.test_swarm import CRC, _swarm_cfg, _wait

HELPER = [sys.executable, str(ROOT / "tests" / "integration" / "swarm_peer.py")]


def _keys(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        goalswarm_argv("keys", *args), env=child_env(), capture_output=True, text=True, timeout=60
    )


def test_keys_cli_generates_and_lists(tmp_path: Path) -> None:
    """`keys generate` writes public+secret files per node and one allow-list per link; `keys list`
    shows the keys; misuse is one line, exit 2."""
    d = tmp_path / "keys"
    r = _keys("generate", "--dir", str(d), "--id", "1", "--id", "2", "--name", "gcs")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in d.iterdir()) == [
        "detector.allow", "drone-1.key", "drone-1.key_secret", "drone-2.key", "drone-2.key_secret",
        "gcs.key", "gcs.key_secret", "swarm.allow",
    ]  # fmt: skip
    assert "detector.allow: drone-1, drone-2" in r.stdout and "swarm.allow: drone-1, drone-2, gcs" in r.stdout
    assert (d / "drone-1.key_secret").stat().st_mode & 0o077 == 0
    r = _keys("list", "--dir", str(d))
    lines = r.stdout.strip().splitlines()
    assert r.returncode == 0 and [ln.split()[0] for ln in lines] == ["drone-1", "drone-2", "gcs"]
    assert all(len(ln.split()[1]) == 40 and ln.split()[2] == "secret" for ln in lines)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["generate", "--id", "1"], "already exist"),
        (["generate"], "give at least one --id"),
        (["generate", "--id", "0"], "drone ids are 1..65535"),
        (["list", "--nope"], "is not a directory"),
    ],
)
def test_keys_cli_misuse_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], needle: str
) -> None:
    """Existing keys, no node, a bad id or a missing directory: exit 2 with one line naming the problem."""
    from companion.cli import main

    d = tmp_path / "keys"
    generate_keys(d, 1)
    argv = [
        "keys",
        args[0],
        "--dir",
        str(d / "nope" if "--nope" in args else d),
        *[a for a in args[1:] if a != "--nope"],
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_missing_keys_are_a_clear_error(tmp_path: Path) -> None:
    """CURVE on without our secret key (or a peer's public key) fails at start with a one-line BusError."""
    generate_keys(tmp_path, 2)
    with pytest.raises(BusError, match="no secret key drone-1.key_secret"):
        SwarmBus(1, f"tcp://127.0.0.1:{free_port()}", {}, cfg=_swarm_cfg(), geom_crc=CRC, clock=time.monotonic,
                 curve_keys_dir=tmp_path)  # fmt: skip
    generate_keys(tmp_path, 1)
    with pytest.raises(BusError, match="no public key drone-3.key"):
        SwarmBus(1, f"tcp://127.0.0.1:{free_port()}", {3: f"tcp://127.0.0.1:{free_port()}"}, cfg=_swarm_cfg(),
                 geom_crc=CRC, clock=time.monotonic, curve_keys_dir=tmp_path)  # fmt: skip


def test_authorised_peer_talks_unauthorised_peer_is_refused(tmp_path: Path) -> None:
    """Drone 2 (listed key) is heard over CURVE; an impostor drone 3 (unlisted key) is refused, logged, counted."""
    good, bad = tmp_path / "swarm", tmp_path / "impostor"
    for i in (1, 2, 3):
        generate_keys(good, i)
    generate_keys(bad, 3)  # a drone-3 key the swarm does not know
    shutil.copy(good / "drone-1.key", bad / "drone-1.key")
    p1, p2, p3 = free_port(), free_port(), free_port()
    procs = [
        subprocess.Popen(
            [
                *HELPER,
                "--id",
                str(i),
                "--pub",
                f"tcp://127.0.0.1:{port}",
                "--peer",
                f"1=tcp://127.0.0.1:{p1}",
                "--ticks",
                "100000",
                "--sync-every",
                "1000",
                "--curve-dir",
                str(keys),
            ],
            env=child_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )  # fmt: skip
        for i, port, keys in ((2, p2, good), (3, p3, bad))
    ]
    bus = SwarmBus(
        1, f"tcp://127.0.0.1:{p1}", {2: f"tcp://127.0.0.1:{p2}", 3: f"tcp://127.0.0.1:{p3}"},
        cfg=_swarm_cfg(), geom_crc=CRC, clock=time.monotonic, curve_keys_dir=good,
    )  # fmt: skip
    try:
        assert _wait(lambda: 2 in bus.active_claims() and bus.stats["auth_refused"] >= 1, bus.receive)
        for _ in range(20):  # keep listening a little: nothing from the impostor may get through
            bus.receive()
            time.sleep(0.02)
        assert 3 not in bus.peers()
        assert bus.stats["auth_admitted"] >= 1 and bus.stats["malformed"] == 0
    finally:
        bus.close()
        for p in procs:
            p.kill()
            p.wait(timeout=10)


@pytest.mark.parametrize("curve", [False, True], ids=["plain", "curve"])
def test_ground_station_command_reaches_drone(tmp_path: Path, curve: bool) -> None:
    """A ground-station bus (id 0, gcs keys) publishes a GcsCommand; the drone receives it, with or without CURVE."""
    from companion.link.codec import GcsCommand

    keys = None
    if curve:
        keys = tmp_path / "keys"
        for node in (1, "gcs"):
            generate_keys(keys, node)
    pg, p1 = free_port(), free_port()
    gcs = SwarmBus(0, f"tcp://127.0.0.1:{pg}", {1: f"tcp://127.0.0.1:{p1}"}, cfg=_swarm_cfg(), geom_crc=CRC,
                   clock=time.monotonic, curve_keys_dir=keys)  # fmt: skip
    drone = SwarmBus(1, f"tcp://127.0.0.1:{p1}", {}, cfg=_swarm_cfg(), geom_crc=CRC, clock=time.monotonic,
                     gcs_endpoint=f"tcp://127.0.0.1:{pg}", curve_keys_dir=keys)  # fmt: skip
    got: list[GcsCommand] = []

    def step() -> None:
        gcs.receive()
        gcs.send(GcsCommand(command="set_prompt", prompt="fridge"))
        got.extend(m for m in drone.receive() if isinstance(m, GcsCommand))

    try:
        assert _wait(lambda: bool(got), step)
        assert got[0].prompt == "fridge" and got[0].sender == 0
        assert 0 not in drone.peers()
    finally:
        gcs.close()
        drone.close()

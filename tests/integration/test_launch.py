"""``goalswarm launch`` as a real process tree: a child that dies is reported with its exit code and
log path and makes the launch exit non-zero; Ctrl-C stops every child and exits 130."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from tests.conftest import child_env, free_port, goalswarm_argv, sigint_default

ROOT = Path(__file__).resolve().parents[2]


def _mission(tmp_path: Path, **extra: object) -> Path:
    """A 2-drone mission on free ports under tmp_path."""
    base = yaml.safe_load((ROOT / "configs" / "mission.yaml").read_text())
    base.update(
        run_dir=str(tmp_path / "runs"),
        ardupilot_base_port=free_port() + 100,
        camera_base_port=free_port() + 100,
        px4_base_port=free_port() + 100,
        px4_local_base_port=free_port() + 100,
        gcs_udp_port=0,
        detector_port=free_port(),
        sitl_config=str(ROOT / "configs" / "sitl.yaml"),
        companion_config=str(ROOT / "configs" / "companion.yaml"),
        max_ticks=20,
    )
    base["link"]["connect_timeout_s"] = 20.0
    base.update(extra)
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(base))
    return path


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _pids(text: str) -> list[int]:
    return [int(line.split("(pid ")[1].split(")")[0]) for line in text.splitlines() if "(pid " in line]


def test_invalid_sitl_config_fails_before_starting(tmp_path: Path) -> None:
    """The SITL config has an unknown key: launch reads it before starting anything and exits 2 with
    one line naming the file and the key; no run folder is made. (A child that dies after starting is
    reported with its own line: tests/integration/test_cli_processes.py.)"""
    bad = tmp_path / "bad_sitl.yaml"
    bad.write_text("no_such_key: 1\n")
    mission = _mission(tmp_path, sitl_config=str(bad))
    proc = subprocess.run(
        goalswarm_argv("launch", str(mission), "--run-dir", str(tmp_path / "run"), "--timeout", "60"),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.strip() == f"goalswarm launch: {bad}: no_such_key: unknown key"
    assert "started" not in proc.stdout and not (tmp_path / "run").exists()


def test_bad_mission_is_one_line(tmp_path: Path) -> None:
    """An unknown key in the mission file: exit 2 with one line naming the key."""
    path = tmp_path / "m.yaml"
    path.write_text("n_drones: 2\nbogus: 1\n")
    proc = subprocess.run(
        goalswarm_argv("launch", str(path)), env=child_env(), capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert "bogus" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_ctrl_c_stops_everything(tmp_path: Path) -> None:
    """SIGINT to launch while the mission runs: every child is stopped, exit status 130."""
    mission = _mission(tmp_path, max_ticks=2000)
    proc = subprocess.Popen(
        goalswarm_argv("launch", str(mission), "--run-dir", str(tmp_path / "run")),
        env=child_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=sigint_default,
    )
    lines: list[str] = []
    assert proc.stdout is not None
    while len([ln for ln in lines if "started companion" in ln]) < 2:
        line = proc.stdout.readline()
        assert line, "".join(lines)
        lines.append(line)
    time.sleep(3.0)
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, "".join(lines) + rest
    for pid in _pids("".join(lines)):
        assert not _alive(pid)


def test_children_argv(tmp_path: Path) -> None:
    """The processes a mission starts and the ports/ids they are given (no process is started)."""
    from companion.mission_config import MissionConfig
    from sitl.launch import _children

    m = MissionConfig(n_drones=2, flavor="px4", start_gcs=True, px4_base_port=15000)
    kids = {k.name: k for k in _children(m, tmp_path, "python", (1.0, 2.0))}
    assert set(kids) == {"sitl", "detector", "gcs", "companion1", "companion2"}
    sitl = kids["sitl"].argv
    assert sitl[sitl.index("--base-port") + 1] == "15000" and sitl[sitl.index("--flavor") + 1] == "px4"
    c2 = kids["companion2"].argv
    assert c2[c2.index("--mavlink") + 1] == "udpin:127.0.0.1:15001" and c2[c2.index("--id") + 1] == "2"
    g = kids["gcs"].argv
    assert g[g.index("--origin") + 1 : g.index("--origin") + 3] == ["1.0", "2.0"]
    assert g[g.index("--telemetry") + 1] == "udpin:127.0.0.1:14550"
    assert all(k.log_path.parent == tmp_path / "logs" for k in kids.values())


def test_curve_mission_wires_bus_and_detector(tmp_path: Path) -> None:
    """`curve_keys_dir` in a mission turns CURVE on for the bus and the detector link of every
    process; a missing key is one line before anything starts (no process is started)."""
    from companion.cli import CliError
    from companion.link.curve import generate_keys
    from companion.mission_config import MissionConfig
    from sitl.launch import _children, check_curve_keys, companion_config_for

    keys = tmp_path / "keys"
    m = MissionConfig(n_drones=2, curve_keys_dir=str(keys))
    for node in (1, 2):
        generate_keys(keys, node)
    with pytest.raises(CliError, match="no secret key detector.key_secret"):
        check_curve_keys(m)
    generate_keys(keys, "detector")
    check_curve_keys(m)
    cfg = companion_config_for(m, (0.0, 0.0))
    assert cfg["swarm"]["curve_keys_dir"] == cfg["perception"]["curve_keys_dir"] == str(keys)
    det = {k.name: k for k in _children(m, tmp_path, "python", (0.0, 0.0))}["detector"].argv
    assert det[det.index("--curve-dir") + 1] == str(keys) and det[det.index("--curve-name") + 1] == "detector"
    plain = {k.name: k for k in _children(MissionConfig(), tmp_path, "python", (0.0, 0.0))}["detector"]
    assert "--curve-dir" not in plain.argv
    with pytest.raises(CliError, match="no secret key gcs.key_secret"):
        check_curve_keys(m.model_copy(update={"start_gcs": True}))

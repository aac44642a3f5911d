"""Bad input to the ``goalswarm`` commands, called in-process: each is one ``goalswarm <cmd>: ...`` line on
stderr and exit status 2, before anything slow loads or any file is written (docs/notes/cli.md)."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from companion.cli import main
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parents[2]


def _one_line(capsys: pytest.CaptureFixture[str], argv: list[str], status: int = 2) -> str:
    """Run the CLI in-process; assert the exit status and exactly one stderr line; return that line."""
    capsys.readouterr()
    assert main(argv) == status
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    return lines[0]


@pytest.fixture
def busy_tcp_port() -> Iterator[int]:
    """A loopback TCP port held in LISTEN for the test's duration."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


def _sitl_ports() -> list[str]:
    """Free ports for an in-process sitl call (nothing on the default 5760/6000, used by other tests)."""
    return ["--base-port", str(free_port()), "--camera-base-port", str(free_port()), "--gcs-port", "0"]


# ------------------------------------------------------------------ strategy and eval configs


def test_bogus_strategy_in_companion_yaml(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`strategy: bogus` in companion.yaml: the config names the key and the known strategies."""
    cfg = tmp_path / "companion.yaml"
    cfg.write_text("strategy: bogus\n")
    line = _one_line(capsys, ["companion", "--config", str(cfg), "--id", "1"])
    assert line.startswith(f"goalswarm companion: {cfg}: strategy: unknown strategy 'bogus'")
    assert "goalswarm" in line.split("known:")[1] and "Value error" not in line


def test_demo_bogus_strategy_fails_before_loading(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """`demo --strategy bogus` fails before the backends (world, detector model) are built."""
    import sitl.eval.parallel as parallel

    def no_loading(ref: str) -> None:
        raise AssertionError("the demo loaded its backends before checking --strategy")

    monkeypatch.setattr(parallel, "resolve_backends", no_loading)
    line = _one_line(capsys, ["demo", "--strategy", "bogus"])
    assert line.startswith("goalswarm demo: --strategy: unknown strategy 'bogus' (known: goalswarm, greedy,")


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        ({"configs": {"goalswarm": {"strategy": "goalswarm", "n_agents": 2}, "b": {"strategy": "bogus", "n_agents": 2}}},
         "eval config 'b': strategy: unknown strategy 'bogus'"),
        ({"configs": {"goalswarm": {"strategy": "goalswarm", "n_agents": 2}},
          "companion": {"timing": {"subtask_budget_ticks": -5}}},
         "timing.subtask_budget_ticks: Input should be greater than or equal to 1"),
    ],
)  # fmt: skip
def test_bad_eval_config_fails_up_front(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: dict, words: str
) -> None:
    """A bad strategy or a negative budget in an eval config: one line, no unit run, no output folder."""
    cfg = tmp_path / "eval.yaml"
    cfg.write_text(yaml.safe_dump(extra))
    out = tmp_path / "run"
    line = _one_line(capsys, ["eval", "--config", str(cfg), "--seeds", "0-0", "--out", str(out)])
    assert line.startswith(f"goalswarm eval: {cfg}: <root>: ") and words in line
    assert not out.exists()


def test_eval_out_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`eval --out FILE` (an existing file): one line, the file untouched."""
    f = tmp_path / "results.txt"
    f.write_text("keep me\n")
    line = _one_line(capsys, ["eval", "--config", str(ROOT / "configs/eval/smoke.yaml"), "--out", str(f)])
    assert line == f"goalswarm eval: --out {f}: exists and is not a folder (give the run's output folder)"
    assert f.read_text() == "keep me\n"


# ------------------------------------------------------------------ scenes


def _scene_with_start(tmp_path: Path, start: tuple[float, float]) -> Path:
    from sitl.scene.generate import generate_house
    from sitl.scene.io import save_scene

    scene = generate_house(3)
    scene.start_xy = start
    path = tmp_path / "house.glb"
    save_scene(scene, path)
    return path


@pytest.mark.parametrize(
    ("start", "words"),
    [((float("nan"), 1.0), "start point (nan, 1.0) is not finite"), ((1e9, 1.0), "start point (1e+09, 1) is outside the scene")],
)  # fmt: skip
def test_scene_start_point_not_finite_or_outside(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], start: tuple[float, float], words: str
) -> None:
    """A GLB whose start point is NaN or 1e9: `scene info` and `sitl --scene` both refuse it in one line."""
    path = _scene_with_start(tmp_path, start)
    line = _one_line(capsys, ["scene", "info", str(path)])
    assert line.startswith(f"goalswarm scene: {path}: ") and words in line
    line = _one_line(capsys, ["sitl", "--scene", str(path), *_sitl_ports(), "--duration", "1"])
    assert line.startswith(f"goalswarm sitl: --scene: {path}: ") and words in line


def test_scene_generate_negative_seed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`scene generate --seed -1`: one line, nothing written."""
    out = tmp_path / "h.glb"
    assert _one_line(capsys, ["scene", "generate", "--seed", "-1", "--out", str(out)]) == (
        "goalswarm scene: house seed must be >= 0, got -1"
    )
    assert not out.exists()


def test_scene_generate_not_glb(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`scene generate --out x.txt` would write a GLB named .txt: refused, nothing written."""
    out = tmp_path / "x.txt"
    line = _one_line(capsys, ["scene", "generate", "--seed", "1", "--out", str(out)])
    assert line == f"goalswarm scene: --out {out}: scenes are written as GLB; name the file *.glb"
    assert not out.exists()


def test_one_scene_reading_everywhere(capsys: pytest.CaptureFixture[str]) -> None:
    """`default`, a seed and a file are read alike by sitl, detector, gcs and mission files; `7x` is
    refused by each with the same words."""
    import argparse

    from gcs.cli import _scene_centre
    from sitl.detector import cli as detector_cli
    from sitl.scene.io import SceneError
    from sitl.scene.spec import load_scene_spec

    parser = detector_cli.build_parser("goalswarm detector")
    default = detector_cli._scene(parser.parse_args(["--backend", "sitl", "--scene", "default"]))
    assert default.seed == load_scene_spec("default").seed == 7
    assert _scene_centre("default") == tuple(float(v) for v in default.center_xy())
    bad: argparse.Namespace = parser.parse_args(["--backend", "sitl", "--scene", "7x"])
    from companion.cli import CliError

    with pytest.raises(
        CliError, match="^--scene: scene '7x' is not 'default', a house seed or an existing scene file$"
    ):
        detector_cli._scene(bad)
    with pytest.raises(SceneError, match="house seed must be >= 0"):
        load_scene_spec("-3")


# ------------------------------------------------------------------ sitl ports and flags


def test_sitl_port_outside_range(capsys: pytest.CaptureFixture[str]) -> None:
    """`sitl --base-port 70000`: the range and the whole plan, one line."""
    line = _one_line(capsys, ["sitl", "--scene", "none", "--base-port", "70000", "--duration", "1"])
    assert line.startswith(
        "goalswarm sitl: --base-port: MAVLink TCP 70000 leaves 1..65535 (port 70000); the plan is:"
    )


def test_sitl_30_vehicles_collide(capsys: pytest.CaptureFixture[str]) -> None:
    """`sitl --vehicles 30` with the default ports: MAVLink 5760.. runs into the cameras at 6010; both
    ranges and the flags that move them are named, before anything is bound."""
    line = _one_line(capsys, ["sitl", "--vehicles", "30", "--duration", "1"])
    assert line == (
        "goalswarm sitl: ports collide: MAVLink TCP 5760..6050 (step 10) and camera TCP 6001..6030 share "
        "6010 and 2 more; move --camera-base-port or --base-port"
    )


def test_sitl_px4_12_vehicles_reach_the_gcs_port(capsys: pytest.CaptureFixture[str]) -> None:
    """PX4 vehicle 11's companion port is 14550, the ground-station output."""
    line = _one_line(
        capsys, ["sitl", "--flavor", "px4", "--vehicles", "12", "--scene", "none", "--duration", "1"]
    )
    assert line.endswith(
        "companion MAVLink UDP 14540..14551 and ground station UDP 14550 share 14550; move --gcs-port or --base-port"
    )


def test_sitl_negative_duration(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        _one_line(capsys, ["sitl", "--duration", "-1"])
        == "goalswarm sitl: --duration must be > 0 seconds, got -1"
    )


def test_sitl_detector_bind_in_use_fails_before_loading(
    capsys: pytest.CaptureFixture[str], busy_tcp_port: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`sitl --detector-bind` on a used port fails before the scene and the text model load."""
    import sitl.cli

    def no_scene(spec: str, cfg: object) -> None:
        raise AssertionError("the scene loaded before the ports were checked")

    monkeypatch.setattr(sitl.cli, "_load_scene", no_scene)
    line = _one_line(
        capsys,
        ["sitl", *_sitl_ports(), "--detector-bind", f"tcp://127.0.0.1:{busy_tcp_port}", "--duration", "1"],
    )
    assert line == (
        f"goalswarm sitl: --detector-bind: TCP 127.0.0.1:{busy_tcp_port} is in use; detector TCP {busy_tcp_port}"
    )


def test_sitl_mavlink_port_in_use(capsys: pytest.CaptureFixture[str], busy_tcp_port: int) -> None:
    line = _one_line(
        capsys, ["sitl", "--scene", "none", "--vehicles", "2", "--base-port", str(busy_tcp_port - 10), "--gcs-port", "0", "--duration", "1"]
    )  # fmt: skip
    assert line.startswith(
        f"goalswarm sitl: --base-port: TCP 127.0.0.1:{busy_tcp_port} (vehicle 2) is in use"
    )


def test_detector_bind_in_use_fails_before_loading(
    capsys: pytest.CaptureFixture[str], busy_tcp_port: int
) -> None:
    """`detector --bind` on a used port: one line before the backend (and its text model) loads."""
    line = _one_line(
        capsys,
        ["detector", "--backend", "sitl", "--scene", "default", "--bind", f"tcp://127.0.0.1:{busy_tcp_port}"],
    )
    assert line.startswith(f"goalswarm detector: --bind: TCP 127.0.0.1:{busy_tcp_port} is in use")


# ------------------------------------------------------------------ companion flags


@pytest.mark.parametrize(
    ("flag", "value", "words"),
    [
        ("--camera", "notaurl", "--camera must be tcp://HOST:PORT, ipc://PATH or inproc://NAME, got 'notaurl'"),
        ("--camera", "tcp://127.0.0.1:0", "--camera must be tcp://HOST:PORT with a port in 1..65535"),
        ("--mavlink", "bogus://x", "--mavlink must be tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT"),
        ("--mavlink", "udpin:127.0.0.1:70000", "--mavlink udpin:127.0.0.1:70000: port must be in 1..65535"),
        ("--mavlink", "/dev/ttyNOPE9,57600", "no such serial device /dev/ttyNOPE9"),
    ],
)  # fmt: skip
def test_companion_bad_endpoints(
    capsys: pytest.CaptureFixture[str], flag: str, value: str, words: str
) -> None:
    line = _one_line(capsys, ["companion", "--id", "1", flag, value])
    assert line.startswith("goalswarm companion: ") and words in line


# ------------------------------------------------------------------ keys


def test_keys_dir_not_a_directory(capsys: pytest.CaptureFixture[str]) -> None:
    assert _one_line(capsys, ["keys", "generate", "--dir", "/proc/keys", "--id", "1"]) == (
        "goalswarm keys: /proc/keys exists and is not a directory"
    )


@pytest.mark.parametrize("name", ["../../evil", "a/b", "/abs", "..", ".hidden", ""])
def test_key_name_is_never_a_path(tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str) -> None:
    """`keys generate --name ../../evil` wrote evil.key two folders up: now refused, and no file at all is
    written (not even the valid --id 1 given with it)."""
    keys = tmp_path / "a" / "b" / "K"
    line = _one_line(capsys, ["keys", "generate", "--dir", str(keys), "--id", "1", "--name", name])
    assert (
        line
        == f"goalswarm keys: key name {name!r} is not a plain name (letters, digits, '_', '.', '-'; no paths)"
    )
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []


# ------------------------------------------------------------------ launch before any process


def _mission(tmp_path: Path, **extra: object) -> Path:
    base = yaml.safe_load((ROOT / "configs" / "mission.yaml").read_text())
    base.update(
        sitl_config=str(ROOT / "configs/sitl.yaml"), companion_config=str(ROOT / "configs/companion.yaml")
    )
    base.update(extra)
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(base))
    return path


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        ({"scene": "7x"}, "scene: scene '7x' is not 'default', a house seed or an existing scene file"),
        ({"goal": "   "}, "goal: must not be blank"),
        ({"sitl_config": "/nonexistent/sitl.yaml"}, "/nonexistent/sitl.yaml: cannot read: No such file or directory"),
    ],
)  # fmt: skip
def test_launch_refuses_before_starting(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    extra: dict,
    words: str,
) -> None:
    """A mission with `scene: 7x`, a blank goal or a missing sitl_config: one line, no process started,
    no run folder."""
    import sitl.launch

    def no_start(self: object, env: object) -> None:
        raise AssertionError("launch started a process")

    monkeypatch.setattr(sitl.launch.Child, "start", no_start)
    run = tmp_path / "run"
    line = _one_line(capsys, ["launch", str(_mission(tmp_path, **extra)), "--run-dir", str(run)])
    assert line.startswith("goalswarm launch: ") and words in line
    assert not run.exists()

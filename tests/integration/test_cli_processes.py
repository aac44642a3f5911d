"""Bad input and signals that are about processes, ports and links, with real ``goalswarm`` processes on
loopback: one line and the exit status, and nothing left running (docs/notes/cli.md)."""

from __future__ import annotations

import json
import os
import pty
import re
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from tests.conftest import child_env, free_port, goalswarm_argv, sigint_default, stop_process
from tests.integration.sitl_proc import sitl_process

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
EVAL_ENV = {"PYTHONPATH": f"{ROOT}:{HERE}"}


@pytest.fixture
def busy_tcp_port() -> Iterator[int]:
    """A loopback TCP port held in LISTEN for the test's duration."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


def _alive(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _children(pid: int) -> set[int]:
    """Direct children of ``pid`` (every thread's), from /proc."""
    out: set[int] = set()
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children", encoding="ascii") as fh:
                out |= {int(c) for c in fh.read().split()}
    except FileNotFoundError:
        pass
    return out


def _wait_gone(pids: set[int], timeout_s: float = 30.0) -> set[int]:
    """Wait until none of ``pids`` is alive (or the timeout); returns those still alive."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        left = {p for p in pids if _alive(p)}
        if not left:
            return set()
        time.sleep(0.1)
    return {p for p in pids if _alive(p)}


def _companion_files(tmp_path: Path, connect_timeout_s: float) -> list[str]:
    """--config / --link-config of a companion on free swarm ports with a short connect timeout."""
    cfg = tmp_path / "companion.yaml"
    port = free_port()
    cfg.write_text(
        yaml.safe_dump({"swarm": {"pub_base_port": port, "gcs_endpoint": f"tcp://127.0.0.1:{port - 1}"}})
    )
    link = tmp_path / "link.yaml"
    link.write_text(yaml.safe_dump({"connect_timeout_s": connect_timeout_s}))
    return ["--config", str(cfg), "--link-config", str(link), "--log-dir", str(tmp_path / "logs")]


# ------------------------------------------------------------------ companion: what was heard


def test_companion_wrong_id_says_which_system_ids_it_heard(tmp_path: Path) -> None:
    """`companion --id 2` against vehicle 1: while waiting it warns what it hears, and its final line says
    heartbeats came only from system 1 and which flags to check; exit 3, no process left."""
    port = free_port()
    with sitl_process("--base-port", str(port), "--gcs-port", "0"):
        proc = subprocess.run(
            goalswarm_argv("companion", "--id", "2", "--mavlink", f"tcp:127.0.0.1:{port}", *_companion_files(tmp_path, 6.0)),
            env=child_env(),
            capture_output=True,
            text=True,
            timeout=120,
        )  # fmt: skip
    heard = "heard autopilot heartbeats only from system id 1, not 2 (check --id / --target-system)"
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert (
        f"goalswarm companion 2: no autopilot heartbeat on tcp:127.0.0.1:{port} within 6 s: {heard}"
        in proc.stdout
    )
    assert f"no autopilot heartbeat yet: {heard}" in proc.stderr  # the early warning, while still waiting
    assert "Traceback" not in proc.stderr


def test_companion_hears_nothing(tmp_path: Path) -> None:
    """A UDP port nobody sends to: "nothing received at all"."""
    port = free_port(socket.SOCK_DGRAM)
    proc = subprocess.run(
        goalswarm_argv("companion", "--id", "1", "--mavlink", f"udpin:127.0.0.1:{port}", *_companion_files(tmp_path, 3.0)),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )  # fmt: skip
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1] == (
        f"goalswarm companion 1: no autopilot heartbeat on udpin:127.0.0.1:{port} within 3 s: "
        "nothing received at all (is the autopilot running on that address?)"
    )


# ------------------------------------------------------------------ gcs ports


def test_gcs_used_bind_port_fails_without_printing_a_url(busy_tcp_port: int) -> None:
    proc = subprocess.run(
        goalswarm_argv("gcs", "--bind", f"127.0.0.1:{busy_tcp_port}", "--origin", "0", "0",
                       "--command-endpoint", f"tcp://127.0.0.1:{free_port()}"),
        env=child_env(), capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "http://" not in proc.stdout
    assert (
        proc.stderr.strip()
        == f"goalswarm gcs: --bind 127.0.0.1:{busy_tcp_port}: cannot listen: Address already in use"
    )


def test_gcs_used_command_endpoint_is_named(busy_tcp_port: int) -> None:
    proc = subprocess.run(
        goalswarm_argv("gcs", "--bind", f"127.0.0.1:{free_port()}", "--origin", "0", "0",
                       "--command-endpoint", f"tcp://127.0.0.1:{busy_tcp_port}"),
        env=child_env(), capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "http://" not in proc.stdout
    assert proc.stderr.strip().startswith(
        f"goalswarm gcs: cannot bind --command-endpoint (the ground-command PUB) on tcp://127.0.0.1:{busy_tcp_port}:"
    )


# ------------------------------------------------------------------ eval: signals end the workers


def _eval_config(tmp_path: Path) -> Path:
    cfg = {
        "configs": {"goalswarm": {"strategy": "goalswarm", "n_agents": 2}, "single": {"strategy": "single", "n_agents": 1}},
        "subtasks_per_episode": 1,
        "bootstrap_samples": 200,
        "companion": {"timing": {"subtask_budget_ticks": 20}, "map": {"cell_m": 0.1}},
    }  # fmt: skip
    path = tmp_path / "eval.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _records(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_to_eval_ends_its_workers(tmp_path: Path, sig: int) -> None:
    """SIGTERM (or Ctrl-C to the process group) to `goalswarm eval --workers 2`: it exits 130, its worker
    processes are gone, and the units recorded before the signal are all still in episodes.jsonl."""
    out = tmp_path / "run"
    argv = goalswarm_argv(
        "eval", "--config", str(_eval_config(tmp_path)), "--seeds", "0-3", "--workers", "2", "--out", str(out),
        "--backends", "blocking_backends:blocking_backends",
    )  # fmt: skip
    proc = subprocess.Popen(
        argv, env=child_env(**EVAL_ENV), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=sigint_default,
    )  # fmt: skip
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 120
        # seed 0's two units finish; the workers then block on seed 1
        while len(_records(out / "episodes.jsonl")) < 2 or len(workers) < 2:
            assert proc.poll() is None, proc.communicate()[1][-2000:]
            assert time.monotonic() < deadline, "eval never recorded seed 0"
            workers |= _children(proc.pid)
            time.sleep(0.1)
        before = _records(out / "episodes.jsonl")
        if sig == signal.SIGINT:
            os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole group
        else:
            proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        stop_process(proc)
    assert proc.returncode == 130, err[-2000:]
    assert err.strip().splitlines()[-1] == "goalswarm eval: interrupted"
    assert "Traceback" not in err
    assert _wait_gone(workers) == set(), "eval's workers outlived it"
    after = _records(out / "episodes.jsonl")
    assert after[: len(before)] == before and {(r["config"], r["seed"]) for r in after} >= {
        ("goalswarm", 0),
        ("single", 0),
    }


def test_a_crashed_worker_fails_its_units_and_the_run_finishes(tmp_path: Path) -> None:
    """A worker process that dies (SIGSEGV while building seed 1's scene): its Python stack is on
    stderr, the run neither hangs nor loses the other units; the units in flight are run again one at a time on a fresh pool, so seed 1's
    units (which kill their worker alone) are reported failed and every other unit is recorded, however
    slow the machine; no worker outlives the command."""
    out = tmp_path / "run"
    argv = goalswarm_argv(
        "eval", "--config", str(_eval_config(tmp_path)), "--seeds", "0-2", "--workers", "2", "--out", str(out),
        "--backends", "blocking_backends:crashing_backends", "--no-progress",
    )  # fmt: skip
    proc = subprocess.Popen(
        argv, env=child_env(**EVAL_ENV), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=sigint_default,
    )  # fmt: skip
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 240
        while proc.poll() is None:
            assert time.monotonic() < deadline, "eval hung after a worker died"
            workers |= _children(proc.pid)
            time.sleep(0.1)
        _, err = proc.communicate(timeout=30)
    finally:
        stop_process(proc)
    assert "Traceback" not in err, err[-2000:]
    # the dead worker said where it died (faulthandler): the crashing scene builder's frame
    assert "Fatal Python error: Segmentation fault" in err and "in _crashing_scene" in err, err[-2000:]
    recorded = {(r["config"], r["seed"]) for r in _records(out / "episodes.jsonl")}
    assert recorded == {("goalswarm", 0), ("single", 0), ("goalswarm", 2), ("single", 2)}
    errors = [json.loads(ln) for ln in (out / "errors.jsonl").read_text().splitlines() if ln.strip()]
    assert {(e["config"], e["seed"]) for e in errors} == {("goalswarm", 1), ("single", 1)}
    assert all("worker process died" in e["error"] for e in errors)
    assert _wait_gone(workers) == set(), "workers outlived the eval"


# ------------------------------------------------------------------ launch reports the SITL's own exit


def test_launch_reports_the_sitls_own_line(tmp_path: Path, busy_tcp_port: int) -> None:
    """The SITL cannot bind its MAVLink port: launch prints the SITL's exit code with its one-line reason
    and log, stops the companion and exits 1; no child is left."""
    base = yaml.safe_load((ROOT / "configs" / "mission.yaml").read_text())
    base.update(
        run_dir=str(tmp_path / "runs"), n_drones=1, start_detector=False, gcs_udp_port=0,
        ardupilot_base_port=busy_tcp_port, camera_base_port=free_port() + 100, max_ticks=20,
        sitl_config=str(ROOT / "configs/sitl.yaml"), companion_config=str(ROOT / "configs/companion.yaml"),
    )  # fmt: skip
    mission = tmp_path / "mission.yaml"
    mission.write_text(yaml.safe_dump(base))
    run = tmp_path / "run"
    proc = subprocess.run(
        goalswarm_argv("launch", str(mission), "--run-dir", str(run), "--timeout", "90"),
        env=child_env(), capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert (
        f"launch: sitl exited with code 2: goalswarm sitl: --base-port: TCP 127.0.0.1:{busy_tcp_port} is in use; "
        f"MAVLink TCP {busy_tcp_port}; log {run / 'logs' / 'sitl.log'}"
    ) in proc.stdout
    assert "launch: goal 'chair' matches category 'chair' (similarity 1.00)" in proc.stdout
    assert (run / "companion.yaml").exists() and (run / "launch_summary.json").exists()
    pids = [int(ln.split("(pid ")[1].split(")")[0]) for ln in proc.stdout.splitlines() if "(pid " in ln]
    assert pids and _wait_gone(set(pids)) == set()


# ------------------------------------------------------------------ progress on a terminal


def _run_on_pty(argv: list[str], env: dict[str, str], timeout_s: float = 180) -> tuple[int, str, str]:
    """Run with stderr on a pseudo-terminal (stdout a pipe); (status, stdout, what the terminal got)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=slave, text=True)
    os.close(slave)
    chunks: list[bytes] = []
    try:
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        out, _ = proc.communicate(timeout=timeout_s)
    finally:
        stop_process(proc)
        os.close(master)
    term = b"".join(chunks).decode("utf-8", errors="replace")
    return proc.returncode, out, re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", term)  # without colours


def test_demo_progress_bar_on_a_terminal(tmp_path: Path) -> None:
    """`goalswarm demo` in a terminal draws ticks, coverage and each drone's state on stderr; stdout keeps
    only its result lines."""
    env = child_env(**EVAL_ENV, COLUMNS="160")
    argv = goalswarm_argv(
        "demo", "--runs", str(tmp_path), "--ticks", "40", "--backends", "test_eval_runner:fake_backends"
    )
    code, out, term = _run_on_pty(argv, env)
    assert code == 0, term[-2000:]
    assert (
        "demo" in term
        and "40/40 ticks" in term
        and "coverage 49 %" in term
        and "1:scripted 2:scripted" in term
    ), term[-2000:]
    assert "ticks" not in out and "\x1b" not in out
    assert out.splitlines()[-2].startswith("SR ")


def test_eval_progress_on_a_terminal(tmp_path: Path) -> None:
    """`goalswarm eval` in a terminal shows units done/total and an ETA on stderr; stdout is the table."""
    env = child_env(**EVAL_ENV, COLUMNS="160")
    argv = goalswarm_argv(
        "eval", "--config", str(_eval_config(tmp_path)), "--seeds", "0-1", "--workers", "1",
        "--out", str(tmp_path / "run"), "--backends", "test_eval_runner:fake_backends",
    )  # fmt: skip
    code, out, term = _run_on_pty(argv, env)
    assert code == 0, term[-2000:]
    assert "4/4 units" in term and "ETA" in term, term[-2000:]
    assert "| goalswarm |" in out and "\x1b" not in out


def test_sigterm_to_launch_stops_every_child(tmp_path: Path) -> None:
    """SIGTERM to `goalswarm launch` right after it started its children: exit 130, none left running."""
    base = yaml.safe_load((ROOT / "configs" / "mission.yaml").read_text())
    base.update(
        run_dir=str(tmp_path / "runs"), n_drones=1, start_detector=False, gcs_udp_port=0,
        ardupilot_base_port=free_port() + 100, camera_base_port=free_port() + 100, max_ticks=2000,
        sitl_config=str(ROOT / "configs/sitl.yaml"), companion_config=str(ROOT / "configs/companion.yaml"),
    )  # fmt: skip
    mission = tmp_path / "mission.yaml"
    mission.write_text(yaml.safe_dump(base))
    proc = subprocess.Popen(
        goalswarm_argv("launch", str(mission), "--run-dir", str(tmp_path / "run")),
        env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        while not any("started companion1" in ln for ln in lines):
            line = proc.stdout.readline()
            assert line, "".join(lines)
            lines.append(line)
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=60)
    finally:
        stop_process(proc)
    assert proc.returncode == 130, "".join(lines) + rest
    assert "launch: interrupted, stopping all processes" in rest
    pids = [int(ln.split("(pid ")[1].split(")")[0]) for ln in lines if "(pid " in ln]
    assert len(pids) == 2 and _wait_gone(set(pids)) == set()

"""``goalswarm launch MISSION.yaml``: the SITL, the detector server, N companions (and optionally the
ground station) as separate processes, supervised until the mission ends.

    goalswarm launch configs/mission.yaml [--run-dir DIR] [--timeout S]

Each process writes its own log under ``<run_dir>/<name>-<UTC time>/logs/``; the companions write
their mission logs and summaries in that run folder. The mission ends when every companion has
exited (goal found or budget spent, landed); then a per-drone summary is printed, everything else
is stopped and the exit status is 0 - or 1 when any process failed (a companion's non-zero exit,
or the SITL / detector / gcs dying early: reported with its exit code and log path). Ctrl-C stops
all children cleanly (companions first, so they land) and exits 130.

``curve_keys_dir`` in the mission (a ``goalswarm keys generate`` directory with ``drone-1`` ..
``drone-N``, ``detector`` and, with the ground station, ``gcs``) turns CURVE on for the swarm bus
and the detector link at once; a companion config that sets ``perception.curve_keys_dir`` itself
gets a CURVE detector too. Missing keys are one line before anything starts.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import yaml

from companion.cli import CliError
from companion.mission_config import MissionConfig, load_mission
from companion.missionlog import summary_path

__all__ = ["Child", "build_parser", "check_curve_keys", "companion_config_for", "detector_curve", "run"]

log = logging.getLogger(__name__)

STOP_GRACE_S = 10.0


@dataclass
class Child:
    """One supervised process: its name, argv, log file and Popen (None before start)."""

    name: str
    argv: list[str]
    log_path: Path
    essential: bool
    proc: subprocess.Popen[bytes] | None = None
    fh: IO[bytes] | None = None
    code: int | None = None

    def start(self, env: dict[str, str] | None) -> None:
        """Start the process with stdout and stderr into its log file."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.fh = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            self.argv,
            stdout=self.fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )

    def poll(self) -> int | None:
        """Exit code once it has exited (cached), else None."""
        if self.code is None and self.proc is not None:
            self.code = self.proc.poll()
        return self.code

    def last_line(self, limit: int = 300) -> str:
        """The last non-empty line of the log (a failed command's one-line error), or ''."""
        try:
            with self.log_path.open("rb") as fh:
                fh.seek(0, 2)
                fh.seek(max(0, fh.tell() - 4096))
                tail = fh.read().decode("utf-8", errors="replace")
        except OSError:
            return ""
        lines = [ln.strip() for ln in tail.splitlines() if ln.strip()]
        return lines[-1][:limit] if lines else ""

    def exit_report(self) -> str:
        """One line: the exit code, the log's last line (the cause) and the log path."""
        cause = self.last_line()
        return f"{self.name} exited with code {self.code}{': ' + cause if cause else ''}; log {self.log_path}"

    def stop(self, grace_s: float) -> None:
        """SIGTERM, then SIGKILL after ``grace_s``; closes the log file."""
        if self.proc is not None and self.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.code = self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.code = self.proc.wait(timeout=5.0)
        if self.fh is not None:
            self.fh.close()
            self.fh = None


def build_parser(prog: str) -> argparse.ArgumentParser:
    """Arguments of ``goalswarm launch``."""
    p = argparse.ArgumentParser(
        prog=prog, description="SITL + detector + N companions (+ gcs) from a mission file."
    )
    p.add_argument("mission", type=Path, help="mission YAML (e.g. configs/mission.yaml)")
    p.add_argument("--run-dir", type=Path, help="put this run here instead of under the mission's run_dir")
    p.add_argument(
        "--timeout", type=float, help="stop everything after this many seconds (default: from the budget)"
    )
    p.add_argument(
        "--python", default=sys.executable, help="interpreter for the children (default: this one)"
    )
    return p


def _goalswarm(python: str, *args: str) -> list[str]:
    return [python, "-m", "companion.cli", *args]


def scene_arg(mission: MissionConfig) -> str:
    """The ``--scene`` value for the SITL and detector: a seed, a file, or the built-in house's seed."""
    if mission.scene != "default":
        return mission.scene
    from sitl.scene.generate import DEFAULT_HOUSE_SEED

    return str(DEFAULT_HOUSE_SEED)


def mission_scene(mission: MissionConfig) -> Any:
    """The mission's scene as the SITL will load it; CliError (one line) if it names none."""
    from sitl.scene.spec import load_scene_spec

    scene_cfg = mission_sitl_scene(mission)  # a bad sitl_config is its own ConfigError
    try:
        return load_scene_spec(mission.scene, scene_cfg)
    except ValueError as err:
        raise CliError(f"scene: {err}") from None


def scene_center(mission: MissionConfig) -> tuple[float, float]:
    """Centre of the mission's scene (the shared map origin, DESIGN §3)."""
    cx, cy = mission_scene(mission).center_xy()
    return float(cx), float(cy)


def goal_category(mission: MissionConfig, scene: Any, matcher: Any = None) -> str:
    """One line: the scene category the mission's goal resolves to, by the SITL detector's matcher
    (sitl/detector/textmatch.py), or a warning that it matches none / one the scene does not hold.
    ``matcher`` defaults to the bundled model, loaded only if the goal is not a category name."""
    from companion.config import load_config
    from sitl.config import SitlConfig
    from sitl.detector.textmatch import TextMatcher, TextMatchError, match_category

    have = sorted({i.category for i in scene.instances})
    vocab = list(scene.categories) + have
    threshold = load_config(mission.sitl_config, SitlConfig).detector.match_threshold
    try:
        match = match_category(matcher or _LazyMatcher(TextMatcher), mission.goal, vocab, threshold)
    except TextMatchError as err:
        return f"warning: cannot match the goal to a category: {err}"
    if match.category is None:
        return f"warning: goal {match.describe()}; the SITL detector will not find it"
    if match.category not in have:
        return f"goal {match.describe()}; the scene has none (it has: {', '.join(have)})"
    return f"goal {match.describe()}"


class _LazyMatcher:
    """Loads the text model on the first similarity asked for (an exact category name needs none)."""

    def __init__(self, factory: Any) -> None:
        self._factory = factory
        self._matcher: Any = None

    def similarity(self, prompt: str, texts: Any) -> Any:
        if self._matcher is None:
            self._matcher = self._factory()
        return self._matcher.similarity(prompt, texts)


def mission_sitl_scene(mission: MissionConfig) -> Any:
    """SceneConfig of the mission's SITL configuration."""
    from companion.config import load_config
    from sitl.config import SitlConfig

    return load_config(mission.sitl_config, SitlConfig).scene


def companion_config_for(mission: MissionConfig, origin_xy: tuple[float, float]) -> dict[str, Any]:
    """The companion configuration every drone of the mission gets: shared map origin, all peers,
    the detector endpoint, and the mission's CURVE keys (if any) for the bus and the detector."""
    cfg = mission.companion()
    cfg.map.origin_enu_m = origin_xy
    cfg.swarm.peers = list(range(1, mission.n_drones + 1))
    cfg.perception.endpoint = mission.detector_url()
    if mission.curve_keys_dir is not None:
        cfg.swarm.curve_keys_dir = mission.curve_keys_dir
        cfg.perception.curve_keys_dir = mission.curve_keys_dir
    return cfg.model_dump(mode="json")


def detector_curve(mission: MissionConfig) -> tuple[str, str] | None:
    """(keys dir, server key name) the detector serves CURVE with, or None for plain TCP: the
    mission's keys, else the companion config's ``perception.curve_keys_dir``."""
    perception = mission.companion().perception
    keys = mission.curve_keys_dir or perception.curve_keys_dir
    return None if keys is None else (keys, perception.curve_server_key)


def check_curve_keys(mission: MissionConfig) -> None:
    """Every secret key the mission's CURVE processes will load exists, and every drone (and the
    ground station) is on the allow-list of each link it uses; CliError (one line) if not."""
    from companion.link.curve import CurveError, allowed_names, key_name, load_keypair, load_public_key

    drones = range(1, mission.n_drones + 1)
    bus = mission.curve_keys_dir or mission.companion().swarm.curve_keys_dir
    det = detector_curve(mission)
    need: list[tuple[str, int | str]] = []
    if bus is not None:
        need += [(bus, i) for i in drones] + ([(bus, "gcs")] if mission.start_gcs else [])
    if det is not None:
        need += [(det[0], i) for i in drones] + ([det] if mission.start_detector else [])
    try:
        for keys, node in dict.fromkeys(need):
            load_keypair(Path(keys), node)
        if det is not None and not mission.start_detector:
            load_public_key(Path(det[0]), det[1])
        links = [(bus, "swarm", [*drones, *([0] if mission.start_gcs else [])])] if bus is not None else []
        links += [(det[0], "detector", list(drones))] if det is not None else []
        for keys, link, nodes in links:
            admitted = set(allowed_names(Path(keys), link))
            for node in nodes:
                if key_name(node) not in admitted:
                    raise CurveError(
                        f"{key_name(node)} is not on the {link} allow-list of {keys} ({link}.allow)"
                    )
    except CurveError as err:
        raise CliError(f"CURVE: {err}") from None


def _children(
    mission: MissionConfig, run_dir: Path, python: str, origin_xy: tuple[float, float]
) -> list[Child]:
    logs = run_dir / "logs"
    base = mission.ardupilot_base_port if mission.flavor == "ardupilot" else mission.px4_base_port
    sitl_args = [
        "sitl", "--vehicles", str(mission.n_drones), "--scene", scene_arg(mission), "--flavor", mission.flavor,
        "--speedup", str(mission.speedup), "--host", mission.host, "--base-port", str(base),
        "--px4-local-base", str(mission.px4_local_base_port), "--gcs-port", str(mission.gcs_udp_port),
        "--camera-base-port", str(mission.camera_base_port), "--seed", str(mission.seed),
    ]  # fmt: skip
    det_args = [
        "detector",
        "--backend",
        "sitl",
        "--bind",
        f"tcp://{mission.host}:{mission.detector_port}",
        "--scene",
        scene_arg(mission),
        "--seed",
        str(mission.seed),
    ]
    if mission.sitl_config:
        sitl_args += ["--config", mission.sitl_config]
        det_args += ["--config", mission.sitl_config]
    curve = detector_curve(mission)
    if curve is not None:
        det_args += ["--curve-dir", curve[0], "--curve-name", curve[1]]
    out = [Child("sitl", _goalswarm(python, "-v", *sitl_args), logs / "sitl.log", True)]
    if mission.start_detector:
        out.append(Child("detector", _goalswarm(python, "-v", *det_args), logs / "detector.log", True))
    if mission.start_gcs:
        gcs_args = ["gcs", "--bind", mission.gcs_bind, "--companion-config", str(run_dir / "companion.yaml"),
                    "--drones", str(mission.n_drones), "--origin", *(str(v) for v in origin_xy)]  # fmt: skip
        if mission.gcs_udp_port:
            gcs_args += ["--telemetry", f"udpin:{mission.host}:{mission.gcs_udp_port}"]
        out.append(Child("gcs", _goalswarm(python, "-v", *gcs_args), logs / "gcs.log", False))
    link_yaml = run_dir / "link.yaml"
    for i in range(1, mission.n_drones + 1):
        args = [
            "-v",
            "companion",
            "--config",
            str(run_dir / "companion.yaml"),
            "--id",
            str(i),
            "--mavlink",
            mission.mavlink_url(i),
            "--camera",
            mission.camera_url(i),
            "--goal",
            mission.goal,
            "--max-ticks",
            str(mission.max_ticks),
            "--speedup",
            str(mission.speedup),
            "--seed",
            str(mission.seed),
            "--n-agents",
            str(mission.n_drones),
            "--log-dir",
            str(run_dir),
            "--link-config",
            str(link_yaml),
        ]
        offset = mission.drone(i).offset_enu_m
        if offset is not None:
            args += ["--offset", *(str(v) for v in offset)]
        if not mission.land_at_end:
            args.append("--no-land")
        out.append(Child(f"companion{i}", _goalswarm(python, *args), logs / f"companion{i}.log", False))
    return out


def _summary_table(
    mission: MissionConfig, run_dir: Path, kids: list[Child]
) -> tuple[list[dict[str, Any]], str]:
    rows: list[dict[str, Any]] = []
    lines = [f"{'drone':>5}  {'goal found':>10}  {'steps':>6}  {'path m':>7}  {'reason':<28} exit"]
    for i in range(1, mission.n_drones + 1):
        kid = next(k for k in kids if k.name == f"companion{i}")
        try:
            s = json.loads(summary_path(run_dir, i).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            s = {"goal_found": False, "steps": 0, "path_length_m": 0.0, "reason": "no summary"}
        s["exit_code"] = kid.code
        rows.append(s)
        lines.append(
            f"{i:>5}  {str(bool(s.get('goal_found'))):>10}  {int(s.get('steps', 0)):>6}  "
            f"{float(s.get('path_length_m', 0.0)):>7.1f}  {str(s.get('reason', '')):<28} {kid.code}"
        )
    return rows, "\n".join(lines)


def _prepare(args: argparse.Namespace) -> tuple[MissionConfig, Path, tuple[float, float]]:
    mission = load_mission(args.mission)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    run_dir = args.run_dir or Path(mission.run_dir) / f"{mission.name}-{stamp}"
    check_curve_keys(mission)
    try:
        scene = mission_scene(mission)  # also loads sitl_config: a missing file fails here
    except ModuleNotFoundError as err:
        raise CliError(f"the simulated world is not available in this build ({err.name} missing)") from None
    cx, cy = scene.center_xy()
    origin = (float(cx), float(cy))
    print(f"launch: {goal_category(mission, scene)}", flush=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "companion.yaml").write_text(
        yaml.safe_dump(companion_config_for(mission, origin)), encoding="utf-8"
    )
    (run_dir / "link.yaml").write_text(yaml.safe_dump(mission.link.model_dump(mode="json")), encoding="utf-8")
    (run_dir / "mission.yaml").write_text(yaml.safe_dump(mission.model_dump(mode="json")), encoding="utf-8")
    return mission, run_dir, origin


def run(args: argparse.Namespace) -> int:
    """Start everything, supervise, summarise; the exit status (module docstring)."""
    mission, run_dir, origin = _prepare(args)
    kids = _children(mission, run_dir, args.python, origin)
    budget_s = mission.max_ticks * mission.companion().timing.dt_s / mission.speedup
    timeout_s = args.timeout or budget_s * 2.0 + 180.0
    print(
        f"launch: {mission.name}: {mission.n_drones} drones, goal {mission.goal!r}, run folder {run_dir}",
        flush=True,
    )
    interrupted = False
    failed: list[str] = []

    def on_signal(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_signal)
    t0 = time.monotonic()
    try:
        for kid in kids:
            kid.start(None)
            print(
                f"  started {kid.name} (pid {kid.proc.pid if kid.proc else '?'}) log {kid.log_path}",
                flush=True,
            )
        companions = [k for k in kids if k.name.startswith("companion")]
        infra = [k for k in kids if k not in companions]
        reported: set[str] = set()

        def report() -> None:
            for kid in kids:
                code = kid.poll()
                if code is not None and kid.name not in reported:
                    reported.add(kid.name)
                    if code != 0 or kid in infra:
                        failed.append(kid.name)
                        print(f"launch: {kid.exit_report()}", flush=True)

        while any(k.poll() is None for k in companions):
            report()
            if any(k.name in failed for k in infra if k.essential):
                time.sleep(0.5)  # others failing for the same reason: report them too
                report()
                break
            if time.monotonic() - t0 > timeout_s:
                print(f"launch: mission timed out after {timeout_s:.0f} s", flush=True)
                failed.append("timeout")
                break
            time.sleep(0.2)
        report()
    except KeyboardInterrupt:
        interrupted = True
        print("launch: interrupted, stopping all processes", flush=True)
    finally:
        for kid in [k for k in kids if k.name.startswith("companion")] + [
            k for k in kids if not k.name.startswith("companion")
        ]:
            kid.stop(STOP_GRACE_S)
        signal.signal(signal.SIGTERM, old)
    for kid in kids:
        if kid.name.startswith("companion") and kid.code not in (0, None) and kid.name not in failed:
            failed.append(kid.name)
            print(f"launch: {kid.exit_report()}", flush=True)
    rows, table = _summary_table(mission, run_dir, kids)
    print(table, flush=True)
    summary = {
        "mission": mission.name,
        "goal": mission.goal,
        "run_dir": str(run_dir),
        "drones": rows,
        "failed": failed,
        "interrupted": interrupted,
        "wall_s": round(time.monotonic() - t0, 2),
    }
    (run_dir / "launch_summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    if interrupted:
        return 130
    return 1 if failed else 0

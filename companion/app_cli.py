"""``goalswarm companion``: one drone's companion process.

    goalswarm companion --config configs/companion.yaml --id 1 --goal chair
    goalswarm companion --config run/companion.yaml --id 2 --mavlink udpin:127.0.0.1:14542 \\
        --camera tcp://127.0.0.1:6002 --log-dir runs/x --max-ticks 400 --speedup 2

Connects to the autopilot (``--mavlink``, default the SITL port of the id for ``--flavor``), the
camera stream (``--camera``), the detector (``perception.endpoint``) and the swarm bus
(``swarm`` section), builds the Agent and flies the mission (companion.app). Writes
``drone<id>.jsonl``, ``drone<id>_map.npz`` and ``drone<id>_summary.json`` under ``--log-dir``.

Exit status: 0 mission ended (goal found or budget spent, landed), 1 an internal error (landed),
3 the autopilot link failed or was lost for good, or the autopilot restarted in flight (the
companion does not re-arm it), 4 aborted from the ground station, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import re
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.cli import CliError
from companion.config import CompanionConfig, load_config
from companion.link.braking import ParamReader, braking_param_names, read_braking
from companion.link.camera import CameraFrame, FrameMetaDetector, ZmqCameraSource
from companion.link.endpoints import EndpointError, parse_endpoint
from companion.link.mavlink_modes import Flavor
from companion.mission_config import LinkConfig
from companion.perception.background import BackgroundDetector

__all__ = ["build_parser", "default_camera_url", "default_mavlink_url", "run"]

log = logging.getLogger(__name__)

EXIT_OK = 0
EXIT_LINK = 3
EXIT_ABORTED = 4


def default_mavlink_url(flavor: str, drone_id: int, host: str = "127.0.0.1") -> str:
    """Multi-vehicle convention of the autopilots (and goalswarm sitl): vehicle i = instance i - 1,
    ArduPilot TCP 5760 + 10 (i - 1), PX4 UDP 14540 + (i - 1)."""
    if flavor == "ardupilot":
        return f"tcp:{host}:{5760 + 10 * (drone_id - 1)}"
    return f"udpin:{host}:{14540 + drone_id - 1}"


def default_camera_url(drone_id: int, host: str = "127.0.0.1") -> str:
    """Camera stream of vehicle i: PUB tcp://host:(6000 + i)."""
    return f"tcp://{host}:{6000 + drone_id}"


def build_parser(prog: str) -> argparse.ArgumentParser:
    """Arguments of ``goalswarm companion``."""
    p = argparse.ArgumentParser(prog=prog, description="One drone's companion: search over MAVLink.")
    p.add_argument("--config", type=Path, help="companion.yaml (default: built-in defaults)")
    p.add_argument("--id", type=int, required=True, help="drone id (1-based; MAVLink system id)")
    p.add_argument("--mavlink", help="pymavlink connection string (udpin:/udpout:/tcp:/serial device)")
    p.add_argument(
        "--flavor", choices=("ardupilot", "px4"), default="ardupilot", help="for the default --mavlink"
    )
    p.add_argument(
        "--target-system",
        type=int,
        default=None,
        help="autopilot system id to accept (default: --id; 0 = any)",
    )
    p.add_argument("--camera", help="camera stream endpoint (default tcp://127.0.0.1:6000+id)")
    p.add_argument("--goal", default="chair", help="target prompt (default 'chair')")
    p.add_argument("--max-ticks", type=int, default=500, help="step budget (default 500)")
    p.add_argument("--n-agents", type=int, default=None, help="swarm size (default 1 + number of peers)")
    p.add_argument("--speedup", type=float, default=1.0, help="SITL real-time factor to follow (default 1)")
    p.add_argument("--seed", type=int, default=0, help="RNG seed (combined with the id)")
    p.add_argument("--log-dir", type=Path, default=Path("runs/companion"), help="mission log folder")
    p.add_argument("--link-config", type=Path, help="YAML of LinkConfig fields (timeouts, origin, offset)")
    p.add_argument(
        "--offset", type=float, nargs=3, metavar=("X", "Y", "Z"), help="ENU offset of the local frame, m"
    )
    p.add_argument("--no-land", action="store_true", help="hover instead of landing at the end")
    return p


def _camera_decoder() -> Any:
    """Decoder of the SITL camera stream (companion.link.camera_codec) as a CameraFrame factory."""
    try:
        codec = importlib.import_module("companion.link.camera_codec")
    except ModuleNotFoundError:
        raise CliError(
            "camera stream codec (companion.link.camera_codec) not available in this build"
        ) from None

    def decode(parts: list[bytes]) -> CameraFrame:
        """One multipart message -> CameraFrame (instance ids kept for the SITL detector)."""
        msg = codec.decode_frame(parts)
        meta = {"instance_id": msg.instance_id, "depth_m": msg.depth_m}
        return CameraFrame(
            rgb=msg.rgb,
            depth_m=msg.depth_m,
            frame_id=int(msg.frame_id),
            time_s=float(msg.time_s),
            pose=msg.pose,
            meta=meta,
        )

    return decode


def _raise_interrupt(signum: int, frame: object) -> None:
    """SIGTERM handler: unwind like Ctrl-C so the app lands and writes its logs."""
    raise KeyboardInterrupt


def _validate(args: argparse.Namespace) -> None:
    if args.id < 1 or args.id > 250:
        raise CliError(f"--id must be in 1..250, got {args.id}")
    if args.max_ticks < 1:
        raise CliError(f"--max-ticks must be >= 1, got {args.max_ticks}")
    if not 0 < args.speedup <= 50:
        raise CliError(f"--speedup must be in (0, 50], got {args.speedup}")
    if not args.goal.strip():
        raise CliError("--goal must not be empty")
    if args.camera is not None:
        try:
            parse_endpoint(args.camera, "--camera")
        except EndpointError as err:
            raise CliError(str(err)) from None
    if args.mavlink is not None:
        _check_mavlink_url(args.mavlink)


_MAVLINK_NET = re.compile(r"(tcp|tcpin|udp|udpin|udpout|udpbcast):([^:]+):(\d{1,5})")


def _check_mavlink_url(url: str) -> None:
    """``--mavlink`` is a pymavlink network string (``tcp:HOST:PORT`` ...) or an existing serial
    device (``/dev/ttyUSB0[,BAUD]``); anything else would be opened as a file and never answer."""
    m = _MAVLINK_NET.fullmatch(url)
    if m is not None:
        if not 0 < int(m.group(3)) < 65536:
            raise CliError(f"--mavlink {url}: port must be in 1..65535")
        return
    device = url.split(",", 1)[0]
    if device.startswith("/dev/") or re.fullmatch(r"COM\d+", device):
        if device.startswith("/dev/") and not Path(device).exists():
            raise CliError(f"--mavlink {url}: no such serial device {device}")
        return
    raise CliError(
        "--mavlink must be tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT (also tcpin, udp, udpbcast) "
        f"or a serial device /dev/...[,BAUD], got {url!r}"
    )


def _vehicle_braking(
    cfg: CompanionConfig, link: ParamReader, flavor: Flavor, timeout_s: float, drone_id: int
) -> CompanionConfig:
    """``cfg`` with the safety filter's braking model read from the vehicle
    (:func:`companion.link.braking.read_braking`), or unchanged (said in one line) when it has none."""
    braking = read_braking(link, flavor, timeout_s)
    sc = cfg.safety
    if braking is None:
        if braking_param_names(flavor):
            print(
                f"drone {drone_id}: braking parameters not read: the config's {sc.brake_accel_m_s2:.2f} m/s^2"
                f" and jerk {sc.jerk_m_s3} m/s^3 stay",
                flush=True,
            )
        return cfg
    print(
        f"drone {drone_id}: braking from the autopilot ({braking.source}): {braking.accel_m_s2:.2f} m/s^2,"
        f" jerk {braking.jerk_m_s3} m/s^3",
        flush=True,
    )
    safety = sc.model_copy(update={"brake_accel_m_s2": braking.accel_m_s2, "jerk_m_s3": braking.jerk_m_s3})
    return cfg.model_copy(update={"safety": safety})


def run(args: argparse.Namespace) -> int:
    """Build the links and the Agent, fly the mission; the exit status (see the module docstring)."""
    _validate(args)
    cfg = load_config(args.config, CompanionConfig)
    link_cfg = load_config(args.link_config, LinkConfig)
    if args.offset:
        link_cfg = link_cfg.model_copy(update={"offset_enu_m": tuple(args.offset)})
    try:
        agent_mod = importlib.import_module("companion.agent")
    except ModuleNotFoundError:
        raise CliError("the Agent (companion.agent) is not available in this build") from None
    from companion.app import AppSettings, CompanionApp, GcsTap
    from companion.core.grid import geometry_from_map_config
    from companion.link.curve import CurveError
    from companion.link.mavlink import AutopilotLink, AutopilotLinkError
    from companion.link.messages import geometry_checksum
    from companion.link.swarm import BusError, SwarmBus
    from companion.missionlog import MissionLog
    from companion.perception.client import DetectorClient

    decode = _camera_decoder()
    # SIGTERM (from goalswarm launch) ends the mission like Ctrl-C: land, write the logs
    signal.signal(signal.SIGTERM, _raise_interrupt)
    origin = cfg.map.origin_enu_m or (0.0, 0.0)
    geometry = geometry_from_map_config(cfg.map.width_cells, cfg.map.cell_m, origin)
    n_agents = args.n_agents or 1 + len([p for p in cfg.swarm.peers if p != args.id])
    url = args.mavlink or default_mavlink_url(args.flavor, args.id)
    source = link_cfg.source_system or 200 + args.id
    target = args.id if args.target_system is None else (args.target_system or None)
    try:
        link = AutopilotLink(
            url,
            link_cfg,
            cfg.timing.setpoint_rate_hz * args.speedup,
            source_system=source,
            target_system=target,
        )
    except AutopilotLinkError as err:  # e.g. an unreadable signing key file
        raise CliError(str(err)) from None
    camera = bus = detector = None
    try:
        try:
            bus = GcsTap(
                SwarmBus.from_config(
                    args.id,
                    cfg.swarm,
                    geometry_checksum(geometry, cfg.map.n_channels),
                    time.monotonic,
                    map_shape=(cfg.map.n_channels, cfg.map.width_cells),
                )
            )
        except BusError as err:
            raise CliError(str(err)) from None
        camera = ZmqCameraSource(args.camera or default_camera_url(args.id), decode)
        try:
            client = DetectorClient.from_config(cfg.perception, node_id=args.id)
        except CurveError as err:
            raise CliError(f"detector link: {err}") from None
        detector = FrameMetaDetector(client)
        if cfg.perception.background_queries:
            detector = BackgroundDetector(detector)
        try:
            flavor = link.connect()
        except AutopilotLinkError as err:
            print(f"goalswarm companion {args.id}: {err}")
            return EXIT_LINK
        print(f"drone {args.id}: {flavor.value} autopilot on {url}, searching for {args.goal!r}", flush=True)
        if cfg.safety.brake_from_autopilot:
            cfg = _vehicle_braking(cfg, link, flavor, link_cfg.param_timeout_s, args.id)
        rng = np.random.default_rng([args.seed, args.id])
        agent = agent_mod.Agent(args.id, cfg, detector, bus, rng, n_agents)
        settings = AppSettings(
            drone_id=args.id,
            goal=args.goal,
            max_ticks=args.max_ticks,
            speedup=args.speedup,
            land_at_end=not args.no_land,
            reconnect_timeout_s=link_cfg.reconnect_timeout_s,
        )
        app = CompanionApp(
            cfg,
            settings,
            link,
            camera,
            agent,
            agent_mod.Observation,
            MissionLog(args.log_dir, args.id),
            bus,
            detector,
        )
        out = app.run()
        print(
            f"drone {args.id}: {out.reason}, goal found {out.goal_found}, {out.steps} steps, "
            f"{out.path_length_m:.1f} m{', ' + out.error if out.error else ''}",
            flush=True,
        )
        if out.reason == "interrupted":
            return 130
        if out.reason in ("autopilot_error", "link_lost", "autopilot_rebooted"):
            return EXIT_LINK
        if out.reason == "error":
            return 1
        if out.reason == "aborted":
            return EXIT_ABORTED
        return EXIT_OK
    finally:
        link.close()
        for part in (camera, detector, bus):
            if part is not None:
                part.close()
        logging.getLogger(__name__).debug("companion %d closed", args.id)

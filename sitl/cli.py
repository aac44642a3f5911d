"""``goalswarm sitl``: real-time MAVLink SITL with N emulated autopilots and camera streams.

Ports (all overridable): ArduPilot flavour, vehicle i listens on TCP ``base + stride*(i-1)``
(5760, 5770, ... as ArduPilot's ``-I0``, ``-I1``); PX4 flavour, vehicle i sends from UDP
``px4-local-base + (i-1)`` (14580 + i - 1) to ``base + (i-1)`` (14540 + i - 1) and answers whoever
writes to it; both also send to UDP ``gcs-port`` (14550) for a ground station. Camera PUB of
vehicle i at ``camera-base-port + i`` (6000 + i). ``--camera-only --autopilot URL`` renders for
an external autopilot instead (see :mod:`sitl.world.camera_only`). ``--signing-key FILE`` starts every
vehicle with that MAVLink 2 signing key installed (docs/protocol.md, "MAVLink signing").
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import selectors
import signal
import sys
from pathlib import Path
from typing import Any

import numpy as np

from companion.cli import CliError
from companion.config import load_config
from companion.core.types import Pose
from companion.link.signing import SigningKeyError, load_key
from sitl.autopilot import Autopilot
from sitl.autopilot.flavor import FLAVORS
from sitl.autopilot.link import TlogWriter, VehicleLink
from sitl.autopilot.signing import SigningStoreError
from sitl.config import SitlConfig
from sitl.sitl_runner import ClockConfig, SitlRunner

__all__ = ["build_parser", "run"]

logger = logging.getLogger(__name__)
_OPEN_HALF_SIZE_M = 11.0  # --scene none: fence half-width (a 22 m house footprint)


def build_parser(prog: str) -> argparse.ArgumentParser:
    """Arguments of ``goalswarm sitl``."""
    p = argparse.ArgumentParser(
        prog=prog, description="MAVLink SITL: emulated ArduPilot/PX4 autopilots, dynamics, cameras."
    )
    p.add_argument("--vehicles", type=int, default=1, help="number of vehicles (system ids 1..N)")
    p.add_argument(
        "--scene",
        default="default",
        help="scene seed (int), scene file (.glb), 'default' (the built-in house) or 'none' (empty floor, no camera)",
    )
    p.add_argument(
        "--flavor", choices=sorted(FLAVORS), default=None, help="autopilot flavour (default: config)"
    )
    p.add_argument("--config", type=Path, default=None, help="SITL config YAML (default: built-in defaults)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated seconds per wall second")
    p.add_argument(
        "--lockstep", action="store_true", help="advance only when every offboard vehicle sent a setpoint"
    )
    p.add_argument("--lockstep-dt", type=float, default=0.25, help="simulated seconds per lockstep tick")
    p.add_argument(
        "--lockstep-timeout",
        type=float,
        default=2.0,
        help="wall seconds to wait for setpoints before stepping anyway",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to bind")
    p.add_argument(
        "--base-port",
        type=int,
        default=None,
        help="ArduPilot TCP port / PX4 client port of vehicle 1 (5760 / 14540)",
    )
    p.add_argument(
        "--port-stride", type=int, default=None, help="port step between vehicles (ArduPilot 10, PX4 1)"
    )
    p.add_argument("--px4-local-base", type=int, default=14580, help="PX4: UDP port vehicle 1 sends from")
    p.add_argument(
        "--gcs-port", type=int, default=14550, help="UDP port of the ground station output (0 = off)"
    )
    p.add_argument("--camera-base-port", type=int, default=6000, help="camera PUB of vehicle i at this + i")
    p.add_argument(
        "--camera-rate", type=float, default=None, help="camera frames per second per vehicle (0 = off)"
    )
    p.add_argument("--camera-compress", action="store_true", help="zstd-compress camera payloads")
    p.add_argument(
        "--camera-only", action="store_true", help="no emulated autopilot: render for --autopilot's pose"
    )
    p.add_argument(
        "--autopilot",
        action="append",
        default=[],
        help="camera-only: pymavlink URL of vehicle i's autopilot (repeat per vehicle)",
    )
    p.add_argument(
        "--detector-bind",
        default=None,
        help="also serve the SITL detector backend for this world here (e.g. tcp://127.0.0.1:5555)",
    )
    p.add_argument("--tlog-dir", type=Path, default=None, help="write vehicle<i>.tlog files here")
    p.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        help="MAVLink 2 signing key installed on every vehicle at start (default: config signing.key_file)",
    )
    p.add_argument(
        "--signing-store",
        type=Path,
        default=None,
        help="vehicle i keeps its signing key in DIR/vehicle<i>.signing (default: config signing.store_dir)",
    )
    p.add_argument("--duration", type=float, default=None, help="exit after this many wall seconds")
    p.add_argument("--seed", type=int, default=0, help="RNG seed of the world (camera noise)")
    return p


def _load_cfg(args: argparse.Namespace) -> SitlConfig:
    cfg = load_config(args.config, SitlConfig) if args.config is not None else SitlConfig()
    if args.flavor is not None:
        cfg.autopilot.flavor = args.flavor
    if args.signing_key is not None:
        cfg.signing.key_file = str(args.signing_key)
    if args.signing_store is not None:
        cfg.signing.store_dir = str(args.signing_store)
    if args.camera_rate is not None:
        if args.camera_rate < 0:
            raise CliError("--camera-rate must be >= 0")
        if args.camera_rate > 0:
            cfg.camera_rate_hz = args.camera_rate
    return cfg


def _check(args: argparse.Namespace) -> None:
    if not 1 <= args.vehicles <= 250:
        raise CliError("--vehicles must be 1..250")
    if not args.speedup > 0:
        raise CliError("--speedup must be > 0")
    if args.lockstep_dt <= 0 or args.lockstep_timeout <= 0:
        raise CliError("--lockstep-dt and --lockstep-timeout must be > 0")
    if args.camera_only and not args.autopilot:
        raise CliError("--camera-only needs --autopilot URL (one per vehicle)")
    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration must be > 0 seconds, got {args.duration:g}")


def _check_ports(args: argparse.Namespace, cfg: SitlConfig) -> None:
    """The whole port plan (sitl/ports.py): in range, no overlaps, every port free - before loading."""
    from sitl.ports import PortPlanError, check_free, check_plan, sitl_port_plan

    px4 = cfg.autopilot.flavor == "px4"
    cameras = args.scene != "none" and args.camera_rate != 0
    try:
        plan = sitl_port_plan(
            args.vehicles,
            px4,
            args.base_port if args.base_port is not None else (14540 if px4 else 5760),
            args.port_stride if args.port_stride is not None else (1 if px4 else 10),
            args.px4_local_base,
            args.gcs_port,
            args.camera_base_port if cameras else None,
            args.detector_bind,
            args.host,
            autopilots=not args.camera_only,
        )
        check_plan(plan)
        check_free(plan)
    except PortPlanError as err:
        raise CliError(str(err)) from None


def _load_scene(spec: str, cfg: SitlConfig) -> Any:
    if spec == "none":
        return None
    try:
        from sitl.scene.spec import load_scene_spec

        return load_scene_spec(spec, cfg.scene)
    except ModuleNotFoundError as err:
        raise CliError(
            f"scenes are not available in this build ({err.name} missing); use --scene none"
        ) from None
    except (OSError, ValueError) as err:
        raise CliError(f"--scene: {err}") from None


def _starts(scene: Any, n: int) -> list[Pose]:
    if scene is not None:
        from sitl.world.lockstep import start_poses

        return start_poses(scene, n)
    return [Pose(0.8 * k, 0.0, 0.0, 0.0) for k in range(n)]


def _build_world(scene: Any, cfg: SitlConfig, starts: list[Pose], seed: int) -> Any:
    if scene is None:
        from sitl.world.open_world import OpenWorld

        return OpenWorld(cfg.vehicle, starts)
    try:
        from sitl.world.lockstep import World
    except ModuleNotFoundError as err:
        raise CliError(f"the scene world is not available in this build ({err.name} missing)") from None
    return World(scene, cfg, starts, np.random.default_rng(seed))


def _fence_xy(scene: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    if scene is None:
        h = _OPEN_HALF_SIZE_M
        return (-h, -h), (h, h)
    lo, hi = scene.bounds()
    return (float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1]))


def _signing_setup(link: VehicleLink, key: bytes | None) -> None:
    """Load the vehicle's key store, then install the configured key (the operator's wins)."""
    try:
        link.signing.load()
        if key is not None:
            link.signing.install(key)
    except SigningStoreError as err:
        if link.tlog is not None:
            link.tlog.close()  # no sockets yet; a close() would overwrite the store it could not read
        raise CliError(str(err)) from None


def _links(args: argparse.Namespace, cfg: SitlConfig, sel: selectors.BaseSelector) -> list[VehicleLink]:
    px4 = cfg.autopilot.flavor == "px4"
    flavor = FLAVORS[cfg.autopilot.flavor]
    base = args.base_port if args.base_port is not None else (14540 if px4 else 5760)
    stride = args.port_stride if args.port_stride is not None else (1 if px4 else 10)
    sc = cfg.signing
    try:
        key = load_key(Path(sc.key_file)) if sc.key_file else None
    except SigningKeyError as err:
        raise CliError(str(err)) from None
    links: list[VehicleLink] = []
    for i in range(1, args.vehicles + 1):
        tlog = TlogWriter(args.tlog_dir / f"vehicle{i}.tlog") if args.tlog_dir is not None else None
        store = Path(sc.store_dir) / f"vehicle{i}.signing" if sc.store_dir else None
        link = VehicleLink(i, sel, tlog, flavor.unsigned_ok_msgs, sc.trust_primary_link, store)
        try:
            _signing_setup(link, key)
        except CliError:
            for lk in links:
                lk.close()
            raise
        try:
            if px4:
                link.add_udp(
                    (args.host, args.px4_local_base + stride * (i - 1)),
                    ("127.0.0.1", base + stride * (i - 1)),
                )
            else:
                link.add_tcp_server(args.host, base + stride * (i - 1))
            if args.gcs_port:
                link.add_udp((args.host, 0), ("127.0.0.1", args.gcs_port))
        except OSError as err:
            for lk in (*links, link):
                lk.close()
            raise CliError(f"vehicle {i}: cannot bind its MAVLink port: {err}") from None
        links.append(link)
    return links


def _cameras(args: argparse.Namespace, cfg: SitlConfig, world: Any, scene: Any) -> Any:
    if scene is None or args.camera_rate == 0:
        return None
    from sitl.world.camera_stream import CameraStreams

    try:
        return CameraStreams(
            args.vehicles, world.render, args.host, args.camera_base_port, args.camera_compress
        )
    except Exception as err:  # zmq.ZMQError: address in use
        raise CliError(f"cannot bind camera streams: {err}") from None


def _detector(args: argparse.Namespace, cfg: SitlConfig, scene: Any, cams: Any) -> Any:
    if args.detector_bind is None:
        return None
    if cams is None:
        raise CliError("--detector-bind needs camera streams (a scene and a camera rate > 0)")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # the text matcher's model is local; never download
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    try:
        from sitl.detector.service import DetectorService

        service = DetectorService(scene, cfg, args.detector_bind, args.seed)
    except ModuleNotFoundError as err:
        raise CliError(f"the SITL detector is not available in this build ({err.name} missing)") from None
    except Exception as err:  # zmq.ZMQError (address in use), TextMatchError (model missing)
        raise CliError(
            f"cannot start the detector on {args.detector_bind}: {str(err).splitlines()[0]}"
        ) from None
    cams.on_frame = service.on_frame
    service.start()
    return service


def run(args: argparse.Namespace) -> int:
    """Start the SITL and serve until interrupted (or ``--duration``)."""
    _check(args)
    cfg = _load_cfg(args)
    _check_ports(args, cfg)
    scene = _load_scene(args.scene, cfg)
    starts = _starts(scene, args.vehicles)
    world = _build_world(scene, cfg, starts, args.seed)
    if args.camera_only:
        from sitl.world.camera_only import run_camera_only

        cams = _cameras(args, cfg, world, scene)
        if cams is None:
            raise CliError("--camera-only needs a scene (--scene SEED|FILE) and a camera rate > 0")
        try:
            key = load_key(Path(cfg.signing.key_file)) if cfg.signing.key_file else None
        except SigningKeyError as err:
            raise CliError(str(err)) from None
        try:
            return run_camera_only(
                world,
                starts,
                args.autopilot,
                cams,
                cfg.camera_rate_hz,
                args.duration,
                lambda s: print(s, flush=True),
                signing_key=key,
                connect_timeout_s=cfg.camera_only_connect_s,
            )
        except ValueError as err:
            raise CliError(str(err)) from None
    flavor = FLAVORS[cfg.autopilot.flavor]
    sel = selectors.DefaultSelector()
    links = _links(args, cfg, sel)
    fmin, fmax = _fence_xy(scene)
    aps = [
        Autopilot(
            i,
            flavor,
            world.vehicle(i),
            links[i - 1],
            cfg.autopilot,
            cfg.vehicle,
            cfg.camera,
            fmin,
            fmax,
            signing=links[i - 1].signing,
        )
        for i in range(1, args.vehicles + 1)
    ]
    cams = _cameras(args, cfg, world, scene)
    clock = ClockConfig(
        physics_dt_s=cfg.vehicle.physics_dt_s,
        speedup=args.speedup,
        lockstep=args.lockstep,
        lockstep_dt_s=args.lockstep_dt,
        lockstep_timeout_s=args.lockstep_timeout,
        camera_rate_hz=cfg.camera_rate_hz,
    )
    detector = _detector(args, cfg, scene, cams)
    runner = SitlRunner(world, aps, links, sel, clock, cams)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: runner.stop())
    for i, link in enumerate(links, start=1):
        cam = f" camera {cams.endpoints[i - 1]}" if cams is not None else ""
        signed = " signing on" if link.signing.enabled else ""
        print(f"vehicle {i} ({flavor.name}, sysid {i}): {' '.join(link.addresses)}{cam}{signed}")
    if detector is not None:
        print(f"detector: serving backend sitl on {detector.bind}")
    print("ready", flush=True)
    try:
        runner.run(args.duration)
    finally:
        for link in links:
            link.close()
        if cams is not None:
            cams.close()
        if detector is not None:
            detector.close()
    bad = sum(link.counters["bad_frames"] for link in links)
    rejected = {
        name: sum(link.counters[f"signing_{name}"] for link in links)
        for name in ("unsigned", "bad_signature", "replay", "old_timestamp")
    }
    detail = ", ".join(f"{name.replace('_', ' ')} {n}" for name, n in rejected.items())
    clear = ", ".join("-" if not math.isfinite(c) else f"{c:.2f}" for c in runner.min_clearance_m)
    print(
        f"stopped after {runner.sim_time_s:.1f} s simulated; {bad} bad frames dropped, "
        f"{sum(rejected.values())} frames rejected by signing ({detail}), {runner.errors} errors; "
        f"contacts per vehicle {runner.contacts()}, least clearance per vehicle [{clear}] m",
        file=sys.stderr,
    )
    return 0

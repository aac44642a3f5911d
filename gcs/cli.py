"""``goalswarm gcs``: the swarm monitor web page (DESIGN §5).

Loads ``configs/gcs.yaml``-style settings (flags override), builds the ground station's swarm
bus (drone PUBs in, ground-command PUB out), the optional MAVLink telemetry listener and serves
the page with uvicorn until Ctrl-C.
"""

from __future__ import annotations

import argparse
import logging
import socket
import time
from pathlib import Path

from companion.cli import CliError
from companion.config import CompanionConfig, load_config
from companion.link.endpoints import EndpointError, parse_endpoint
from gcs.config import GcsConfig

__all__ = ["build_parser", "run"]

log = logging.getLogger(__name__)


def build_parser(prog: str) -> argparse.ArgumentParser:
    """Flags of ``goalswarm gcs``."""
    p = argparse.ArgumentParser(
        prog=prog, description="Swarm monitor: live fused map, drone status, mission control."
    )
    p.add_argument("--config", help="ground-station YAML (configs/gcs.yaml); default: built-in defaults")
    p.add_argument("--bind", help="HOST:PORT of the web page (default 127.0.0.1:8080)")
    p.add_argument("--companion-config", help="the companions' YAML (map geometry, swarm ports)")
    p.add_argument("--drones", type=int, help="listen to drones 1..N (default: the config's list)")
    p.add_argument("--base-port", type=int, help="drone i's swarm PUB is tcp://127.0.0.1:(PORT + i)")
    p.add_argument("--command-endpoint", help="ground-command PUB to bind (default tcp://127.0.0.1:7100)")
    p.add_argument("--origin", type=float, nargs=2, metavar=("X_M", "Y_M"), help="map centre, ENU m")
    p.add_argument("--scene", help="take the map centre from this scene (seed, 'default' or a scene file)")
    p.add_argument("--telemetry", help="MAVLink ground port to listen to, e.g. udpin:127.0.0.1:14550")
    return p


def _scene_centre(spec: str) -> tuple[float, float]:
    try:
        from sitl.scene.spec import load_scene_spec
    except ImportError:
        raise ValueError("scenes need the sitl package, not in this build; give --origin X Y") from None
    scene = load_scene_spec(spec)
    cx, cy = scene.center_xy()
    return float(cx), float(cy)


def _split_bind(bind: str) -> tuple[str, int]:
    host, sep, port = bind.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise CliError(f"--bind must be HOST:PORT, got {bind!r}")
    return host, int(port)


def _listen(host: str, port: int) -> socket.socket:
    """The web page's listening socket, bound now so a used port fails before anything is printed."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
        sock.listen(128)
    except OSError as err:
        sock.close()
        raise CliError(f"--bind {host}:{port}: cannot listen: {err.strerror or err}") from None
    sock.set_inheritable(True)
    return sock


def configure(args: argparse.Namespace) -> tuple[GcsConfig, CompanionConfig]:
    """The effective configs from the files and flags (raises CliError / ConfigError, one line)."""
    cfg = load_config(args.config, GcsConfig)
    if args.bind:
        cfg.bind = args.bind
    if args.companion_config:
        cfg.companion_config = args.companion_config
    if args.drones is not None:
        if args.drones < 1:
            raise CliError("--drones must be >= 1")
        cfg.drones = list(range(1, args.drones + 1))
    if args.command_endpoint:
        cfg.command_endpoint = args.command_endpoint
    if args.telemetry:
        cfg.telemetry_endpoint = args.telemetry
    if cfg.command_endpoint:
        try:
            parse_endpoint(cfg.command_endpoint, "--command-endpoint")
        except EndpointError as err:
            raise CliError(str(err)) from None
    ccfg = load_config(cfg.companion_config, CompanionConfig)
    if args.base_port is not None:
        ccfg.swarm.pub_base_port = args.base_port
    if args.origin:
        cfg.map_origin_enu_m = (args.origin[0], args.origin[1])
    elif args.scene:
        try:
            cfg.map_origin_enu_m = _scene_centre(args.scene)
        except (OSError, ValueError) as err:
            raise CliError(f"--scene {args.scene}: {str(err).splitlines()[0]}") from None
    _split_bind(cfg.bind)
    return cfg, ccfg


def run(args: argparse.Namespace) -> int:
    """Serve the page until interrupted."""
    import uvicorn

    from companion.link.bus import GCS_ID
    from companion.link.messages import geometry_checksum
    from companion.link.signing import SigningKeyError, load_key
    from companion.link.swarm import BusError, SwarmBus, peer_endpoint
    from gcs.runtime import GcsRuntime, mission_geometry
    from gcs.server import create_app
    from gcs.telemetry import MavlinkTelemetry, TelemetryError

    cfg, ccfg = configure(args)
    host, port = _split_bind(cfg.bind)
    listener = _listen(host, port)
    geom = mission_geometry(ccfg, cfg.map_origin_enu_m)
    if ccfg.map.origin_enu_m is None and cfg.map_origin_enu_m is None:
        print("gcs: warning: no map origin given (--origin / --scene / map.origin_enu_m); using (0, 0)")
    peers = {i: cfg.drone_endpoints.get(i, peer_endpoint(ccfg.swarm, i)) for i in cfg.drones}
    command_ep = cfg.command_endpoint or ccfg.swarm.gcs_endpoint
    try:
        bus = SwarmBus(
            GCS_ID,
            command_ep,
            peers,
            cfg=ccfg.swarm,
            geom_crc=geometry_checksum(geom, ccfg.map.n_channels),
            clock=time.monotonic,
            map_shape=(ccfg.map.n_channels, ccfg.map.width_cells),
            pub_name="--command-endpoint (the ground-command PUB)",
        )
    except BusError as err:
        listener.close()
        raise CliError(str(err)) from None
    telemetry = None
    if cfg.telemetry_endpoint:
        try:
            key = load_key(Path(cfg.telemetry_signing_key_file)) if cfg.telemetry_signing_key_file else None
            telemetry = MavlinkTelemetry(cfg.telemetry_endpoint, signing_key=key)
        except (TelemetryError, SigningKeyError) as err:
            bus.close()
            listener.close()
            raise CliError(str(err)) from None
    t0 = time.monotonic()
    runtime = GcsRuntime(cfg, ccfg, geom, bus, lambda: time.monotonic() - t0, telemetry)  # s since start
    app = create_app(runtime)
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"gcs: warning: serving on {host}, not loopback: anyone who can reach it can command the swarm")
    print(
        f"gcs: http://{host}:{port}/  drones {', '.join(f'{i}={e}' for i, e in peers.items())}; "
        f"commands on {command_ep}",
        flush=True,
    )
    server = uvicorn.Server(
        uvicorn.Config(app, host=host, port=port, log_level="warning", ws_ping_interval=None)
    )
    try:
        server.run(sockets=[listener])  # uvicorn ends on SIGTERM / SIGINT
    finally:
        listener.close()
        if telemetry is not None:
            telemetry.close()
        bus.close()
    return 0

"""``goalswarm detector``: the zero-shot detector server (SITL ground-truth backend or SAM3).

    goalswarm detector --backend sitl --bind tcp://127.0.0.1:5555 --scene 7
    goalswarm detector --backend sitl --instances labels.json
    goalswarm detector --backend sitl --scene 7 --camera tcp://127.0.0.1:6001 --camera tcp://127.0.0.1:6002
    goalswarm detector --backend sam3 --weights /models/sam3 --bind tcp://0.0.0.0:5555
    goalswarm detector --backend sitl --scene 7 --curve-dir keys

The SITL backend needs the ground truth of each frame: either the requests carry the frame's
instance-id image (and depth) as ``camera_meta`` arrays (docs/protocol.md), or the server
subscribes to the SITL's camera streams (``--camera tcp://127.0.0.1:6001``, repeat per vehicle)
and finds a request's frame by ``meta.vehicle_id`` and ``frame_id``. The scene (``--scene SEED|FILE``, or just
its labels with ``--instances FILE``, a JSON list of ``{"id", "category", "description"}``) gives
the instances' categories and descriptions. With ``--curve-dir DIR`` (or
``detector_server.curve_keys_dir`` of ``--config``) the link uses ZMQ CURVE: the server's key pair
is ``DIR/detector.key_secret`` (``--curve-name``) and only clients whose public key is a ``*.key``
file of DIR get answers; refused attempts are logged and counted in the final line. Prints one
``serving`` line when ready; stops on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.cli import CliError
from companion.config import load_config
from sitl.config import DetectorServerConfig, SitlConfig

__all__ = ["LabelledInstance", "LabelledScene", "build_parser", "load_instances", "run", "server_config"]

log = logging.getLogger(__name__)

DEFAULT_BIND = "tcp://127.0.0.1:5555"


@dataclass(frozen=True, slots=True)
class LabelledInstance:
    """The part of a scene instance the SITL backend reads: id, category, description."""

    id: int
    category: str
    description: str


@dataclass(frozen=True, slots=True)
class LabelledScene:
    """A scene known only by its instance labels (``--instances FILE``)."""

    instances: list[LabelledInstance]
    categories: list[str]


def load_instances(path: Path) -> LabelledScene:
    """Read a JSON list of ``{"id": int >= 1, "category": str, "description": str}``; CliError if bad."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise CliError(f"{path}: cannot read: {err.strerror or err}") from None
    except json.JSONDecodeError as err:
        raise CliError(f"{path}: not JSON: {err.msg} (line {err.lineno})") from None
    if not isinstance(data, list):
        raise CliError(f"{path}: expected a JSON list of instances")
    out: list[LabelledInstance] = []
    for n, item in enumerate(data):
        ok = (
            isinstance(item, dict)
            and isinstance(item.get("id"), int)
            and item["id"] >= 1
            and isinstance(item.get("category"), str)
        )
        if not ok:
            raise CliError(f"{path}: entry {n} needs an integer 'id' >= 1 and a string 'category'")
        out.append(
            LabelledInstance(item["id"], item["category"], str(item.get("description", item["category"])))
        )
    return LabelledScene(out, list(dict.fromkeys(i.category for i in out)))


def build_parser(prog: str) -> argparse.ArgumentParser:
    """Arguments of ``goalswarm detector``."""
    p = argparse.ArgumentParser(prog=prog, description="Zero-shot detector server over ZMQ REQ/REP.")
    p.add_argument("--backend", choices=("sitl", "sam3"), required=True, help="detection backend")
    p.add_argument("--bind", default=DEFAULT_BIND, help=f"ZMQ address to bind (default {DEFAULT_BIND})")
    p.add_argument("--scene", help="sitl: scene seed (integer) or scene file")
    p.add_argument("--instances", type=Path, help="sitl: JSON list of instance labels instead of --scene")
    p.add_argument(
        "--camera",
        action="append",
        default=[],
        metavar="URL",
        help="sitl: subscribe to a SITL camera stream (repeat per vehicle) for frames' ground truth",
    )
    p.add_argument(
        "--config", type=Path, help="sitl.yaml: the detector noise model (sitl) and detector_server (CURVE)"
    )
    p.add_argument("--curve-dir", type=Path, help="CURVE keys directory (goalswarm keys generate)")
    p.add_argument("--curve-name", help="name of the server's own key files (default: from the config)")
    p.add_argument("--seed", type=int, default=0, help="sitl: seed of the noise model (default 0)")
    p.add_argument("--no-noise", action="store_true", help="sitl: deterministic scores, no misses/ghosts")
    p.add_argument("--weights", type=Path, help="sam3: local directory of the SAM3 weights")
    p.add_argument("--device", default="auto", help="sam3: auto, cpu or cuda[:N] (default auto)")
    p.add_argument("--score-threshold", type=float, default=0.1, help="sam3: output score threshold")
    p.add_argument("--max-requests", type=int, default=None, help="exit after this many requests")
    return p


def _scene(args: argparse.Namespace) -> object:
    if args.instances is not None:
        return load_instances(args.instances)
    if args.scene is None:
        raise CliError("--backend sitl needs --scene default|SEED|FILE or --instances FILE")
    from sitl.scene.spec import load_scene_spec

    try:
        return load_scene_spec(args.scene)
    except ValueError as err:
        raise CliError(f"--scene: {err}") from None


def _backend(args: argparse.Namespace, sitl_cfg: SitlConfig) -> object:
    if args.backend == "sitl":
        from sitl.detector.backend import GroundTruthStore, SceneIdRenderer, SitlDetectorBackend
        from sitl.detector.textmatch import TextMatcher, TextMatchError

        cfg = sitl_cfg.detector
        if args.no_noise:
            cfg = cfg.model_copy(update={"enabled": False})
        scene = _scene(args)
        try:
            matcher = TextMatcher(cache_size=cfg.text_cache_size)
        except TextMatchError as err:
            raise CliError(str(err)) from None
        store = GroundTruthStore(cfg.stream_capacity_frames) if args.camera else None
        rng = np.random.default_rng(args.seed)
        # a mesh scene answers stored-frame requests by rendering the ids again at the stored pose
        render = SceneIdRenderer(scene, sitl_cfg.camera) if hasattr(scene, "faces") else None
        return SitlDetectorBackend(scene, cfg, rng, matcher, store=store, render_ids=render)  # type: ignore[arg-type]
    if args.weights is None:
        raise CliError("--backend sam3 needs --weights DIR (a local SAM3 checkpoint)")
    from sitl.detector.sam3 import Sam3Backend, Sam3Error

    try:
        return Sam3Backend.from_pretrained(
            args.weights, device=args.device, score_threshold=args.score_threshold
        )
    except Sam3Error as err:
        raise CliError(str(err)) from None


def server_config(args: argparse.Namespace, sitl_cfg: SitlConfig) -> DetectorServerConfig:
    """The server's link settings: ``detector_server`` of the config, with ``--curve-*`` on top."""
    update: dict[str, str] = {}
    if args.curve_dir is not None:
        update["curve_keys_dir"] = str(args.curve_dir)
    if args.curve_name is not None:
        if not args.curve_name.strip():
            raise CliError("--curve-name must not be empty")
        update["curve_key_name"] = args.curve_name
    return sitl_cfg.detector_server.model_copy(update=update)


def _check_bind(bind: str) -> None:
    """``--bind`` is a ZMQ endpoint and, for tcp, its port can be bound now (sitl/ports.py)."""
    from companion.link.endpoints import EndpointError, parse_endpoint
    from sitl.ports import PortPlanError, PortRange, check_free

    try:
        ep = parse_endpoint(bind, "--bind")
        if ep.port is not None:
            host = "0.0.0.0" if ep.host == "*" else ep.host
            check_free([PortRange("detector", "tcp", ep.port, 1, 1, True, "--bind", host)])
    except (EndpointError, PortPlanError) as err:
        raise CliError(str(err)) from None


def run(args: argparse.Namespace) -> int:
    """Start the backend and serve until stopped; returns the exit status."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    import zmq

    from companion.link.curve import CurveError, list_keys, load_keypair
    from sitl.detector.server import DetectorServer

    sitl_cfg = load_config(args.config, SitlConfig)
    link = server_config(args, sitl_cfg)
    _check_bind(args.bind)  # before the (slow) backend loads
    if link.curve_keys_dir is not None:  # before the (slow) backend loads
        try:
            load_keypair(Path(link.curve_keys_dir), link.curve_key_name)
            list_keys(Path(link.curve_keys_dir))
        except CurveError as err:
            raise CliError(str(err)) from None
    backend = _backend(args, sitl_cfg)
    server = DetectorServer(backend, args.bind, cfg=link)  # type: ignore[arg-type]
    try:
        server.open()
    except zmq.ZMQError as err:
        server.close()
        raise CliError(f"cannot bind {args.bind}: {err}") from None
    except CurveError as err:
        server.close()
        raise CliError(str(err)) from None
    subscriber = None
    if args.backend == "sitl" and args.camera:
        from sitl.detector.stream import CameraStreamSubscriber

        subscriber = CameraStreamSubscriber(args.camera, backend.store)  # type: ignore[attr-defined]
        subscriber.start()
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    security = f" with CURVE (keys {link.curve_keys_dir})" if server.curve else ""
    print(f"detector: serving backend {args.backend} on {args.bind}{security}", flush=True)
    try:
        served = server.serve(stop=stop, max_requests=args.max_requests)
    finally:
        server.close()
        if subscriber is not None:
            subscriber.stop()
    st = server.stats
    auth = f"{st.admitted} clients admitted, " if server.curve else ""
    print(
        f"detector: stopped after {served} requests ({st.errors} errors, {auth}{st.refused} connections "
        f"refused: {st.refused_key} unknown keys, {st.refused_handshake} failed handshakes)",
        flush=True,
    )
    return 0

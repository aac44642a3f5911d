"""The ``goalswarm`` console script: one entry point, sub-commands loaded lazily.

Each sub-command lives in its own module exposing ``build_parser(prog: str) -> argparse.ArgumentParser``
and ``run(args: argparse.Namespace) -> int``. Errors that users can fix (bad config, bad file,
bad flag) are raised as :class:`CliError` or :class:`~companion.config.ConfigError` and printed as one line.
This is the only place (with the sub-command modules' ``run``) where configuration enters from the
environment and where ``print`` is used.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Sequence

__all__ = ["COMMANDS", "CliError", "main"]


class CliError(Exception):
    """A user-facing error: printed as ``goalswarm <cmd>: <message>`` and exit status 2."""


# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": (
        "sitl.eval.demo_cli",
        "2 drones search for 'chair' in the built-in house (lockstep); writes runs/",
    ),
    "scene": ("sitl.scene.cli", "generate a procedural house or summarise a scene file"),
    "sitl": ("sitl.cli", "real-time MAVLink SITL: autopilots, dynamics and camera streams"),
    "detector": ("sitl.detector.cli", "zero-shot detector server (sitl or sam3 backend)"),
    "companion": ("companion.app_cli", "one drone's companion process"),
    "launch": ("sitl.launch", "SITL + detector + N companions (+ gcs) from a mission file"),
    "eval": ("sitl.eval.cli", "the benchmark: SR/SPL of GoalSwarm and its ablations"),
    "gcs": ("gcs.cli", "swarm monitor web page"),
    "keys": ("companion.link.keys_cli", "CURVE keys for the swarm bus and detector; MAVLink signing keys"),
}

# Small per-frame matrix work is slower with idle BLAS threads spinning (see README).
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _raise_interrupt(signum: int, frame: object) -> None:
    """SIGTERM handler of every command: unwind like Ctrl-C (children stopped, logs closed, exit 130).
    Commands with their own shutdown (sitl, detector, companion, launch, gcs) install their own."""
    raise KeyboardInterrupt


def _top_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="goalswarm",
        description="GoalSwarm: decentralised multi-UAV open-vocabulary object search.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="commands:\n" + "\n".join(f"  {n:<10} {h}" for n, (_, h) in COMMANDS.items()),
    )
    p.add_argument("command", nargs="?", help="one of: " + ", ".join(COMMANDS))
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    p.add_argument("--version", action="store_true", help="print the version and exit")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the process exit status."""
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")
    argv = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    # split global flags from the command and its own arguments
    head: list[str] = []
    while argv and argv[0].startswith("-"):
        head.append(argv.pop(0))
    if not argv:
        ns = top.parse_args(head)
        if ns.version:
            from companion import __version__

            print(__version__)
            return 0
        top.print_help()
        return 0 if ("-h" in head or "--help" in head) else 2
    ns = top.parse_args(head + [argv[0]])
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"goalswarm: unknown command {name!r} (one of: {', '.join(COMMANDS)})", file=sys.stderr)
        return 2
    level = logging.WARNING - 10 * min(ns.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    module_name, _ = COMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and module_name.startswith(err.name):
            print(f"goalswarm {name}: not available in this build ({module_name} missing)", file=sys.stderr)
            return 2
        raise
    parser = module.build_parser(f"goalswarm {name}")
    args = parser.parse_args(rest)
    from companion.config import ConfigError

    main_thread = threading.current_thread() is threading.main_thread()
    old_sigterm = signal.signal(signal.SIGTERM, _raise_interrupt) if main_thread else None
    try:
        return int(module.run(args) or 0)
    except (CliError, ConfigError) as err:
        print(f"goalswarm {name}: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"goalswarm {name}: interrupted", file=sys.stderr)
        return 130
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, old_sigterm)


if __name__ == "__main__":  # pragma: no cover
    # run the imported module's main, so sub-commands' ``companion.cli.CliError`` is the class caught
    from companion.cli import main as _main

    sys.exit(_main())

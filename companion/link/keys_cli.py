"""``goalswarm keys``: generate and list the CURVE keys of the swarm bus and the detector link.

``goalswarm keys generate --dir D --id N [--id M ...] [--name gcs] [--force]`` writes
``drone-N.key`` / ``drone-N.key_secret`` (ZMQ certificate files, keys from zmq.curve_keypair);
``goalswarm keys list --dir D`` prints each key's name, public key and whether its secret is there.
Give every drone a directory with all public keys and its own secret, and set
``swarm.curve_keys_dir`` (and ``perception.curve_keys_dir`` for the detector link) to it; the
detector server's keys are ``--name detector`` (``goalswarm detector --curve-dir``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.cli import CliError
from companion.link.curve import CurveError, generate_keys, list_keys

__all__ = ["build_parser", "run"]


def build_parser(prog: str) -> argparse.ArgumentParser:
    """Parser of ``goalswarm keys``."""
    p = argparse.ArgumentParser(
        prog=prog, description="Generate and list CURVE keys for the swarm bus and the detector link."
    )
    sub = p.add_subparsers(dest="action", required=True)
    gen = sub.add_parser("generate", help="create keypairs for drones (--id) and/or named nodes (--name)")
    gen.add_argument("--dir", type=Path, required=True, help="key directory (created if missing)")
    gen.add_argument("--id", type=int, action="append", default=[], help="drone id (repeatable)")
    gen.add_argument(
        "--name", action="append", default=[], help="named node, e.g. gcs or detector (repeatable)"
    )
    gen.add_argument("--force", action="store_true", help="replace existing keys")
    ls = sub.add_parser("list", help="list the keys in a directory")
    ls.add_argument("--dir", type=Path, required=True)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``keys generate`` or ``keys list``; user errors raise :class:`CliError`."""
    try:
        if args.action == "generate":
            nodes: list[int | str] = [*args.id, *args.name]
            if not nodes:
                raise CliError("give at least one --id N or --name NAME")
            bad = [i for i in args.id if i < 1 or i > 65535]
            if bad:
                raise CliError(f"drone ids are 1..65535, got {bad[0]}")
            for node in nodes:
                public, secret = generate_keys(args.dir, node, overwrite=args.force)
                print(f"wrote {public} and {secret}")
            return 0
        rows = list_keys(args.dir)
        if not rows:
            print(f"no keys in {args.dir}")
            return 0
        for name, public, has_secret in rows:
            print(f"{name:<12} {public.decode()}  {'secret' if has_secret else 'public only'}")
        return 0
    except CurveError as err:
        raise CliError(str(err)) from None

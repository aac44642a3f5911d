"""``goalswarm keys``: CURVE keys of the swarm bus and the detector link; MAVLink signing keys.

``goalswarm keys generate --dir D --id N [--id M ...] [--name gcs] [--force]`` writes
``drone-N.key`` / ``drone-N.key_secret`` (ZMQ certificate files, keys from zmq.curve_keypair);
``goalswarm keys list --dir D`` prints each key's name, public key and whether its secret is there.
Give every drone a directory with all public keys and its own secret, and set
``swarm.curve_keys_dir`` (and ``perception.curve_keys_dir`` for the detector link) to it; the
detector server's keys are ``--name detector`` (``goalswarm detector --curve-dir``). ``generate``
also writes (or extends with the new keys) one allow-list per link, ``swarm.allow`` (drones and
gcs) and ``detector.allow`` (drones): each server admits only the names of its link's list; edit
them to narrow a link (a line ``# removed: NAME`` keeps a later ``generate`` from adding it back).

``goalswarm keys signing --out FILE [--passphrase TEXT] [--force]`` writes a MAVLink 2 signing key
(32 bytes as 64 hex characters, mode 0600): random, or SHA-256 of the passphrase, which is the key
MAVProxy's ``signing setup PASSPHRASE`` installs. Give it to ``goalswarm sitl --signing-key`` and
the companion's ``link.signing.key_file`` (docs/protocol.md, "MAVLink signing").
"""

from __future__ import annotations

import argparse
from pathlib import Path

from companion.cli import CliError
from companion.link.curve import (
    CurveError,
    allowed_names,
    generate_keys,
    key_name,
    list_keys,
    write_allow_lists,
)
from companion.link.signing import SigningKeyError, generate_key, key_from_passphrase, write_key

__all__ = ["build_parser", "run"]


def build_parser(prog: str) -> argparse.ArgumentParser:
    """Parser of ``goalswarm keys``."""
    p = argparse.ArgumentParser(
        prog=prog,
        description="Generate and list CURVE keys (swarm bus, detector link); make MAVLink signing keys.",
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
    sg = sub.add_parser("signing", help="write a MAVLink 2 signing key (companion <-> autopilot)")
    sg.add_argument("--out", type=Path, required=True, help="key file to write (64 hex characters)")
    sg.add_argument(
        "--passphrase", default=None, help="derive the key as MAVProxy does (SHA-256); default random"
    )
    sg.add_argument("--force", action="store_true", help="replace an existing file")
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``keys generate`` or ``keys list``; user errors raise :class:`CliError`."""
    if args.action == "signing":
        try:
            key = key_from_passphrase(args.passphrase) if args.passphrase is not None else generate_key()
            write_key(args.out, key, overwrite=args.force)
        except SigningKeyError as err:
            raise CliError(str(err)) from None
        print(f"wrote {args.out} (MAVLink signing key, 32 bytes)")
        return 0
    try:
        if args.action == "generate":
            nodes: list[int | str] = [*args.id, *args.name]
            if not nodes:
                raise CliError("give at least one --id N or --name NAME")
            bad = [i for i in args.id if i < 1 or i > 65535]
            if bad:
                raise CliError(f"drone ids are 1..65535, got {bad[0]}")
            for node in nodes:  # every name checked before any file is written
                key_name(node)
            for node in nodes:
                public, secret = generate_keys(args.dir, node, overwrite=args.force)
                print(f"wrote {public} and {secret}")
            for allow in write_allow_lists(args.dir):
                print(f"{allow.name}: {', '.join(allowed_names(args.dir, allow.stem)) or '(none)'}")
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

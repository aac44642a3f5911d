"""``goalswarm scene``: generate a procedural house (GLB) or summarise a scene file."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from companion.cli import CliError
from companion.config import load_config
from sitl.config import SitlConfig
from sitl.scene.generate import generate_house
from sitl.scene.io import SceneError, load_scene, save_scene
from sitl.scene.layout import LayoutError
from sitl.scene.model import Scene
from sitl.scene.spec import check_seed

__all__ = ["build_parser", "run", "summary"]

logger = logging.getLogger(__name__)


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Procedural houses and scene files.")
    sub = p.add_subparsers(dest="action", required=True)
    g = sub.add_parser("generate", help="write a procedural house as GLB with annotations")
    g.add_argument("--seed", type=int, required=True, help="house seed >= 0 (same seed -> same house)")
    g.add_argument("--out", type=Path, required=True, help="output .glb file")
    g.add_argument("--config", type=Path, default=None, help="sitl YAML (scene section); default: built-in")
    i = sub.add_parser("info", help="rooms, instance counts per category, bounds, triangle count")
    i.add_argument("file", type=Path, help=".glb (GoalSwarm or labelled external) or .obj")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    i.add_argument(
        "--map",
        action="append",
        default=[],
        metavar="NAME=CATEGORY",
        help="category map entry for external meshes (node/material name fragment -> category)",
    )
    return p


def summary(scene: Scene) -> dict:
    """A JSON-able summary of a scene."""
    lo, hi = scene.bounds()
    return {
        "seed": scene.seed,
        "rooms": [
            {
                "name": r.name,
                "kind": r.kind,
                "size_m": [round(s, 2) for s in r.size_xy],
                "ceiling_m": r.ceiling_m,
            }
            for r in scene.rooms
        ],
        "instances": len(scene.instances),
        "per_category": dict(sorted(scene.category_counts().items())),
        "bounds_m": [[round(float(x), 3) for x in lo], [round(float(x), 3) for x in hi]],
        "triangles": scene.n_triangles,
        "start_xy": list(scene.start_xy),
    }


def _print_summary(path: Path, s: dict) -> None:
    print(
        f"{path}: seed {s['seed']}, {len(s['rooms'])} rooms, {s['instances']} instances, {s['triangles']} triangles"
    )
    lo, hi = s["bounds_m"]
    print(f"bounds: x {lo[0]}..{hi[0]} m, y {lo[1]}..{hi[1]} m, z {lo[2]}..{hi[2]} m; start {s['start_xy']}")
    for r in s["rooms"]:
        print(
            f"  room {r['name']:<14} {r['kind']:<12} {r['size_m'][0]:5.2f} x {r['size_m'][1]:5.2f} m, ceiling {r['ceiling_m']} m"
        )
    for cat, n in s["per_category"].items():
        print(f"  {cat:<14} {n}")


def run(args: argparse.Namespace) -> int:
    try:
        if args.action == "generate":
            check_seed(args.seed)
            if args.out.suffix.lower() != ".glb":
                raise CliError(f"--out {args.out}: scenes are written as GLB; name the file *.glb")
            if args.out.is_dir():
                raise CliError(f"--out {args.out}: is a folder; name the .glb file to write")
            cfg = load_config(args.config, SitlConfig)
            scene = generate_house(args.seed, cfg.scene)
            save_scene(scene, args.out)
            print(
                f"wrote {args.out}: {len(scene.rooms)} rooms, {len(scene.instances)} instances, {scene.n_triangles} triangles"
            )
            return 0
        cmap = {}
        for entry in args.map:
            name, sep, cat = entry.partition("=")
            if not sep or not name or not cat:
                raise CliError(f"--map wants NAME=CATEGORY, got {entry!r}")
            cmap[name] = cat
        scene = load_scene(args.file, cmap or None)
        s = summary(scene)
        if args.json:
            print(json.dumps(s, indent=2))
        else:
            _print_summary(args.file, s)
        return 0
    except (SceneError, LayoutError) as err:
        raise CliError(str(err)) from None

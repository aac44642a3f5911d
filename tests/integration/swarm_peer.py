"""Helper process for the swarm-bus integration tests: one synthetic drone on the real ZMQ bus.

It explores the synthetic house of ``benchmarks/bench_sync.py`` one tick per ``--period-s``,
publishes heartbeats, a claim and a MapDelta every ``--sync-every`` ticks, answers MapRequests
with a FullMap, and after ``--ticks`` ticks publishes a last delta, writes its map and quantised
value layers to ``--out`` (npz) and keeps serving for ``--linger-s`` seconds. Prints one line per
delta (``delta K``) so a test can wait for progress.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.bench_sync import SyntheticExplorer
from companion.config import CompanionConfig, SwarmConfig
from companion.core.grid import geometry_from_map_config
from companion.link import cellcode
from companion.link.codec import Claim, Heartbeat, MapDeltaEncoder, geometry_checksum
from companion.link.swarm import SwarmBus


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--id", type=int, required=True)
    ap.add_argument("--pub", required=True)
    ap.add_argument("--peer", action="append", default=[], help="ID=ENDPOINT")
    ap.add_argument("--ticks", type=int, default=100)
    ap.add_argument("--sync-every", type=int, default=10)
    ap.add_argument("--period-s", type=float, default=0.02)
    ap.add_argument("--linger-s", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--curve-dir")
    args = ap.parse_args()
    cfg = CompanionConfig()
    geom = geometry_from_map_config(cfg.map.width_cells, cfg.map.cell_m, (0.0, 0.0))
    crc = geometry_checksum(geom, cfg.map.n_channels)
    peers = {int(k): v for k, v in (p.split("=", 1) for p in args.peer)}
    swarm = SwarmConfig(heartbeat_hz=10.0, peer_timeout_s=2.0, map_request_retry_s=0.3)
    bus = SwarmBus(
        args.id,
        args.pub,
        peers,
        cfg=swarm,
        geom_crc=crc,
        clock=time.monotonic,
        curve_keys_dir=args.curve_dir,
        map_shape=(cfg.map.n_channels, cfg.map.width_cells),
    )
    explorer = SyntheticExplorer(args.seed, cfg)
    enc = MapDeltaEncoder(cfg.map.n_channels, cfg.map.width_cells, cfg.value_map.mu0, cfg.value_map.var0)
    tick = 0
    deltas = 0
    done_at: float | None = None
    try:
        while done_at is None or time.monotonic() - done_at < args.linger_s:
            bus.receive()
            if bus.full_map_requested():
                bus.send(enc.full_map(explorer.map_data, explorer.mean, explorer.var))
            if bus.heartbeat_due():
                bus.send(Heartbeat(x_m=explorer.x_m, y_m=explorer.y_m, z_m=2.0, yaw_rad=explorer.yaw_rad))
            if done_at is None:
                tick += 1
                explorer.step()
                bus.send(
                    Claim(
                        frontier_id=7, x_m=explorer.x_m + 1.0, y_m=explorer.y_m, score=1.5, valid_for_s=60.0
                    )
                )
                if tick % args.sync_every == 0 or tick == args.ticks:
                    bus.send(enc.encode_delta(explorer.map_data, explorer.mean, explorer.var))
                    deltas += 1
                    print(f"delta {deltas}", flush=True)
                if tick == args.ticks:
                    if args.out is not None:
                        np.savez(
                            args.out.with_suffix(".tmp.npz"),
                            map_data=explorer.map_data,
                            mean_q=cellcode.quantise_mean(explorer.mean),
                            var_q=cellcode.quantise_var(explorer.var),
                        )
                        args.out.with_suffix(".tmp.npz").replace(args.out)
                    print("done", flush=True)
                    done_at = time.monotonic()
            time.sleep(args.period_s)
    finally:
        bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

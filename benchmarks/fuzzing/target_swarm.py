"""Fuzz target (c): swarm bus frames into a drone's bus endpoint and its map, decode to fusion.

Each input is a sequence of ZMQ frames (each ``u32 little-endian length | bytes``; a length past
the end takes the rest), delivered to drone 1's :class:`~companion.link.bus.HubEndpoint` of an
:class:`~companion.link.bus.InMemoryHub` (the eval's bus: :meth:`BusCore.accept` decodes with
:func:`companion.link.codec.decode` and checks version, geometry, sender and sequence) and
drained by :meth:`companion.agent_swarm.SwarmView.receive` into a
:class:`~companion.core.semantic_map.SemanticMap` that holds a goal and some content: map deltas
are max-fused (label tables remapped, ``SemanticMap.fuse``) and the peers' value layers applied
(``PeerValueLayers.apply``). The map is small (``MAP_SIZE_M`` at the default resolution,
``N_SEMANTIC`` slots) so that an input takes microseconds; every limit the codec checks scales
with it.

Fine: a frame dropped and counted by the bus (malformed, wrong version / geometry, own, stale), a
well-formed map message that does not fit and is counted ``rejected``. A crash: any exception out
of ``receive``, and these invariants:

- every frame is accounted for once: received, or counted as dropped in the bus stats;
- obstacle, explored and goal channels only grow (max fusion); the label table stays a valid
  slot assignment with the goal in slot 0;
- peers' value layers hold finite means in [0, 1] and positive finite variances;
- peers' positions are finite, announced goals have a confidence in [0, 1] (docs/protocol.md),
  commands come only from the ground station and are known ones;
- a frame that decodes encodes again and decodes to the same message.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter

import numpy as np
import zstandard

from benchmarks.fuzzing.engine import InvariantError, Target
from benchmarks.fuzzing.jsonmut import dumps, loads_or_none, mutate_json
from companion.agent_swarm import SwarmView
from companion.config import MapConfig, SwarmConfig, ValueMapConfig
from companion.core.grid import geometry_from_map_config
from companion.core.semantic_map import SemanticMap
from companion.link.bus import GCS_ID, BusCore, InMemoryHub
from companion.link.codec import (
    HEADER,
    Claim,
    CodecError,
    GcsCommand,
    GoalFound,
    Heartbeat,
    LabelTable,
    MapDeltaEncoder,
    MapRequest,
    Message,
    PeerValueLayers,
    decode,
    encode,
    geometry_checksum,
)
from companion.link.messages import GCS_COMMANDS

__all__ = ["join_frames", "make_target", "split_frames"]

MY_ID = 1
MAP_SIZE_M = 1.6
N_SEMANTIC = 4
MAX_FRAMES = 12
GOAL = "chair"
_LABELS = ["chair", "table", "sofa", "bed", "plant", "tv"]
_EXTRA_KEYS = ["extra", "x_m", "labels", "n", "command", "prompt", "\x00"]
_MAX_BODY_BYTES = 1 << 20  # bodies the mutator re-compresses (larger ones are left alone)
_BODY_LEVEL = 1  # zstd level of re-compressed mutated bodies (speed; any level decodes the same)


def split_frames(data: bytes) -> list[bytes]:
    """The frames of an input: ``u32`` length prefixes (a length past the end takes the rest)."""
    out: list[bytes] = []
    i = 0
    while i < len(data) and len(out) < MAX_FRAMES:
        if i + 4 > len(data):
            out.append(data[i:])
            break
        n = int.from_bytes(data[i : i + 4], "little")
        out.append(data[i + 4 : i + 4 + n])
        i += 4 + n
    return out


def join_frames(frames: list[bytes]) -> bytes:
    """Inverse of :func:`split_frames`."""
    return b"".join(len(f).to_bytes(4, "little") + f for f in frames)


def _same(a: Message, b: Message) -> bool:
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not (isinstance(y, np.ndarray) and x.dtype == y.dtype and np.array_equal(x, y)):
                return False
        elif x != y:
            return False
    return True


class SwarmTarget:
    """The map geometry, a sender's bus core for the seeds and the prepared map; fresh bus per input."""

    def __init__(self) -> None:
        self.map_cfg = MapConfig(size_m=MAP_SIZE_M, n_semantic=N_SEMANTIC)
        self.vm = ValueMapConfig()
        self.swarm = SwarmConfig()
        self.w = self.map_cfg.width_cells
        self.c = self.map_cfg.n_channels
        self.geometry = geometry_from_map_config(self.w, self.map_cfg.cell_m, (0.0, 0.0))
        self.geom_crc = geometry_checksum(self.geometry, self.c)
        rng = np.random.default_rng(0)
        self.base = SemanticMap(self.map_cfg, self.geometry)
        self.base.set_goal(GOAL)
        self.base.data[:3] = (rng.random((3, self.w, self.w)) < 0.2) * rng.integers(
            1, 256, (3, self.w, self.w)
        )
        self.stats: Counter[str] = Counter()
        self._fresh: list[bytes] = []

    # ---------------------------------------------------------------- inputs
    def _messages(self, rng: np.random.Generator) -> list[Message]:
        enc = MapDeltaEncoder(self.c, self.w, self.vm.mu0, self.vm.var0)
        data = np.zeros((self.c, self.w, self.w), np.uint8)
        mean = np.full((self.w, self.w), self.vm.mu0, np.float32)
        var = np.full((self.w, self.w), self.vm.var0, np.float32)
        labels = {lbl: k for k, lbl in enumerate(rng.permutation(_LABELS)[:N_SEMANTIC].tolist())}
        msgs: list[Message] = [LabelTable(labels=labels)]
        for _ in range(3):
            cells = rng.integers(0, data.size, int(rng.integers(1, 40)))
            data.reshape(-1)[cells] = rng.integers(1, 256, cells.size)
            vc = rng.integers(0, mean.size, int(rng.integers(0, 20)))
            mean.reshape(-1)[vc] = rng.random(vc.size)
            var.reshape(-1)[vc] = rng.uniform(1e-5, 0.5, vc.size)
            msgs.append(enc.encode_delta(data, mean, var, labels if rng.random() < 0.5 else None))
        msgs.append(enc.full_map(data, mean, var, labels))
        xy = rng.uniform(-1, 1, 2).tolist()
        msgs += [
            Heartbeat(x_m=xy[0], y_m=xy[1], z_m=1.0, yaw_rad=0.3, phase="explore", mode="GUIDED",
                      battery_frac=0.8, claim_frontier_id=3, claim_x_m=0.2, claim_y_m=-0.1),
            Claim(frontier_id=3, x_m=0.2, y_m=-0.1, score=1.5, valid_for_s=2.0),
            Claim(frontier_id=3, x_m=0.2, y_m=-0.1, score=1.5, valid_for_s=2.0, released=True),
            GoalFound(x_m=0.4, y_m=0.1, label=GOAL, confidence=0.9),
            MapRequest(target=MY_ID),
            MapRequest(),
        ]  # fmt: skip
        return msgs

    def seeds(self, rng: np.random.Generator) -> list[bytes]:
        """Frame sequences of two peers and the ground station, stamped for this map's geometry."""
        clock = lambda: 0.0  # noqa: E731
        peers = [
            BusCore(s, self.swarm, self.geom_crc, clock, epoch=int(rng.integers(1, 2**32))) for s in (2, 3)
        ]
        gcs = BusCore(GCS_ID, self.swarm, self.geom_crc, clock, epoch=5)
        seqs: list[list[bytes]] = []
        self._fresh = []
        for core in peers:
            frames = [core.stamp(m) for m in self._messages(rng)]
            self._fresh += frames
            seqs.append(frames[:5])
            seqs.append(frames[4:])
            seqs += [[f] for f in frames]
        cmds = [gcs.stamp(GcsCommand(command="set_prompt", prompt="sofa")), gcs.stamp(GcsCommand(command="start")),
                gcs.stamp(GcsCommand(command="abort")), gcs.stamp(MapRequest(target=-1))]  # fmt: skip
        self._fresh += cmds
        seqs.append(cmds)
        return [join_frames(s) for s in seqs]

    def mutate(self, data: bytes, rng: np.random.Generator) -> bytes:
        """Structure-aware: a header field, a JSON value or key, or the decompressed map body of one frame
        (lengths re-computed, body re-compressed), or the frame order."""
        frames = split_frames(data)
        if not frames or rng.random() < 0.12:
            frames.insert(
                int(rng.integers(len(frames) + 1)), self._fresh[int(rng.integers(len(self._fresh)))]
            )
            return join_frames(frames)
        i = int(rng.integers(len(frames)))
        r = rng.random()
        if r < 0.08:
            del frames[i]
        elif r < 0.14:
            frames.insert(i, frames[i])
        elif r < 0.2:
            j = int(rng.integers(len(frames)))
            frames[i], frames[j] = frames[j], frames[i]
        else:
            frames[i] = self._mutate_frame(frames[i], rng)
        return join_frames(frames)

    def _mutate_frame(self, f: bytes, rng: np.random.Generator) -> bytes:
        if len(f) < HEADER.size:
            return f
        magic, version, mtype, sender, epoch, geom, seq, jlen = HEADER.unpack_from(f)
        text, body = f[HEADER.size : HEADER.size + jlen], f[HEADER.size + jlen :]
        op = int(rng.integers(6))
        if op == 0:  # one header field (the geometry checksum rarely: it gates everything else)
            k = int(rng.integers(6))
            vals = [version, mtype, sender, epoch, seq, geom]
            limits = [255, 255, 65535, 2**32 - 1, 2**64 - 1, 2**32 - 1]
            vals[k] = int(rng.choice([0, 1, 2, 3, MY_ID, limits[k], vals[k] + 1, max(vals[k] - 1, 0)]))
            vals[k] = min(max(vals[k], 0), limits[k])
            if k == 5 and rng.random() < 0.7:
                vals[5] = geom
            head = HEADER.pack(magic, vals[0], vals[1], vals[2], vals[3], vals[5], vals[4], jlen)
            return head + f[HEADER.size :]
        if op <= 2:  # a JSON value (top level or inside a table), or a key added / removed
            meta = loads_or_none(text)
            if isinstance(meta, dict):
                text = dumps(mutate_json(meta, rng, _EXTRA_KEYS)) or text
        elif op == 3:  # raw JSON bytes
            t = bytearray(text)
            if t:
                t[int(rng.integers(len(t)))] = int(rng.choice(list(b'{}[]",:0123456789-eE.ntf\\ ')))
            text = bytes(t)
        elif op == 4 and body:  # the decompressed map body: bytes changed, cut or grown, re-compressed
            try:  # (a mutated header may declare any size: decompress() would allocate it)
                small = 0 <= zstandard.frame_content_size(body) <= _MAX_BODY_BYTES
                raw = bytearray(
                    zstandard.ZstdDecompressor().decompress(body, _MAX_BODY_BYTES) if small else b""
                )
            except zstandard.ZstdError:
                raw = bytearray()
            if raw:
                for _ in range(int(rng.integers(1, 4))):
                    raw[int(rng.integers(len(raw)))] = int(
                        rng.choice([0, 1, 0x7F, 0x80, 0xFF, int(rng.integers(256))])
                    )
                if rng.random() < 0.2:
                    del raw[int(rng.integers(len(raw))) :]
                if rng.random() < 0.1:
                    raw += bytes(rng.integers(0, 256, int(rng.integers(1, 9)), dtype=np.uint8))
            body = zstandard.ZstdCompressor(level=_BODY_LEVEL).compress(bytes(raw))
        else:  # the compressed body itself
            b = bytearray(body)
            if b:
                b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
            body = bytes(b)
        return HEADER.pack(magic, version, mtype, sender, epoch, geom, seq, len(text)) + text + body

    # ---------------------------------------------------------------- the target
    def run(self, data: bytes) -> None:
        """Deliver the input's frames to drone 1 and drain them into its map; raise on a crash."""
        frames = split_frames(data)
        hub = InMemoryHub(self.swarm, self.geom_crc, np.random.default_rng(0), 0.25, 1, 0.0, (self.c, self.w))
        me = hub.endpoint(MY_ID)
        for f in frames:
            me.inject(f)
        view = SwarmView(
            my_id=MY_ID,
            bus=me,
            encoder=MapDeltaEncoder(self.c, self.w, self.vm.mu0, self.vm.var0),
            peer_values=PeerValueLayers(self.w, self.vm.mu0, self.vm.var0),
        )
        fused = SemanticMap(self.map_cfg, self.geometry)
        fused.set_goal(GOAL)
        fused.data[...] = self.base.data
        view.receive(fused)
        st = me.stats
        dropped = sum(st[k] for k in ("malformed", "wrong_version", "wrong_geometry", "own", "stale"))
        if st["received"] + dropped != len(frames):
            raise InvariantError(f"{len(frames)} frames but {st['received']} received + {dropped} dropped")
        self.stats["received"] += st["received"]
        self.stats["malformed"] += st["malformed"]
        self.stats["map_messages"] += view.stats["map_messages"]
        self.stats["rejected"] += view.stats["rejected"]
        self._check_map(fused)
        self._check_view(view)
        for f in frames:
            self._round_trip(f)

    def _check_map(self, fused: SemanticMap) -> None:
        if np.any(fused.data[:3] < self.base.data[:3]):
            raise InvariantError("obstacle / explored / goal channel decreased")
        labels = fused.labels
        slots = list(labels.values())
        if (
            labels.get(GOAL) != 0
            or len(set(slots)) != len(slots)
            or not all(0 <= s < N_SEMANTIC for s in slots)
        ):
            raise InvariantError(f"bad label table {labels}")

    def _check_view(self, view: SwarmView) -> None:
        for mean, var in view.peer_values.layers():
            if not (np.isfinite(mean).all() and np.isfinite(var).all()):
                raise InvariantError("non-finite peer value layer")
            if mean.min() < 0.0 or mean.max() > 1.0 or var.min() <= 0.0:
                raise InvariantError(
                    f"peer value layer out of range: mean {mean.min()}..{mean.max()}, var min {var.min()}"
                )
        if not all(math.isfinite(x) and math.isfinite(y) for x, y in view.peer_xy.values()):
            raise InvariantError(f"non-finite peer position {view.peer_xy}")
        for g in view.goals:
            if not 0.0 <= g.confidence <= 1.0:
                raise InvariantError(f"goal confidence {g.confidence} outside [0, 1]")
        for cmd in view.commands:
            if cmd.sender != GCS_ID or cmd.command not in GCS_COMMANDS:
                raise InvariantError(f"command {cmd.command!r} from {cmd.sender}")

    def _round_trip(self, f: bytes) -> None:
        try:
            msg = decode(f)
        except CodecError:
            return
        self.stats["decoded"] += 1
        try:
            again = decode(encode(msg))
        except CodecError as err:
            raise InvariantError(
                f"decoded {type(msg).__name__} does not survive encode/decode: {err}"
            ) from None
        if not _same(msg, again):
            raise InvariantError(f"{type(msg).__name__} changed in an encode/decode round trip")


def make_target() -> Target:
    """The swarm codec / map fusion target."""
    t = SwarmTarget()
    return Target("swarm_codec", t.run, t.seeds, t.mutate, max_len=16384, stats=t.stats)

"""Fuzz target (d): detector protocol frames into the server's request handling and the client's reply handling.

Each input is a list of ZMQ frames (``u32 little-endian length | bytes`` each, as in the swarm
target). The same frames go

1. as a request to :meth:`sitl.detector.server.DetectorServer.handle` (the server's pure
   frames -> frames step: :func:`companion.perception.protocol.decode_request`, the SITL backend
   :class:`sitl.detector.backend.SitlDetectorBackend` on the built-in house's instances, reading the
   request's ``instance_id`` / ``depth_m`` arrays or a :class:`GroundTruthStore` holding frames 1
   and 2 of vehicle 0, then :func:`encode_reply`), and
2. as a reply to :class:`companion.perception.client.DetectorClient`'s reply handler
   (``_handle``: :func:`decode_reply`, the request-id check, the mask-area floor), with the
   client's request id taken from the frames (so most replies get past the id check).

The backend's sentence-embedding matcher is replaced by :class:`LexicalMatcher` (character
trigrams): the text model is not what is fuzzed and would cap the run at a few inputs per
second. Its noise generator is seeded per input from the input's CRC32, the store is not waited
on and there is no added latency.

Fine: an error reply (the server's documented answer to a bad request), a reply the client
drops and counts (``bad_replies``, ``errors``). A crash: any exception out of either; an exception
the backend raised, which the server turns into a "backend failure" error reply so that it keeps
serving (the target re-raises the backend's own exception, with its traceback); and these
invariants:

- the server answers with exactly one frame that :func:`decode_reply` accepts, echoing the
  request's ids, and, without an error, masks of the request image's size;
- the client counts every reply exactly once (used, bad or error) and hands out only detections
  with a finite score in [0, 1] (docs/protocol.md) and a boolean 2-D mask.
"""

from __future__ import annotations

import math
import time
import zlib
from collections import Counter
from collections.abc import Sequence
from functools import lru_cache

import cv2
import numpy as np
import zmq

from benchmarks.fuzzing.engine import InvariantError, Target
from benchmarks.fuzzing.jsonmut import dumps, loads_or_none, mutate_json
from benchmarks.fuzzing.target_swarm import join_frames, split_frames
from companion.perception.client import DetectorClient
from companion.perception.protocol import (
    Detection,
    DetectReply,
    DetectRequest,
    ProtocolError,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
)
from sitl.config import DetectorNoiseConfig
from sitl.detector.backend import GroundTruthStore, SitlDetectorBackend
from sitl.detector.server import DetectorServer

__all__ = ["LexicalMatcher", "make_target"]

H, W = 6, 8
VEHICLE = 0
STORED_FRAMES = (1, 2)
_PROMPTS = ["chair", "sofa", "couch", "red chair", "bed", "mirror", "plant", "toilet", "table", "zzz"]
_EXTRA_KEYS = ["v", "prompt", "frame_id", "req_id", "encoding", "height", "width", "meta", "arrays",
               "detections", "error", "server_ms", "vehicle_id", "instance_id", "depth_m"]  # fmt: skip


def _trigrams(text: str) -> frozenset[str]:
    t = f"  {text.strip().lower()} "
    return frozenset(t[i : i + 3] for i in range(len(t) - 2))


@lru_cache(maxsize=4096)
def _similarity(prompt: str, text: str) -> float:
    a, b = _trigrams(prompt), _trigrams(text)
    if prompt.strip().lower() in text.lower().split() or prompt == text:
        return 1.0
    return len(a & b) / max(1, len(a | b))


class LexicalMatcher:
    """Text similarity in [0, 1]: 1 for a word match, else the Jaccard index of character trigrams."""

    def similarity(self, prompt: str, descriptions: Sequence[str]) -> np.ndarray:
        """Similarity float32 (N,) of ``prompt`` to each description."""
        return np.asarray([_similarity(prompt, d) for d in descriptions], dtype=np.float32)


class _Recording:
    """The backend as the server sees it, keeping the exception it raised (the server swallows it)."""

    def __init__(self, backend: SitlDetectorBackend) -> None:
        self.backend = backend
        self.raised: BaseException | None = None

    @property
    def latency_ms(self) -> float:
        return float(self.backend.latency_ms)

    def detect_request(self, req: DetectRequest) -> list[Detection]:
        try:
            return self.backend.detect_request(req)
        except (ProtocolError, ValueError):  # the backend's documented refusal of a bad request
            raise
        except Exception as err:
            self.raised = err
            raise


class DetectorTarget:
    """Scene, store, ZMQ context (never a socket) and the seed frames; fresh server, backend and client per input."""

    def __init__(self) -> None:
        from sitl.scene.generate import default_house

        self.scene = default_house()
        self.noise = DetectorNoiseConfig(latency_ms=0.0, stream_wait_ms=0.0)
        self.matcher = LexicalMatcher()
        self.ctx = zmq.Context()
        ids = [i.id for i in self.scene.instances]
        self.store = GroundTruthStore(self.noise.stream_capacity_frames)
        rng = np.random.default_rng(0)
        for f in STORED_FRAMES:
            self.store.put(
                f,
                rng.choice(ids[:6] + [0], (H, W)).astype(np.int32),
                np.full((H, W), 2.0, np.float32),
                VEHICLE,
            )
        self._ids = ids
        self.stats: Counter[str] = Counter()
        self._fresh: list[bytes] = []

    def close(self) -> None:
        """Terminate the ZMQ context."""
        self.ctx.term()

    # ---------------------------------------------------------------- inputs
    def _backend(self, seed: int) -> SitlDetectorBackend:
        return SitlDetectorBackend(
            self.scene, self.noise, np.random.default_rng(seed), self.matcher, store=self.store
        )

    def seeds(self, rng: np.random.Generator) -> list[bytes]:
        """Requests (JPEG / PNG, with arrays or by stored frame id) and replies (with detections, errors)."""
        out: list[list[bytes]] = []
        backend = self._backend(0)
        for k in range(16):
            rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            ids = rng.choice(self._ids[:8] + [0, 0], (H, W)).astype(np.int32)
            depth = rng.uniform(0.0, 6.0, (H, W)).astype(np.float32)
            prompt = _PROMPTS[k % len(_PROMPTS)]
            meta: dict[str, object] = (
                {"instance_id": ids, "depth_m": depth} if k % 4 else {"vehicle_id": VEHICLE}
            )
            if k % 5 == 0:
                meta["camera"] = {"hfov_deg": 90.0, "pitch_deg": -20.0}
            frame_id = STORED_FRAMES[k % 2] if k % 4 == 0 else k
            req = DetectRequest(prompt, frame_id, rgb, meta, req_id=k + 1)
            out.append(encode_request(req, "png" if k % 3 == 0 else "jpeg"))
            dets = backend.detect(prompt, ids, depth)
            mask = np.zeros((H, W), bool)
            mask[1:3, 2:5] = True
            dets.append(Detection(0.5, (2, 1, 5, 3), mask, prompt, -1))
            out.append(encode_reply(DetectReply(dets, 3.5, None, req_id=k + 1, frame_id=frame_id), H, W))
        out.append(encode_reply(DetectReply([], 1.0, "image frame could not be decoded", 7, 3), 1, 1))
        self._fresh = [f for frames in out for f in frames]
        return [join_frames(f) for f in out]

    def mutate(self, data: bytes, rng: np.random.Generator) -> bytes:
        """Structure-aware: a JSON value / key / list element of the header, the image (bytes, size,
        encoding) or an array frame of one input, or the frame list itself."""
        frames = split_frames(data)
        if not frames or rng.random() < 0.1:
            frames.insert(
                int(rng.integers(len(frames) + 1)), self._fresh[int(rng.integers(len(self._fresh)))]
            )
            return join_frames(frames)
        r = rng.random()
        i = int(rng.integers(len(frames)))
        if r < 0.05:
            del frames[i]
        elif r < 0.1:
            frames.insert(i, frames[i])
        elif r < 0.6 or len(frames) == 1:  # the JSON header
            doc = loads_or_none(frames[0])
            if doc is not None:
                frames[0] = dumps(mutate_json(doc, rng, _EXTRA_KEYS)) or frames[0]
        elif i == 1 or r < 0.75:  # the image
            frames[1] = self._mutate_image(frames[1], rng)
        else:  # an array frame: cut, grown, or bytes changed
            b = bytearray(frames[i])
            if b and rng.random() < 0.6:
                for _ in range(int(rng.integers(1, 4))):
                    b[int(rng.integers(len(b)))] = int(rng.choice([0, 1, 0x7F, 0x80, 0xFF]))
            elif b and rng.random() < 0.5:
                del b[int(rng.integers(len(b))) :]
            else:
                b += bytes(int(rng.integers(1, 9)))
            frames[i] = bytes(b)
        return join_frames(frames)

    @staticmethod
    def _mutate_image(img: bytes, rng: np.random.Generator) -> bytes:
        r = rng.random()
        if r < 0.5 and img:
            b = bytearray(img)
            for _ in range(int(rng.integers(1, 4))):
                b[int(rng.integers(len(b)))] = int(rng.integers(256))
            return bytes(b)
        if r < 0.7 and img:
            return img[: int(rng.integers(len(img)))]
        h, w = int(rng.integers(1, 12)), int(rng.integers(1, 12))
        ext = ".png" if rng.random() < 0.5 else ".jpg"
        ok, buf = cv2.imencode(ext, rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
        return buf.tobytes() if ok else img

    # ---------------------------------------------------------------- the target
    def run(self, data: bytes) -> None:
        """The input's frames as a request to a fresh server and as a reply to a fresh client; raise on a crash."""
        frames = split_frames(data)
        seed = zlib.crc32(data)
        self._server(frames, seed)
        self._client(frames, seed)

    def _server(self, frames: list[bytes], seed: int) -> None:
        backend = _Recording(self._backend(seed))
        server = DetectorServer(backend, "inproc://fuzz-detector", context=self.ctx)
        reply = server.handle(frames)
        if backend.raised is not None:  # a backend bug, answered "backend failure" by the server
            raise backend.raised
        if not (isinstance(reply, list) and len(reply) == 1 and isinstance(reply[0], bytes)):
            raise InvariantError(f"server replied with {type(reply).__name__} of {len(reply)} frames")
        if server.stats.requests != 1:
            raise InvariantError(f"server counted {server.stats.requests} requests for one")
        try:
            rep = decode_reply(reply)
        except ProtocolError as err:
            raise InvariantError(f"the server's reply does not decode: {err}") from None
        try:
            req = decode_request(frames)
        except ProtocolError:
            req = None
        if rep.error is not None and rep.error.startswith("backend failure"):
            raise InvariantError(f"the server reported a backend failure: {rep.error}")
        if req is None or rep.error is not None:
            self.stats["server_errors"] += 1
            if req is None and rep.error is None:
                raise InvariantError("an undecodable request got a reply without an error")
            return
        self.stats["server_answered"] += 1
        self.stats["server_detections"] += len(rep.detections)
        if (rep.req_id, rep.frame_id) != (req.req_id, req.frame_id):
            raise InvariantError(
                f"reply ids {(rep.req_id, rep.frame_id)} for request {(req.req_id, req.frame_id)}"
            )
        for d in rep.detections:
            if d.mask.shape != req.rgb.shape[:2]:
                raise InvariantError(f"mask {d.mask.shape} for an image of {req.rgb.shape[:2]}")

    def _client(self, frames: list[bytes], seed: int) -> None:
        client = DetectorClient("inproc://fuzz-detector", 1, 0, context=self.ctx)
        head = loads_or_none(frames[0]) if frames else None
        req_id = head.get("req_id") if isinstance(head, dict) else None
        client._req_id = (
            req_id if isinstance(req_id, int) and seed % 8 else seed % 1000
        )  # waiting for this id
        before = (client.stats.replies, client.stats.bad_replies, client.stats.errors)
        dets = client._handle(frames, time.perf_counter())
        after = (client.stats.replies, client.stats.bad_replies, client.stats.errors)
        if sum(after) - sum(before) != 1:
            raise InvariantError(f"client counted one reply as {after} (was {before})")
        if dets is None:
            self.stats["client_dropped"] += 1
            return
        self.stats["client_used"] += 1
        for d in dets:
            if not (isinstance(d.score, float) and math.isfinite(d.score) and 0.0 <= d.score <= 1.0):
                raise InvariantError(f"detection score {d.score!r} outside [0, 1]")
            if not (isinstance(d.mask, np.ndarray) and d.mask.dtype == bool and d.mask.ndim == 2):
                raise InvariantError("detection mask is not a boolean image")


def make_target() -> Target:
    """The detector protocol target."""
    t = DetectorTarget()
    return Target("detector_protocol", t.run, t.seeds, t.mutate, max_len=16384, stats=t.stats, close=t.close)

"""Caches a hostile peer can feed stay bounded: pymavlink's PARAM_VALUE store on the companion's
MAVLink connection, the SITL detector's per-prompt scores and the text matcher's embeddings.

Each test feeds 10^5 distinct names and checks the container sizes and, with tracemalloc over the
last 10^4 names, that the memory held after the last 5 000 is what it was before them, within a
small slack (flat: an unbounded cache would hold 5 000 more entries, 0.4 MB and more). Nothing here
is timed.
"""

from __future__ import annotations

import gc
import tracemalloc
import zlib
from collections.abc import Callable

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.core.lru import LruDict
from companion.link.mavlink import bound_param_store
from companion.mission_config import LinkConfig
from tests.conftest import free_port

N = 100_000
SLACK_BYTES = 64 * 1024  # allocator noise; 5 000 more kept names are 0.4 MB (pymavlink) to 30 MB


def _held_after(feed: Callable[[int, int], None]) -> tuple[int, int]:
    """Feed names [0, 10^5): traced bytes held (allocated since name 90 000) after name 95 000 and
    after the last."""
    feed(0, N - 10_000)
    tracemalloc.start()
    try:
        feed(N - 10_000, N - 5_000)
        gc.collect()
        first, _ = tracemalloc.get_traced_memory()
        feed(N - 5_000, N)
        gc.collect()
        last, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return first, last


def test_lru_dict_keeps_the_most_recently_used() -> None:
    """Reads and writes make a key recent; inserting past the bound drops the least recent."""
    d: LruDict[str, int] = LruDict(2)
    d["a"], d["b"] = 1, 2
    assert d["a"] == 1  # a is now the most recent
    d["c"] = 3
    assert list(d) == ["a", "c"] and d.evicted == 1 and d.get("b") is None
    with pytest.raises(ValueError):
        LruDict(0)


def _param_frames(start: int, stop: int, sysid: int, compid: int = 1) -> list[bytes]:
    sender = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return [
        sender.param_value_encode(f"P{k:014d}".encode(), float(k), 9, 65535, k % 65535).pack(sender)
        for k in range(start, stop)
    ]


def test_pymavlink_param_store_is_bounded_under_distinct_names() -> None:
    """10^5 PARAM_VALUEs with distinct names from one sender, parsed and posted by a real pymavlink
    connection as its reader does: the sender's store holds the configured most recent names (the
    last one readable through pymavlink's own ``params``), and memory stays flat."""
    cfg = LinkConfig()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{free_port()}", dialect="ardupilotmega")
    try:
        bound_param_store(conn, cfg.param_store_max, cfg.param_senders_max)

        frames = _param_frames(0, N, sysid=1)

        def feed(start: int, stop: int) -> None:
            for frame in frames[start:stop]:
                for msg in conn.mav.parse_buffer(frame) or []:
                    conn.post_message(msg)

        first, last = _held_after(feed)
        store = conn.param_state[(1, 1)].params
        assert len(store) == cfg.param_store_max and store.evicted == N - cfg.param_store_max
        conn.target_system, conn.target_component = 1, 1
        assert conn.params[f"P{N - 1:014d}"] == pytest.approx(N - 1)
        assert last - first < SLACK_BYTES, f"held {first} B after 10^4 names, {last} B after 10^5"
    finally:
        conn.close()


def test_pymavlink_param_store_keeps_a_bounded_number_of_senders() -> None:
    """PARAM_VALUEs from 250 system ids: at most param_senders_max senders' stores (plus
    pymavlink's current target's) are kept, the newest."""
    cfg = LinkConfig(param_senders_max=4)
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{free_port()}", dialect="ardupilotmega")
    try:
        bound_param_store(conn, cfg.param_store_max, cfg.param_senders_max)
        for sysid in range(1, 251):
            for frame in _param_frames(0, 3, sysid=sysid):
                for msg in conn.mav.parse_buffer(frame) or []:
                    conn.post_message(msg)
        senders = set(conn.param_state)
        assert len(senders) <= cfg.param_senders_max + 1
        assert conn.param_sysid in senders and (250, 1) in senders
    finally:
        conn.close()


def test_sitl_detector_prompt_cache_is_bounded_under_distinct_prompts() -> None:
    """10^5 distinct prompts to the SITL detector backend keep at most prompt_cache_size prompts'
    scores, and memory stays flat (the text matcher here is a lexical stand-in: its own cache is
    tested below)."""
    from benchmarks.fuzzing.target_detector import LexicalMatcher
    from sitl.config import DetectorNoiseConfig
    from sitl.detector.backend import SitlDetectorBackend
    from sitl.scene.generate import default_house

    noise = DetectorNoiseConfig()
    backend = SitlDetectorBackend(default_house(), noise, np.random.default_rng(0), _NoCacheMatcher())

    def feed(start: int, stop: int) -> None:
        for k in range(start, stop):
            backend._scores_for(f"thing {k}")

    first, last = _held_after(feed)
    assert len(backend._prompt_cache) == noise.prompt_cache_size
    assert last - first < SLACK_BYTES, f"held {first} B after 10^4 prompts, {last} B after 10^5"
    assert LexicalMatcher  # the fuzz target's matcher is the same kind of stand-in


class _NoCacheMatcher:
    """Similarity 0.5 for everything, keeping nothing (so only the backend's cache is measured)."""

    def similarity(self, prompt: str, descriptions: list[str]) -> np.ndarray:
        return np.full(len(descriptions), 0.5, dtype=np.float32)


class _FakeModel:
    """A sentence-transformers stand-in: a fixed 4-d unit vector per text, from its CRC32 bytes."""

    def encode(self, texts: list[str], **_: object) -> np.ndarray:
        crc = np.array([zlib.crc32(t.encode()) for t in texts], dtype="<u4")
        out = crc.view(np.uint8).reshape(-1, 4).astype(np.float32) + 1.0
        return out / np.linalg.norm(out, axis=1, keepdims=True)


def test_text_matcher_embedding_cache_is_bounded_under_distinct_prompts() -> None:
    """10^5 distinct prompts against the same descriptions keep at most text_cache_size embeddings,
    memory stays flat, and a cached text still gives the same similarity."""
    from sitl.config import DetectorNoiseConfig
    from sitl.detector.textmatch import TextMatcher

    size = DetectorNoiseConfig().text_cache_size
    matcher = TextMatcher.__new__(TextMatcher)  # the real class without loading the real model
    matcher._model = _FakeModel()
    matcher._cache = LruDict(size)
    descs = ["red wooden chair", "grey fabric sofa"]
    before = matcher.similarity("chair", descs)

    def feed(start: int, stop: int) -> None:
        for k in range(start, stop):
            matcher.similarity(f"prompt {k}", descs)

    first, last = _held_after(feed)
    assert len(matcher._cache) == size
    assert "red wooden chair" in matcher._cache  # used on every call: never the least recent
    np.testing.assert_allclose(matcher.similarity("chair", descs), before)
    assert last - first < SLACK_BYTES, f"held {first} B after 10^4 prompts, {last} B after 10^5"

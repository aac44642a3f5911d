"""Swarm wire codec: round trips, index coding, quantisation, map-delta sync, rejection of bad bytes."""

from __future__ import annotations

import json
import struct
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.bench_sync import SyntheticExplorer
from companion.config import CompanionConfig
from companion.core.grid import GridGeometry
from companion.link import cellcode
from companion.link.codec import (
    FORMAT_VERSION,
    HEADER,
    MAGIC,
    Claim,
    CodecError,
    FullMap,
    GcsCommand,
    GoalFound,
    Heartbeat,
    LabelTable,
    MapDelta,
    MapDeltaEncoder,
    MapRequest,
    PeerValueLayers,
    VersionError,
    decode,
    encode,
    fuse_map,
    geometry_checksum,
)

CFG = CompanionConfig()
SMALL = [
    Heartbeat(sender=2, seq=9, epoch=77, geom_crc=5, x_m=1.5, y_m=-2.0, z_m=2.0, yaw_rad=0.3, phase="room",
              mode="GUIDED", battery_frac=0.8, claim_frontier_id=4, claim_x_m=3.0, claim_y_m=1.0),
    Heartbeat(sender=1, seq=1, x_m=0.0, y_m=0.0, z_m=0.0, yaw_rad=0.0),
    Claim(sender=3, seq=2, frontier_id=11, x_m=1.0, y_m=2.0, score=0.7, valid_for_s=5.0),
    Claim(sender=3, seq=3, frontier_id=11, x_m=1.0, y_m=2.0, score=0.7, valid_for_s=5.0, released=True),
    GoalFound(sender=1, seq=4, x_m=-3.0, y_m=4.0, label="red chair", confidence=0.9),
    GoalFound(sender=2, seq=6, x_m=1.0, y_m=2.0, label="sink", confidence=0.4, from_memory=True),
    MapRequest(sender=2, seq=5, target=1),
    GcsCommand(sender=0, seq=1, command="set_prompt", prompt="fridge"),
    GcsCommand(sender=0, seq=2, command="abort"),
    LabelTable(sender=1, seq=6, labels={"chair": 0, "fridge": 1}),
]  # fmt: skip


def _frame(mtype: int, meta: object, body: bytes = b"", version: int = FORMAT_VERSION) -> bytes:
    text = json.dumps(meta).encode()
    return HEADER.pack(MAGIC, version, mtype, 1, 0, 0, 1, len(text)) + text + body


@pytest.mark.parametrize("msg", SMALL, ids=lambda m: type(m).__name__)
def test_small_messages_round_trip(msg: object) -> None:
    """Every non-map message decodes to an equal message, header fields included."""
    assert decode(encode(msg)) == msg  # type: ignore[arg-type]


def test_map_delta_round_trip_is_identity_on_quantised_values() -> None:
    """decode(encode(delta)) gives back the same indices, values and quantised layers."""
    rng = np.random.default_rng(1)
    idx = np.unique(rng.integers(0, 18 * 480 * 480, 5000))
    vidx = np.unique(rng.integers(0, 480 * 480, 3000))
    msg = MapDelta(sender=2, seq=3, width_cells=480, n_channels=18, snapshot=4, map_index=idx, labels={"chair": 0, "red sofa": 3},
                   map_value=rng.integers(0, 256, idx.size, dtype=np.uint8), value_index=vidx,
                   mean_q=rng.integers(0, 256, vidx.size, dtype=np.uint8),
                   var_q=rng.integers(0, 256, vidx.size, dtype=np.uint8))  # fmt: skip
    out = decode(encode(msg))
    assert type(out) is MapDelta and out.snapshot == 4 and out.sender == 2
    assert out.labels == {"chair": 0, "red sofa": 3}
    for name in ("map_index", "map_value", "value_index", "mean_q", "var_q"):
        assert np.array_equal(getattr(out, name), getattr(msg, name)), name


@settings(max_examples=60, deadline=None)
@given(st.sets(st.integers(0, 2**31), max_size=300))
def test_index_coding_round_trips(values: set[int]) -> None:
    """Any sorted index set survives encode_indices/decode_indices in the codec it picks."""
    idx = np.array(sorted(values), dtype=np.int64)
    codec, data = cellcode.encode_indices(idx)
    assert np.array_equal(cellcode.decode_indices(codec, data, idx.size, 2**31 + 1), idx)


def test_index_coding_picks_smallest_layout() -> None:
    """Dense runs go to varints (1 byte a gap), gaps in 16k..64k to uint16, huge gaps to uint32."""
    assert cellcode.encode_indices(np.arange(100))[0] == "var"
    assert cellcode.encode_indices(np.arange(100) * 20000)[0] == "u16"
    assert cellcode.encode_indices(np.arange(100) * (1 << 30))[0] == "u32"
    with pytest.raises(cellcode.CellCodeError):
        cellcode.encode_indices(np.array([3, 3]))


def test_quantisation_codes_are_fixed_points_and_errors_bounded() -> None:
    """Every uint8 code re-quantises to itself; mean error <= 1/510, var relative error <= 2.8 %."""
    q = np.arange(256, dtype=np.uint8)
    assert np.array_equal(cellcode.quantise_mean(cellcode.dequantise_mean(q)), q)
    assert np.array_equal(cellcode.quantise_var(cellcode.dequantise_var(q)), q)
    m = np.linspace(0, 1, 1001, dtype=np.float32)
    assert np.abs(cellcode.dequantise_mean(cellcode.quantise_mean(m)) - m).max() <= 1 / 510 + 1e-6
    v = np.geomspace(1e-6, 1.0, 1001).astype(np.float32)
    rel = np.abs(cellcode.dequantise_var(cellcode.quantise_var(v)) / v - 1)
    assert rel.max() <= 0.028


def _sender(ticks: int, seed: int = 5) -> tuple[SyntheticExplorer, MapDeltaEncoder]:
    ex = SyntheticExplorer(seed, CFG)
    enc = MapDeltaEncoder(CFG.map.n_channels, CFG.map.width_cells, CFG.value_map.mu0, CFG.value_map.var0)
    return ex, enc


def _receiver() -> tuple[np.ndarray, PeerValueLayers]:
    w = CFG.map.width_cells
    return np.zeros((CFG.map.n_channels, w, w), np.uint8), PeerValueLayers(
        w, CFG.value_map.mu0, CFG.value_map.var0
    )


def _assert_same(ex: SyntheticExplorer, rmap: np.ndarray, layers: PeerValueLayers, peer: int) -> None:
    assert np.array_equal(rmap, ex.map_data)
    mean, var = layers.layer(peer)
    assert np.array_equal(cellcode.quantise_mean(mean), cellcode.quantise_mean(ex.mean))
    assert np.array_equal(cellcode.quantise_var(var), cellcode.quantise_var(ex.var))


def test_receiver_reproduces_sender_after_deltas_and_after_full_map_on_join() -> None:
    """Deltas every 25 ticks rebuild the sender's map exactly; a late joiner gets there via FullMap + deltas."""
    ex, enc = _sender(0)
    early_map, early_layers = _receiver()
    late_map, late_layers = _receiver()
    for t in range(1, 151):
        ex.step()
        if t % 25 == 0:
            msg = decode(encode(replace(enc.encode_delta(ex.map_data, ex.mean, ex.var), sender=2)))
            fuse_map(msg, early_map)
            early_layers.apply(msg)
            if t == 75:  # joins now: gets a full map instead of the past deltas
                full = decode(encode(replace(enc.full_map(ex.map_data, ex.mean, ex.var), sender=2)))
                assert isinstance(full, FullMap)
                fuse_map(full, late_map)
                late_layers.apply(full)
            elif t > 75:
                fuse_map(msg, late_map)
                late_layers.apply(msg)
    _assert_same(ex, early_map, early_layers, 2)
    _assert_same(ex, late_map, late_layers, 2)
    assert np.count_nonzero(ex.map_data[1]) > 1000  # the map really grew


def test_unchanged_map_gives_empty_delta() -> None:
    """A second delta without changes carries no cells (and decodes)."""
    ex, enc = _sender(0)
    for _ in range(10):
        ex.step()
    enc.encode_delta(ex.map_data, ex.mean, ex.var)
    again = decode(encode(enc.encode_delta(ex.map_data, ex.mean, ex.var)))
    assert isinstance(again, MapDelta) and again.map_index.size == 0 and again.value_index.size == 0


def test_geometry_checksum_distinguishes_maps() -> None:
    """Another origin, size, resolution or channel count changes the checksum."""
    g = GridGeometry(480, 0.05, 0.0, 0.0)
    base = geometry_checksum(g, 18)
    others = [
        GridGeometry(480, 0.05, 0.5, 0.0),
        GridGeometry(400, 0.05, 0.0, 0.0),
        GridGeometry(480, 0.1, 0.0, 0.0),
    ]
    assert all(geometry_checksum(o, 18) != base for o in others)
    assert geometry_checksum(g, 17) != base and base == geometry_checksum(GridGeometry(480, 0.05), 18)


@pytest.mark.parametrize(
    ("frame", "needle"),
    [
        (b"", "shorter than the header"),
        (b"XX" + bytes(40), "bad magic"),
        (_frame(99, {}), "unknown message type"),
        (_frame(1, [1, 2]), "not an object"),
        (_frame(1, {"x_m": 1, "y_m": 2, "z_m": 3}), "missing field 'yaw_rad'"),
        (_frame(1, {"x_m": "a", "y_m": 2, "z_m": 3, "yaw_rad": 0}), "'x_m' is not a finite number"),
        (_frame(1, {"x_m": 1, "y_m": 2, "z_m": 3, "yaw_rad": 0, "evil": 1}), "unknown field 'evil'"),
        (_frame(2, {"frontier_id": True, "x_m": 1, "y_m": 1, "score": 1, "valid_for_s": 1}), "not an integer"),
        (_frame(7, {"command": "selfdestruct"}), "unknown ground-station command"),
        (_frame(8, {"labels": {"a": "b"}}), "str -> int table"),
        (_frame(6, {"target": 1}, b"junk"), "trailing bytes"),
        (_frame(1, {"x_m": 10**400, "y_m": 2, "z_m": 3, "yaw_rad": 0}), "'x_m' is not a finite number"),
        (HEADER.pack(MAGIC, FORMAT_VERSION, 1, 1, 0, 0, 1, 200000) + b"[" * 100000 + b"]" * 100000, "not valid"),
        (_frame(4, {"w": 480}), "bad or missing header fields"),
        (_frame(4, {"w": float("inf"), "c": 1, "n": 0, "nv": 0, "ib": 0, "vb": 0, "snap": 0, "ic": "var",
                    "vc": "var"}), "bad or missing header fields"),
        (_frame(4, {"w": 480, "c": 18, "n": 1, "nv": 0, "ib": 1, "vb": 0, "snap": 0, "ic": "var", "vc": "var"},
                b"notzstd"), "bad zstd body"),
    ],
)  # fmt: skip
def test_bad_frames_raise_one_line_codec_error(frame: bytes, needle: str) -> None:
    """Malformed frames raise CodecError with a one-line message naming the problem."""
    with pytest.raises(CodecError) as info:
        decode(frame)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_wrong_version_is_a_version_error() -> None:
    """A frame of another format version raises VersionError (counted separately by the bus)."""
    good = encode(SMALL[1])
    with pytest.raises(VersionError):
        decode(good[:2] + bytes([FORMAT_VERSION + 1]) + good[3:])


def test_unencodable_values_raise_codec_error() -> None:
    """NaN positions and out-of-range header ints are refused at encode time."""
    with pytest.raises(CodecError):
        encode(Heartbeat(x_m=float("nan"), y_m=0.0, z_m=0.0, yaw_rad=0.0))
    with pytest.raises(CodecError):
        encode(Heartbeat(sender=70000, x_m=0.0, y_m=0.0, z_m=0.0, yaw_rad=0.0))


def test_map_body_index_out_of_range_is_rejected() -> None:
    """A delta whose indices point outside C*W*W is rejected, not applied."""
    msg = MapDelta(width_cells=4, n_channels=2, snapshot=1, map_index=np.array([31], np.int64),
                   map_value=np.array([9], np.uint8))  # fmt: skip
    wire = bytearray(encode(msg))
    text_len = struct.unpack_from("<I", wire, HEADER.size - 4)[0]
    meta = json.loads(wire[HEADER.size : HEADER.size + text_len])
    meta["w"] = 3  # now index 31 >= 2*3*3
    forged = _frame(4, meta, bytes(wire[HEADER.size + text_len :]))
    with pytest.raises(CodecError, match="out of range"):
        decode(forged)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.integers(0, 400), st.integers(0, 255))
def test_fuzzed_frames_only_raise_codec_error(noise: bytes, pos: int, byte: int) -> None:
    """Random bytes and single-byte corruptions of valid frames never raise anything but CodecError."""
    for frame in (noise, *SMALL[:3]):
        data = bytearray(frame if isinstance(frame, bytes) else encode(frame))
        if data and not isinstance(frame, bytes):
            data[pos % len(data)] = byte
        try:
            decode(bytes(data))
        except CodecError:
            pass


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=4), kids, max_size=3),
    max_leaves=8,
)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, len(SMALL) + 1), st.text(max_size=10), _JSON)
def test_fuzzed_json_fields_only_raise_codec_error(which: int, key: str, value: object) -> None:
    """Any JSON value in any (or an extra) field of any message type decodes or raises CodecError only."""
    if which < len(SMALL):
        frame = encode(SMALL[which])
        mtype = frame[3]
        meta = json.loads(frame[HEADER.size :].decode())
    else:  # a map message header
        msg = decode(encode(MapDelta(width_cells=4, n_channels=2, snapshot=1)))
        assert isinstance(msg, MapDelta)
        mtype = 4
        meta = {"w": 4, "c": 2, "n": 0, "nv": 0, "ib": 0, "vb": 0, "snap": 0, "ic": "var", "vc": "var"}
    target = key if not meta or key.startswith("x") else list(meta)[len(key) % len(meta)]
    meta[target] = value
    try:
        text = json.dumps(meta)
    except ValueError:
        return
    try:
        decode(_frame(mtype, json.loads(text)))
    except CodecError:
        pass


def test_semantic_map_fuses_a_decoded_delta_with_label_remap() -> None:
    """SemanticMap.fuse of a decoded delta (with the sender's label table) puts each label in the receiver's slot."""
    from companion.core.grid import geometry_from_map_config
    from companion.core.semantic_map import SemanticMap

    geom = geometry_from_map_config(CFG.map.width_cells, CFG.map.cell_m, (0.0, 0.0))
    sender, receiver = SemanticMap(CFG.map, geom), SemanticMap(CFG.map, geom)
    sender.set_goal("chair")
    receiver.set_goal("chair")
    sofa_tx, lamp_rx = sender.slot_for("sofa"), receiver.slot_for("lamp")
    sofa_rx = receiver.slot_for("sofa")
    assert sofa_tx == lamp_rx != sofa_rx  # the same label sits in different slots
    rng = np.random.default_rng(4)
    rc = rng.integers(0, CFG.map.width_cells, (500, 2))
    for ch, value in ((0, 255), (1, 255), (2, 200), (2 + sofa_tx, 150)):
        sender.integrate_cells(ch, rc[ch * 100 : ch * 100 + 120], value)
    enc = MapDeltaEncoder(CFG.map.n_channels, CFG.map.width_cells, CFG.value_map.mu0, CFG.value_map.var0)
    w = CFG.map.width_cells
    prior = np.full((w, w), 0.5, np.float32)
    msg = decode(encode(enc.encode_delta(sender.data, prior, prior, labels=sender.labels)))
    assert isinstance(msg, MapDelta) and msg.labels == sender.labels
    receiver.fuse((msg.map_index, msg.map_value), peer_labels=msg.labels)
    assert np.array_equal(receiver.data[:3], sender.data[:3])  # obstacle, explored, goal slot
    assert np.array_equal(receiver.data[2 + sofa_rx], sender.data[2 + sofa_tx])
    assert not receiver.data[2 + lamp_rx].any()

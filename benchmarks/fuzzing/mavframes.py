"""MAVLink frame surgery for the structure-aware mutators: find frames, mutate fields, fix CRCs.

Wire layout (MAVLink 2): ``0xFD len incompat compat seq sysid compid msgid[3] payload[len]
crc[2] (signature[13] if incompat & 1)``; MAVLink 1: ``0xFE len seq sysid compid msgid
payload[len] crc[2]``. The CRC is X.25 (CRC-16/MCRF4XX) over everything after the magic byte up
to the payload's end, then the message's ``crc_extra`` byte. A frame mutated here gets a correct
CRC again (so the mutation reaches the message handler) unless the mutation is a raw byte flip.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "MAGIC_V1",
    "MAGIC_V2",
    "FieldSlot",
    "crc_ok",
    "field_slots",
    "fix_crc",
    "frame_spans",
    "mutate_frames",
    "random_message",
    "x25",
]

M = mavlink
MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
_V2_HEADER = 10
_V1_HEADER = 6
_SIGNATURE = 13
_FMT_TOKEN = re.compile(r"(\d*)([a-zA-Z?])")

_INT_RANGES = {
    "b": (-(2**7), 2**7 - 1), "B": (0, 2**8 - 1), "h": (-(2**15), 2**15 - 1), "H": (0, 2**16 - 1),
    "i": (-(2**31), 2**31 - 1), "I": (0, 2**32 - 1), "q": (-(2**63), 2**63 - 1), "Q": (0, 2**64 - 1),
}  # fmt: skip
_FLOATS = (0.0, -0.0, 1.0, -1.0, 0.5, np.nan, np.inf, -np.inf, 3.4e38, -3.4e38, 1e-45, 1e30, 21196.0, 100.0)


def x25(data: bytes | bytearray, crc: int = 0xFFFF) -> int:
    """X.25 CRC-16 of ``data`` continuing from ``crc`` (MAVLink's checksum)."""
    for b in data:
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def _crc_extra(msgid: int) -> int | None:
    cls = M.mavlink_map.get(msgid)
    return None if cls is None else int(cls.crc_extra)


def _header_len(magic: int) -> int:
    return _V2_HEADER if magic == MAGIC_V2 else _V1_HEADER


def _msgid(frame: bytes | bytearray) -> int:
    if frame[0] == MAGIC_V2:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5]


def frame_crc(frame: bytes | bytearray) -> int | None:
    """The CRC a frame should carry (None for an unknown message id)."""
    extra = _crc_extra(_msgid(frame))
    if extra is None:
        return None
    end = _header_len(frame[0]) + frame[1]
    return x25(bytes([extra]), x25(frame[1:end]))


def crc_ok(frame: bytes | bytearray) -> bool:
    """True when the frame's CRC matches its header and payload (independent of pymavlink)."""
    end = _header_len(frame[0]) + frame[1]
    if len(frame) < end + 2:
        return False
    want = frame_crc(frame)
    return want is not None and frame[end] | frame[end + 1] << 8 == want


def fix_crc(frame: bytearray) -> None:
    """Rewrite the frame's CRC in place (frames of unknown message ids are left alone)."""
    want = frame_crc(frame)
    if want is None:
        return
    end = _header_len(frame[0]) + frame[1]
    frame[end : end + 2] = struct.pack("<H", want)


def frame_spans(data: bytes | bytearray) -> list[tuple[int, int]]:
    """(start, end) of every complete-looking frame: a magic byte and enough bytes for its length."""
    spans: list[tuple[int, int]] = []
    i, n = 0, len(data)
    while i < n - 1:
        magic = data[i]
        if magic not in (MAGIC_V1, MAGIC_V2):
            i += 1
            continue
        end = i + _header_len(magic) + data[i + 1] + 2
        if magic == MAGIC_V2 and i + 2 < n and data[i + 2] & 0x01:
            end += _SIGNATURE
        if end > n:
            i += 1
            continue
        spans.append((i, end))
        i = end
    return spans


@dataclass(frozen=True, slots=True)
class FieldSlot:
    """One wire field of a message: name, struct code, element count and byte offset in the payload."""

    name: str
    code: str
    count: int
    offset: int

    @property
    def size(self) -> int:
        """Bytes on the wire."""
        return struct.calcsize("<" + (f"{self.count}s" if self.code == "s" else self.code * self.count))


_SLOTS: dict[int, tuple[list[FieldSlot], int]] = {}


def field_slots(msgid: int) -> tuple[list[FieldSlot], int]:
    """Wire fields of message ``msgid`` and its full payload length ([] and 0 if unknown)."""
    cached = _SLOTS.get(msgid)
    if cached is not None:
        return cached
    cls = M.mavlink_map.get(msgid)
    if cls is None:
        return [], 0
    slots: list[FieldSlot] = []
    offset = 0
    tokens = _FMT_TOKEN.findall(cls.unpacker.format.lstrip("<"))
    for name, (count, code) in zip(cls.ordered_fieldnames, tokens, strict=True):
        slot = FieldSlot(name, code, int(count or 1), offset)
        slots.append(slot)
        offset += slot.size
    _SLOTS[msgid] = (slots, offset)
    return slots, offset


def _interesting(code: str, rng: np.random.Generator, name: str, own_sysid: int) -> bytes:
    if code in "fd":
        v = (
            float(_FLOATS[int(rng.integers(len(_FLOATS)))])
            if rng.random() < 0.7
            else float(rng.normal(0, 1e3))
        )
        return struct.pack("<" + code, v)
    lo, hi = _INT_RANGES.get(code, (0, 255))
    if name in ("target_system", "target_component") and rng.random() < 0.7:
        v = int(rng.choice([0, 1, own_sysid, 2, 255, 154, 190]))
    elif rng.random() < 0.5:
        v = int(rng.choice([lo, hi, 0, 1, -1 if lo < 0 else 2, hi // 2 + 1]))
    else:
        v = int(rng.integers(max(lo, -(2**62)), min(hi, 2**62), endpoint=True))
    return struct.pack("<" + code, min(max(v, lo), hi))


def _full_payload(frame: bytearray) -> tuple[int, bytearray]:
    """(header length, payload zero-extended to the message's full length)."""
    h = _header_len(frame[0])
    payload = bytearray(frame[h : h + frame[1]])
    _, full = field_slots(_msgid(frame))
    if len(payload) < full:
        payload += bytes(full - len(payload))
    return h, payload


def _rebuild(frame: bytearray, header_len: int, payload: bytes, trim: bool) -> bytearray:
    """The frame with a new payload (MAVLink 2 trailing zeros trimmed when ``trim``), CRC fixed."""
    signed = frame[0] == MAGIC_V2 and frame[2] & 0x01
    sig = frame[-_SIGNATURE:] if signed and len(frame) >= header_len + frame[1] + 2 + _SIGNATURE else b""
    if trim and frame[0] == MAGIC_V2:
        payload = payload.rstrip(b"\x00") or payload[:1]
    payload = bytes(payload[:255])
    out = bytearray(frame[:header_len]) + payload + b"\x00\x00" + sig
    out[1] = len(payload)
    fix_crc(out)
    return out


def _mutate_one(
    frame: bytearray, rng: np.random.Generator, msg_ids: Sequence[int], own_sysid: int
) -> bytearray:
    """One structure-aware mutation of one frame; the CRC is valid afterwards."""
    h, payload = _full_payload(frame)
    slots, _ = field_slots(_msgid(frame))
    op = int(rng.integers(9))
    if op <= 2 and slots:  # one field (or one array element) to an interesting value
        slot = slots[int(rng.integers(len(slots)))]
        if slot.code == "s":
            text = rng.choice([b"", b"\xff\xfe", b"A" * slot.count, b"RTL_ALT", b"PILOT_TKOFF_ALT", b"\x00x"])
            payload[slot.offset : slot.offset + slot.count] = bytes(text)[: slot.count].ljust(
                slot.count, b"\x00"
            )
        else:
            k = int(rng.integers(slot.count))
            width = struct.calcsize("<" + slot.code)
            at = slot.offset + k * width
            payload[at : at + width] = _interesting(slot.code, rng, slot.name, own_sysid)
        return _rebuild(frame, h, payload, trim=True)
    if op == 3:  # random payload bytes
        for _ in range(int(rng.integers(1, 5))):
            if payload:
                payload[int(rng.integers(len(payload)))] = int(rng.integers(256))
        return _rebuild(frame, h, payload, trim=True)
    if op == 4:  # another message id, same payload (re-interpreted)
        mid = int(rng.choice(msg_ids))
        if frame[0] == MAGIC_V1 and mid > 255:
            return frame
        out = bytearray(frame)
        if out[0] == MAGIC_V2:
            out[7:10] = mid.to_bytes(3, "little")
        else:
            out[5] = mid
        _, full = field_slots(mid)
        p = bytes(payload[:full]).ljust(full, b"\x00")
        return _rebuild(out, h, p, trim=True)
    if op == 5:  # shorter or longer payload than the message's
        cut = int(rng.integers(0, len(payload) + 8))
        p = bytes(payload[:cut]) + rng.integers(0, 256, max(0, cut - len(payload)), dtype=np.uint8).tobytes()
        return _rebuild(frame, h, p, trim=False)
    if op == 6:  # source system / component
        out = bytearray(frame)
        sys_at, comp_at = (5, 6) if out[0] == MAGIC_V2 else (3, 4)
        out[sys_at] = int(rng.choice([1, 255, own_sysid, 2, 0]))
        out[comp_at] = int(rng.choice([1, 190, 191, 0, 154, 250]))
        fix_crc(out)
        return out
    if op == 7 and frame[0] == MAGIC_V2:  # flags: unknown incompat / compat bits, or signed
        out = bytearray(frame)
        bit = int(rng.integers(8))
        if rng.random() < 0.5:
            out[2] ^= 1 << bit
            if out[2] & 0x01 and len(out) == h + out[1] + 2:
                out += rng.integers(0, 256, _SIGNATURE, dtype=np.uint8).tobytes()
        else:
            out[3] ^= 1 << bit
        fix_crc(out)
        return out
    # op 8 (or 7 on v1): the other protocol version
    mid = _msgid(frame)
    if frame[0] == MAGIC_V2 and mid <= 255:
        out = bytearray([MAGIC_V1, 0, frame[4], frame[5], frame[6], mid])
        return _rebuild(out, _V1_HEADER, bytes(payload), trim=False)
    if frame[0] == MAGIC_V1:
        out = bytearray([MAGIC_V2, 0, 0, 0, frame[2], frame[3], frame[4], mid, 0, 0])
        return _rebuild(out, _V2_HEADER, bytes(payload), trim=True)
    return frame


def mutate_frames(
    data: bytes,
    rng: np.random.Generator,
    msg_ids: Sequence[int],
    fresh: list[bytes],
    own_sysid: int = 1,
) -> bytes:
    """Structure-aware mutation of a byte string of MAVLink frames.

    Mutates one frame's fields / ids / length / flags / version with a correct CRC (most often), or
    reorders the frames: drop, duplicate, swap, or insert one of ``fresh`` (valid frames).
    """
    spans = frame_spans(data)
    if not spans or rng.random() < 0.1:
        k = int(rng.integers(len(spans) + 1)) if spans else 0
        at = spans[k][0] if k < len(spans) else len(data)
        return data[:at] + fresh[int(rng.integers(len(fresh)))] + data[at:]
    frames = [bytearray(data[a:b]) for a, b in spans]
    r = rng.random()
    i = int(rng.integers(len(frames)))
    if r < 0.75:
        frames[i] = _mutate_one(frames[i], rng, msg_ids, own_sysid)
    elif r < 0.83:
        del frames[i]
    elif r < 0.91:
        frames.insert(i, bytearray(frames[i]))
    else:
        j = int(rng.integers(len(frames)))
        frames[i], frames[j] = frames[j], frames[i]
    # bytes between / around frames (garbage from earlier byte mutations) stay where they were
    out = bytearray(data[: spans[0][0]])
    for k, f in enumerate(frames):
        out += f
        if k < len(spans) - 1 and k + 1 < len(frames):
            out += data[spans[k][1] : spans[k + 1][0]]
    out += data[spans[-1][1] :]
    return bytes(out)


_INT_CODES = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I",
              "int32_t": "i", "uint64_t": "Q", "int64_t": "q"}  # fmt: skip


def random_message(
    rng: np.random.Generator, name: str, commands: Sequence[int], own_sysid: int
) -> mavlink.MAVLink_message:
    """A message of type ``name`` with random field values (extremes, NaN, random commands and targets)."""
    cls = getattr(M, f"MAVLink_{name.lower()}_message")
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args: list[object] = []
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        alen = lengths[fname]
        if ftype == "char":
            args.append(bytes(rng.integers(32, 127, int(rng.integers(0, (alen or 1) + 1))).tolist()))
            continue

        def one(fname: str = fname, ftype: str = ftype) -> object:
            if ftype in ("float", "double"):
                return struct.unpack("<f", _interesting("f", rng, fname, own_sysid))[0]
            if fname == "command":
                return int(rng.choice(commands))
            code = _INT_CODES[ftype]
            return struct.unpack("<" + code, _interesting(code, rng, fname, own_sysid))[0]

        args.append([one() for _ in range(alen)] if alen else one())
    return cls(*args)

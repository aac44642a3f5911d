"""Structure-aware JSON mutation: change one value, key or list element anywhere in a document.

Values are drawn from :data:`JSON_VALUES` (extreme and wrongly typed numbers, NaN / Infinity,
huge integers, odd strings, containers) or nudged (an integer +-1, negated, scaled). Documents
are re-serialised with ``allow_nan`` (Python's ``json`` writes and reads ``NaN`` / ``Infinity``).
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

__all__ = ["JSON_VALUES", "dumps", "loads_or_none", "mutate_json"]

JSON_VALUES: list[Any] = [
    0, 1, -1, 2, 255, 256, 65536, 2**31, 2**32, 2**63, 2**64 + 1, -(2**63) - 1, 10**400, 0.5, -0.0,
    1e-300, 1e308, math.inf, -math.inf, math.nan, True, False, None, "", "x", "chair", "\ud800",
    "a" * 300, [], {}, [0], [1, 2], [[[[]]]], {"chair": 0}, {"x": -1}, "row-major", "jpeg", "png",
    "uint8", "float64", "bool", "var", "u16", "start",
]  # fmt: skip


def loads_or_none(text: bytes) -> Any:
    """The parsed document, or None when ``text`` is not JSON."""
    try:
        return json.loads(text)
    except (ValueError, RecursionError):
        return None


def dumps(doc: Any) -> bytes:
    """Compact UTF-8 JSON (lone surrogates kept as escapes); b'' when the document nests too deep."""
    try:
        return json.dumps(doc, separators=(",", ":")).encode("utf-8", "surrogatepass")
    except RecursionError:
        return b""


def _containers(doc: Any, out: list[Any], depth: int = 0) -> None:
    if depth > 8:
        return
    if isinstance(doc, dict | list):
        out.append(doc)
        for v in doc.values() if isinstance(doc, dict) else doc:
            _containers(v, out, depth + 1)


def _new_value(old: Any, rng: np.random.Generator) -> Any:
    if isinstance(old, int) and not isinstance(old, bool) and rng.random() < 0.4:
        return old + int(rng.choice([-1, 1, -2 * old, 2**20, -old - 1]))
    if isinstance(old, float) and rng.random() < 0.3:
        return old * float(rng.choice([-1.0, 2.0, 1e10, 0.0]))
    return JSON_VALUES[int(rng.integers(len(JSON_VALUES)))]


def mutate_json(doc: Any, rng: np.random.Generator, extra_keys: list[str]) -> Any:
    """``doc`` with one change in one of its (nested) objects or lists; top-level scalars are replaced."""
    boxes: list[Any] = []
    _containers(doc, boxes)
    if not boxes:
        return _new_value(doc, rng)
    box = boxes[int(rng.integers(len(boxes)))]
    r = rng.random()
    if isinstance(box, dict):
        keys = list(box)
        if keys and r < 0.7:
            k = keys[int(rng.integers(len(keys)))]
            box[k] = _new_value(box[k], rng)
        elif keys and r < 0.85:
            del box[keys[int(rng.integers(len(keys)))]]
        else:
            box[str(rng.choice(extra_keys))] = JSON_VALUES[int(rng.integers(len(JSON_VALUES)))]
        return doc
    if box and r < 0.6:
        i = int(rng.integers(len(box)))
        box[i] = _new_value(box[i], rng)
    elif box and r < 0.75:
        del box[int(rng.integers(len(box)))]
    elif box and r < 0.9:
        i = int(rng.integers(len(box)))
        box.insert(i, box[i])
    else:
        box.append(JSON_VALUES[int(rng.integers(len(JSON_VALUES)))])
    return doc

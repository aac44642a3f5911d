"""Mission log of one companion: one JSON line per tick, the final map and a summary.

Files under the log directory (``drone<id>``-prefixed so N drones can share one folder):

- ``drone<id>.jsonl``: one object per tick, written and flushed to the OS every tick, so a
  SIGKILL loses at most the tick being written (the OS keeps what was flushed);
- ``drone<id>_map.npz``: the final map arrays (compressed);
- ``drone<id>_summary.json``: the outcome (goal found, steps, path length...), written atomically
  (temporary file + rename) so a reader never sees half a file.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["MissionLog", "read_jsonl", "summary_path"]

log = logging.getLogger(__name__)


def _jsonable(value: Any) -> Any:
    """JSON-ready copy: numpy scalars/arrays to Python, non-finite floats to None, dataclasses by fields."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        if value.size > 64:
            return {"shape": list(value.shape), "dtype": str(value.dtype)}
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    fields = getattr(value, "__dataclass_fields__", None)
    if fields is not None:
        return {k: _jsonable(getattr(value, k)) for k in fields}
    return str(value)


def summary_path(log_dir: str | Path, drone_id: int) -> Path:
    """Where drone ``drone_id`` writes its summary JSON."""
    return Path(log_dir) / f"drone{drone_id}_summary.json"


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """Records of a JSONL file; a torn last line (killed mid-write) is skipped."""
    out: list[dict[str, Any]] = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            log.warning("skipping a torn line in %s", path)
    return out


class MissionLog:
    """Append-only per-tick log of one drone in ``log_dir`` (created if missing)."""

    def __init__(self, log_dir: str | Path, drone_id: int) -> None:
        self.dir = Path(log_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.drone_id = int(drone_id)
        self.path = self.dir / f"drone{drone_id}.jsonl"
        self._fh: IO[str] | None = self.path.open("a", encoding="utf-8")
        self.records = 0

    def write(self, record: Mapping[str, Any]) -> None:
        """Append one tick record and flush it to the OS."""
        if self._fh is None:
            raise ValueError(f"mission log {self.path} is closed")
        self._fh.write(json.dumps(_jsonable(record), separators=(",", ":")) + "\n")
        self._fh.flush()
        self.records += 1

    def save_map(self, arrays: Mapping[str, np.ndarray]) -> Path:
        """Write the final map arrays to ``drone<id>_map.npz``; returns the path."""
        path = self.dir / f"drone{self.drone_id}_map.npz"
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, **{k: np.asarray(v) for k, v in arrays.items()})
        os.replace(tmp, path)
        return path

    def write_summary(self, summary: Mapping[str, Any]) -> Path:
        """Write the outcome JSON atomically; returns the path."""
        path = summary_path(self.dir, self.drone_id)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(_jsonable(summary), indent=2, sort_keys=True) + "\n", encoding="utf-8")
        os.replace(tmp, path)
        return path

    def close(self) -> None:
        """Close the JSONL file (idempotent)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

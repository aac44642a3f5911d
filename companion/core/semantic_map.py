"""Top-down semantic occupancy map (paper §III-B, eq. 4) with max fusion.

``data`` is uint8 (C, W, W), channel first, 0..255 meaning 0..1: channel 0 obstacle, 1 explored,
2 + slot the semantic slots. Slot 0 (channel 2) belongs to the current goal prompt; slots
1..K-1 are handed out to other labels (earlier goals, other detections) as they are seen, the
label -> slot table (``labels``) travelling with the map on the bus. Every write is an element-wise
max (eq. 4), so integrating frames and fusing peers' maps or deltas is commutative, associative
and idempotent: the order in which drones hear of each other never matters.

Row index grows with +y (north), column with +x (east); see ``companion.core.grid``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.config import MapConfig
from companion.core.grid import GridGeometry
from companion.core.projection import LocalObservation
from companion.core.render import to_image

__all__ = ["CHANNEL_EXPLORED", "CHANNEL_OBSTACLE", "SEMANTIC_BASE", "SemanticMap", "to_image"]

log = logging.getLogger(__name__)

CHANNEL_OBSTACLE = 0
CHANNEL_EXPLORED = 1
SEMANTIC_BASE = 2

CellDelta = tuple[NDArray[np.integer], NDArray[np.uint8]]


class SemanticMap:
    """One drone's map: ``data`` uint8 (2 + K, W, W) and the label -> slot table."""

    def __init__(self, map_cfg: MapConfig, geometry: GridGeometry) -> None:
        if geometry.width_cells != map_cfg.width_cells:
            raise ValueError(
                f"geometry has {geometry.width_cells} cells, map config has {map_cfg.width_cells}"
            )
        self.cfg = map_cfg
        self.geometry = geometry
        w = geometry.width_cells
        self.data: NDArray[np.uint8] = np.zeros((map_cfg.n_channels, w, w), dtype=np.uint8)
        self._labels: dict[str, int] = {}
        self._slot_age: dict[int, int] = {}
        self._clock = 0
        self.goal_label: str | None = None
        self.n_dropped = 0

    # --- channels -------------------------------------------------------------------------
    @property
    def n_channels(self) -> int:
        return int(self.data.shape[0])

    @property
    def width_cells(self) -> int:
        return int(self.data.shape[1])

    def obstacle(self) -> NDArray[np.bool_]:
        """bool (W, W): cells ever seen as obstacle."""
        return self.data[CHANNEL_OBSTACLE] > 0

    def explored(self) -> NDArray[np.bool_]:
        """bool (W, W): cells ever seen free or hit."""
        return self.data[CHANNEL_EXPLORED] > 0

    def semantic(self, slot: int) -> NDArray[np.uint8]:
        """uint8 (W, W) view of the channel of ``slot``."""
        return self.data[self._channel_of_slot(slot)]

    def _channel_of_slot(self, slot: int) -> int:
        if not 0 <= slot < self.cfg.n_semantic:
            raise ValueError(f"semantic slot {slot} outside 0..{self.cfg.n_semantic - 1}")
        return SEMANTIC_BASE + slot

    def clear_channel(self, ch: int) -> None:
        """Zero channel ``ch`` (0..C-1)."""
        if not 0 <= ch < self.n_channels:
            raise ValueError(f"channel {ch} outside 0..{self.n_channels - 1}")
        self.data[ch].fill(0)

    # --- writes (all element-wise max) ----------------------------------------------------
    def integrate(self, obs: LocalObservation) -> None:
        """Max-fuse one projected frame (obstacle and explored masks over its window), eq. 4."""
        r0, r1, c0, c1 = obs.window
        if r1 <= r0 or c1 <= c0:
            return
        self.data[CHANNEL_OBSTACLE, r0:r1, c0:c1][obs.obstacle_win] = 255
        self.data[CHANNEL_EXPLORED, r0:r1, c0:c1][obs.explored_win] = 255

    def integrate_cells(self, channel: int, rc: ArrayLike, value_u8: int = 255) -> None:
        """Max-fuse ``value_u8`` (0..255) into ``channel`` at cells ``rc`` int (N, 2); off-map cells are dropped."""
        if not 0 <= channel < self.n_channels:
            raise ValueError(f"channel {channel} outside 0..{self.n_channels - 1}")
        if not 0 <= int(value_u8) <= 255:
            raise ValueError(f"value_u8 must be in 0..255, got {value_u8}")
        cells = np.asarray(rc, dtype=np.int64).reshape(-1, 2)
        keep = self.geometry.in_bounds(cells[:, 0], cells[:, 1])
        self.n_dropped += int(cells.shape[0] - np.count_nonzero(keep))
        r, c = cells[keep, 0], cells[keep, 1]
        plane = self.data[channel]
        plane[r, c] = np.maximum(plane[r, c], np.uint8(value_u8))

    def fuse(
        self, other: NDArray[np.uint8] | CellDelta, peer_labels: Mapping[str, int] | None = None
    ) -> None:
        """Element-wise max with a peer's map: a full uint8 (C, W, W) array, or a delta.

        A delta is ``(flat_index, values)``: int indices into the flattened (C, W, W) array and
        uint8 values; a repeated index counts with its largest value. With ``peer_labels`` (the
        peer's label -> slot table) the peer's semantic slots are written into this map's slots
        of the same labels (new labels get slots here); slots the table does not name are skipped.
        Without it the channels are fused as they are.
        """
        chan_map = self._channel_remap(peer_labels)
        if isinstance(other, tuple):
            self._fuse_delta(other, chan_map)
            return
        arr = np.asarray(other)
        if arr.shape != self.data.shape or arr.dtype != np.uint8:
            raise ValueError(f"peer map is {arr.dtype}{arr.shape}, expected uint8{self.data.shape}")
        if chan_map is None:
            np.maximum(self.data, arr, out=self.data)
            return
        for src, dst in enumerate(chan_map):
            if dst >= 0:
                np.maximum(self.data[dst], arr[src], out=self.data[dst])

    def _fuse_delta(self, delta: CellDelta, chan_map: list[int] | None) -> None:
        idx = np.asarray(delta[0], dtype=np.int64).reshape(-1)
        val = np.asarray(delta[1]).reshape(-1)
        if idx.shape != val.shape:
            raise ValueError(f"map delta has {idx.size} indices and {val.size} values")
        if val.size and (val.min() < 0 or val.max() > 255):
            raise ValueError("map delta values must be in 0..255")
        plane = self.width_cells * self.width_cells
        ok = (idx >= 0) & (idx < self.data.size)
        self.n_dropped += int(idx.size - np.count_nonzero(ok))
        idx, val = idx[ok], val[ok].astype(np.uint8)
        if chan_map is not None:
            ch = np.asarray(chan_map, dtype=np.int64)[idx // plane]
            keep = ch >= 0
            idx = ch[keep] * plane + idx[keep] % plane
            val = val[keep]
        np.maximum.at(self.data.reshape(-1), idx, val)

    # --- labels ---------------------------------------------------------------------------
    @property
    def labels(self) -> dict[str, int]:
        """Copy of the label -> slot table (the goal prompt, when set, has slot 0)."""
        return dict(self._labels)

    def slot_for(self, label: str) -> int:
        """The slot of ``label``, giving it a free slot 1..K-1 if new.

        When every slot is taken, the least recently used label loses its slot (its channel is
        cleared and reused; logged).
        """
        if not isinstance(label, str) or not label.strip():
            raise ValueError(f"label must be a non-empty string, got {label!r}")
        self._clock += 1
        if label in self._labels:
            slot = self._labels[label]
            self._slot_age[slot] = self._clock
            return slot
        used = set(self._labels.values())
        free = [s for s in range(1, self.cfg.n_semantic) if s not in used]
        if free:
            slot = free[0]
        elif self.cfg.n_semantic > 1:
            slot = min((s for s in used if s != 0), key=lambda s: self._slot_age.get(s, 0))
            old = next(lbl for lbl, s in self._labels.items() if s == slot)
            log.info("semantic slots full: label %r loses slot %d to %r", old, slot, label)
            del self._labels[old]
            self.clear_channel(SEMANTIC_BASE + slot)
        else:
            raise ValueError(f"no semantic slot for {label!r}: the map has only the goal slot")
        self._labels[label] = slot
        self._slot_age[slot] = self._clock
        return slot

    def set_goal(self, prompt: str) -> None:
        """Make ``prompt`` the goal (slot 0).

        The previous goal's channel moves to a slot of its own label (kept as an earlier goal);
        slot 0 is cleared, then refilled with what an existing slot of ``prompt`` held (that slot
        is freed). Setting the current goal again changes nothing.
        """
        if not isinstance(prompt, str) or not prompt.strip():
            raise ValueError(f"goal prompt must be a non-empty string, got {prompt!r}")
        if prompt == self.goal_label:
            return
        goal_ch = SEMANTIC_BASE
        if self.goal_label is not None:
            old = self.goal_label
            del self._labels[old]
            if self.cfg.n_semantic > 1:
                slot = self.slot_for(old)
                ch = SEMANTIC_BASE + slot
                np.maximum(self.data[ch], self.data[goal_ch], out=self.data[ch])
        self.clear_channel(goal_ch)
        if prompt in self._labels:
            slot = self._labels.pop(prompt)
            ch = SEMANTIC_BASE + slot
            self.data[goal_ch] = self.data[ch]
            self.clear_channel(ch)
            self._slot_age.pop(slot, None)
        self._labels[prompt] = 0
        self.goal_label = prompt

    def _channel_remap(self, peer_labels: Mapping[str, int] | None) -> list[int] | None:
        """Peer channel -> my channel (-1 = skip), or None when no label table is given."""
        if peer_labels is None:
            return None
        remap = [CHANNEL_OBSTACLE, CHANNEL_EXPLORED] + [-1] * self.cfg.n_semantic
        for label, slot in peer_labels.items():
            if not 0 <= int(slot) < self.cfg.n_semantic:
                self.n_dropped += 1
                continue
            mine = 0 if label == self.goal_label else self.slot_for(label)
            remap[SEMANTIC_BASE + int(slot)] = SEMANTIC_BASE + mine
        return remap

    def to_image(self, **kwargs: object) -> NDArray[np.uint8]:
        """``to_image(self, ...)``: see :func:`companion.core.render.to_image`."""
        return to_image(self, **kwargs)  # type: ignore[arg-type]

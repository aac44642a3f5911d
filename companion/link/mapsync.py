"""Map sync: the sender's delta encoder and the receiver's fusion of map cells and value layers.

Pure numpy (no I/O). The wire coding of the resulting messages is in :mod:`companion.link.codec`,
the index coding and quantisation in :mod:`companion.link.cellcode`. These names are re-exported
by ``codec`` (the contract names ``codec.MapDeltaEncoder``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from companion.link import cellcode
from companion.link.messages import FullMap, MapDelta

M = TypeVar("M", bound=MapDelta)

__all__ = ["MapDeltaEncoder", "PeerValueLayers", "fuse_map"]


def _check_layers(map_data: NDArray[np.uint8], mean: NDArray[np.floating], var: NDArray[np.floating]) -> None:
    if map_data.ndim != 3 or map_data.dtype != np.uint8 or map_data.shape[1] != map_data.shape[2]:
        raise ValueError(f"map_data must be uint8 (C, W, W), got {map_data.dtype} {map_data.shape}")
    w = map_data.shape[1]
    if mean.shape != (w, w) or var.shape != (w, w):
        raise ValueError(f"value layers must be ({w}, {w}), got {mean.shape} and {var.shape}")


class MapDeltaEncoder:
    """Sender side of map sync: remembers the last published snapshot and codes what changed.

    The map is the uint8 (C, W, W) semantic map; ``value_mean`` / ``value_var`` are the sender's
    *own* value-map layers (float32 (W, W)), quantised as in :mod:`companion.link.cellcode`.
    ``mu0`` / ``var0`` is the value-map prior: cells still at the prior are never sent.
    """

    def __init__(self, n_channels: int, width_cells: int, mu0: float, var0: float) -> None:
        self.n_channels = int(n_channels)
        self.width_cells = int(width_cells)
        w = self.width_cells
        self._last_map = np.zeros((self.n_channels, w, w), dtype=np.uint8)
        self._prior_mean_q = int(cellcode.quantise_mean(np.float32(mu0)))
        self._prior_var_q = int(cellcode.quantise_var(np.float32(var0)))
        self._last_mean_q = np.full((w, w), self._prior_mean_q, dtype=np.uint8)
        self._last_var_q = np.full((w, w), self._prior_var_q, dtype=np.uint8)
        self.snapshot = 0

    def _check(
        self, map_data: NDArray[np.uint8], mean: NDArray[np.floating], var: NDArray[np.floating]
    ) -> None:
        _check_layers(map_data, mean, var)
        if map_data.shape != self._last_map.shape:
            raise ValueError(f"map_data shape {map_data.shape}, encoder expects {self._last_map.shape}")

    def encode_delta(
        self,
        map_data: NDArray[np.uint8],
        value_mean: NDArray[np.floating],
        value_var: NDArray[np.floating],
        labels: Mapping[str, int] | None = None,
    ) -> MapDelta:
        """Cells changed since the previous call (or since the empty map), and take a new snapshot.

        ``labels`` (the map's label -> slot table) travels with the delta when given.
        """
        self._check(map_data, value_mean, value_var)
        map_index = np.flatnonzero(map_data.ravel() != self._last_map.ravel())
        mean_q = cellcode.quantise_mean(value_mean)
        var_q = cellcode.quantise_var(value_var)
        changed = (mean_q != self._last_mean_q) | (var_q != self._last_var_q)
        value_index = np.flatnonzero(changed.ravel())
        self._last_map[...] = map_data
        self._last_mean_q = mean_q
        self._last_var_q = var_q
        self.snapshot += 1
        return self._message(MapDelta, map_data, map_index, mean_q, var_q, value_index, labels)

    def full_map(
        self,
        map_data: NDArray[np.uint8],
        value_mean: NDArray[np.floating],
        value_var: NDArray[np.floating],
        labels: Mapping[str, int] | None = None,
    ) -> FullMap:
        """Every non-zero map cell and every value cell off the prior; the snapshot is not changed."""
        self._check(map_data, value_mean, value_var)
        map_index = np.flatnonzero(map_data.ravel())
        mean_q = cellcode.quantise_mean(value_mean)
        var_q = cellcode.quantise_var(value_var)
        off_prior = (mean_q != self._prior_mean_q) | (var_q != self._prior_var_q)
        value_index = np.flatnonzero(off_prior.ravel())
        return self._message(FullMap, map_data, map_index, mean_q, var_q, value_index, labels)

    def _message(
        self,
        cls: type[M],
        map_data: NDArray[np.uint8],
        map_index: NDArray[np.intp],
        mean_q: NDArray[np.uint8],
        var_q: NDArray[np.uint8],
        value_index: NDArray[np.intp],
        labels: Mapping[str, int] | None,
    ) -> M:
        """A map message of the cells ``map_index`` and value cells ``value_index`` at the current snapshot."""
        return cls(
            width_cells=self.width_cells,
            n_channels=self.n_channels,
            snapshot=self.snapshot,
            labels=dict(labels or {}),
            map_index=map_index.astype(np.int64),
            map_value=map_data.ravel()[map_index].copy(),
            value_index=value_index.astype(np.int64),
            mean_q=mean_q.ravel()[value_index].copy(),
            var_q=var_q.ravel()[value_index].copy(),
        )


def fuse_map(msg: MapDelta, map_data: NDArray[np.uint8]) -> int:
    """Max-fuse a delta's (or full map's) cells into ``map_data`` in place; returns cells raised.

    Raises ``ValueError`` (one line) when the message's shape does not match ``map_data``.
    """
    shape = (msg.n_channels, msg.width_cells, msg.width_cells)
    if map_data.shape != shape or map_data.dtype != np.uint8:
        raise ValueError(f"map message is {shape}, map is {map_data.dtype} {map_data.shape}")
    flat = map_data.reshape(-1)
    old = flat[msg.map_index]
    new = np.maximum(old, msg.map_value)
    flat[msg.map_index] = new
    return int(np.count_nonzero(new != old))


class PeerValueLayers:
    """Receiver side of the value layers: each peer's own (mean, var) layers, never merged in place.

    Cells a peer never sent hold the exact prior (``mu0``, ``var0``); the others hold the
    dequantised values of the latest message. :meth:`layers` feeds ``ValueMap.combined``.
    """

    def __init__(self, width_cells: int, mu0: float, var0: float) -> None:
        self.width_cells = int(width_cells)
        self.mu0 = float(mu0)
        self.var0 = float(var0)
        self._layers: dict[int, tuple[NDArray[np.float32], NDArray[np.float32]]] = {}

    def _fresh(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        w = self.width_cells
        return np.full((w, w), self.mu0, np.float32), np.full((w, w), self.var0, np.float32)

    def apply(self, msg: MapDelta) -> None:
        """Overwrite the sender's layers at the message's cells (a FullMap resets them first)."""
        if msg.width_cells != self.width_cells:
            raise ValueError(f"value layers are {msg.width_cells} wide, expected {self.width_cells}")
        if isinstance(msg, FullMap) or msg.sender not in self._layers:
            self._layers[msg.sender] = self._fresh()
        mean, var = self._layers[msg.sender]
        mean.reshape(-1)[msg.value_index] = cellcode.dequantise_mean(msg.mean_q)
        var.reshape(-1)[msg.value_index] = cellcode.dequantise_var(msg.var_q)

    def drop(self, peer: int) -> None:
        """Forget a peer's layers."""
        self._layers.pop(peer, None)

    def peers(self) -> list[int]:
        """Ids whose layers are held."""
        return sorted(self._layers)

    def layer(self, peer: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """(mean, var) float32 (W, W) of one peer (the prior if nothing was received)."""
        return self._layers.get(peer) or self._fresh()

    def layers(self) -> list[tuple[NDArray[np.float32], NDArray[np.float32]]]:
        """(mean, var) of every peer, in id order."""
        return [self._layers[p] for p in sorted(self._layers)]

"""A size-bounded mapping that forgets the least recently used key (caches fed by peers' input).

Anything a peer can grow by sending new names (prompts, parameter ids) is kept in an :class:`LruDict`
so memory stays bounded however many distinct names arrive: a read or a write makes a key the most
recent, and inserting past ``max_items`` drops the oldest (counted in ``evicted``).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable
from typing import Any, TypeVar

__all__ = ["LruDict"]

K = TypeVar("K")
V = TypeVar("V")


class LruDict(OrderedDict[K, V]):
    """An OrderedDict of at most ``max_items`` keys, least recently used first."""

    def __init__(self, max_items: int, items: Iterable[tuple[K, V]] | dict[K, V] = ()) -> None:
        if int(max_items) < 1:
            raise ValueError(f"max_items must be >= 1, got {max_items}")
        self.max_items = int(max_items)
        self.evicted = 0
        super().__init__()
        for k, v in items.items() if isinstance(items, dict) else items:
            self[k] = v

    def __getitem__(self, key: K) -> V:
        value = super().__getitem__(key)
        self.move_to_end(key)
        return value

    def get(self, key: K, default: Any = None) -> Any:
        """The value of ``key`` (now the most recent), or ``default``."""
        if key in self:
            return self[key]
        return default

    def __setitem__(self, key: K, value: V) -> None:
        if key in self:
            self.move_to_end(key)
        super().__setitem__(key, value)
        while len(self) > self.max_items:
            self.popitem(last=False)
            self.evicted += 1

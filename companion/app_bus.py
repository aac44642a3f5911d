"""The companion's view of the swarm bus: the bus Protocol, and :class:`GcsTap`, the wrapper that lets
both the Agent and the app see ground-station commands."""

from __future__ import annotations

from collections import Counter
from typing import Any, Protocol

from companion.link.messages import GcsCommand

__all__ = ["BusLike", "GcsTap"]


class BusLike(Protocol):
    """Swarm bus: ``send(msg)``, ``receive() -> list[msg]``."""

    def send(self, msg: Any) -> None: ...

    def receive(self) -> list[Any]: ...


class GcsTap:
    """Bus wrapper handed to the agent: everything passes through; ground-station commands are
    also kept for the app (abort, set_prompt), so the agent and the app both see them. When the
    agent did not poll since the last :meth:`take_gcs` (the loop is paused), the tap polls itself
    and keeps the other messages for the agent's next :meth:`receive` (at most ``backlog_max``)."""

    def __init__(self, bus: BusLike, backlog_max: int = 1000) -> None:
        self.bus = bus
        self.backlog_max = backlog_max
        self._gcs: list[GcsCommand] = []
        self._backlog: list[Any] = []
        self._agent_polled = False
        self.dropped = 0
        self.received: Counter[str] = Counter()

    def send(self, msg: Any) -> None:
        """Forward to the bus."""
        self.bus.send(msg)

    def receive(self) -> list[Any]:
        """Kept messages plus new ones from the bus; GcsCommand messages are copied aside."""
        msgs, self._backlog = self._backlog, []
        new = self.bus.receive()
        self.received.update(type(m).__name__ for m in new)
        self._gcs.extend(m for m in new if isinstance(m, GcsCommand))
        self._agent_polled = True
        return msgs + new

    def take_gcs(self) -> list[GcsCommand]:
        """Ground-station commands seen since the last call."""
        if not self._agent_polled:
            new = self.bus.receive()
            self.received.update(type(m).__name__ for m in new)
            self._gcs.extend(m for m in new if isinstance(m, GcsCommand))
            room = self.backlog_max - len(self._backlog)
            self.dropped += max(0, len(new) - room)
            self._backlog.extend(new[: max(0, room)])
        self._agent_polled = False
        out, self._gcs = self._gcs, []
        return out

    def __getattr__(self, name: str) -> Any:
        """Everything else (peers(), active_claims(), stats...) is the wrapped bus's."""
        if name.startswith("_") or name == "bus":
            raise AttributeError(name)
        return getattr(self.bus, name)

    def close(self) -> None:
        """Close the wrapped bus when it can be closed."""
        close = getattr(self.bus, "close", None)
        if callable(close):
            close()

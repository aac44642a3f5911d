"""ZMQ endpoint strings given on the command line or in configs: checked before any socket exists.

``tcp://HOST:PORT`` (port 1..65535; ``*`` as host for a bind), ``ipc://PATH`` and
``inproc://NAME``. :func:`parse_endpoint` raises :class:`EndpointError` with one line naming the
option it came from.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Endpoint", "EndpointError", "parse_endpoint"]

_SCHEMES = ("tcp", "ipc", "inproc")


class EndpointError(ValueError):
    """Not a usable ZMQ endpoint; ``str()`` is one line."""


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed endpoint: ``port`` is None for ipc/inproc."""

    scheme: str
    host: str
    port: int | None


def parse_endpoint(url: str, what: str = "endpoint") -> Endpoint:
    """Parse ``url`` (module docstring); ``what`` names it in the error (e.g. ``--camera``)."""
    form = "tcp://HOST:PORT, ipc://PATH or inproc://NAME"
    scheme, sep, rest = str(url).partition("://")
    if not sep or scheme not in _SCHEMES or not rest:
        raise EndpointError(f"{what} must be {form}, got {url!r}")
    if scheme != "tcp":
        return Endpoint(scheme, rest, None)
    host, colon, port = rest.rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise EndpointError(f"{what} must be tcp://HOST:PORT with a port in 1..65535, got {url!r}")
    return Endpoint(scheme, host, int(port))

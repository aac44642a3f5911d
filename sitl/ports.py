"""The ports a ``goalswarm sitl`` will use, checked as a whole before anything loads.

:func:`sitl_port_plan` lists every port range of the run (MAVLink per vehicle, cameras, the
ground-station output, the built-in detector); :func:`check_plan` rejects a plan whose ports are
outside 1..65535 or whose ranges overlap, naming both ranges and the flags that move them;
:func:`check_free` tries to bind each port the SITL itself binds and names the first one in use.
Errors are :class:`PortPlanError` with one line.
"""

from __future__ import annotations

import errno
import socket
from dataclasses import dataclass

from companion.link.endpoints import EndpointError, parse_endpoint

__all__ = [
    "PortPlanError",
    "PortRange",
    "check_free",
    "check_plan",
    "describe_plan",
    "sitl_port_plan",
    "tcp_endpoint_port",
]


class PortPlanError(ValueError):
    """A port plan that cannot work; ``str()`` is one line."""


@dataclass(frozen=True, slots=True)
class PortRange:
    """Ports ``start``, ``start + step``, ... (``count`` of them) of one role.

    ``proto`` is "tcp" or "udp"; ``bound`` whether the SITL binds them itself (else they are where
    it sends to, bound by a companion or ground station); ``flag`` the option that moves them.
    """

    role: str
    proto: str
    start: int
    count: int
    step: int
    bound: bool
    flag: str
    host: str = "127.0.0.1"

    @property
    def ports(self) -> list[int]:
        return [self.start + self.step * k for k in range(self.count)]

    def describe(self) -> str:
        """e.g. ``MAVLink TCP 5760..6050 (step 10)``."""
        last = self.start + self.step * (self.count - 1)
        if self.count == 1:
            return f"{self.role} {self.proto.upper()} {self.start}"
        step = f" (step {self.step})" if self.step != 1 else ""
        return f"{self.role} {self.proto.upper()} {self.start}..{last}{step}"


def tcp_endpoint_port(url: str, flag: str) -> tuple[str, int]:
    """(host, port) of a ZMQ ``tcp://HOST:PORT`` endpoint; PortPlanError if it is not one."""
    try:
        ep = parse_endpoint(url, flag)
    except EndpointError as err:
        raise PortPlanError(str(err)) from None
    if ep.port is None:
        raise PortPlanError(f"{flag} must be tcp://HOST:PORT, got {url!r}")
    return ("0.0.0.0" if ep.host == "*" else ep.host), ep.port


def sitl_port_plan(
    n_vehicles: int,
    px4: bool,
    base_port: int,
    stride: int,
    px4_local_base: int,
    gcs_port: int,
    camera_base_port: int | None,
    detector_bind: str | None,
    host: str = "127.0.0.1",
    autopilots: bool = True,
) -> list[PortRange]:
    """Every port range of a SITL run (module docstring); ``camera_base_port`` None = no cameras,
    ``autopilots`` False = no emulated autopilots (``--camera-only``: no MAVLink or ground-station ports)."""
    if stride < 1:
        raise PortPlanError(f"--port-stride must be >= 1, got {stride}")
    plan: list[PortRange] = []
    if autopilots and px4:
        plan.append(
            PortRange("MAVLink", "udp", px4_local_base, n_vehicles, stride, True, "--px4-local-base", host)
        )
        plan.append(
            PortRange("companion MAVLink", "udp", base_port, n_vehicles, stride, False, "--base-port")
        )
    elif autopilots:
        plan.append(PortRange("MAVLink", "tcp", base_port, n_vehicles, stride, True, "--base-port", host))
    if gcs_port and autopilots:
        plan.append(PortRange("ground station", "udp", gcs_port, 1, 1, False, "--gcs-port"))
    if camera_base_port is not None:
        plan.append(
            PortRange("camera", "tcp", camera_base_port + 1, n_vehicles, 1, True, "--camera-base-port", host)
        )
    if detector_bind is not None:
        det_host, det_port = tcp_endpoint_port(detector_bind, "--detector-bind")
        plan.append(PortRange("detector", "tcp", det_port, 1, 1, True, "--detector-bind", det_host))
    return plan


def describe_plan(plan: list[PortRange]) -> str:
    """The whole plan on one line."""
    return ", ".join(r.describe() for r in plan)


def check_plan(plan: list[PortRange]) -> None:
    """PortPlanError if a port is outside 1..65535 or two ranges of one protocol share a port."""
    for r in plan:
        bad = [p for p in r.ports if not 0 < p < 65536]
        if bad:
            raise PortPlanError(
                f"{r.flag}: {r.describe()} leaves 1..65535 (port {bad[0]}); the plan is: {describe_plan(plan)}"
            )
    for i, a in enumerate(plan):
        for b in plan[i + 1 :]:
            if a.proto != b.proto:
                continue
            shared = sorted(set(a.ports) & set(b.ports))
            if shared:
                more = f" and {len(shared) - 1} more" if len(shared) > 1 else ""
                raise PortPlanError(
                    f"ports collide: {a.describe()} and {b.describe()} share {shared[0]}{more}; "
                    f"move {b.flag} or {a.flag}"
                )


def _in_use(proto: str, host: str, port: int) -> OSError | None:
    kind = socket.SOCK_STREAM if proto == "tcp" else socket.SOCK_DGRAM
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, kind) as s:
        if proto == "tcp":
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the servers do
        try:
            s.bind((host, port))
        except OSError as err:
            return err
    return None


def check_free(plan: list[PortRange]) -> None:
    """PortPlanError naming the first port the SITL binds that cannot be bound (in use, no permission)."""
    for r in plan:
        if not r.bound:
            continue
        for k, port in enumerate(r.ports):
            err = _in_use(r.proto, r.host, port)
            if err is None:
                continue
            what = "in use" if err.errno == errno.EADDRINUSE else f"not bindable ({err.strerror or err})"
            who = f" (vehicle {k + 1})" if r.count > 1 else ""
            raise PortPlanError(f"{r.flag}: {r.proto.upper()} {r.host}:{port}{who} is {what}; {r.describe()}")

"""MAVLink adapter to one autopilot (ArduPilot Copter or PX4), the only NED <-> ENU boundary.

:class:`AutopilotLink` opens a pymavlink connection from a connection string (``udpin:``,
``udpout:``, ``udp:``, ``tcp:``, a serial device), waits for the autopilot's HEARTBEAT (GCS and
onboard-computer heartbeats are ignored), detects the flavour from it, and then runs two threads:

- the reader keeps the latest telemetry (:class:`~companion.link.mavlink_state.LinkState`),
  answers TIMESYNC, collects COMMAND_ACKs, notices a lost link (reconnecting TCP links) and a mode
  change away from GUIDED / OFFBOARD (from HEARTBEAT or, on PX4, the CURRENT_MODE it sends on
  every change) - after which it stops commanding at once;
- the writer sends the companion's own HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, 1 Hz) and streams
  the current velocity setpoint (SET_POSITION_TARGET_LOCAL_NED, velocity + yaw rate) at
  ``setpoint_rate_hz``; on PX4 a zero horizontal velocity becomes, once the vehicle has braked, a
  horizontal position hold (PX4 does not hold position under a velocity setpoint). A new setpoint
  from :meth:`AutopilotLink.set_velocity` is written at once in the caller's thread; the stream
  only repeats it. With :meth:`AutopilotLink.enable_obstacles` it
  also sends OBSTACLE_DISTANCE at its own rate: the latest sectors handed to
  :meth:`AutopilotLink.set_obstacles`, aged to the current pose
  (:func:`companion.core.obstacle.age_sectors`); sectors older than ``max_age_s`` are not sent, so
  the autopilot's own stale-data timeout acts.

With ``cfg.signing.key_file`` set the link is MAVLink 2 signed both ways
(:mod:`companion.link.mavlink_signing`); with ``cfg.signing.install`` it first installs the key on
the autopilot (SETUP_SIGNING) and connects only once the autopilot signs with it.

Commands (COMMAND_LONG and its ack, telemetry requests, the gimbal) go through the link's command
channel, a member (``link.commands``, :class:`~companion.link.mavlink_commands.CommandChannel`); the
link keeps thin methods of the same names. Flight sequences (takeoff, land, readiness) are in
:mod:`companion.link.mavlink_flight`. Time comes only from the ``clock`` and ``sleep`` given to the
constructor (the threads' waits are ``Event.wait``). Every failure is an :class:`AutopilotLinkError`
with a one-line message; a refused or unanswered command is its subclass
:class:`~companion.link.mavlink_commands.AutopilotCommandError` with the MAV_RESULT as ``result``.
"""

from __future__ import annotations

import enum
import functools
import logging
import math
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.core.lru import LruDict
from companion.core.obstacle import N_SECTORS, SECTOR_DEG, age_sectors
from companion.core.types import VelocityCommand
from companion.link.mavlink_commands import (
    AutopilotCommandError,
    AutopilotLinkError,
    CommandChannel,
    MavResult,
)
from companion.link.mavlink_modes import Flavor, control_mode_name, enu_to_ned_velocity, mode_name
from companion.link.mavlink_signing import LinkSigner
from companion.link.mavlink_state import LinkState, TelemetryState
from companion.link.signing import SigningKeyError, Verdict, load_key
from companion.mission_config import LinkConfig

__all__ = [
    "HOLD_TYPE_MASK",
    "VELOCITY_TYPE_MASK",
    "AutopilotCommandError",
    "AutopilotLink",
    "AutopilotLinkError",
    "MavResult",
    "StreamPolicy",
    "bound_param_store",
]

log = logging.getLogger(__name__)

# SET_POSITION_TARGET_LOCAL_NED type_mask: ignore position, acceleration and yaw; use the
# velocity and the yaw rate (POSITION_TARGET_TYPEMASK bits 0-2, 6-8, 10).
VELOCITY_TYPE_MASK = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)

# The same, for a horizontal position hold (PX4 after a stop): x and y positions used, with the
# velocity as feed-forward (zero horizontally, the climb rate vertically) and the yaw rate.
HOLD_TYPE_MASK = VELOCITY_TYPE_MASK & ~(
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
)

# Heartbeat types that are never the autopilot.
_NOT_AUTOPILOT_TYPES = {
    mavlink2.MAV_TYPE_GCS,
    mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink2.MAV_TYPE_GIMBAL,
    mavlink2.MAV_TYPE_CAMERA,
    mavlink2.MAV_TYPE_ADSB,
}


class StreamPolicy(enum.Enum):
    """When the writer streams the velocity setpoint."""

    OFF = "off"  # never (before takeoff, while landing)
    ALWAYS = "always"  # regardless of mode (PX4: setpoints must flow before OFFBOARD is accepted)
    GUARDED = "guarded"  # only while the autopilot is in GUIDED / OFFBOARD


def bound_param_store(conn: Any, max_params: int, max_senders: int) -> None:
    """Bound what pymavlink keeps of the PARAM_VALUEs it hears on ``conn``.

    A pymavlink ``mavfile`` stores every PARAM_VALUE it receives, by sender (system, component)
    in ``conn.param_state`` and by name in each sender's ``params`` dict (read by ``param_fetch*``
    and ``conn.params``), forever: a peer sending ever new names or sender ids grows it without
    bound. A message hook (run after pymavlink's own store) turns each sender's ``params`` into an
    :class:`~companion.core.lru.LruDict` of ``max_params`` names and keeps at most ``max_senders``
    senders besides pymavlink's current target (oldest dropped). What pymavlink reads stays there.
    """

    def hook(c: Any, msg: Any) -> None:
        if msg.get_type() != "PARAM_VALUE":
            return
        states = c.param_state
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        ps = states.get(src)
        if ps is not None and not isinstance(ps.params, LruDict):
            ps.params = LruDict(max_params, ps.params)
        extra = len(states) - max_senders - 1
        if extra > 0:
            keep = {c.param_sysid, src}
            for key in [k for k in states if k not in keep][:extra]:
                del states[key]

    conn.message_hooks.append(hook)


def detect_flavor(autopilot: int) -> Flavor | None:
    """Flavour from HEARTBEAT.autopilot: ARDUPILOTMEGA or PX4; None for anything else."""
    if autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Flavor.ARDUPILOT
    if autopilot == mavlink2.MAV_AUTOPILOT_PX4:
        return Flavor.PX4
    return None


_EARLY_WARN_S = 5.0  # connect(): say what was heard after this long (or a third of the timeout)


class HeardLog:
    """What :meth:`AutopilotLink.connect` received while waiting, for its one-line diagnosis."""

    def __init__(self, wanted_system: int | None) -> None:
        self.wanted_system = wanted_system
        self.frames = 0
        self.autopilots: dict[int, int] = {}  # system id -> autopilot heartbeats heard
        self.open_error: str | None = None

    def frame(self, msg: Any) -> None:
        """Note one received message (None: nothing within the poll)."""
        if msg is None or msg.get_type() == "BAD_DATA":
            return
        self.frames += 1
        if msg.get_type() == "HEARTBEAT":
            if msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID and msg.type not in _NOT_AUTOPILOT_TYPES:
                sysid = int(msg.get_srcSystem())
                self.autopilots[sysid] = self.autopilots.get(sysid, 0) + 1

    def summary(self) -> str:
        """Nothing at all, the open error, autopilots of other system ids, or frames without one."""
        if self.frames == 0:
            if self.open_error:
                return self.open_error
            return "nothing received at all (is the autopilot running on that address?)"
        others = sorted(s for s in self.autopilots if s != self.wanted_system)
        if others:
            ids = ", ".join(str(s) for s in others)
            return (
                f"heard autopilot heartbeats only from system id {ids}, not {self.wanted_system} "
                "(check --id / --target-system)"
            )
        return f"{self.frames} frames received, none an autopilot heartbeat"


@dataclass(frozen=True, slots=True)
class _Obstacles:
    """Sectors as measured: distances (cm, body FRD), the link's pose then, the limits, the time."""

    distances_cm: NDArray[np.uint16]
    x_m: float
    y_m: float
    yaw_rad: float
    min_cm: int
    max_cm: int
    time_s: float


# PX4 packs integer parameters bytewise into PARAM_VALUE's float field: the struct format to read them
_INT_PARAM_FORMATS = {
    mavlink2.MAV_PARAM_TYPE_UINT8: "<I",
    mavlink2.MAV_PARAM_TYPE_INT8: "<i",
    mavlink2.MAV_PARAM_TYPE_UINT16: "<I",
    mavlink2.MAV_PARAM_TYPE_INT16: "<i",
    mavlink2.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink2.MAV_PARAM_TYPE_INT32: "<i",
}


class AutopilotLink:
    """Thread-backed MAVLink link to one autopilot; see the module docstring.

    ``url`` is a pymavlink connection string; ``source_system`` the companion's MAVLink system id
    (by convention the drone id, i.e. the vehicle's own system id, with component 191);
    ``setpoint_rate_hz`` the stream rate of setpoints (>= 10 Hz keeps both autopilots happy);
    ``target_system`` restricts which autopilot is accepted (None = the first one heard);
    ``clock`` monotonic seconds and ``sleep(s)`` are the only time sources.
    """

    def __init__(
        self,
        url: str,
        cfg: LinkConfig,
        setpoint_rate_hz: float,
        source_system: int,
        target_system: int | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not url:
            raise AutopilotLinkError("empty MAVLink connection string")
        self.url = url
        self.cfg = cfg
        self.setpoint_period_s = 1.0 / setpoint_rate_hz
        self.source_system = int(source_system)
        self._wanted_system = target_system
        self.clock = clock
        self.sleep = sleep
        self._clock = clock
        self._t0 = clock()
        self._conn: Any = None
        self._lock = threading.RLock()  # telemetry + setpoint state
        self._write_lock = threading.Lock()  # one writer on the connection at a time
        self._telemetry = TelemetryState(offset_enu_m=cfg.offset_enu_m)
        self._setpoint_ned = (0.0, 0.0, 0.0, 0.0)
        self._hold_ned: tuple[float, float] | None = None  # PX4: where a stop holds (north, east)
        self._zero_since_s: float | None = None  # when the horizontal command became zero
        self._policy = StreamPolicy.OFF
        self._takeover = False
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._last_setpoint_s = -math.inf
        self._eof_conn: Any = None  # the connection whose TCP peer closed it (reader reopens)
        self.setpoints_sent = 0
        self.obstacles_sent = 0
        self.mode_changes = 0  # autopilot mode changes seen (every one is logged)
        self._obstacle_period_s = math.inf  # OBSTACLE_DISTANCE off until enable_obstacles
        self._obstacle_max_age_s = 0.0
        self._obstacles: _Obstacles | None = None
        self._last_obstacle_s = -math.inf
        self._warned_v1 = False
        self._fixed_noted = False
        self._params_wanted: set[str] = set()  # names read_params asks for; their PARAM_VALUEs are kept
        self._params: dict[str, float] = {}
        self.commands = CommandChannel(
            cfg,
            self._send,
            self._target,
            lambda: self.flavor,
            self._lock,
            clock,
            source=(self.source_system, cfg.source_component),
        )
        self.signer: LinkSigner | None = None
        sc = cfg.signing
        if sc.key_file:
            try:
                key = load_key(Path(sc.key_file))
            except SigningKeyError as err:
                raise AutopilotLinkError(str(err)) from None
            self.signer = LinkSigner(key, sc.link_id, self._write_lock, accept_unsigned=sc.install)

    # ----------------------------------------------------------------- connection

    def connect(self) -> Flavor:
        """Open the connection, wait for the autopilot heartbeat, start the threads; the flavour.

        A TCP connection the autopilot side closes or resets meanwhile (it is still starting, or
        restarting) is opened again until ``connect_timeout_s``."""
        deadline = self._clock() + self.cfg.connect_timeout_s
        next_hb = self._clock()
        heard = HeardLog(self._wanted_system)
        warn_at = self._clock() + min(_EARLY_WARN_S, self.cfg.connect_timeout_s / 3)
        while self._clock() < deadline:
            if warn_at is not None and self._clock() >= warn_at:
                warn_at = None  # once, while still waiting: what has been heard so far
                log.warning("MAVLink %s: no autopilot heartbeat yet: %s", self.url, heard.summary())
            if self._conn is None or self._conn is self._eof_conn:
                self._drop_conn()
                try:
                    self._conn = self._open()
                except AutopilotLinkError as err:
                    heard.open_error = str(err)
                    if self._clock() >= deadline:
                        raise
                    self.sleep(0.2)
                    continue
            if self._clock() >= next_hb:
                self._send_heartbeat()  # udpout peers learn our address from it
                next_hb = self._clock() + 0.2
            try:
                msg = self._conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError) as err:
                log.warning("MAVLink %s: %s while connecting", self.url, err)
                self._eof_conn = self._conn
                self.sleep(0.2)
                continue
            heard.frame(msg)
            # every frame goes through the signature check (and its count), a heartbeat decides
            if msg is not None and self._admit(msg) and msg.get_type() == "HEARTBEAT":
                if self._accept_autopilot(msg):
                    break
        else:
            rejected = self.signer.rejected if self.signer is not None else 0
            hint = f" ({rejected} frames failed the signature check: is our key on it?)" if rejected else ""
            self.close()
            raise AutopilotLinkError(
                f"no autopilot heartbeat on {self.url} within {self.cfg.connect_timeout_s:.0f} s: "
                f"{heard.summary()}{hint}"
            )
        if self.signer is not None and self.cfg.signing.install:
            self._install_key(deadline)
        flavor = self._telemetry.flavor
        assert flavor is not None
        log.info("autopilot %d on %s: %s", self._telemetry.system_id, self.url, flavor.value)
        for target, name in ((self._reader, "mavlink-reader"), (self._writer, "mavlink-writer")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        self.request_telemetry()
        return flavor

    def _install_key(self, deadline: float) -> None:
        """SETUP_SIGNING with our key (repeated every command timeout) until a frame of the
        autopilot arrives signed with it; from then on unsigned frames are refused."""
        signer = self.signer
        assert signer is not None and self._conn is not None
        tel = self._telemetry
        next_send = self._clock()
        while self._clock() < deadline:
            if self._clock() >= next_send:
                next_send = self._clock() + self.cfg.command_timeout_s
                self._send(
                    lambda m: m.setup_signing_send(
                        tel.system_id, tel.component_id, list(signer.key), int(m.signing.timestamp)
                    )
                )
            msg = self._conn.recv_match(blocking=True, timeout=0.2)
            ours = msg is not None and msg.get_srcSystem() == tel.system_id
            if ours and msg.get_srcComponent() == tel.component_id:
                if signer.check(msg, self._conn.mav) is Verdict.OK:
                    signer.accept_unsigned = False
                    log.info("autopilot %d signs with our key", tel.system_id)
                    return
        self.close()
        raise AutopilotLinkError(
            f"the autopilot on {self.url} did not take the signing key within "
            f"{self.cfg.connect_timeout_s:.0f} s (ArduPilot refuses SETUP_SIGNING while armed)"
        )

    def _admit(self, msg: Any) -> bool:
        """The signature check of a received message (always True without a key)."""
        if self.signer is None or msg.get_type() == "BAD_DATA" or self._conn is None:
            return True
        return self.signer.admit(msg, self._conn.mav)

    def _open(self) -> Any:
        conn = self._connect_url()
        if self.signer is not None:
            self.signer.attach(conn)
        return conn

    def _connect_url(self) -> Any:
        try:
            conn = mavutil.mavlink_connection(
                self.url,
                source_system=self.source_system,
                source_component=self.cfg.source_component,
                dialect="ardupilotmega",
                autoreconnect=False,
                retries=0,
                reconnect_delay=0.05,
            )
        except (OSError, ValueError) as err:
            raise AutopilotLinkError(f"cannot open MAVLink connection {self.url!r}: {err}") from None
        bound_param_store(conn, self.cfg.param_store_max, self.cfg.param_senders_max)
        if hasattr(conn, "handle_eof"):  # TCP: pymavlink prints on every read after EOF; note it instead
            conn.handle_eof = conn.handle_disconnect = functools.partial(self._note_eof, conn)
        return conn

    def _note_eof(self, conn: Any) -> None:
        """The TCP peer closed ``conn``: the reader stops reading it and reopens."""
        if self._eof_conn is not conn:
            log.warning("MAVLink %s: connection closed by the autopilot side", self.url)
        self._eof_conn = conn

    def _accept_autopilot(self, msg: Any) -> bool:
        if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID or msg.type in _NOT_AUTOPILOT_TYPES:
            return False
        if self._wanted_system is not None and msg.get_srcSystem() != self._wanted_system:
            return False
        flavor = detect_flavor(msg.autopilot)
        if flavor is None:
            return False
        with self._lock:
            tel = self._telemetry
            tel.flavor = flavor
            tel.system_id = msg.get_srcSystem()
            tel.component_id = msg.get_srcComponent()
            tel.apply(msg, self._clock())
        self._wanted_system = tel.system_id
        return True

    def close(self) -> None:
        """Stop the threads and close the connection (idempotent)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        self._drop_conn()

    def _drop_conn(self) -> None:
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None

    @property
    def flavor(self) -> Flavor:
        """The connected autopilot's flavour; raises before :meth:`connect`."""
        if self._telemetry.flavor is None:
            raise AutopilotLinkError("not connected")
        return self._telemetry.flavor

    def state(self) -> LinkState:
        """Snapshot of the latest telemetry."""
        with self._lock:
            return self._telemetry.snapshot(self._clock(), self.cfg.link_lost_s)

    def _target(self) -> tuple[int, int]:
        """(system, component) of the connected autopilot."""
        tel = self._telemetry
        return (tel.system_id, tel.component_id)

    # ----------------------------------------------------------------- commands (the channel's)

    def command_long(
        self, command: int, params: tuple[float, ...] = (), wait_ack: bool = True
    ) -> MavResult | int | None:
        """:meth:`CommandChannel.command_long`: the MAV_RESULT (None when not waited / no ack)."""
        return self.commands.command_long(command, params, wait_ack)

    def require_accepted(self, command: int, params: tuple[float, ...], what: str) -> None:
        """:meth:`CommandChannel.require_accepted`: :class:`AutopilotCommandError` unless accepted."""
        self.commands.require_accepted(command, params, what)

    def request_telemetry(self) -> None:
        """:meth:`CommandChannel.request_telemetry`."""
        self.commands.request_telemetry()

    def set_camera_pitch(self, pitch_rad: float) -> None:
        """:meth:`CommandChannel.set_camera_pitch` (rad, positive = up; sent when it changes).

        Once the vehicle has shown it has no gimbal (:meth:`CommandChannel.check_gimbal`) the camera
        is fixed: nothing is sent, the pose's camera pitch is the mount's fixed value
        (``fixed_camera_pitch_deg``, unless the autopilot reports a mount attitude), said once."""
        self.commands.set_camera_pitch(pitch_rad)
        self._note_fixed_camera()

    def _note_fixed_camera(self) -> None:
        reason = self.commands.check_gimbal()
        if reason is None or self._fixed_noted:
            return
        self._fixed_noted = True
        pitch = math.radians(self.cfg.fixed_camera_pitch_deg)
        with self._lock:
            if not self._telemetry.mount_reported:
                self._telemetry.cam_pitch_rad = pitch
            pitch = self._telemetry.cam_pitch_rad
        log.warning("%s: fixed camera, pitch %.1f deg from now on", reason, math.degrees(pitch))

    @property
    def fixed_camera_pitch_rad(self) -> float | None:
        """The fixed camera's pitch (rad, positive up) once the vehicle has shown it has no
        gimbal; None while a gimbal may be there (the agent's pitch assumption reads this)."""
        if self.commands.check_gimbal() is None:
            return None
        self._note_fixed_camera()
        with self._lock:
            return self._telemetry.cam_pitch_rad

    def _note_param(self, msg: Any) -> None:
        """Keep a PARAM_VALUE that :meth:`read_params` asked for (caller holds the lock); PX4 packs
        integer types bytewise into the float field, ArduPilot sends every value as a float."""
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if name not in self._params_wanted:
            return
        value = float(msg.param_value)
        fmt = _INT_PARAM_FORMATS.get(int(msg.param_type))
        if self._telemetry.flavor is Flavor.PX4 and fmt is not None:
            value = float(struct.unpack(fmt, struct.pack("<f", value))[0])
        if math.isfinite(value):
            self._params[name] = value

    def read_params(self, names: Sequence[str], timeout_s: float) -> dict[str, float]:
        """Read parameters by name from the autopilot (PARAM_REQUEST_READ, asked again every 0.5 s
        until answered); after ``timeout_s`` returns those that arrived (an autopilot does not answer
        for a name it does not have). Values as the autopilot's units, integers decoded."""
        wanted = [n for n in names if n]
        with self._lock:
            self._params_wanted.update(wanted)
        deadline = self._clock() + timeout_s
        next_ask = self._clock()
        while True:
            with self._lock:
                got = {n: self._params[n] for n in wanted if n in self._params}
            missing = [n for n in wanted if n not in got]
            now = self._clock()
            if not missing or now >= deadline:
                return got
            if now >= next_ask:
                next_ask = now + 0.5
                target = self._target()
                for n in missing:
                    self._send(
                        lambda m, _n=n, _t=target: m.param_request_read_send(
                            _t[0], _t[1], _n.encode("ascii"), -1
                        )
                    )
            self.sleep(0.02)

    def send_message(self, build: Callable[[Any], None]) -> bool:
        """Send any message: ``build(mav)`` calls one ``mav.<name>_send(...)``; False on failure."""
        return self._send(build)

    def wait_until(self, predicate: Callable[[LinkState], bool], timeout_s: float, what: str) -> LinkState:
        """Poll the state until ``predicate`` holds; raise :class:`AutopilotLinkError` after timeout."""
        deadline = self._clock() + timeout_s
        while True:
            st = self.state()
            if predicate(st):
                return st
            if self._clock() >= deadline:
                raise AutopilotLinkError(
                    f"timed out after {timeout_s:.0f} s waiting for {what} (mode {st.mode})"
                )
            self.sleep(0.02)

    def time_boot_ms(self) -> int:
        """Milliseconds since this link was created (the time_boot_ms field of what it sends)."""
        return int((self._clock() - self._t0) * 1000.0) & 0xFFFFFFFF

    # ----------------------------------------------------------------- threads

    def _reader(self) -> None:
        last_reconnect_s = self._clock()
        while not self._stop.is_set():
            conn = self._conn
            if conn is None:
                break
            if conn is self._eof_conn:
                # the peer closed this stream (autopilot restarted, cable or relay gone): reading
                # it again only reads EOF; reopen about once a second until the autopilot is back
                now = self._clock()
                if now - last_reconnect_s > 1.0:
                    last_reconnect_s = now
                    self._reopen()
                else:
                    self._stop.wait(0.05)
                continue
            t_read = self._clock()
            try:
                msg = conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ValueError) as err:
                log.warning("MAVLink read failed on %s: %s", self.url, err)
                msg = None
                self._stop.wait(0.2)
            now = self._clock()
            if msg is None and now - t_read < 0.005:
                self._stop.wait(0.02)  # a closed TCP peer reads as EOF at once: do not spin
            if msg is not None:
                self._handle(msg, now)
            with self._lock:
                lost = now - self._telemetry.heartbeat_time_s > self.cfg.link_lost_s
            if lost and self._is_stream_url() and now - last_reconnect_s > 1.0:
                last_reconnect_s = now
                self._reopen()

    def _is_stream_url(self) -> bool:
        return self.url.startswith(("tcp:", "tcpout:"))

    def _reopen(self) -> None:
        """Replace a dead TCP connection by a new one (the autopilot or the cable came back)."""
        try:
            new = self._open()
        except AutopilotLinkError as err:
            log.debug("reconnect failed: %s", err)
            return
        with self._write_lock:
            old, self._conn = self._conn, new
            if self.signer is not None and old is not None:
                LinkSigner.carry_over(old, new)
        with self._lock:
            self._telemetry.reconnects += 1
        try:
            old.close()
        except OSError:
            pass
        log.warning("reconnected MAVLink %s", self.url)
        self.request_telemetry()

    def _handle(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            with self._lock:
                self._telemetry.bad_messages += 1
            return
        if msg.get_srcSystem() != self._wanted_system or not self._admit(msg):
            return
        if kind == "TIMESYNC":
            if msg.tc1 == 0:
                now_ns = int(self._clock() * 1e9)
                self._send(lambda m: m.timesync_send(now_ns, msg.ts1))
            return
        if kind == "HEARTBEAT" and (
            msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID or msg.type in _NOT_AUTOPILOT_TYPES
        ):
            return
        with self._lock:
            was_connected = now - self._telemetry.heartbeat_time_s <= self.cfg.link_lost_s
            mode_before = self._telemetry.custom_mode
            self._telemetry.apply(msg, now)
            mode_msg = kind in ("HEARTBEAT", "CURRENT_MODE")  # PX4: CURRENT_MODE comes at once
            if mode_msg and self._telemetry.custom_mode != mode_before:
                self.mode_changes += 1
                tel = self._telemetry
                assert tel.flavor is not None
                log.info(
                    "autopilot mode %s -> %s",
                    mode_name(tel.flavor, mode_before),
                    mode_name(tel.flavor, tel.custom_mode),
                )
            if kind == "COMMAND_ACK":
                self.commands.on_ack(int(msg.command), int(msg.result))
            if kind == "PARAM_VALUE":
                self._note_param(msg)
            if mode_msg:
                self._check_mode()
            if kind == "HEARTBEAT":
                if not was_connected:
                    log.warning("autopilot heartbeat back on %s", self.url)

    def _check_mode(self) -> None:
        """Called on every autopilot heartbeat and CURRENT_MODE: stop commanding when
        GUIDED/OFFBOARD is left."""
        tel = self._telemetry
        in_control = mode_name(tel.flavor, tel.custom_mode) == control_mode_name(tel.flavor)  # type: ignore[arg-type]
        if self._policy is StreamPolicy.GUARDED:
            if not in_control and not self._takeover:
                self._takeover = True
                self._setpoint_ned = (0.0, 0.0, 0.0, 0.0)
                self._hold_ned = self._zero_since_s = None  # the pilot moves it: hold anew
                log.warning("mode left %s: companion stops commanding", control_mode_name(tel.flavor))  # type: ignore[arg-type]
            elif in_control and self._takeover:
                self._takeover = False
                self._hold_ned = self._zero_since_s = None
                log.warning("mode back to %s: companion resumes", control_mode_name(tel.flavor))  # type: ignore[arg-type]

    def _writer(self) -> None:
        hb_period = 1.0 / self.cfg.heartbeat_hz
        next_hb = self._clock()
        while not self._stop.is_set():
            now = self._clock()
            if now >= next_hb:
                self._send_heartbeat()
                next_hb = now + hb_period
            with self._lock:
                due = now - self._last_setpoint_s >= self.setpoint_period_s
            if due and (self.commanding() or self._px4_keepalive()):
                self._send_setpoint()
            if now - self._last_obstacle_s >= self._obstacle_period_s:
                self._last_obstacle_s = now
                self._send_obstacles(now)
            with self._lock:
                next_sp = self._last_setpoint_s + self.setpoint_period_s
            next_ob = self._last_obstacle_s + self._obstacle_period_s
            wait = max(0.001, min(next_hb, next_ob, max(next_sp, now + 0.005)) - self._clock())
            self._stop.wait(min(wait, self.setpoint_period_s))

    def _send(self, fn: Callable[[Any], None]) -> bool:
        """Write one message under the write lock; False when the connection is gone or fails."""
        with self._write_lock:
            conn = self._conn
            if conn is None:
                return False
            try:
                if self.signer is not None:
                    self.signer.stamp(conn.mav)
                fn(conn.mav)
                return True
            except (OSError, ValueError) as err:
                log.debug("MAVLink write failed: %s", err)
                return False

    def _send_heartbeat(self) -> None:
        self._send(
            lambda m: m.heartbeat_send(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink2.MAV_STATE_ACTIVE,
            )
        )

    # ----------------------------------------------------------------- setpoints

    def commanding(self) -> bool:
        """Whether velocity setpoints are being sent now (policy, mode and link allow it)."""
        with self._lock:
            if self._policy is StreamPolicy.OFF:
                return False
            connected = self._clock() - self._telemetry.heartbeat_time_s <= self.cfg.link_lost_s
            if self._policy is StreamPolicy.ALWAYS:
                return connected
            return connected and not self._takeover

    def _px4_keepalive(self) -> bool:
        """PX4 while taken over: keep streaming the zero setpoint (PX4 ignores it outside OFFBOARD)
        so that the pilot can hand control back by selecting OFFBOARD, which PX4 only accepts with
        a live setpoint stream; the vehicle then hovers until the companion's next command."""
        with self._lock:
            return (
                self._telemetry.flavor is Flavor.PX4
                and self._policy is StreamPolicy.GUARDED
                and self._takeover
                and self._clock() - self._telemetry.heartbeat_time_s <= self.cfg.link_lost_s
            )

    def taken_over(self) -> bool:
        """True while the pilot / a failsafe holds the vehicle outside GUIDED / OFFBOARD."""
        with self._lock:
            return self._takeover

    def set_stream(self, policy: StreamPolicy) -> None:
        """Switch the setpoint stream policy; leaving OFF re-checks the current mode."""
        with self._lock:
            self._policy = policy
            self._takeover = False
            if policy is StreamPolicy.GUARDED:
                self._check_mode()

    def set_velocity(self, cmd: VelocityCommand) -> bool:
        """Make ``cmd`` (world ENU velocities, yaw rate) the current setpoint and send it now.

        Returns False (nothing sent) when commanding is not allowed (mode left GUIDED/OFFBOARD,
        link lost, stream off); the stored setpoint is then not changed.
        """
        values = (cmd.vx_m_s, cmd.vy_m_s, cmd.vz_m_s, cmd.yaw_rate_rad_s)
        if not all(math.isfinite(v) for v in values):
            raise AutopilotLinkError(f"non-finite velocity command {values}")
        if not self.commanding():
            return False
        with self._lock:
            self._setpoint_ned = enu_to_ned_velocity(*values)
            if values[0] or values[1]:
                self._hold_ned = self._zero_since_s = None
        return self._send_setpoint()

    def hover(self) -> bool:
        """Zero velocity and yaw rate (sent at once when commanding)."""
        return self.set_velocity(VelocityCommand())

    def _update_hold(self) -> tuple[float, float] | None:
        """PX4 only (``cfg.px4_hold_position``): the horizontal position a zero-velocity setpoint
        holds. PX4 flies a velocity setpoint without holding the position, so at zero it kept
        drifting at up to 0.3 m/s for seconds (SIH, 1.15: 1.7 m in 7 s after one stop). The point
        is latched once the vehicle has braked - horizontal speed under ``px4_hold_speed_m_s`` (a
        position step at speed would brake more softly than the velocity controller), or
        ``px4_hold_after_s`` after the command became zero (the drift itself can exceed that speed)
        - and dropped by any horizontal command, or when the vehicle is farther than
        ``px4_hold_max_m`` from it (an estimator reset moved the local frame). Caller holds the lock."""
        tel = self._telemetry
        if tel.flavor is not Flavor.PX4 or not self.cfg.px4_hold_position or not tel.have_position:
            self._hold_ned = self._zero_since_s = None
            return None
        vn, ve = self._setpoint_ned[0], self._setpoint_ned[1]
        if vn or ve:
            self._hold_ned = self._zero_since_s = None
            return None
        now = self._clock()
        if self._zero_since_s is None:
            self._zero_since_s = now
        here = (tel.x_ned_m, tel.y_ned_m)
        hold = self._hold_ned
        if hold is not None and math.hypot(hold[0] - here[0], hold[1] - here[1]) > self.cfg.px4_hold_max_m:
            hold = self._hold_ned = None
        slow = math.hypot(tel.vx_ned_m_s, tel.vy_ned_m_s) < self.cfg.px4_hold_speed_m_s
        if hold is None and (slow or now - self._zero_since_s >= self.cfg.px4_hold_after_s):
            hold = self._hold_ned = here
        return hold

    def _send_setpoint(self) -> bool:
        with self._lock:
            vn, ve, vd, yaw_rate = self._setpoint_ned
            hold = self._update_hold()
            tel = self._telemetry
            target = (tel.system_id, tel.component_id)
            self._last_setpoint_s = self._clock()
        mask, (x, y) = (VELOCITY_TYPE_MASK, (0.0, 0.0)) if hold is None else (HOLD_TYPE_MASK, hold)
        ok = self._send(
            lambda m: m.set_position_target_local_ned_send(
                self.time_boot_ms(),
                target[0],
                target[1],
                mavlink2.MAV_FRAME_LOCAL_NED,
                mask,
                x,
                y,
                0.0,
                vn,
                ve,
                vd,
                0.0,
                0.0,
                0.0,
                0.0,
                yaw_rate,
            )
        )
        if ok:
            self.setpoints_sent += 1
        return ok

    # ----------------------------------------------------------------- obstacle distances

    def enable_obstacles(self, rate_hz: float, max_age_s: float) -> None:
        """Send OBSTACLE_DISTANCE at ``rate_hz`` from the writer thread, from sectors at most
        ``max_age_s`` old (older ones are not sent: the autopilot's stale-data timeout acts)."""
        if not (rate_hz > 0 and max_age_s > 0):
            raise AutopilotLinkError(f"bad obstacle stream rate {rate_hz} Hz / age {max_age_s} s")
        with self._lock:
            self._obstacle_period_s = 1.0 / rate_hz
            self._obstacle_max_age_s = max_age_s

    def set_obstacles(self, distances_cm: NDArray[np.uint16], min_cm: int, max_cm: int) -> bool:
        """The newest 72 sectors (cm, body FRD, :mod:`companion.core.obstacle`), measured at the
        link's current pose; False (ignored) before the first position or for a wrong shape."""
        d = np.asarray(distances_cm)
        if d.shape != (N_SECTORS,):
            log.warning("obstacle sectors of shape %s dropped", d.shape)
            return False
        st = self.state()
        if st.pose is None:
            return False
        with self._lock:
            self._obstacles = _Obstacles(
                d.astype(np.uint16), st.pose.x_m, st.pose.y_m, st.pose.yaw_rad, min_cm, max_cm, self._clock()
            )
        return True

    def _send_obstacles(self, now: float) -> bool:
        """One OBSTACLE_DISTANCE from the latest sectors aged to the current pose (if fresh enough)."""
        with self._lock:
            ob = self._obstacles
            max_age = self._obstacle_max_age_s
            connected = now - self._telemetry.heartbeat_time_s <= self.cfg.link_lost_s
        if ob is None or not connected or now - ob.time_s > max_age:
            return False
        pose = self.state().pose
        if pose is None:
            return False
        moved = math.hypot(pose.x_m - ob.x_m, pose.y_m - ob.y_m)
        dyaw = math.remainder(pose.yaw_rad - ob.yaw_rad, math.tau)
        d = age_sectors(ob.distances_cm, dyaw, moved, ob.min_cm, ob.max_cm)
        values = [int(v) for v in d]
        conn = self._conn
        if conn is not None and not conn.mavlink20():
            if not self._warned_v1:  # message id 330 exists only in MAVLink 2
                self._warned_v1 = True
                log.warning("MAVLink %s speaks MAVLink 1: no OBSTACLE_DISTANCE until it speaks 2", self.url)
            return False
        ok = self._send(
            lambda m: m.obstacle_distance_send(
                int(self.time_boot_ms()) * 1000,
                mavlink2.MAV_DISTANCE_SENSOR_UNKNOWN,
                values,
                int(SECTOR_DEG),
                ob.min_cm,
                ob.max_cm,
                float(SECTOR_DEG),
                0.0,
                mavlink2.MAV_FRAME_BODY_FRD,
            )
        )
        if ok:
            self.obstacles_sent += 1
        return ok

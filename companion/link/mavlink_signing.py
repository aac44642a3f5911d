"""MAVLink 2 signing of :class:`~companion.link.mavlink.AutopilotLink` (``link.signing`` in the config).

With a key the link signs everything it sends (pymavlink's ``setup_signing`` on the connection,
forced to MAVLink 2 from the first frame) and admits from the autopilot only frames that
:func:`companion.link.signing.check_frame` accepts, plus unsigned RADIO_STATUS / RADIO from a
telemetry radio. Everything else is dropped and counted, the first one logged.

pymavlink's own incoming check is switched off on the connection (it records a stream's timestamp
before checking the signature, and it updates the sender's timestamp from the reader thread while
the writer thread signs); this class does both, the timestamp under the link's write lock. The
outgoing timestamp never falls behind the wall clock and carries over to a reopened connection,
so a reconnect is never a replay.

``install``: before the first signed heartbeat the link also admits *unsigned* frames, so that it
can reach an autopilot that has no key yet and send it SETUP_SIGNING; from the first heartbeat
signed with the key on, unsigned frames are refused.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from companion.link.signing import RADIO_MSG_IDS, Verdict, check_frame, signing_timestamp

__all__ = ["LinkSigner"]

log = logging.getLogger(__name__)


def _admit_at_parse(mav: Any, msg_id: int) -> bool:
    """pymavlink's allow_unsigned_callback: let every frame through to :meth:`LinkSigner.admit`."""
    return True


def _no_parse_check(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """Replaces pymavlink's check_signature on the connection (see the module docstring)."""
    return False


class LinkSigner:
    """Signing state of one link: ``key`` (32 bytes), the ``link_id`` of what it signs, the link's
    ``write_lock`` (held while a frame is signed and sent), ``wall_clock`` in Unix seconds."""

    def __init__(
        self,
        key: bytes,
        link_id: int,
        write_lock: threading.Lock,
        accept_unsigned: bool = False,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.key = key
        self.link_id = link_id
        self._lock = write_lock
        self._wall = wall_clock
        self.accept_unsigned = accept_unsigned
        self.streams: dict[tuple[int, int, int], int] = {}
        self.rejected = 0
        self._warned = False

    def attach(self, conn: Any) -> None:
        """Sign everything ``conn`` (a mavutil connection) sends from now on."""
        if not conn.mavlink20():
            conn.auto_mavlink_version(bytes([253]))  # pymavlink's switch to MAVLink 2 (signing needs it)
        conn.setup_signing(
            self.key,
            sign_outgoing=True,
            allow_unsigned_callback=_admit_at_parse,
            initial_timestamp=signing_timestamp(self._wall()),
            link_id=self.link_id,
        )
        conn.mav.check_signature = _no_parse_check

    @staticmethod
    def carry_over(old: Any, new: Any) -> None:
        """Call under the write lock when ``new`` replaces ``old``: ``new`` continues past ``old``'s
        last timestamp (same link id and system/component ids: the same stream)."""
        new.mav.signing.timestamp = max(int(new.mav.signing.timestamp), int(old.mav.signing.timestamp) + 1)

    def stamp(self, mav: Any) -> None:
        """Call under the write lock before a send: the timestamp is at least the wall clock."""
        s = mav.signing
        s.timestamp = max(int(s.timestamp), signing_timestamp(self._wall()))

    def check(self, msg: Any, mav: Any) -> Verdict:
        """The signature verdict of a received message; an accepted one raises our timestamp."""
        verdict, stamp = check_frame(
            self.key,
            msg.get_msgbuf(),
            msg.get_srcSystem(),
            msg.get_srcComponent(),
            self.streams,
            int(mav.signing.timestamp),
        )
        if verdict is Verdict.OK:
            with self._lock:
                mav.signing.timestamp = max(int(mav.signing.timestamp), stamp)
        return verdict

    def admit(self, msg: Any, mav: Any) -> bool:
        """Whether a received message is used; a dropped one is counted (and the first logged)."""
        verdict = self.check(msg, mav)
        if verdict is Verdict.OK:
            return True
        if verdict is Verdict.UNSIGNED and (self.accept_unsigned or msg.get_msgId() in RADIO_MSG_IDS):
            return True
        self.rejected += 1
        if not self._warned:
            self._warned = True
            log.warning(
                "dropped %s from %d/%d: %s (link signing is on); further ones are only counted",
                msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), verdict.value.replace("_", " "),
            )  # fmt: skip
        return False

"""The link's command channel on its own (companion.link.mavlink_commands): acks, retries, typed
errors with the MAV_RESULT as a field, and time only from the injected clock."""

from __future__ import annotations

import threading
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as m2

from companion.link.mavlink_commands import (
    AutopilotCommandError,
    AutopilotLinkError,
    CommandChannel,
    MavResult,
)
from companion.link.mavlink_modes import Flavor
from companion.mission_config import LinkConfig


class StepClock:
    """A clock that advances ``step_s`` every time it is read (no real time involved)."""

    def __init__(self, step_s: float = 0.25) -> None:
        self.t = 0.0
        self.step_s = step_s

    def __call__(self) -> float:
        self.t += self.step_s
        return self.t


class Recorder:
    """The link's ``send``: records (command, confirmation, params) and acks through ``answer``."""

    def __init__(self, answer: dict[int, int]) -> None:
        self.sent: list[tuple[int, int, tuple[float, ...]]] = []
        self.answer = answer
        self.channel: CommandChannel | None = None

    def __call__(self, build: Any) -> bool:
        rec = self

        class Mav:
            def command_long_send(self, system: int, comp: int, cmd: int, conf: int, *p: float) -> None:
                rec.sent.append((cmd, conf, p))
                if cmd in rec.answer and rec.channel is not None:
                    rec.channel.on_ack(cmd, rec.answer[cmd])

        build(Mav())
        return True


def _channel(answer: dict[int, int], retries: int = 2) -> tuple[CommandChannel, Recorder]:
    cfg = LinkConfig(command_retries=retries, command_timeout_s=0.5)
    rec = Recorder(answer)
    ch = CommandChannel(cfg, rec, lambda: (1, 1), lambda: Flavor.ARDUPILOT, threading.RLock(), StepClock())
    rec.channel = ch
    return ch, rec


def test_ack_is_returned_as_mav_result() -> None:
    """An ACCEPTED ack ends the command after one send; the result is a MavResult."""
    ch, rec = _channel({m2.MAV_CMD_NAV_LAND: m2.MAV_RESULT_ACCEPTED})
    assert ch.command_long(m2.MAV_CMD_NAV_LAND, (0.0,)) is MavResult.ACCEPTED
    assert [s[:2] for s in rec.sent] == [(m2.MAV_CMD_NAV_LAND, 0)]


def test_refusal_is_a_typed_error_callers_can_branch_on() -> None:
    """A DENIED ack raises AutopilotCommandError(result=DENIED, command) with the usual one-line text."""
    ch, _ = _channel({m2.MAV_CMD_NAV_TAKEOFF: m2.MAV_RESULT_DENIED})
    with pytest.raises(AutopilotCommandError) as info:
        ch.require_accepted(m2.MAV_CMD_NAV_TAKEOFF, (), "NAV_TAKEOFF")
    err = info.value
    assert isinstance(err, AutopilotLinkError)
    assert (
        err.result is MavResult.DENIED and err.command == m2.MAV_CMD_NAV_TAKEOFF and err.what == "NAV_TAKEOFF"
    )
    assert str(err) == "NAV_TAKEOFF: refused by the autopilot (MAV_RESULT 2)"


def test_no_ack_retries_with_confirmation_then_result_none() -> None:
    """Without an ack the command is resent with confirmation 1..retries, then fails with result None."""
    ch, rec = _channel({}, retries=2)
    with pytest.raises(AutopilotCommandError) as info:
        ch.require_accepted(m2.MAV_CMD_DO_SET_MODE, (1.0, 4.0), "set mode GUIDED")
    assert info.value.result is None and "no COMMAND_ACK" in str(info.value)
    assert [s[1] for s in rec.sent] == [0, 1, 2]


def test_unknown_result_number_stays_an_int() -> None:
    """A MAV_RESULT this dialect does not know is kept as its number."""
    assert MavResult.of(42) == 42 and not isinstance(MavResult.of(42), MavResult)
    assert MavResult.of(None) is None and MavResult.of(5) is MavResult.IN_PROGRESS

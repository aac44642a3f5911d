"""The braking model read from the vehicle's parameters (companion/link/braking.py)."""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from companion.link.braking import Braking, braking_from_params, braking_param_names, read_braking
from companion.link.mavlink_modes import Flavor

SOURCE = "WPNAV_ACCEL, PSC_JERK_XY"


def test_arducopter_parameters_become_its_braking_model() -> None:
    """WPNAV_ACCEL is cm/s^2 (0 or less: ArduCopter's built-in 250), PSC_JERK_XY m/s^3."""
    assert braking_from_params(Flavor.ARDUPILOT, {"WPNAV_ACCEL": 250.0, "PSC_JERK_XY": 5.0}) == Braking(
        2.5, 5.0, SOURCE
    )
    assert braking_from_params(Flavor.ARDUPILOT, {"WPNAV_ACCEL": 0.0, "PSC_JERK_XY": 8.0}) == Braking(
        2.5, 8.0, SOURCE
    )


@pytest.mark.parametrize(
    "values",
    [
        {"WPNAV_ACCEL": 250.0},  # a parameter missing
        {"WPNAV_ACCEL": 250.0, "PSC_JERK_XY": float("nan")},
        {"WPNAV_ACCEL": 5.0e4, "PSC_JERK_XY": 5.0},  # 500 m/s^2: not a multicopter's braking
        {"WPNAV_ACCEL": 250.0, "PSC_JERK_XY": 0.0},
    ],
)
def test_missing_or_implausible_parameters_leave_the_config_model(values: dict[str, float]) -> None:
    assert braking_from_params(Flavor.ARDUPILOT, values) is None


def test_px4_reads_nothing() -> None:
    """PX4's OFFBOARD velocity control has no shaping parameters: nothing is asked, the config stays."""
    assert braking_param_names(Flavor.PX4) == ()
    asked: list[Sequence[str]] = []

    class Link:
        def read_params(self, names: Sequence[str], timeout_s: float) -> dict[str, float]:
            asked.append(names)
            return {}

    assert read_braking(Link(), Flavor.PX4, 1.0) is None
    assert asked == []
    assert braking_from_params(Flavor.PX4, {"WPNAV_ACCEL": 250.0, "PSC_JERK_XY": 5.0}) is None


def test_an_unanswered_read_leaves_the_config_model() -> None:
    class Link:
        def read_params(self, names: Sequence[str], timeout_s: float) -> dict[str, float]:
            return {"WPNAV_ACCEL": 250.0}

    assert read_braking(Link(), Flavor.ARDUPILOT, 1.0) is None

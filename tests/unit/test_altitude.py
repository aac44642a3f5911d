"""Altitude: PID gains verified with python-control, the discrete PID matches, phases and clamps."""

from __future__ import annotations

import math
import warnings

import control
import numpy as np
import pytest
from scipy.linalg import expm

from companion.config import AltitudeConfig, CameraConfig, TimingConfig
from companion.core.altitude import AltitudeManager, Phase, VerticalPid

DT = TimingConfig().dt_s


def _plant(tau_s: float) -> control.TransferFunction:
    """Vertical dynamics: vz follows the setpoint with a first-order lag; altitude integrates vz."""
    return control.tf([1.0], [tau_s, 1.0, 0.0])


def _closed_loop_discrete(cfg: AltitudeConfig, dt_s: float) -> control.TransferFunction:
    """r -> alt with the discrete PID of VerticalPid (I on error, D on measurement) and a ZOH plant."""
    z = control.tf([1.0, 0.0], [1.0], dt_s)
    integ = dt_s * z / (z - 1)
    c_r = cfg.kp + cfg.ki * integ
    c_y = cfg.kp + cfg.ki * integ + cfg.kd * (1 - 1 / z) / dt_s
    gd = control.c2d(_plant(cfg.vertical_tau_s), dt_s, "zoh")
    return control.feedback(gd, c_y) * c_r


def _closed_loop_continuous(cfg: AltitudeConfig) -> control.TransferFunction:
    s = control.tf([1.0, 0.0], [1.0])
    c_r = cfg.kp + cfg.ki / s
    c_y = cfg.kp + cfg.ki / s + cfg.kd * s
    return control.feedback(_plant(cfg.vertical_tau_s), c_y) * c_r


def test_default_gains_meet_overshoot_and_settling_specs() -> None:
    """Closed-loop step (continuous and sampled at dt): overshoot <= 10 %, 2 % settling <= 3 s."""
    cfg = AltitudeConfig()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cont = control.step_info(_closed_loop_continuous(cfg), T=np.arange(0.0, 20.0, 0.005))
        disc = control.step_info(_closed_loop_discrete(cfg, DT), T=np.arange(0.0, 20.0, DT))
    for info in (cont, disc):
        assert info["Overshoot"] <= 10.0, info
        assert info["SettlingTime"] <= 3.0, info
        assert info["SteadyStateValue"] == pytest.approx(1.0, abs=1e-6)


def _simulate(pid: VerticalPid, tau_s: float, alt0_m: float, target_m: float, n: int) -> np.ndarray:
    """The PID in a loop with the exact ZOH discretisation of the plant; altitudes after each tick."""
    a = np.array([[0.0, 1.0], [0.0, -1.0 / tau_s]])
    b = np.array([[0.0], [1.0 / tau_s]])
    m = expm(np.block([[a, b], [np.zeros((1, 3))]]) * pid.dt_s)
    ad, bd = m[:2, :2], m[:2, 2]
    x = np.array([alt0_m, 0.0])
    out = [x[0]]
    for _ in range(n):
        x = ad @ x + bd * pid.update(target_m, float(x[0]))
        out.append(x[0])
    return np.array(out)


@pytest.mark.parametrize("ki", [0.0, 0.3])
def test_discrete_pid_in_loop_matches_control_step_response(ki: float) -> None:
    """Unsaturated, VerticalPid in a simulated loop reproduces control.step_response of the discrete loop."""
    cfg = AltitudeConfig(ki=ki)
    pid = VerticalPid.from_config(cfg, DT)
    step_m, n = 0.4, 60
    sim = _simulate(pid, cfg.vertical_tau_s, 1.31, 1.31 + step_m, n) - 1.31
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = control.step_response(_closed_loop_discrete(cfg, DT), T=np.arange(n + 1) * DT)
    np.testing.assert_allclose(sim, step_m * np.asarray(ref.outputs).ravel(), atol=1e-9)


@pytest.mark.parametrize(("alt0", "target"), [(1.31, 2.1), (2.6, 1.5), (0.5, 2.6)])
def test_saturated_phase_changes_still_meet_specs(alt0: float, target: float) -> None:
    """Real phase changes, with vz clipped at vz_max: overshoot <= 10 %, and settled (2 %) within the
    slew time at vz_max plus 3 s."""
    cfg = AltitudeConfig()
    y = _simulate(VerticalPid.from_config(cfg, DT), cfg.vertical_tau_s, alt0, target, 80)
    step = target - alt0
    rel = (y - alt0) / step
    assert (rel.max() - 1.0) * 100.0 <= 10.0
    outside = np.nonzero(np.abs(rel - 1.0) > 0.02)[0]
    settle_s = (outside[-1] + 1) * DT
    assert settle_s <= abs(step) / cfg.vz_max_m_s + 3.0


def test_pid_output_clipped_and_integral_does_not_wind_up() -> None:
    """Output never exceeds vz_max; a long saturated climb with ki > 0 does not overshoot by much."""
    cfg = AltitudeConfig(ki=0.5)
    pid = VerticalPid.from_config(cfg, DT)
    assert pid.update(10.0, 0.0) == cfg.vz_max_m_s
    y = _simulate(VerticalPid.from_config(cfg, DT), cfg.vertical_tau_s, 0.5, 3.0, 80)
    assert y.max() <= 3.0 + 0.1 * 2.5
    with pytest.raises(ValueError, match="finite"):
        pid.update(float("nan"), 1.0)


def test_phase_switching_rule() -> None:
    """survey for survey_ticks after a subtask starts, then room; a gated detection or exploit -> inspect,
    held for inspect_hold_ticks after the last gated detection."""
    cfg = AltitudeConfig()
    m = AltitudeManager(cfg, DT)
    phases = [m.choose_phase(False, False) for _ in range(cfg.survey_ticks + 2)]
    assert phases == [Phase.SURVEY] * cfg.survey_ticks + [Phase.ROOM] * 2
    assert m.choose_phase(True, False) == Phase.INSPECT
    held = [m.choose_phase(False, False) for _ in range(cfg.inspect_hold_ticks + 1)]
    assert held == [Phase.INSPECT] * cfg.inspect_hold_ticks + [Phase.ROOM]
    assert m.choose_phase(False, True) == Phase.INSPECT
    m.start_subtask()
    assert m.choose_phase(False, False) == Phase.SURVEY


def test_targets_clamped_to_ceiling_and_pitch_snapped() -> None:
    """Targets: 3.0/2.0/1.5 m clamped to ceiling - 0.4 m and >= min_alt_m; pitches snap to 30 deg steps."""
    m = AltitudeManager(AltitudeConfig(), DT)
    assert m.target_alt_m(Phase.SURVEY, 10.0) == 3.0
    assert m.target_alt_m(Phase.SURVEY, 2.5) == pytest.approx(2.1)
    assert m.target_alt_m(Phase.ROOM, 2.5) == 2.0
    assert m.target_alt_m(Phase.ROOM, 2.2) == pytest.approx(1.8)
    assert m.target_alt_m(Phase.INSPECT, 0.6) == 0.5
    with pytest.raises(ValueError, match="ceiling_m"):
        m.target_alt_m(Phase.ROOM, float("nan"))
    assert m.cam_pitch_rad(Phase.SURVEY) == pytest.approx(math.radians(-30))
    assert m.cam_pitch_rad(Phase.INSPECT) == 0.0
    odd = AltitudeManager(AltitudeConfig(room_pitch_deg=-50.0), DT, CameraConfig())
    assert odd.cam_pitch_rad(Phase.ROOM) == pytest.approx(math.radians(-60))
    cmd = m.step(1.31, 2.8)
    assert cmd.phase == Phase.SURVEY and cmd.target_alt_m == pytest.approx(2.4) and cmd.vz_m_s > 0


def test_hold_altitude_overrides_the_phase_height_within_the_same_limits() -> None:
    """``hold_alt_m`` (a look at an object from the height that centres it) replaces the phase's target,
    clamped to the ceiling margin and ``min_alt_m``; the phase itself is still chosen by the rule."""
    m = AltitudeManager(AltitudeConfig(), DT)
    cmd = m.step(1.5, 2.5, exploit=True, hold_alt_m=1.07)
    assert cmd.phase == Phase.INSPECT and cmd.target_alt_m == pytest.approx(1.07) and cmd.vz_m_s < 0
    assert m.step(1.5, 2.5, exploit=True, hold_alt_m=2.4).target_alt_m == pytest.approx(2.1)
    assert m.step(1.5, 2.5, exploit=True, hold_alt_m=0.1).target_alt_m == pytest.approx(0.5)
    with pytest.raises(ValueError, match="hold_alt_m"):
        m.step(1.5, 2.5, hold_alt_m=float("nan"))

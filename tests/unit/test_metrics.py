"""Metrics on hand-built trajectories: SPL, Wilson intervals, path length, geodesics, paired statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.eval.metrics import (
    geodesic_field_m,
    mcnemar_exact_p,
    paired_bootstrap_diff,
    path_length_m,
    spl_term,
    wilson_interval,
)


def test_spl_straight_optimal_path_is_one() -> None:
    """A straight path of exactly the shortest length scores SPL 1."""
    path = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [4.0, 0.0]])
    assert spl_term(True, 4.0, path_length_m(path)) == pytest.approx(1.0)


def test_spl_twice_as_long_is_half() -> None:
    """Going out 2 m and back before a 2 m straight run (l = 4 m = 2 l*) scores 0.5."""
    path = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0], [2.0, 0.0]])
    length = path_length_m(path)
    assert length == pytest.approx(4.0)
    assert spl_term(True, 2.0, length) == pytest.approx(0.5)


def test_spl_failure_is_zero_and_shorter_path_is_capped() -> None:
    """A failure scores 0 whatever the path; a path shorter than l* (grid error) is capped at 1."""
    assert spl_term(False, 3.0, 3.0) == 0.0
    assert spl_term(True, 3.0, 2.9) == pytest.approx(1.0)
    assert spl_term(True, 0.0, 0.0) == 1.0


def test_spl_rejects_bad_input() -> None:
    """NaN or negative lengths are refused with a one-line error."""
    with pytest.raises(ValueError, match="shortest"):
        spl_term(True, float("nan"), 1.0)
    with pytest.raises(ValueError, match="path length"):
        spl_term(True, 1.0, -1.0)


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        (5, 10, 0.2366, 0.7634),
        (0, 10, 0.0, 0.2775),
        (10, 10, 0.7225, 1.0),
        (45, 100, 0.3561, 0.5476),
        (1, 20, 0.0089, 0.2361),
    ],
)
def test_wilson_known_values(k: int, n: int, lo: float, hi: float) -> None:
    """Wilson 95 % intervals match published values (e.g. 5/10 -> [0.237, 0.763])."""
    a, b = wilson_interval(k, n)
    assert a == pytest.approx(lo, abs=1e-4)
    assert b == pytest.approx(hi, abs=1e-4)


def test_wilson_edge_cases() -> None:
    """No trials gives the uninformative [0, 1]; impossible counts are refused."""
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_path_length_is_horizontal() -> None:
    """Only x, y count: a climb adds nothing."""
    assert path_length_m([[0, 0, 0], [3, 4, 10]]) == pytest.approx(5.0)
    assert path_length_m([[1.0, 2.0]]) == 0.0


def test_geodesic_goes_around_a_wall() -> None:
    """FMM distance around a wall is longer than the straight line and close to the true detour."""
    cell = 0.1
    free = np.ones((60, 60), dtype=bool)
    free[10:60, 30] = False  # wall from row 10 up, gap at rows 0..9
    tgt = np.zeros_like(free)
    tgt[50, 50] = True
    field = geodesic_field_m(free, tgt, cell)
    start = (50, 10)
    straight = math.hypot(0, 40) * cell
    detour = (math.hypot(50 - 9.5, 30 - 10) + math.hypot(50 - 9.5, 50 - 30)) * cell
    assert field[start] > straight + 1.0
    assert field[start] == pytest.approx(detour, rel=0.08)
    assert field[50, 50] == 0.0
    assert math.isinf(field[20, 30])


def test_geodesic_unreachable_is_inf() -> None:
    """A pocket cut off from the target is inf, so l* of a start there is inf."""
    free = np.ones((20, 20), dtype=bool)
    free[:, 10] = False
    tgt = np.zeros_like(free)
    tgt[5, 15] = True
    field = geodesic_field_m(free, tgt, 0.05)
    assert np.isinf(field[5, 3])
    assert np.isfinite(field[5, 12])


def test_paired_bootstrap_and_mcnemar() -> None:
    """A paired difference of 0.3 in success has a bootstrap interval around it; identical runs give p = 1."""
    a = np.array([1] * 6 + [0] * 4, dtype=float)
    b = np.array([1] * 3 + [0] * 7, dtype=float)
    d, lo, hi = paired_bootstrap_diff(a, b, np.random.default_rng(0), n_boot=2000)
    assert d == pytest.approx(0.3)
    assert lo <= 0.3 <= hi and lo >= 0.0
    assert mcnemar_exact_p(a.astype(bool), a.astype(bool)) == 1.0
    # 3 discordant pairs all one way: p = 2 * 0.5^3 = 0.25
    assert mcnemar_exact_p(a.astype(bool), b.astype(bool)) == pytest.approx(0.25)

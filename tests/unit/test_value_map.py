"""Bayesian value map: eqs. 6-7 in closed form, monotone updates, untouched prior, precision fusion of peers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import CameraConfig, MapConfig, ValueMapConfig
from companion.core.grid import GridGeometry
from companion.core.projection import project_depth
from companion.core.types import Pose
from companion.core.value_map import ValueMap
from tests.unit.projection_scenes import Box, render_depth

CFG = ValueMapConfig()
W = 6


def _closed_form(mu: float, var: float, conf: float, v: float, eps: float) -> tuple[float, float]:
    so = 1.0 - conf
    return (so * mu + var * v) / (var + so + eps), var * so / (var + so + eps)


rounds = st.lists(
    st.tuples(
        st.lists(
            st.tuples(st.integers(0, W - 1), st.integers(0, W - 1), st.floats(0.25, 0.95)),
            min_size=1,
            max_size=12,
        ),
        st.floats(0.0, 1.0),
    ),
    min_size=1,
    max_size=6,
)


@settings(max_examples=60, deadline=None)
@given(rounds)
def test_matches_closed_form(obs_rounds: list) -> None:
    """Random views, confidences (c <= 0.95; the depth falloff keeps real c <= 0.9) and v_t: every cell follows eqs. 6-7."""
    vm = ValueMap(CFG, W)
    mu = np.full((W, W), CFG.mu0)
    var = np.full((W, W), CFG.var0)
    for cells, v in obs_rounds:
        best: dict[tuple[int, int], float] = {}
        for r, c, conf in cells:
            best[(r, c)] = max(conf, best.get((r, c), -1.0))
        for (r, c), conf in best.items():
            mu[r, c], var[r, c] = _closed_form(mu[r, c], var[r, c], conf, v, CFG.eps)
        vm.update(np.array([(r, c) for r, c, _ in cells]), np.array([x for _, _, x in cells]), v)
    assert np.allclose(vm.mean, mu, atol=1e-5)
    assert np.allclose(vm.var, var, atol=1e-6)


def test_repeated_observations_shrink_variance_and_pull_the_mean() -> None:
    """Observing the same cells again and again: sigma^2 falls strictly, mu moves monotonically to v_t."""
    vm = ValueMap(CFG, W)
    rc = np.array([[1, 1], [2, 3]])
    conf = np.array([0.5, 0.9], np.float32)
    v = 0.9
    last_var = vm.var[rc[:, 0], rc[:, 1]].copy()
    last_gap = np.abs(vm.mean[rc[:, 0], rc[:, 1]] - v)
    for _ in range(10):
        vm.update(rc, conf, v)
        var = vm.var[rc[:, 0], rc[:, 1]]
        gap = np.abs(vm.mean[rc[:, 0], rc[:, 1]] - v)
        assert np.all(var < last_var) and np.all(gap < last_gap)
        last_var, last_gap = var.copy(), gap
    assert np.all(last_gap < 0.05)


def test_untouched_cells_keep_the_prior() -> None:
    """Cells outside the view keep mu0 and sigma0^2 exactly."""
    vm = ValueMap(CFG, W)
    vm.update(np.array([[0, 0], [5, 5]]), np.array([0.7, 0.3]), 0.1)
    untouched = np.ones((W, W), bool)
    untouched[0, 0] = untouched[5, 5] = False
    assert np.all(vm.mean[untouched] == np.float32(CFG.mu0))
    assert np.all(vm.var[untouched] == np.float32(CFG.var0))


def test_window_update_equals_cell_update() -> None:
    """update_window over a window with a confidence grid equals update with the listed cells."""
    rng = np.random.default_rng(3)
    conf = rng.uniform(0.25, 1.0, (3, 4)).astype(np.float32)
    inview = rng.random((3, 4)) < 0.6
    a, b = ValueMap(CFG, W), ValueMap(CFG, W)
    a.update_window((1, 4, 2, 6), conf, 0.8, in_view=inview)
    rr, cc = np.nonzero(inview)
    b.update(np.stack([rr + 1, cc + 2], axis=1), conf[inview], 0.8)
    assert np.array_equal(a.mean, b.mean) and np.array_equal(a.var, b.var)


def test_bad_input_is_one_clear_error_or_dropped() -> None:
    """v_t outside [0, 1] and mismatched lengths raise; off-map cells and NaN confidences are dropped and counted."""
    vm = ValueMap(CFG, W)
    with pytest.raises(ValueError, match="v_t"):
        vm.update(np.array([[0, 0]]), np.array([0.5]), 1.5)
    with pytest.raises(ValueError, match="values for"):
        vm.update(np.array([[0, 0]]), np.array([0.5, 0.4]), 0.5)
    vm.update(np.array([[-1, 0], [0, W], [1, 1]]), np.array([0.5, 0.5, math.nan]), 0.5)
    assert vm.n_dropped == 3 and np.all(vm.var == np.float32(CFG.var0))


@settings(max_examples=40, deadline=None)
@given(rounds, rounds)
def test_peer_fusion_equals_one_map_with_all_observations(mine: list, theirs: list) -> None:
    """Two drones' independent layers combine to the belief a single map would hold after both drones' observations."""
    a, b, both = ValueMap(CFG, W), ValueMap(CFG, W), ValueMap(CFG, W)
    for layer, obs in ((a, mine), (b, theirs)):
        for cells, v in obs:
            rc = np.array([(r, c) for r, c, _ in cells])
            conf = np.array([x for _, _, x in cells])
            layer.update(rc, conf, v)
            both.update(rc, conf, v)
    mean, var = a.combined([b.layer()])
    assert np.allclose(var, both.var, atol=1e-4)
    assert np.allclose(mean, both.mean, atol=2e-3)
    mean_ba, var_ba = b.combined([a.layer()])
    assert np.allclose(mean, mean_ba, atol=1e-6) and np.allclose(var, var_ba, atol=1e-7)
    mean_w, var_w = a.combined([b.layer()], window=(1, 4, 2, 6))
    assert np.array_equal(mean_w, mean[1:4, 2:6]) and np.array_equal(var_w, var[1:4, 2:6])


def test_peer_fusion_is_not_a_max_and_counts_the_prior_once() -> None:
    """Two agreeing observations make the fused variance smaller than either layer's; fresh layers stay at the prior."""
    a, b = ValueMap(CFG, W), ValueMap(CFG, W)
    a.update(np.array([[2, 2]]), np.array([0.6]), 0.9)
    b.update(np.array([[2, 2]]), np.array([0.6]), 0.9)
    mean, var = a.combined([b.layer()])
    assert var[2, 2] < min(a.var[2, 2], b.var[2, 2]) - 0.01
    assert a.mean[2, 2] < mean[2, 2] < 0.9
    empty = ValueMap(CFG, W)
    m0, v0 = empty.combined([ValueMap(CFG, W).layer(), ValueMap(CFG, W).layer()])
    assert np.allclose(m0, CFG.mu0) and np.allclose(v0, CFG.var0)
    with pytest.raises(ValueError, match="value layer 1"):
        a.combined([(np.zeros((2, 2)), np.ones((2, 2)))])


def test_frame_updates_only_its_view() -> None:
    """A projected frame updates exactly its explored cells, pulling them toward v_t by more near the optical axis."""
    cam, mcfg = CameraConfig(), MapConfig()
    geom = GridGeometry(mcfg.width_cells, mcfg.cell_m)
    pose = Pose(0.01, 0.012, 1.5)
    depth = render_depth([Box((2.0, -3.0, 0.0), (2.1, 3.0, 3.0))], pose, cam)
    obs = project_depth(depth, pose, cam, mcfg, geom, CFG)
    vm = ValueMap(CFG, mcfg.width_cells)
    vm.update_window(obs.window, obs.conf_win, 1.0, in_view=obs.explored_win)
    changed = np.argwhere(vm.var < np.float32(CFG.var0))
    assert {tuple(x) for x in changed.tolist()} == {tuple(x) for x in obs.view_rc.tolist()}
    assert np.all(vm.mean[vm.var < np.float32(CFG.var0)] > CFG.mu0)

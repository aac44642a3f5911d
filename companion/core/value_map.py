"""Bayesian value map (paper eqs. 6-7): per-cell Gaussian belief of goal relevance.

Each cell holds a mean mu and a variance sigma^2, starting at the prior (mu0, sigma0^2). A frame
with detection confidence v_t observes every cell of its view with mean v_t and variance
sigma_obs^2 = 1 - c(x), c the cone confidence of eq. 8 (computed by the projection); the cell's
belief becomes the product of the two Gaussians (eqs. 6-7, with the paper's small epsilon in
the denominators). Cells outside the view are untouched.

Peer fusion (:meth:`ValueMap.combined`). Eqs. 6-7 add precisions: 1/sigma_{t+1}^2 =
1/sigma_t^2 + 1/sigma_obs^2, and mu/sigma^2 gains mu_obs/sigma_obs^2. A layer k that started
at the prior therefore carries the information I_k = 1/sigma_k^2 - 1/sigma0^2 and the evidence
e_k = mu_k/sigma_k^2 - mu0/sigma0^2 beyond the prior. Layers built from independent
observations (each drone's own frames) combine as

    1/sigma^2 = 1/sigma0^2 + sum_k I_k,      mu = (mu0/sigma0^2 + sum_k e_k) * sigma^2,

which is exactly the belief one map would hold after all the layers' observations (up to the
epsilon). The prior is counted once; an element-wise max would throw away the count of
observations, and a plain product of the layers would count the prior once per layer. The
layers must be independent: a drone sends only its own layer and never one it combined.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.config import ValueMapConfig

__all__ = ["ValueMap"]

log = logging.getLogger(__name__)

Window = tuple[int, int, int, int]


class ValueMap:
    """Mean and variance grids, float32 (W, W), of one drone's own observations."""

    def __init__(self, cfg: ValueMapConfig, width_cells: int) -> None:
        if width_cells < 1:
            raise ValueError(f"width_cells must be >= 1, got {width_cells}")
        self.cfg = cfg
        self.width_cells = int(width_cells)
        self.mean: NDArray[np.float32] = np.full((width_cells, width_cells), cfg.mu0, dtype=np.float32)
        self.var: NDArray[np.float32] = np.full((width_cells, width_cells), cfg.var0, dtype=np.float32)
        self.n_dropped = 0

    def reset(self) -> None:
        """Back to the prior everywhere (a new goal prompt)."""
        self.mean.fill(self.cfg.mu0)
        self.var.fill(self.cfg.var0)

    @staticmethod
    def _check_value(v_t: float) -> float:
        v = float(v_t)
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"observation value v_t must be in [0, 1], got {v_t!r}")
        return v

    def update_window(
        self,
        window: Window,
        conf_win: NDArray[np.floating],
        v_t: float,
        in_view: NDArray[np.bool_] | None = None,
    ) -> None:
        """Eqs. 6-7 for the cells of ``window = (r0, r1, c0, c1)`` that are in the view.

        ``conf_win``: c(x) in [0, 1] per window cell; ``in_view``: which cells were observed
        (default: ``conf_win > 0``). sigma_obs^2 = 1 - c, observation mean ``v_t`` in [0, 1].
        """
        v = self._check_value(v_t)
        r0, r1, c0, c1 = (int(x) for x in window)
        if not (0 <= r0 <= r1 <= self.width_cells and 0 <= c0 <= c1 <= self.width_cells):
            raise ValueError(f"window {window} is not inside a {self.width_cells}-cell map")
        conf = np.asarray(conf_win, dtype=np.float32)
        if conf.shape != (r1 - r0, c1 - c0):
            raise ValueError(f"conf_win is {conf.shape}, window is {(r1 - r0, c1 - c0)}")
        mask = conf > 0 if in_view is None else np.asarray(in_view, dtype=bool)
        if mask.shape != conf.shape:
            raise ValueError(f"in_view is {mask.shape}, window is {conf.shape}")
        if not mask.any():
            return
        mu_w = self.mean[r0:r1, c0:c1]
        var_w = self.var[r0:r1, c0:c1]
        mu = mu_w[mask]
        var = var_w[mask]
        var_obs = 1.0 - np.clip(conf[mask], 0.0, 1.0)
        denom = var + var_obs + np.float32(self.cfg.eps)
        mu_w[mask] = (var_obs * mu + var * np.float32(v)) / denom
        var_w[mask] = var * var_obs / denom

    def update(self, view_rc: ArrayLike, view_conf: ArrayLike, v_t: float) -> None:
        """Eqs. 6-7 for the cells ``view_rc`` (int (K, 2) row, col) with cone confidences ``view_conf`` (K,).

        Cells outside the map, or with a non-finite confidence, are dropped and counted in
        ``n_dropped``; a cell listed twice is observed once, with its largest confidence.
        """
        rc = np.asarray(view_rc, dtype=np.int64).reshape(-1, 2)
        conf = np.asarray(view_conf, dtype=np.float32).reshape(-1)
        if conf.shape[0] != rc.shape[0]:
            raise ValueError(f"view_conf has {conf.shape[0]} values for {rc.shape[0]} cells")
        w = self.width_cells
        keep = (rc[:, 0] >= 0) & (rc[:, 0] < w) & (rc[:, 1] >= 0) & (rc[:, 1] < w) & np.isfinite(conf)
        self.n_dropped += int(rc.shape[0] - np.count_nonzero(keep))
        rc, conf = rc[keep], np.clip(conf[keep], 0.0, 1.0)
        if rc.shape[0] == 0:
            self._check_value(v_t)
            return
        r0, c0 = rc.min(axis=0)
        r1, c1 = rc.max(axis=0) + 1
        conf_win = np.full((r1 - r0, c1 - c0), -1.0, dtype=np.float32)
        np.maximum.at(conf_win, (rc[:, 0] - r0, rc[:, 1] - c0), conf)
        self.update_window((int(r0), int(r1), int(c0), int(c1)), conf_win, v_t, in_view=conf_win >= 0)

    def layer(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """This drone's own (mean, var): what it sends to its peers."""
        return self.mean, self.var

    def combined(
        self,
        peers: Iterable[tuple[ArrayLike, ArrayLike]] = (),
        window: Window | None = None,
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Precision-weighted fusion of this layer and the peers' independent layers (module doc).

        Each peer layer is (mean, var), float (W, W). Variances are clipped to [eps, sigma0^2]
        (a layer never holds less than the prior's information). With ``window = (r0, r1, c0, c1)``
        only that part is fused and returned (cheaper when a caller reads a few footprints).
        Returns new float32 arrays.
        """
        cfg = self.cfg
        r0, r1, c0, c1 = window if window is not None else (0, self.width_cells, 0, self.width_cells)
        if not (0 <= r0 <= r1 <= self.width_cells and 0 <= c0 <= c1 <= self.width_cells):
            raise ValueError(f"window {window} is not inside a {self.width_cells}-cell map")
        p0 = 1.0 / cfg.var0
        shape = (r1 - r0, c1 - c0)
        info = np.zeros(shape, dtype=np.float64)
        evid = np.zeros(shape, dtype=np.float64)
        mu_p0 = cfg.mu0 * p0
        layers = [(self.mean, self.var), *peers]
        # the same float64 operations in the same order as info += prec - p0, evid += m * prec - mu0 * p0,
        # written into two per-layer buffers instead of five temporaries
        for i, (m, v) in enumerate(layers):
            m_a = np.asarray(m)
            v_a = np.asarray(v)
            if m_a.shape != self.mean.shape or v_a.shape != self.mean.shape:
                raise ValueError(f"value layer {i} is {m_a.shape}/{v_a.shape}, map is {self.mean.shape}")
            m_w = m_a[r0:r1, c0:c1].astype(np.float64)
            prec = v_a[r0:r1, c0:c1].astype(np.float64)
            np.clip(prec, cfg.eps, cfg.var0, out=prec)
            np.divide(1.0, prec, out=prec)
            np.multiply(m_w, prec, out=m_w)
            np.subtract(m_w, mu_p0, out=m_w)
            evid += m_w
            np.subtract(prec, p0, out=prec)
            info += prec
        var = np.add(p0, info, out=info)
        np.divide(1.0, var, out=var)
        mean = np.add(mu_p0, evid, out=evid)
        np.multiply(mean, var, out=mean)
        return mean.astype(np.float32), var.astype(np.float32)

"""Baseline: classical time-delay control with PD error dynamics::

    τ_m = M̄ (q̈_d − K_D ė − K_P e) + f̂

so that, with a perfect estimate, ë + K_D ė + K_P e = 0. Written once, :func:`tdc_law`, compiled;
both engines run it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numba as nb
import numpy as np

from .base import Gains, per_joint
from .law import CompiledController
from .tde import (
    tde_applied,
    tde_estimate,
    tde_param_size,
    tde_params,
    tde_record,
    tde_state,
)

__all__ = ["TdcGains", "Tdc", "tdc_law"]


@dataclass(frozen=True)
class TdcGains(Gains):
    """Gains of TDC.

    Attributes:
        M_bar: M̄ [kg·m²] (0.12, as the other controllers).
        Kp: K_P [1/s²] (default 100: natural frequency 10 rad/s) [choice].
        Kd: K_D [1/s] (default 20: critically damped) [choice].
        tde_startup, tde_filter_hz, tde_delay_steps, tde_averaged: as for AST-MFTSM.
    """

    M_bar: Any = 0.12
    Kp: Any = 100.0
    Kd: Any = 20.0
    tde_startup: Any = None
    tde_filter_hz: Any = None
    tde_delay_steps: Any = 1
    tde_averaged: bool = False

    _positive: ClassVar[tuple[str, ...]] = (
        "M_bar", "tde_startup", "tde_filter_hz", "tde_delay_steps")
    _nonnegative: ClassVar[tuple[str, ...]] = ("Kp", "Kd")
    _optional: ClassVar[tuple[str, ...]] = ("tde_startup", "tde_filter_hz")


# Parameters after the TDE block: K_P, K_D (n each). No state after the TDE block.
@nb.njit(cache=True)
def tdc_law(t, dt, q, dq, ref, env, P, X, tau, diag):  # noqa: ARG001 - no envelope
    """One sample of TDC; diagnostics: S = ė + K_D e, no adaptive gain."""
    n = q.shape[0]
    tp = tde_param_size(n)
    tde_estimate(t, dt, q, P, X)
    for j in range(n):
        e = q[j] - ref[0, j]
        de = dq[j] - ref[1, j]
        Kp, Kd = P[tp + j], P[tp + n + j]
        tau[j] = P[tp - n + j] * (ref[2, j] - Kd * de - Kp * e) + X[n + j]
        diag[0, j] = de + Kd * e
        diag[1, j] = 0.0
    tde_record(P, X, tau)


@nb.njit(cache=True)
def tdc_applied(P, X, tau):
    """The TDE keeps the torque the plant received, not the command."""
    tde_applied(P, X, tau)


class Tdc(CompiledController):
    """Classical TDC. See the module docstring."""

    name: ClassVar[str] = "tdc"
    gains_class = TdcGains
    law = tdc_law
    applied_law = tdc_applied

    def __init__(self, n: int, dt: float, gains: TdcGains | None = None) -> None:
        super().__init__(n, dt)
        self.gains = g = gains or TdcGains()
        self.M_bar = per_joint(g.M_bar, n, "M_bar")
        self.Kp, self.Kd = per_joint(g.Kp, n, "Kp"), per_joint(g.Kd, n, "Kd")
        self.tde_block = tde_params(self.M_bar, dt, g.tde_startup, g.tde_filter_hz,
                                    g.tde_delay_steps, g.tde_averaged)
        self.delay_steps = int(g.tde_delay_steps)
        self._setup()

    def params(self) -> np.ndarray:
        return np.concatenate([self.tde_block, self.Kp, self.Kd])

    def initial_state(self, q0: np.ndarray, tau0: np.ndarray) -> np.ndarray:
        return tde_state(self.n, self.delay_steps, q0, tau0)

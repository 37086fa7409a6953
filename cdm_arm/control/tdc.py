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
from .layout import Layout, N, joints
from .tde import tde_estimate, tde_param_size, tde_record
from .tde_law import TdeController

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


#: Parameters after the TDE block; no state after it.
PARAMS = Layout(Kp=N, Kd=N)
STATE = Layout()
KP, KD = PARAMS.slots


@nb.njit(cache=True)
def tdc_law(t, dt, q, dq, ref, env, P, X, tau, diag):  # noqa: ARG001 - no envelope
    """One sample of TDC; diagnostics: S = ė + K_D e, no adaptive gain."""
    n = q.shape[0]
    pb = tde_param_size(n)
    Kp, Kd = joints(P, KP, n, pb), joints(P, KD, n, pb)
    tde_estimate(t, dt, q, P, X)
    for j in range(n):
        e = q[j] - ref[0, j]
        de = dq[j] - ref[1, j]
        tau[j] = P[pb - n + j] * (ref[2, j] - Kd[j] * de - Kp[j] * e) + X[n + j]
        diag[0, j] = de + Kd[j] * e
        diag[1, j] = 0.0
    tde_record(P, X, tau)


class Tdc(TdeController):
    """Classical TDC. See the module docstring."""

    name: ClassVar[str] = "tdc"
    gains_class = TdcGains
    law = tdc_law
    param_layout, state_layout = PARAMS, STATE

    def __init__(self, n: int, dt: float, gains: TdcGains | None = None) -> None:
        super().__init__(n, dt, gains)
        self.Kp, self.Kd = per_joint(self.gains.Kp, n, "Kp"), per_joint(self.gains.Kd, n, "Kd")
        self._setup()

    def law_params(self) -> dict[str, Any]:
        return {"Kp": self.Kp, "Kd": self.Kd}

    def law_state(self, q0: np.ndarray, tau0: np.ndarray) -> dict[str, Any]:
        return {}

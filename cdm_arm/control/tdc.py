"""Baseline: classical time-delay control with PD error dynamics::

    τ_m = M̄ (q̈_d − K_D ė − K_P e) + f̂

so that, with a perfect estimate, ë + K_D ė + K_P e = 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .base import Controller, Gains, Observation, per_joint
from .tde import TimeDelayEstimator

__all__ = ["TdcGains", "Tdc"]


@dataclass(frozen=True)
class TdcGains(Gains):
    """Gains of TDC.

    Attributes:
        M_bar: M̄ [kg·m²] (0.12, as the other controllers).
        Kp: K_P [1/s²] (default 100: natural frequency 10 rad/s) [choice].
        Kd: K_D [1/s] (default 20: critically damped) [choice].
        tde_startup, tde_filter_hz, tde_delay_steps: as for AST-MFTSM.
    """

    M_bar: Any = 0.12
    Kp: Any = 100.0
    Kd: Any = 20.0
    tde_startup: Any = None
    tde_filter_hz: Any = None
    tde_delay_steps: Any = 1

    _positive: ClassVar[tuple[str, ...]] = (
        "M_bar", "tde_startup", "tde_filter_hz", "tde_delay_steps")
    _nonnegative: ClassVar[tuple[str, ...]] = ("Kp", "Kd")
    _optional: ClassVar[tuple[str, ...]] = ("tde_startup", "tde_filter_hz")


class Tdc(Controller):
    """Classical TDC. See the module docstring."""

    name: ClassVar[str] = "tdc"

    def __init__(self, n: int, dt: float, gains: TdcGains | None = None) -> None:
        super().__init__(n, dt)
        self.gains = g = gains or TdcGains()
        self.M_bar = per_joint(g.M_bar, n, "M_bar")
        self.Kp, self.Kd = per_joint(g.Kp, n, "Kp"), per_joint(g.Kd, n, "Kd")
        self.tde = TimeDelayEstimator(self.M_bar, dt, g.tde_startup, g.tde_filter_hz,
                                      g.tde_delay_steps)
        self.reset(np.zeros(n), np.zeros(n))

    def reset(self, q0: np.ndarray, tau0: np.ndarray) -> None:
        self.tde.reset(q0, tau0)
        self._diag = {"S": np.zeros(self.n)}

    def compute(self, obs: Observation) -> np.ndarray:
        e = obs.q - obs.ref.q
        de = obs.dq - obs.ref.dq
        f_hat = self.tde.estimate(obs.t, obs.q)
        tau = self.M_bar * (obs.ref.ddq - self.Kd * de - self.Kp * e) + f_hat
        self.tde.record(tau)
        self._diag = {"S": de + self.Kd * e}
        return tau

    def diagnostics(self) -> dict[str, np.ndarray]:
        return self._diag

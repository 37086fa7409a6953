"""A controller of your own, at fused-engine speed: PD error dynamics on a time-delay estimate.

    τ_m = M̄ (q̈_d − K_D ė − K_P e) + f̂,     f̂ = τ(t − Δt) − M̄ q̈(t − Δt)  (cdm_arm.control.tde)

Run it on the paper's case (the law is compiled once, then runs in the fused engine):

    cdm-arm run benchmarks/paper_2dof.toml --controller examples/custom_controller.py:PdTde

or name it in a scenario, its gains beside it (the path relative to the scenario file)::

    [controllers.mine]
    type = "../examples/custom_controller.py:PdTde"
    Kp = 300.0
"""

from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np

from cdm_arm.control import CompiledController, Gains
from cdm_arm.control.base import per_joint
from cdm_arm.control.tde import (
    tde_applied,
    tde_estimate,
    tde_param_size,
    tde_params,
    tde_record,
    tde_state,
)


@dataclass(frozen=True)
class PdTdeGains(Gains):
    """M_bar: M̄ [kg·m²]. Kp: K_P [1/s²]. Kd: K_D [1/s] (critically damped at 20 rad/s)."""

    M_bar: Any = 0.12
    Kp: Any = 400.0
    Kd: Any = 40.0
    _positive = ("M_bar",)
    _nonnegative = ("Kp", "Kd")


@nb.njit(cache=True)
def pd_tde_law(t, dt, q, dq, ref, env, P, X, tau, diag):
    """P = [TDE block, K_P (n), K_D (n)]; X = the TDE state (f̂ at X[n:2n] once estimated)."""
    n = q.shape[0]
    tde_estimate(t, dt, q, P, X)
    tp = tde_param_size(n)
    for j in range(n):
        e, de = q[j] - ref[0, j], dq[j] - ref[1, j]
        Kp, Kd, M_bar = P[tp + j], P[tp + n + j], P[tp - n + j]  # M̄ ends the TDE block (any n)
        tau[j] = M_bar * (ref[2, j] - Kd * de - Kp * e) + X[n + j]
        diag[0, j] = de + Kd * e  # recorded as S
        diag[1, j] = 0.0  # no adaptive gain
    tde_record(P, X, tau)  # the TDE remembers this sample's torque...


@nb.njit(cache=True)
def pd_tde_applied(P, X, tau):
    tde_applied(P, X, tau)  # ...corrected to what the plant received (saturation, drops)


class PdTde(CompiledController):
    """PD + TDE (see the module docstring)."""

    name = "pd_tde"
    gains_class = PdTdeGains
    law = pd_tde_law
    applied_law = pd_tde_applied

    def __init__(self, n: int, dt: float, gains: PdTdeGains | None = None) -> None:
        super().__init__(n, dt)
        self.gains = g = gains or PdTdeGains()
        self.M_bar = per_joint(g.M_bar, n, "M_bar")
        self.Kp, self.Kd = per_joint(g.Kp, n, "Kp"), per_joint(g.Kd, n, "Kd")
        self._setup()

    def params(self) -> np.ndarray:
        return np.concatenate([tde_params(self.M_bar, self.dt), self.Kp, self.Kd])

    def initial_state(self, q0: np.ndarray, tau0: np.ndarray) -> np.ndarray:
        return tde_state(self.n, 1, q0, tau0)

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

from cdm_arm.control import Gains
from cdm_arm.control.base import per_joint
from cdm_arm.control.layout import Layout, N, joints
from cdm_arm.control.tde import tde_estimate, tde_param_size, tde_record
from cdm_arm.control.tde_law import TdeController


@dataclass(frozen=True)
class PdTdeGains(Gains):
    """M_bar: M̄ [kg·m²]. Kp: K_P [1/s²]. Kd: K_D [1/s] (critically damped at 20 rad/s)."""

    M_bar: Any = 0.12
    Kp: Any = 400.0
    Kd: Any = 40.0
    _positive = ("M_bar",)
    _nonnegative = ("Kp", "Kd")


PARAMS = Layout(Kp=N, Kd=N)  # P after the TDE block (which ends with M̄); no state of our own
KP, KD = PARAMS.slots


@nb.njit(cache=True)
def pd_tde_law(t, dt, q, dq, ref, env, P, X, tau, diag):
    n = q.shape[0]
    tde_estimate(t, dt, q, P, X)  # f̂ into X[n:2n]
    pb = tde_param_size(n)
    Kp, Kd, M_bar = joints(P, KP, n, pb), joints(P, KD, n, pb), P[pb - n:pb]  # M̄ ends it
    for j in range(n):
        e, de = q[j] - ref[0, j], dq[j] - ref[1, j]
        tau[j] = M_bar[j] * (ref[2, j] - Kd[j] * de - Kp[j] * e) + X[n + j]
        diag[0, j] = de + Kd[j] * e  # recorded as S
        diag[1, j] = 0.0  # no adaptive gain
    tde_record(P, X, tau)  # the TDE remembers this torque (corrected to what the plant got)


class PdTde(TdeController):
    """PD + TDE (see the module docstring)."""

    name = "pd_tde"
    gains_class = PdTdeGains
    law = pd_tde_law
    param_layout, state_layout = PARAMS, Layout()

    def __init__(self, n: int, dt: float, gains: PdTdeGains | None = None) -> None:
        super().__init__(n, dt, gains)  # self.gains, self.M_bar
        self.Kp, self.Kd = per_joint(self.gains.Kp, n, "Kp"), per_joint(self.gains.Kd, n, "Kd")
        self._setup()

    def law_params(self) -> dict[str, Any]:
        return {"Kp": self.Kp, "Kd": self.Kd}

    def law_state(self, q0, tau0) -> dict[str, Any]:
        return {}

"""A slow, plain reference solution of the plant, to check :class:`FlexiblePlant` against.

It writes SPEC section 1 out again, directly from the Pinocchio model and the transmission
arrays (no code shared with :mod:`cdm_arm.plant.flexible`), and integrates each
zero-order-hold interval with SciPy's ``solve_ivp`` (DOP853 or Radau) at a tight tolerance,
restarting at every sample so that the piecewise-constant torques are honoured exactly.
:class:`ReferencePlant` does the same one control period at a time behind
:meth:`FlexiblePlant.step`'s interface, so that a closed loop (:func:`cdm_arm.simulate`) can
run on the reference solution.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin
from scipy.integrate import solve_ivp

from ..model.arm import Arm
from ..model.transmission import Transmission
from .flexible import PlantState

__all__ = ["reference_rhs", "integrate_reference", "sub_stepped_rk4", "ReferencePlant"]


def reference_rhs(
    model: pin.Model, tr: Transmission
) -> Callable[[float, np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """f(t, x, tau_m, tau_d) for x = [q, θ, q̇, θ̇]."""
    data = model.createData()
    n = model.nv

    def rhs(_t: float, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray) -> np.ndarray:
        q, th, dq, dth = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        tau_s = tr.cable_damping * (dth - dq) + tr.cable_stiffness * (th - q)
        friction = tr.viscous_friction * dq + tr.coulomb_friction * np.tanh(
            dq / tr.coulomb_velocity
        )
        ddq = pin.aba(model, data, q, dq, tau_s - friction - tau_d)
        ddth = (tau_m - tau_s - tr.motor_damping * dth) / tr.motor_inertia
        return np.concatenate([dq, dth, ddq, ddth])

    return rhs


def integrate_reference(
    model: pin.Model,
    tr: Transmission,
    x0: np.ndarray,
    tau_m: np.ndarray,
    dt: float,
    tau_d: np.ndarray | None = None,
    method: str = "DOP853",
    rtol: float = 1e-12,
    atol: float = 1e-12,
) -> np.ndarray:
    """States at every sample, shape ``(K + 1, 4n)``, for ZOH torques ``tau_m`` of shape
    ``(K, n)`` (and ``tau_d`` likewise, default zero) applied over intervals of ``dt`` [s]."""
    rhs = reference_rhs(model, tr)
    tau_d = np.zeros_like(tau_m) if tau_d is None else tau_d
    out = np.empty((len(tau_m) + 1, x0.size))
    out[0] = x = np.array(x0, dtype=float)
    for k in range(len(tau_m)):
        sol = solve_ivp(
            rhs, (0.0, dt), x, method=method, rtol=rtol, atol=atol, args=(tau_m[k], tau_d[k])
        )
        if not sol.success:
            raise RuntimeError(f"reference integration failed at sample {k}: {sol.message}")
        out[k + 1] = x = sol.y[:, -1]
    return out


def sub_stepped_rk4(
    model: pin.Model,
    tr: Transmission,
    x0: np.ndarray,
    tau_m: np.ndarray,
    dt: float,
    substeps: int,
    tau_d: np.ndarray | None = None,
) -> np.ndarray:
    """The same ZOH problem with classical RK4, ``substeps`` steps per sample: the plain
    explicit baseline the benchmarks compare against."""
    rhs = reference_rhs(model, tr)
    tau_d = np.zeros_like(tau_m) if tau_d is None else tau_d
    h = dt / substeps
    out = np.empty((len(tau_m) + 1, x0.size))
    out[0] = x = np.array(x0, dtype=float)
    for k in range(len(tau_m)):
        u, d = tau_m[k], tau_d[k]
        for _ in range(substeps):
            k1 = rhs(0.0, x, u, d)
            k2 = rhs(0.0, x + 0.5 * h * k1, u, d)
            k3 = rhs(0.0, x + 0.5 * h * k2, u, d)
            k4 = rhs(0.0, x + h * k3, u, d)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        out[k + 1] = x
    return out


class ReferencePlant:
    """The plant integrated by SciPy (DOP853 by default) at a tight tolerance, one control
    period per :meth:`step` (restarted at every sample, inputs held): the independent
    reference of closed-loop accuracy checks. Has the methods :func:`~cdm_arm.simulate`
    calls (``equilibrium_state``, ``holding_torque``, ``step``); slow (about 2 ms per step on
    the 2-DOF arm).

    Args:
        arm: The arm and its transmission.
        method: A ``solve_ivp`` method name.
        rtol, atol: Its tolerances.
    """

    def __init__(self, arm: Arm, method: str = "DOP853", rtol: float = 1e-11,
                 atol: float = 1e-12) -> None:
        self.arm = arm
        self.method, self.rtol, self.atol = method, rtol, atol
        self._rhs = reference_rhs(arm.model, arm.transmission)

    def holding_torque(self, q0: np.ndarray) -> np.ndarray:
        """g(q0) [N·m]."""
        return self.arm.gravity(q0)

    def equilibrium_state(self, q0: np.ndarray, t: float = 0.0) -> PlantState:
        """At rest at q0, θ0 = q0 + k_s⁻¹ g(q0) (SPEC section 1, Start)."""
        q0 = np.asarray(q0, dtype=float)
        theta0 = q0 + self.arm.gravity(q0) / self.arm.transmission.cable_stiffness
        return PlantState.from_parts(t, q0, theta0, np.zeros_like(q0), np.zeros_like(q0))

    def step(self, state: PlantState, tau_m: np.ndarray, dt: float,
             tau_d: np.ndarray | None = None) -> PlantState:
        tau_d = np.zeros(self.arm.n_joints) if tau_d is None else np.asarray(tau_d, float)
        sol = solve_ivp(self._rhs, (0.0, dt), state.x, method=self.method, rtol=self.rtol,
                        atol=self.atol, args=(np.asarray(tau_m, float), tau_d))
        if not sol.success:
            raise RuntimeError(f"reference integration failed at t = {state.t}: {sol.message}")
        return PlantState(state.t + dt, sol.y[:, -1])

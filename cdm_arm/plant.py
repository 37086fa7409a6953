"""The cable-driven plant: motor side, cable spring-damper, rigid links (SPEC section 1).

State x = [q, θ, q̇, θ̇] (each of shape ``(n,)``)::

    J θ̈ + d_m θ̇ = τ_m − τ_s
    M(q) q̈ + C(q, q̇) q̇ + g(q) + f_r(q̇) + τ_d = τ_s          (links: Pinocchio ABA)
    τ_s = d_s (θ̇ − q̇) + k_s (θ − q),   f_r = F_v q̇ + F_c tanh(q̇ / v_s)

The cable makes the system stiff (poles near −5000 1/s on the paper's arm), so an explicit
method at the 1 ms control period diverges. :meth:`FlexiblePlant.step` uses a linearly implicit
Rosenbrock method with the *exact* Jacobian of the whole right-hand side: the cable, motor and
friction terms analytically, the link terms from ``pinocchio.computeABADerivatives``
(∂q̈/∂q, ∂q̈/∂q̇, M⁻¹). A Rosenbrock method keeps its order only with the exact Jacobian
(SPEC section 8).

Method chosen by measurement (``benchmarks/integrator_accuracy.py``): RODAS4 (Hairer &
Wanner, 6 stages, order 4, L-stable and stiffly accurate), one step per control period; on the
paper's 2-DOF arm over a 5 s open-loop run it stays within 1e-6 rad of a DOP853 reference at
rtol 1e-12, and it is stable for cable stiffness up to 1e6 N·m/rad and beyond without
sub-steps. Shampine's 4-stage ROS4 (3 dynamics calls instead of 6) is available as
``method="ros4"``; it is cheaper but less accurate (see the benchmark).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import lu_factor, lu_solve

from .arm import Arm
from .errors import ModelError, SimulationDiverged

__all__ = ["FlexiblePlant", "PlantState", "RosenbrockTableau", "TABLEAUS", "DIVERGENCE_LIMIT"]

#: A state entry or torque larger than this in magnitude is treated as divergence.
DIVERGENCE_LIMIT = 1e10


@dataclass(frozen=True, eq=False)
class PlantState:
    """State of the plant at time ``t`` [s].

    Attributes:
        t: Simulated time [s].
        x: The stacked state [q, θ, q̇, θ̇], shape ``(4n,)`` (read-only).
    """

    t: float
    x: np.ndarray

    def __post_init__(self) -> None:
        x = np.array(self.x, dtype=float)
        if x.ndim != 1 or x.size % 4 != 0 or x.size == 0:
            raise ModelError(
                f"state vector should be flat with 4n entries [q, theta, dq, dtheta], "
                f"its shape is {x.shape}", field="x", value=x.shape,
            )
        x.setflags(write=False)
        object.__setattr__(self, "x", x)

    @property
    def n(self) -> int:
        return self.x.size // 4

    @property
    def q(self) -> np.ndarray:
        """Link positions q [rad]."""
        return self.x[: self.n]

    @property
    def theta(self) -> np.ndarray:
        """Motor positions θ (reflected to the joint) [rad]."""
        return self.x[self.n : 2 * self.n]

    @property
    def dq(self) -> np.ndarray:
        """Link velocities q̇ [rad/s]."""
        return self.x[2 * self.n : 3 * self.n]

    @property
    def dtheta(self) -> np.ndarray:
        """Motor velocities θ̇ [rad/s]."""
        return self.x[3 * self.n :]

    @classmethod
    def from_parts(
        cls, t: float, q: np.ndarray, theta: np.ndarray, dq: np.ndarray, dtheta: np.ndarray
    ) -> PlantState:
        return cls(t, np.concatenate([q, theta, dq, dtheta]))


@dataclass(frozen=True)
class RosenbrockTableau:
    """Coefficients of a Rosenbrock method in the form (Hairer & Wanner, KPP)::

        (I / (h γ) − J) k_i = f(x + Σ_j a_ij k_j) + Σ_j (c_ij / h) k_j,   x⁺ = x + Σ_i m_i k_i

    Attributes:
        name: Method name.
        gamma: Diagonal coefficient γ.
        a: Strictly lower-triangular stage matrix, shape ``(s, s)``.
        c: Strictly lower-triangular coupling matrix, shape ``(s, s)``.
        m: Output weights, shape ``(s,)``.
        order: Classical order.
    """

    name: str
    gamma: float
    a: np.ndarray
    c: np.ndarray
    m: np.ndarray
    order: int

    @property
    def stages(self) -> int:
        return len(self.m)

    def new_evaluation(self, i: int) -> bool:
        """Whether stage ``i`` needs f at a new point (False: same point as stage i−1)."""
        return i == 0 or not np.array_equal(self.a[i], self.a[i - 1])


def _lower(n: int, rows: list[list[float]]) -> np.ndarray:
    out = np.zeros((n, n))
    for i, row in enumerate(rows, start=1):
        out[i, : len(row)] = row
    return out


# RODAS4, Hairer & Wanner, "Solving ODEs II", Springer 1996, in the transformed form.
_RODAS4_A = _lower(6, [
    [1.544],
    [0.9466785280815826, 0.2557011698983284],
    [3.314825187068521, 2.896124015972201, 0.9986419139977817],
    [1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895],
    [1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895, 1.0],
])
_RODAS4_C = _lower(6, [
    [-5.6688],
    [-2.430093356833875, -0.2063599157091915],
    [-0.1073529058151375, -9.594562251023355, -20.47028614809616],
    [7.496443313967647, -10.24680431464352, -33.99990352819905, 11.7089089320616],
    [8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136,
     -6.058818238834054],
])
# Shampine's ROS4 (1982), as in Numerical Recipes' `stiff`: stage 4 reuses stage 3's point.
_ROS4_A = _lower(4, [[2.0], [48 / 25, 6 / 25], [48 / 25, 6 / 25, 0.0]])
_ROS4_C = _lower(4, [[-8.0], [372 / 25, 12 / 5], [-112 / 125, -54 / 125, -2 / 5]])

TABLEAUS: dict[str, RosenbrockTableau] = {
    "rodas4": RosenbrockTableau(
        "rodas4", 0.25, _RODAS4_A, _RODAS4_C,
        np.array([1.221224509226641, 6.019134481288629, 12.53708332932087,
                  -0.687886036105895, 1.0, 1.0]),
        order=4,
    ),
    "ros4": RosenbrockTableau(
        "ros4", 0.5, _ROS4_A, _ROS4_C, np.array([19 / 9, 1 / 2, 25 / 108, 125 / 108]), order=4
    ),
}


class FlexiblePlant:
    """Arm + per-joint cable transmission, integrated one control period at a time.

    Args:
        arm: The arm (its Pinocchio model and :attr:`Arm.transmission`).
        method: Rosenbrock tableau name, ``"rodas4"`` (default) or ``"ros4"``.
        substeps: Rosenbrock steps per call of :meth:`step` (default 1; the accuracy figure in
            the module docstring is for 1).
    """

    def __init__(self, arm: Arm, method: str = "rodas4", substeps: int = 1) -> None:
        if method not in TABLEAUS:
            raise ModelError(
                f"unknown integration method {method!r}; choose one of {sorted(TABLEAUS)}",
                field="method", value=method,
            )
        if not isinstance(substeps, int) or substeps < 1:
            raise ModelError(f"substeps must be an integer >= 1, got {substeps!r}",
                             field="substeps", value=substeps)
        self.arm = arm
        self.tableau = TABLEAUS[method]
        self.substeps = substeps
        self.n = arm.n_joints
        self._model = arm.model
        self._data = arm.model.createData()
        tr = arm.transmission
        self._J = np.array(tr.motor_inertia)
        self._dm = np.array(tr.motor_damping)
        self._ds = np.array(tr.cable_damping)
        self._ks = np.array(tr.cable_stiffness)
        self._Fv = np.array(tr.viscous_friction)
        self._Fc = np.array(tr.coulomb_friction)
        self._vs = np.array(tr.coulomb_velocity)
        n = self.n
        # Constant part of the Jacobian: kinematic rows and the motor rows.
        jac = np.zeros((4 * n, 4 * n))
        idx = np.arange(n)
        jac[idx, 2 * n + idx] = 1.0
        jac[n + idx, 3 * n + idx] = 1.0
        jac[3 * n + idx, idx] = self._ks / self._J
        jac[3 * n + idx, n + idx] = -self._ks / self._J
        jac[3 * n + idx, 2 * n + idx] = self._ds / self._J
        jac[3 * n + idx, 3 * n + idx] = -(self._ds + self._dm) / self._J
        self._jac_const = jac
        self._zeros = np.zeros(n)

    # ------------------------------------------------------------------ model pieces
    def friction(self, dq: np.ndarray) -> np.ndarray:
        """Link friction f_r(q̇) = F_v q̇ + F_c tanh(q̇ / v_s) [N·m]."""
        return self._Fv * dq + self._Fc * np.tanh(dq / self._vs)

    def cable_torque(self, state: PlantState) -> np.ndarray:
        """Cable torque τ_s = d_s (θ̇ − q̇) + k_s (θ − q) [N·m]."""
        return self._ds * (state.dtheta - state.dq) + self._ks * (state.theta - state.q)

    def derivative(self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray) -> np.ndarray:
        """Right-hand side ẋ = f(x) with τ_m and τ_d held constant."""
        n = self.n
        q, th, v, w = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        tau_s = self._ds * (w - v) + self._ks * (th - q)
        ddq = pin.aba(self._model, self._data, q, v, tau_s - self.friction(v) - tau_d)
        ddth = (tau_m - tau_s - self._dm * w) / self._J
        return np.concatenate([v, w, ddq, ddth])

    def jacobian(
        self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(∂f/∂x, f(x)): the exact Jacobian of :meth:`derivative`, and its value at x."""
        n = self.n
        q, th, v, w = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        tau_s = self._ds * (w - v) + self._ks * (th - q)
        tanh = np.tanh(v / self._vs)
        tau = tau_s - (self._Fv * v + self._Fc * tanh) - tau_d
        ddq_dq, ddq_dv, minv = pin.computeABADerivatives(self._model, self._data, q, v, tau)
        jac = self._jac_const.copy()
        dfr_dv = self._Fv + self._Fc * (1.0 - tanh * tanh) / self._vs
        jac[2 * n : 3 * n, :n] = ddq_dq - minv * self._ks
        jac[2 * n : 3 * n, n : 2 * n] = minv * self._ks
        jac[2 * n : 3 * n, 2 * n : 3 * n] = ddq_dv - minv * (self._ds + dfr_dv)
        jac[2 * n : 3 * n, 3 * n :] = minv * self._ds
        ddth = (tau_m - tau_s - self._dm * w) / self._J
        f = np.concatenate([v, w, self._data.ddq, ddth])
        return jac, f

    def energy(self, state: PlantState) -> float:
        """Total mechanical energy [J]: link kinetic + gravity potential, motor kinetic,
        cable potential ½ k_s (θ − q)²."""
        q, dq = state.q, state.dq
        links = self.arm.kinetic_energy(q, dq) + self.arm.potential_energy(q)
        motor = 0.5 * float(np.sum(self._J * state.dtheta**2))
        cable = 0.5 * float(np.sum(self._ks * (state.theta - q) ** 2))
        return links + motor + cable

    def power_in(self, state: PlantState, tau_m: np.ndarray, tau_d: np.ndarray) -> float:
        """Power delivered by the motor torque and the disturbance [W] (τ_d opposes q̇)."""
        return float(np.dot(tau_m, state.dtheta) - np.dot(tau_d, state.dq))

    # ------------------------------------------------------------------ states
    def holding_torque(self, q0: object) -> np.ndarray:
        """Motor torque that holds the arm at rest at ``q0``: g(q0) [N·m]."""
        return self.arm.gravity(q0)

    def equilibrium_state(self, q0: object, t: float = 0.0) -> PlantState:
        """At rest at ``q0``, the cable pre-tensioned to carry gravity (SPEC section 1, Start):
        θ0 = q0 + k_s⁻¹ g(q0), all velocities zero. Held by τ_m = :meth:`holding_torque`."""
        q0 = self.arm.check_q(q0, "q0")
        theta0 = q0 + self.arm.gravity(q0) / self._ks
        return PlantState.from_parts(t, q0, theta0, self._zeros, self._zeros)

    # ------------------------------------------------------------------ integration
    def _check_inputs(
        self, state: PlantState, tau_m: object, tau_d: object, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(state, PlantState):
            raise ModelError(f"state should be a PlantState, got {type(state).__name__}",
                             field="state")
        if state.n != self.n:
            raise ModelError(
                f"state has {state.n} joints, the plant {self.n}", field="state", value=state.n
            )
        if not (isinstance(dt, int | float) and np.isfinite(dt) and dt > 0):
            raise ModelError(f"dt must be a finite number > 0 [s], got {dt!r}", field="dt",
                             value=dt)
        tau_m = self.arm.check_q(tau_m, "tau_m")
        tau_d = self._zeros if tau_d is None else self.arm.check_q(tau_d, "tau_d")
        return tau_m, tau_d

    def _rosenbrock_step(
        self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray, h: float
    ) -> np.ndarray:
        tab = self.tableau
        jac, f0 = self.jacobian(x, tau_m, tau_d)
        lhs = -jac
        lhs[np.diag_indices_from(lhs)] += 1.0 / (h * tab.gamma)
        lu = lu_factor(lhs, check_finite=False)
        ks: list[np.ndarray] = []
        x_new = x.copy()
        f = f0
        for i in range(tab.stages):
            if i > 0 and tab.new_evaluation(i):
                xi = x.copy()
                for j in range(i):
                    if tab.a[i, j] != 0.0:
                        xi += tab.a[i, j] * ks[j]
                f = self.derivative(xi, tau_m, tau_d)
            rhs = f.copy()
            for j in range(i):
                rhs += (tab.c[i, j] / h) * ks[j]
            k = lu_solve(lu, rhs, check_finite=False)
            ks.append(k)
            x_new += tab.m[i] * k
        return x_new

    def step(
        self, state: PlantState, tau_m: object, dt: float, tau_d: object = None
    ) -> PlantState:
        """Advance by ``dt`` [s] with ``tau_m`` [N·m] (motor torque) and ``tau_d`` [N·m]
        (link-side disturbance, default zero) held constant over the step (zero-order hold).

        Raises:
            ModelError: a state, torque or ``dt`` of the wrong shape or non-finite.
            SimulationDiverged: the new state is non-finite or larger than
                :data:`DIVERGENCE_LIMIT`; names the variable, joint and time.
        """
        tau_m, tau_d = self._check_inputs(state, tau_m, tau_d, dt)
        h = dt / self.substeps
        x = np.array(state.x)
        for _ in range(self.substeps):
            x = self._rosenbrock_step(x, tau_m, tau_d, h)
        t_new = state.t + dt
        bad = ~np.isfinite(x) | (np.abs(x) > DIVERGENCE_LIMIT)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            variable = ("q", "theta", "dq", "dtheta")[i // self.n]
            raise SimulationDiverged(variable, self.arm.joint_names[i % self.n], t_new, float(x[i]))
        return PlantState(t_new, x)

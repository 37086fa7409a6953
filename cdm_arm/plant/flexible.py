"""The cable-driven plant: motor side, cable spring-damper, rigid links (SPEC section 1).

State x = [q, θ, q̇, θ̇] (each of shape ``(n,)``)::

    J θ̈ + d_m θ̇ = τ_m − τ_s
    M(q) q̈ + C(q, q̇) q̇ + g(q) + f_r(q̇) + τ_d = τ_s          (links: Pinocchio ABA)
    τ_s = d_s (θ̇ − q̇) + k_s (θ − q),   f_r = F_v q̇ + F_c tanh(q̇ / v_s)

The cable makes the system stiff (poles near −5000 1/s on the paper's arm), so an explicit
method at the 1 ms control period diverges. :meth:`FlexiblePlant.step` uses a linearly implicit
Rosenbrock method with the Jacobian of the whole right-hand side: the cable, motor and friction
terms analytically, the link terms from Pinocchio (∂q̈/∂q, ∂q̈/∂q̇ and M⁻¹ from
``computeABADerivatives``). A Rosenbrock method keeps its order only with the exact Jacobian
(SPEC section 8); a W-method keeps it with an approximate one.

Methods (:data:`TABLEAUS`, measured in ``benchmarks/integrator_accuracy.py``): the W-methods
ROS34PW2 (Rang & Angermann: 4 stages, order 3, L-stable, stiffly accurate; the default) and
ROS3Pw, RODAS4 (Hairer & Wanner, 6 stages, order 4, L-stable), RODAS3 (4 stages, 3 evaluations,
order 3) and Shampine's ROS4. Each has an embedded solution of lower order, whose difference is
the local error estimate.

Jacobian reuse (W-methods, ``jacobian_reuse`` = N, default 50): the link derivatives ∂q̈/∂q,
∂q̈/∂q̇ (the Coriolis and gravity terms: not stiff) serve up to N steps; every step still
evaluates M⁻¹ at its start (``aba`` then ``computeMinverse``, which reuses that ABA: nearly
free) and the cable and friction slopes, the stiff terms. A rejected sub-step whose derivatives
are older than its start renews them. Reusing M⁻¹ as well loses 1e-6 rad unseen by the error
estimate (the benchmark's second table), so it is not reused.

Two modes. Fixed steps (``substeps=k``): k equal steps per control period. Error-controlled
(``substeps=None``): inside each period (inputs held) sub-steps are accepted or rejected on the
embedded error estimate against ``rtol``/``atol`` (:class:`StepControl`), with the usual
step-size rule; the first sub-step of a period is the size the last period's first sub-step
proposed (the inputs change at a period's start, so that sub-step is the hard one), the whole
period at the start. What is kept between periods (:class:`_StepMemory`) serves only a step
that starts where the last one ended; a step from any other state is a function of
(state, inputs, dt) alone. On the paper's arm with its Coulomb friction and the paper's
disturbance switched on at t = 0 (the arm at rest, on the steep F_c tanh(q̇/v_s)), one RODAS4
step per period is 1.25e-5 rad off a DOP853 reference within 1.3 s, almost all of it made in
the first period; the error control takes several sub-steps there and one in nearly every
later period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import lu_factor, lu_solve

from ..errors import DIVERGENCE_LIMIT, ModelError, SimulationDiverged, StepSizeTooSmall
from ..model.arm import Arm

__all__ = ["FlexiblePlant", "PlantState", "RosenbrockTableau", "Rollout", "StepControl",
           "StepInfo", "TABLEAUS", "DIVERGENCE_LIMIT", "DEFAULT_METHOD", "DEFAULT_SUBSTEPS",
           "DEFAULT_JACOBIAN_REUSE"]

#: The default integrator (FlexiblePlant, the engines, scenario files): its tableau and its
#: mode (None: error-controlled sub-steps with :class:`StepControl`'s defaults).
DEFAULT_METHOD = "ros34pw2"
DEFAULT_SUBSTEPS: int | None = None
#: Steps one Jacobian serves in a W-method (FlexiblePlant's ``jacobian_reuse``) unless a
#: rejected sub-step asks for a new one first.
DEFAULT_JACOBIAN_REUSE = 50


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

    with the embedded solution x̂⁺ = x + Σ_i m̂_i k_i of lower order: x⁺ − x̂⁺ is the local
    error estimate of the error-controlled mode.

    Attributes:
        name: Method name.
        gamma: Diagonal coefficient γ.
        a: Strictly lower-triangular stage matrix, shape ``(s, s)``.
        c: Strictly lower-triangular coupling matrix, shape ``(s, s)``.
        m: Output weights, shape ``(s,)``.
        order: Classical order.
        m_hat: Weights of the embedded solution, shape ``(s,)``.
        embedded_order: Order of the embedded solution.
        w_method: Whether the order holds with an approximate Jacobian (a W-method).
    """

    name: str
    gamma: float
    a: np.ndarray
    c: np.ndarray
    m: np.ndarray
    order: int
    m_hat: np.ndarray
    embedded_order: int
    w_method: bool = False

    @classmethod
    def from_standard(
        cls, name: str, alpha: np.ndarray, gamma_matrix: np.ndarray, b: np.ndarray,
        b_hat: np.ndarray, order: int, embedded_order: int, w_method: bool = False,
    ) -> RosenbrockTableau:
        """From the standard form (I − h γ J) k_i = h f(x + Σ α_ij k_j) + h J Σ γ_ij k_j,
        x⁺ = x + Σ b_i k_i (Γ = (γ_ij) lower triangular, γ_ii = γ): a = α Γ⁻¹,
        c = diag(1/γ) − Γ⁻¹, m = b Γ⁻¹ (Hairer & Wanner II, section IV.7)."""
        g_inv = np.linalg.inv(gamma_matrix)
        gamma = float(gamma_matrix[0, 0])
        c = np.tril(np.diag(1.0 / np.diag(gamma_matrix)) - g_inv, -1)
        return cls(name, gamma, np.tril(alpha @ g_inv, -1), c, b @ g_inv, order,
                   b_hat @ g_inv, embedded_order, w_method)

    @property
    def stages(self) -> int:
        return len(self.m)

    @property
    def evaluations(self) -> int:
        """Right-hand-side evaluations per step (the first one comes with the Jacobian)."""
        return sum(self.new_evaluation(i) for i in range(self.stages))

    def new_evaluation(self, i: int) -> bool:
        """Whether stage ``i`` needs f at a new point (False: same point as stage i−1)."""
        return i == 0 or not np.array_equal(self.a[i], self.a[i - 1])


def _lower(n: int, rows: list[list[float]]) -> np.ndarray:
    out = np.zeros((n, n))
    for i, row in enumerate(rows, start=1):
        out[i, : len(row)] = row
    return out


# RODAS4, Hairer & Wanner, "Solving ODEs II", Springer 1996, in the transformed form. The
# embedded solution is the last stage's point (m̂ = m with m̂_6 = 0): the error estimate is k_6.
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
_RODAS4_M = np.array([1.221224509226641, 6.019134481288629, 12.53708332932087,
                      -0.687886036105895, 1.0, 1.0])
# Shampine's ROS4 (1982), as in Numerical Recipes' `stiff`: stage 4 reuses stage 3's point;
# error estimate Σ e_i k_i with e = (17/54, 7/36, 0, 125/108).
_ROS4_A = _lower(4, [[2.0], [48 / 25, 6 / 25], [48 / 25, 6 / 25, 0.0]])
_ROS4_C = _lower(4, [[-8.0], [372 / 25, 12 / 5], [-112 / 125, -54 / 125, -2 / 5]])
_ROS4_M = np.array([19 / 9, 1 / 2, 25 / 108, 125 / 108])
# RODAS3 (Sandu et al., "Benchmarking stiff ODE solvers for atmospheric chemistry problems II",
# 1997), standard form: 4 stages, order 3 (embedded 2), L-stable, stiffly accurate; stage 2
# at the same point as stage 1, so 3 evaluations per step.
_G = 0.5
_RODAS3 = RosenbrockTableau.from_standard(
    "rodas3",
    alpha=np.array([[0, 0, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0], [3 / 4, -1 / 4, 1 / 2, 0]]),
    gamma_matrix=np.array([[_G, 0, 0, 0], [1, _G, 0, 0], [-1 / 4, -1 / 4, _G, 0],
                           [1 / 12, 1 / 12, -2 / 3, _G]]),
    b=np.array([5 / 6, -1 / 6, -1 / 6, 1 / 2]), b_hat=np.array([3 / 4, -1 / 4, 1 / 2, 0]),
    order=3, embedded_order=2,
)
# ROS34PW2 (Rang & Angermann, BIT 45, 2005), standard form: 4 stages, order 3 (embedded 2),
# L-stable, stiffly accurate, a W-method (order 3 with any approximate Jacobian).
_G = 4.3586652150845900e-01
_ROS34PW2 = RosenbrockTableau.from_standard(
    "ros34pw2",
    alpha=np.array([[0, 0, 0, 0], [8.7173304301691801e-01, 0, 0, 0],
                    [8.4457060015369423e-01, -1.1299064236484185e-01, 0, 0], [0, 0, 1, 0]]),
    gamma_matrix=np.array([
        [_G, 0, 0, 0], [-8.7173304301691801e-01, _G, 0, 0],
        [-9.0338057013044082e-01, 5.4180672388095326e-02, _G, 0],
        [2.4212380706095346e-01, -1.2232505839045147e+00, 5.4526025533510214e-01, _G]]),
    b=np.array([2.4212380706095346e-01, -1.2232505839045147e+00, 1.5452602553351020e+00, _G]),
    b_hat=np.array([3.7810903145819369e-01, -9.6042292212423178e-02, 0.5,
                    2.1793326075422950e-01]),
    order=3, embedded_order=2, w_method=True,
)
# ROS3Pw (Rang & Angermann 2005): 3 stages, order 3 (embedded 2), A-stable (not L-stable),
# a W-method.
_G = 7.8867513459481287e-01
_ROS3PW = RosenbrockTableau.from_standard(
    "ros3pw",
    alpha=np.array([[0, 0, 0], [1.5773502691896257e+00, 0, 0], [0.5, 0, 0]]),
    gamma_matrix=np.array([[_G, 0, 0], [-1.5773502691896257e+00, _G, 0],
                           [-6.7075317547305480e-01, -1.7075317547305482e-01, _G]]),
    b=np.array([1.0566243270259355e-01, 4.9038105676657971e-02, 8.4529946162074843e-01]),
    b_hat=np.array([-1.7863279495408180e-01, 1 / 3, 8.4529946162074843e-01]),
    order=3, embedded_order=2, w_method=True,
)

TABLEAUS: dict[str, RosenbrockTableau] = {
    "rodas4": RosenbrockTableau("rodas4", 0.25, _RODAS4_A, _RODAS4_C, _RODAS4_M, 4,
                                np.concatenate([_RODAS4_M[:5], [0.0]]), 3),
    "ros4": RosenbrockTableau("ros4", 0.5, _ROS4_A, _ROS4_C, _ROS4_M, 4,
                              _ROS4_M - np.array([17 / 54, 7 / 36, 0.0, 125 / 108]), 3),
    "rodas3": _RODAS3,
    "ros34pw2": _ROS34PW2,
    "ros3pw": _ROS3PW,
}


@dataclass(frozen=True)
class StepControl:
    """Error control of the sub-steps inside one control period (the inputs held).

    A sub-step of size h is accepted when the RMS over the 4n state components of
    ``(x⁺ − x̂⁺) / (atol + rtol · max(|x|, |x⁺|))`` is at most 1 (x̂⁺ the embedded solution);
    the next size is h · min(max_growth, max(max_shrink, safety · err^(−1/(p̂+1)))), p̂ the
    embedded order, and no growth right after a rejection. A period starts with the size the
    last period's first sub-step proposed (at most dt; dt for a step that does not continue
    the last one).

    Attributes:
        rtol: Relative tolerance [-].
        atol: Absolute tolerance, in the state's units [rad] and [rad/s].
        safety: Safety factor on the predicted step size.
        max_growth: Largest factor between consecutive sub-steps.
        max_shrink: Smallest factor between consecutive sub-steps.
        min_step: Floor on the sub-step [s]; asking for less raises
            :class:`~cdm_arm.errors.StepSizeTooSmall`.
    """

    rtol: float = 1e-5
    atol: float = 1e-5
    safety: float = 0.9
    max_growth: float = 5.0
    max_shrink: float = 0.2
    min_step: float = 1e-8

    def __post_init__(self) -> None:
        for name, lo, hi in (("rtol", 0.0, 1.0), ("atol", 0.0, np.inf), ("safety", 0.0, 1.0),
                             ("max_shrink", 0.0, 1.0), ("min_step", 0.0, np.inf)):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and lo < v <= hi and np.isfinite(v)):
                raise ModelError(f"{name} must be a number in ({lo:g}, {hi:g}], got {v!r}",
                                 field=name, value=v)
        if not (isinstance(self.max_growth, int | float) and 1.0 < self.max_growth < np.inf):
            raise ModelError(f"max_growth must be a number > 1, got {self.max_growth!r}",
                             field="max_growth", value=self.max_growth)


@dataclass(frozen=True, eq=False)
class Rollout:
    """States of :meth:`FlexiblePlant.rollout`.

    Attributes:
        t: Times [s], shape ``(K + 1,)``.
        x: States [q, θ, q̇, θ̇] at those times, shape ``(K + 1, 4n)`` (row 0: the start).
        substeps: Accepted sub-steps in total.
        substeps_max: Most accepted sub-steps in one period.
        rejected: Rejected sub-steps in total.
    """

    t: np.ndarray
    x: np.ndarray
    substeps: int
    substeps_max: int
    rejected: int

    @property
    def q(self) -> np.ndarray:
        """Link positions [rad], shape ``(K + 1, n)``."""
        return self.x[:, : self.x.shape[1] // 4]

    @property
    def dq(self) -> np.ndarray:
        """Link velocities [rad/s], shape ``(K + 1, n)``."""
        n = self.x.shape[1] // 4
        return self.x[:, 2 * n : 3 * n]


@dataclass(frozen=True)
class StepInfo:
    """What one :meth:`FlexiblePlant.step_info` call took.

    Attributes:
        substeps: Accepted sub-steps (the fixed count in fixed-step mode).
        rejected: Rejected sub-steps (error control only).
        h_min: Smallest accepted sub-step [s].
    """

    substeps: int
    rejected: int
    h_min: float


class _StepMemory:
    """What the integrator keeps from one control period to the next, used only when the next
    :meth:`FlexiblePlant.step` starts where the last one ended (the same time and state, as
    in a simulation loop; any other start forgets it): the link derivatives ∂q̈/∂q, ∂q̈/∂q̇
    last evaluated (``links``) and the steps they have served (``age``; 0: evaluate at the
    next step), and (error control) the first sub-step of the next period (``carry``; 0: the
    whole period)."""

    def __init__(self) -> None:
        self.forget()

    def forget(self) -> None:
        self.age, self.carry = 0, 0.0
        self.links: tuple[np.ndarray, np.ndarray] | None = None
        self.x_end: np.ndarray | None = None
        self.t_end = math.nan

    def continue_from(self, state: PlantState) -> None:
        if not (state.t == self.t_end and np.array_equal(state.x, self.x_end)):
            self.forget()

    def ended(self, t: float, x: np.ndarray) -> None:
        self.t_end, self.x_end = t, x.copy()

    def aged(self, accepted: bool, reuse: int) -> None:
        """After a step (the kernels' ``_jacobian_aged``): an accepted step ages the link
        derivatives, due again once they have served ``reuse`` steps; a rejected one keeps
        those of its own start (the retry starts there) and drops older ones."""
        if accepted:
            self.age = 0 if self.age >= reuse else self.age + 1
        elif self.age > 1:
            self.age = 0


class FlexiblePlant:
    """Arm + per-joint cable transmission, integrated one control period at a time.

    Args:
        arm: The arm (its Pinocchio model and :attr:`Arm.transmission`).
        method: Rosenbrock tableau name (:data:`TABLEAUS`): ``"ros34pw2"`` (default),
            ``"ros3pw"``, ``"rodas4"``, ``"rodas3"`` or ``"ros4"``.
        substeps: Fixed-step mode: that many equal Rosenbrock steps per call of :meth:`step`
            (default 1). ``None``: error-controlled sub-steps (``control``).
        control: Tolerances and step-size rules of the error-controlled mode (default
            :class:`StepControl`'s); unused in fixed-step mode.
        backend: What :meth:`step` and :meth:`rollout` run: ``"compiled"`` (default) the
            fused engine's kernels (:mod:`cdm_arm.plant.compiled_step`, Pinocchio through the native
            shim; the NumPy step where the shim is unavailable), ``"numpy"`` the NumPy
            reference (:meth:`step_info`, which the reference engine uses). Equal to
            round-off.
        jacobian_reuse: Most steps the link derivatives of the Jacobian serve (W-methods
            only; default :data:`DEFAULT_JACOBIAN_REUSE` for them, 0 for the others: an exact
            Jacobian every step).
    """

    def __init__(self, arm: Arm, method: str = DEFAULT_METHOD,
                 substeps: int | None = DEFAULT_SUBSTEPS,
                 control: StepControl | None = None, backend: str = "compiled",
                 jacobian_reuse: int | None = None) -> None:
        if backend not in ("compiled", "numpy"):
            raise ModelError(f"backend must be 'compiled' or 'numpy', got {backend!r}",
                             field="backend", value=backend)
        self.backend = backend
        self._stepper: object = None  # the compiled plant, built on first use
        if method not in TABLEAUS:
            raise ModelError(
                f"unknown integration method {method!r}; choose one of {sorted(TABLEAUS)}",
                field="method", value=method,
            )
        if substeps is not None and (
            not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1
        ):
            raise ModelError(f"substeps must be an integer >= 1 or None (error control), "
                             f"got {substeps!r}", field="substeps", value=substeps)
        if control is not None and not isinstance(control, StepControl):
            raise ModelError(f"control should be a StepControl, got {type(control).__name__}",
                             field="control")
        self.control = control or StepControl()
        self.jacobian_reuse = self._check_reuse(method, jacobian_reuse)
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
        self._memory = _StepMemory()

    @staticmethod
    def _check_reuse(method: str, reuse: int | None) -> int:
        if reuse is None:
            return DEFAULT_JACOBIAN_REUSE if TABLEAUS[method].w_method else 0
        if not isinstance(reuse, int) or isinstance(reuse, bool) or reuse < 0:
            raise ModelError(f"jacobian_reuse must be an integer >= 0 (steps a Jacobian "
                             f"serves; 0: a new one every step), got {reuse!r}",
                             field="jacobian_reuse", value=reuse)
        if reuse > 1 and not TABLEAUS[method].w_method:
            raise ModelError(f"jacobian_reuse = {reuse} needs a W-method (its order holds with "
                             f"an old Jacobian): {method} is not one; use "
                             + " or ".join(k for k, t in TABLEAUS.items() if t.w_method),
                             field="jacobian_reuse", value=reuse)
        return reuse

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
        ddq = pin.aba(self._model, self._data, q, v, tau_s - self.friction(v) - tau_d,
                      pin.Convention.WORLD)
        ddth = (tau_m - tau_s - self._dm * w) / self._J
        return np.concatenate([v, w, ddq, ddth])

    def jacobian(
        self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(∂f/∂x, f(x)): the exact Jacobian of :meth:`derivative`, and its value at x."""
        return self._jacobian(x, tau_m, tau_d, None)[:2]

    def _jacobian(
        self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray,
        links: tuple[np.ndarray, np.ndarray] | None,
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """(∂f/∂x, f(x), (∂q̈/∂q, ∂q̈/∂q̇)). With ``links`` (the link derivatives of an
        earlier point) those serve and only q̈ and M⁻¹ are evaluated at x (``aba`` then
        ``computeMinverse``, which reuses its factorisation): the cable and friction terms,
        the stiff ones, stay exact."""
        n = self.n
        q, th, v, w = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        tau_s = self._ds * (w - v) + self._ks * (th - q)
        tanh = np.tanh(v / self._vs)
        tau = tau_s - (self._Fv * v + self._Fc * tanh) - tau_d
        if links is None:
            ddq_dq, ddq_dv, minv = pin.computeABADerivatives(self._model, self._data, q, v,
                                                             tau)
            links = (np.array(ddq_dq), np.array(ddq_dv))
        else:
            ddq_dq, ddq_dv = links
            pin.aba(self._model, self._data, q, v, tau, pin.Convention.WORLD)
            minv = pin.computeMinverse(self._model, self._data)
        jac = self._jac_const.copy()
        dfr_dv = self._Fv + self._Fc * (1.0 - tanh * tanh) / self._vs
        jac[2 * n : 3 * n, :n] = ddq_dq - minv * self._ks
        jac[2 * n : 3 * n, n : 2 * n] = minv * self._ks
        jac[2 * n : 3 * n, 2 * n : 3 * n] = ddq_dv - minv * (self._ds + dfr_dv)
        jac[2 * n : 3 * n, 3 * n :] = minv * self._ds
        ddth = (tau_m - tau_s - self._dm * w) / self._J
        f = np.concatenate([v, w, self._data.ddq, ddth])
        return jac, f, links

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
        return self._vector(tau_m, "tau_m"), self._zeros if tau_d is None else self._vector(
            tau_d, "tau_d")

    def _vector(self, v: object, name: str) -> np.ndarray:
        """A finite float array of shape (n,): as is when it already is one (the hot path of
        a Python loop), else through :meth:`Arm.check_q` (its errors)."""
        if (type(v) is np.ndarray and v.shape == (self.n,) and v.dtype == np.float64
                and np.isfinite(v).all()):
            return v
        return self.arm.check_q(v, name)

    def _rosenbrock_step(
        self, x: np.ndarray, tau_m: np.ndarray, tau_d: np.ndarray, h: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """One step of size h: (x⁺, x⁺ − x̂⁺), the new state and the local error estimate.
        The Jacobian's link derivatives ∂q̈/∂q, ∂q̈/∂q̇ are evaluated here when the memory
        says they are due, else those kept there serve (M⁻¹ and the friction slope are always
        of x); the engine's kernels do the same."""
        tab = self.tableau
        mem = self._memory
        jac, f0, links = self._jacobian(x, tau_m, tau_d, None if mem.age == 0 else mem.links)
        if mem.age == 0:
            mem.links, mem.age = links, 1
        lhs = -jac
        lhs[np.diag_indices_from(lhs)] += 1.0 / (h * tab.gamma)
        lu = lu_factor(lhs, check_finite=False)
        ks: list[np.ndarray] = []
        x_new = x.copy()
        err = np.zeros_like(x)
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
            e = tab.m[i] - tab.m_hat[i]
            if e != 0.0:
                err += e * k
        return x_new, err

    @property
    def error_controlled(self) -> bool:
        """Whether :meth:`step` chooses its sub-steps by error control (``substeps=None``)."""
        return self.substeps is None

    def describe(self) -> dict[str, object]:
        """The integrator settings, for a run's metadata."""
        out: dict[str, object] = {"method": self.tableau.name,
                                  "jacobian_reuse": self.jacobian_reuse}
        if self.substeps is None:
            out.update(mode="error-controlled", rtol=self.control.rtol, atol=self.control.atol)
        else:
            out.update(mode="fixed", substeps=self.substeps)
        return out

    def _check_state(self, x: np.ndarray, t: float) -> None:
        bad = ~np.isfinite(x) | (np.abs(x) > DIVERGENCE_LIMIT)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            variable = ("q", "theta", "dq", "dtheta")[i // self.n]
            raise SimulationDiverged(variable, self.arm.joint_names[i % self.n], t, float(x[i]))

    def step(
        self, state: PlantState, tau_m: object, dt: float, tau_d: object = None
    ) -> PlantState:
        """Advance by ``dt`` [s] with ``tau_m`` [N·m] (motor torque) and ``tau_d`` [N·m]
        (link-side disturbance, default zero) held constant over the step (zero-order hold).

        Raises:
            ModelError: a state, torque or ``dt`` of the wrong shape or non-finite.
            SimulationDiverged: the new state is non-finite or larger than
                :data:`DIVERGENCE_LIMIT`; names the variable, joint and time.
            StepSizeTooSmall: (error control) a sub-step below ``control.min_step`` needed.
        """
        stepper = self._compiled()
        if stepper is None:
            return self.step_info(state, tau_m, dt, tau_d)[0]
        tau_m, tau_d = self._check_inputs(state, tau_m, tau_d, dt)
        return PlantState(state.t + dt, stepper.step(state.t, state.x, tau_m, tau_d, float(dt)))

    def rollout(
        self, state: PlantState, tau_m: object, dt: float, tau_d: object = None
    ) -> Rollout:
        """Replay a torque sequence in one call: ``tau_m`` of shape ``(K, n)`` [N·m] (and
        ``tau_d`` likewise, default zero), each held over one period of ``dt`` [s], from
        ``state``. Runs the compiled plant (``backend="compiled"``) or :meth:`step_info`.

        Raises:
            ModelError: inputs of the wrong shape or non-finite.
            SimulationDiverged, StepSizeTooSmall: as :meth:`step`.
        """
        taus = np.array(tau_m, dtype=float)
        if taus.ndim != 2 or taus.shape[1] != self.n or not np.all(np.isfinite(taus)):
            raise ModelError(f"tau_m should be a finite array of shape (K, {self.n}), its "
                             f"shape is {taus.shape}", field="tau_m", value=taus.shape)
        tds = np.zeros_like(taus) if tau_d is None else np.array(tau_d, dtype=float)
        if tds.shape != taus.shape or not np.all(np.isfinite(tds)):
            raise ModelError(f"tau_d should be a finite array of shape {taus.shape}, its "
                             f"shape is {tds.shape}", field="tau_d", value=tds.shape)
        self._check_inputs(state, self._zeros, None, dt)
        t = state.t + np.arange(len(taus) + 1) * dt
        stepper = self._compiled()
        if stepper is not None:
            xs, (total, most, rejected) = stepper.rollout(state.t, np.array(state.x), taus,
                                                          tds, float(dt))
            return Rollout(t, xs, total, most, rejected)
        xs = np.empty((len(taus) + 1, state.x.size))
        xs[0] = state.x
        total = most = rejected = 0
        for k in range(len(taus)):
            state, info = self.step_info(state, taus[k], dt, tds[k])
            xs[k + 1] = state.x
            total, most = total + info.substeps, max(most, info.substeps)
            rejected += info.rejected
        return Rollout(t, xs, total, most, rejected)

    def _compiled(self) -> object:
        """The compiled plant (built once), or None for the NumPy step."""
        if self.backend != "compiled":
            return None
        if self._stepper is None:
            from . import compiled_step as stepper

            lib = stepper.native_library()
            self._stepper = False if lib is None else stepper.CompiledStepper(self, lib)
        return self._stepper or None

    def step_info(
        self, state: PlantState, tau_m: object, dt: float, tau_d: object = None
    ) -> tuple[PlantState, StepInfo]:
        """:meth:`step`, and the sub-steps it took (:class:`StepInfo`)."""
        tau_m, tau_d = self._check_inputs(state, tau_m, tau_d, dt)
        x = np.array(state.x)
        t_new = state.t + dt
        mem = self._memory
        mem.continue_from(state)
        if self.substeps is not None:
            h = dt / self.substeps
            for _ in range(self.substeps):
                x = self._rosenbrock_step(x, tau_m, tau_d, h)[0]
                mem.aged(True, self.jacobian_reuse)
            self._check_state(x, t_new)
            mem.ended(t_new, x)
            return PlantState(t_new, x), StepInfo(self.substeps, 0, h)
        ctl = self.control
        exponent = -1.0 / (self.tableau.embedded_order + 1)
        h = mem.carry if 0.0 < mem.carry <= dt else float(dt)
        done, h_min = 0.0, np.inf
        accepted = rejected = 0
        rejected_last = False
        while True:
            last = h >= (dt - done) * (1.0 - 1e-12)
            if last:
                h = dt - done
            x_new, err = self._rosenbrock_step(x, tau_m, tau_d, h)
            scale = ctl.atol + ctl.rtol * np.maximum(np.abs(x), np.abs(x_new))
            ratio = err / scale
            acc = 0.0
            for r in ratio.tolist():  # summed in index order, as the compiled kernel does, so
                acc += r * r  # that both take the same accept / reject decisions
            norm = math.sqrt(acc / ratio.size)
            if not np.isfinite(norm):
                factor = ctl.max_shrink
            elif norm == 0.0:
                factor = ctl.max_growth
            else:
                factor = min(ctl.max_growth, max(ctl.max_shrink, ctl.safety * norm**exponent))
            ok = bool(np.isfinite(norm) and norm <= 1.0)
            mem.aged(ok, self.jacobian_reuse)
            if ok:
                if accepted == 0:
                    mem.carry = h * factor  # the next period's first sub-step
                accepted += 1
                h_min = min(h_min, h)
                x = x_new
                if last:
                    break
                done += h
                self._check_state(x, state.t + done)
                h *= min(factor, 1.0) if rejected_last else factor
                rejected_last = False
            else:
                rejected += 1
                rejected_last = True
                h *= min(factor, 1.0)
                if h < ctl.min_step:
                    mem.forget()
                    i = int(np.nanargmax(np.abs(np.where(np.isfinite(ratio), ratio, np.inf))))
                    raise StepSizeTooSmall(("q", "theta", "dq", "dtheta")[i // self.n],
                                           self.arm.joint_names[i % self.n], state.t + done,
                                           h, ctl.min_step)
        self._check_state(x, t_new)
        mem.ended(t_new, x)
        return PlantState(t_new, x), StepInfo(accepted, rejected, h_min)

"""The Rosenbrock / W-method tableaus of the plant's integrator: :class:`RosenbrockTableau`
(stages, coefficients, the embedded solution of lower order) and :data:`TABLEAUS`, the methods
by name (ROS34PW2, ROS3Pw, RODAS3, RODAS4, ROS4; Hairer & Wanner, Rang & Angermann).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["RosenbrockTableau", "TABLEAUS"]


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

    def step(self, x: np.ndarray, f0: np.ndarray, h: float,
               derivative: Callable[[np.ndarray], np.ndarray],
               solve: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """One step of size ``h`` from ``x`` (f(x) = ``f0``): (x⁺, x⁺ − x̂⁺), the new state and
        the local error estimate. ``derivative(x)`` is f; ``solve(r)`` is (I/(hγ) − J)⁻¹ r,
        the stage matrix factored by the caller (the plain NumPy steps of the plants; the
        compiled kernels have their own)."""
        ks: list[np.ndarray] = []
        x_new = x.copy()
        err = np.zeros_like(x)
        f = f0
        for i in range(self.stages):
            if i > 0 and self.new_evaluation(i):
                xi = x.copy()
                for j in range(i):
                    if self.a[i, j] != 0.0:
                        xi += self.a[i, j] * ks[j]
                f = derivative(xi)
            rhs = f.copy()
            for j in range(i):
                rhs += (self.c[i, j] / h) * ks[j]
            k = solve(rhs)
            ks.append(k)
            x_new += self.m[i] * k
            e = self.m[i] - self.m_hat[i]
            if e != 0.0:
                err += e * k
        return x_new, err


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

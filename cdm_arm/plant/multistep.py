"""The plant's multistep method for arms that are not stiff at the control period: Adams–
Bashforth–Moulton of order 6 in PECE form, one step per control period, one link evaluation per
step (:data:`MULTISTEP`, run by the kernels of :mod:`cdm_arm.plant.kernels.adams`).

One step from t_n to t_n+1 = t_n + h (h the control period, inputs τ_m, τ_d held)::

    x_p = x_n + h Σ_j β_j g_n−j          (Adams–Bashforth, 6 nodes: order 6)
    f_p = f(x_p)                          (the one evaluation: ``aba`` + ``computeMinverse``)
    x_c = x_n + h (β*_0 f_p + Σ_j β*_j+1 g_n−j)   (Adams–Moulton, 5 nodes + f_p: order 6)
    f_c = f_p + J (x_c − x_p)             (the final E, linearised: |x_c − x_p| ~ 1e-9 relative)

Two things make the history g_n−j fit the current period, whose inputs differ from the past
ones (zero-order hold: f jumps at every period boundary, and a polynomial through the jumps
would lose the order):

1. The inputs enter f linearly: f(x, τ_m, τ_d) = f_0(x) + B τ_m − M⁻¹(q) τ_d (B = J_m⁻¹ on the
   θ̈ rows), so each stored f(x_j, τ_m,j, τ_d,j) is shifted to the current inputs exactly
   (M⁻¹ of the current point for τ_d).
2. The past states lie on trajectories of the old inputs. The history is moved to the
   trajectory of the current inputs through x_n, to first order in the input differences:
   y_j − x_j = e_j with ė = J e + b(t), e(t_n) = 0, b = B (τ_m − τ_m(t)) − M⁻¹ (τ_d − τ_d(t)),
   so e_j = Σ_i≤j e^((j−i)h̄J) h̄ φ₁(h̄J) b_i (h̄ = −h, b_i the difference over the period that
   ended at node i−1), and g_j += J e_j. Only the weighted sums Σ_j β_j e_j enter; they are
   taken to first order in hJ for the corrector, to zeroth for the predictor (whose error
   the corrector multiplies by h β*_0 J): ``_kink_sum`` in the kernels, coefficients in
   :meth:`MultistepMethod.table`. Without this the UR5 closed loop is 1e-6 rad off.

J is the Jacobian of the last evaluation: M⁻¹ and the cable and friction terms of that point
(``aba`` + ``computeMinverse`` every step; an M⁻¹ kept for 50 steps costs 1e-7 rad on UR5),
the link derivatives ∂q̈/∂q, ∂q̈/∂q̇ renewed every ``reuse`` evaluations.

Local error estimate (Milne): C (x_c − x_p), C = C*₇ / (C₇ − C*₇) from the error constants of
the two formulas; a step is accepted when its RMS over the state in the norm
``atol + rtol max(|x_n|, |x_c|)`` is at most 1 (:class:`MultistepMethod`'s tolerance, 1e-9:
far below the Rosenbrock's 1e-5, since the estimate is free and the steps it lets through
are accurate; at 1e-7 a Coulomb reversal or a step of τ_d passes with 1e-7 rad of error). A
rejected step, a period without six nodes (the first five, from the start) and every period
of an element the method does not select run the fallback RODAS4 (order 4, error-controlled
at the plant's tolerances, an exact Jacobian each step: its errors, unlike ROS34PW2's, stay
small enough not to read as kinks in the history); the node of the state it ends at is
evaluated at the start of the next period.

Selection: ABM6 in PECE form is stable for |hλ| up to about 0.52 in the left half-plane near
the imaginary axis (0.70 on the negative real axis; ``benchmarks/multistep_accuracy.py``
prints the boundary). An element runs it only where h |λ|max(∂f/∂x) <= ``stiffness_limit`` at
its start state with q̇ = 0 (where the Coulomb friction's slope F_c / v_s is steepest); every
other element runs the fallback alone, so its results are RODAS4's. The paper's 2-DOF arm
(h |λ|max = 23) never runs it; UR5 and Panda with the default transmission (0.29-0.34) do.
Only the compiled kernels run it (the fused engine with the native shim, the compiled
plant); :meth:`FlexiblePlant.step_info`, the reference engine and the engine without the
native shim run the fallback.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ModelError

if TYPE_CHECKING:
    from .flexible import FlexiblePlant

__all__ = ["MultistepMethod", "MULTISTEP", "adams_weights"]


def _integral_weights(nodes: list[int]) -> list[Fraction]:
    """w_j with ∫_0^1 p(s) ds = Σ_j w_j y_j for the polynomial p through (nodes_j, y_j)."""
    weights = []
    for j, xj in enumerate(nodes):
        coef, den = [Fraction(1)], Fraction(1)
        for i, xi in enumerate(nodes):
            if i != j:
                coef = [(coef[k - 1] if k else 0) - xi * (coef[k] if k < len(coef) else 0)
                        for k in range(len(coef) + 1)]
                den *= xj - xi
        weights.append(sum(c / (k + 1) for k, c in enumerate(coef)) / den)
    return weights


@functools.cache
def _weights(order: int) -> tuple[np.ndarray, np.ndarray, float]:
    return adams_weights(order)


def adams_weights(order: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(β, β*, C): the Adams–Bashforth weights on the nodes 0, −1, …, −(p−1), the Adams–Moulton
    weights on 1, 0, …, −(p−2) (order p each) and Milne's factor C of the estimate
    C (x_c − x_p), from the error constants (the weights' error on s^(p) / p!)."""
    p = order
    ab = _integral_weights([-j for j in range(p)])
    am = _integral_weights([1] + [-j for j in range(p - 1)])

    def error_constant(w: list[Fraction], nodes: list[int]) -> Fraction:
        return Fraction(1, p + 1) - sum(wj * Fraction(x) ** p for wj, x in zip(w, nodes,
                                                                               strict=True))

    c_ab = error_constant(ab, [-j for j in range(p)])
    c_am = error_constant(am, [1] + [-j for j in range(p - 1)])
    return (np.array([float(w) for w in ab]), np.array([float(w) for w in am]),
            float(c_am / (c_ab - c_am)))


@dataclass(frozen=True)
class MultistepMethod:
    """An Adams PECE method with its fallback (the module docstring).

    Attributes:
        name: Method name.
        order: Order p (nodes of the predictor).
        fallback: The Rosenbrock tableau of the periods it does not take.
        rtol: Relative tolerance of its error estimate [-].
        atol: Absolute tolerance of its error estimate [rad], [rad/s].
        stiffness_limit: Largest h |λ|max(∂f/∂x) at the start state (q̇ = 0) for which an
            element runs it [-].
        reuse: Evaluations the link derivatives ∂q̈/∂q, ∂q̈/∂q̇ of its J serve (M⁻¹ and the
            cable and friction terms are of each evaluation).
    """

    name: str
    order: int
    fallback: str
    rtol: float = 1e-9
    atol: float = 1e-9
    stiffness_limit: float = 0.4
    reuse: int = 50

    def table(self) -> np.ndarray:
        """The kernels' table, shape (7, p): β; β*; [C, rtol, atol, reuse, 0, …]; then for
        the predictor (rows 3, 4) and the corrector (rows 5, 6) the coefficients C_r,i =
        Σ_j≥i w_j a_r(j − i) of the kink sums, a_0 = 1, a_1(k) = k + 1/2 (h̄ ∫_0^1
        e^((k+s) h̄J) ds to first order in h̄J), w_j = β_j (j = 1 … p−1) and β*_j+1
        (j = 1 … p−2)."""
        ab, am, c = _weights(self.order)
        p = self.order
        out = np.zeros((7, p))
        out[0], out[1] = ab, am
        out[2, :4] = [c, self.rtol, self.atol, self.reuse]
        for base, w in ((3, {j: ab[j] for j in range(1, p)}),
                        (5, {j: am[j + 1] for j in range(1, p - 1)})):
            for i in range(1, p):
                for j, wj in w.items():
                    if j >= i:
                        out[base:base + 2, i] += wj * np.array([1.0, j - i + 0.5])
        return out

    def stiffness(self, plant: FlexiblePlant, x: np.ndarray, dt: float) -> float:
        """h |λ|max of ∂f/∂x at x with q̇ = 0 (the friction's steepest slope) [-]."""
        n = plant.n
        x0 = np.array(x, dtype=float)
        x0[2 * n : 3 * n] = 0.0
        jac, _ = plant.jacobian(x0, plant.arm.gravity(x0[:n]), np.zeros(n))
        return float(dt * np.abs(np.linalg.eigvals(jac)).max())

    def selects(self, plant: FlexiblePlant, x: np.ndarray, dt: float) -> bool:
        """Whether an element starting at x with period dt [s] runs this method."""
        if not (dt > 0.0 and np.isfinite(dt)):
            raise ModelError(f"dt must be a finite number > 0, got {dt!r}", field="dt",
                             value=dt)
        return self.stiffness(plant, x, dt) <= self.stiffness_limit


#: The multistep methods by name (``FlexiblePlant(arm, "abm6")``, ``[integrator] method``).
MULTISTEP: dict[str, MultistepMethod] = {
    "abm6": MultistepMethod("abm6", 6, "rodas4"),
}
